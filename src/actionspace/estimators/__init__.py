"""Gradient estimators, one module per information level (the paper's subject).

An estimator is shaped like an optax transformation (README, "Adding your own problem or
method"):

* ``init(params) -> state``
* ``estimate(key, params, state, oracle) -> (direction, state, samples)``: a descent
  direction for an optax optimizer, the new state, and the samples its oracle calls
  served (summed from the oracle's own counts, never computed here).
* ``obs_norm(state)``: the observation normaliser the current policy applies, or None.
* ``test_batch``: the method's training batch size (the code's test batch, Q9).

An estimator with ``own_step = True`` (ARS) instead takes its step itself, with the
episodic estimators' ``update(state, oracle, key_alg, key_env, H) -> (state, samples)``
and ``gain(state)``; it is one class for bandit and episodic problems alike.
"""

from .action import CategoricalReinforce, NaturalReinforce, Reinforce
from .full import SGD, Newton
from .parameter import ARS, RunningStat

__all__ = ["ARS", "CategoricalReinforce", "SGD", "Newton", "NaturalReinforce", "Reinforce",
           "RunningStat"]
