"""Gradient estimators, one module per information level (the paper's subject).

An estimator is shaped like an optax transformation (DESIGN.md):

* ``init(params) -> state``
* ``estimate(key, params, state, oracle) -> (direction, state, samples)``: a descent
  direction for an optax optimizer, the new state, and the samples its oracle calls
  served (summed from the oracle's own counts, never computed here).
* ``obs_norm(state)``: the observation normaliser the current policy applies, or None.
* ``test_batch``: the method's training batch size (the code's test batch, Q9).
"""

from .action import CategoricalReinforce, NaturalReinforce, Reinforce
from .full import SGD, Newton
from .parameter import ARS, RunningStat

__all__ = ["ARS", "CategoricalReinforce", "SGD", "Newton", "NaturalReinforce", "Reinforce",
           "RunningStat"]
