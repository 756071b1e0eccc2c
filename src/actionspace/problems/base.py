"""Oracles at the paper's three information levels, and the sample counter.

An estimator is handed exactly one oracle, of its own level (README, "Adding your own
problem or method"):

=============  ========================================  ==================================
level          the learner sees                           oracle
=============  ========================================  ==================================
``full``       features x and labels y                    :class:`FullOracle`
``action``     x, its own action's reward                  :class:`ActionOracle`
``parameter``  the reward of the parameters it proposes    :class:`ParameterOracle`
=============  ========================================  ==================================

Every oracle response carries ``samples``: the number of samples *that call* served,
counted here and nowhere else (PROTOCOL 0.1).  It is a static Python int, so the
training loop knows a method's samples per update before it runs.  Test-time
evaluation is not an oracle and never counts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .episodic import Returns

Array = jax.Array


class Examples(NamedTuple):
    """Full information: labelled examples."""

    x: Array
    y: Array
    samples: int


class ActionFeedback(NamedTuple):
    """Contextual bandit: contexts, the learner's own actions, and only their rewards."""

    x: Array
    action: Array
    aux: Any
    reward: Array
    samples: int


class ParameterFeedback(NamedTuple):
    """Bandit in parameter space: the return of each proposed parameter vector.

    ``obs`` are the policy inputs the proposals saw (what an RL agent observes as
    states); ARS V2 feeds them to its running normaliser.  Labels are never returned.
    """

    obs: Array
    reward: Array
    samples: int


class Problem:
    """A problem is pure functions of an *instance* pytree (vmappable over seeds).

    Subclasses provide ``make_instance`` (host side, once per seed), ``init_params``,
    ``draw`` (contexts and hidden targets), ``reward``, ``apply`` (the policy's mean
    action), ``loss`` and ``evaluate``.
    """

    name: str = "problem"
    metric: str = "metric"
    higher_is_better: bool = False
    discrete_actions: bool = False  # REINFORCE: categorical (True) or Gaussian policy
    unsupported: tuple[str, ...] = ()  # methods that make no sense here
    obs_skip: int = 0  # leading policy inputs ARS's filter leaves alone (a bias feature)
    # how the runner batches seeds: "vmap" (one batched program) or "map" (one seed after
    # another, each unbatched; faster where a vmapped matmul is slower than several plain
    # ones, as for MNIST's LeNet on XLA:CPU)
    seed_batching: str = "vmap"

    # what the runner asks the class (a problem of yours may keep these defaults) ------
    @classmethod
    def from_config(cls, cfg) -> Problem:
        """The problem a bandit run config (``experiments.bandit.RunConfig``) runs on."""
        return cls()

    @staticmethod
    def run_id(cfg) -> str:
        """Its name in the store (a problem with sizes names them, ``linreg-d100``)."""
        return cfg.experiment

    @staticmethod
    def params_of(cfg) -> int:
        """About how many parameters it learns (orders a sweep's jobs, sizes tuning jobs)."""
        return 1

    @staticmethod
    def memory(cfg, batch: int, dirs: int, item: int) -> tuple[int, int, str, Any]:
        """(bytes per seed, bytes once, the setting that sets them, its value): the size
        check before a run (default: nothing to check)."""
        return 0, 0, "problem", cfg.experiment

    def coords(self) -> dict[str, Any]:
        return {}

    # data shared by every seed (passed to the compiled loop once, not per seed) ----------
    def shared_data(self) -> Any:
        return None

    def bind(self, shared: Any, inst: Any) -> Any:
        """The instance the problem's functions see: this seed's part plus the shared part."""
        return inst

    # the policy in the three roles ------------------------------------------------------
    def train_apply(self, params, x, key):
        """The model in training mode (stochastic layers such as dropout use ``key``)."""
        return self.apply(params, x)

    def param_policy(self, params, x, key, t):
        """The action a parameter vector takes when ARS scores it (update index ``t``)."""
        return self.apply(params, x)

    # oracles -------------------------------------------------------------------------
    def full_oracle(self, inst) -> FullOracle:
        return FullOracle(self, inst)

    def action_oracle(self, inst) -> ActionOracle:
        return ActionOracle(self, inst)

    def parameter_oracle(self, inst) -> ParameterOracle:
        return ParameterOracle(self, inst)

    def oracle(self, level: str, inst):
        return {"full": self.full_oracle, "action": self.action_oracle,
                "parameter": self.parameter_oracle}[level](inst)


class FullOracle:
    """Supervised learning: ``examples(key, n)`` returns n labelled examples."""

    level = "full"

    def __init__(self, problem: Problem, inst):
        self._p, self._inst = problem, inst
        self.apply = problem.apply
        self.train_apply = problem.train_apply
        self.loss = problem.loss

    def examples(self, key, n: int) -> Examples:
        x, y = self._p.draw(self._inst, key, n)
        return Examples(x=x, y=y, samples=n)


class ActionOracle:
    """Contextual bandit: the oracle draws n contexts, the learner acts, rewards return.

    ``act(key, x) -> (action, aux)`` is the learner's (stochastic) policy; ``aux`` is
    anything it wants back (its mean action, or the vjp of its log-probabilities).
    The hidden targets stay here.
    """

    level = "action"

    def __init__(self, problem: Problem, inst):
        self._p, self._inst = problem, inst
        self.apply = problem.apply
        self.train_apply = problem.train_apply

    def query(self, key, n: int, act: Callable) -> ActionFeedback:
        k_ctx, k_act = jax.random.split(key)
        x, hidden = self._p.draw(self._inst, k_ctx, n)
        action, aux = act(k_act, x)
        reward = self._p.reward(action, hidden)
        return ActionFeedback(x=x, action=action, aux=aux, reward=reward, samples=n)


class ParameterOracle:
    """Bandit feedback on parameters: ``query(key, params, policy)``.

    ``params`` has leading shape ``(k, m)``: k fresh contexts (one per direction, as in
    the authors' ARS), each scored under its m parameter vectors (m = 2 for the +/-
    pair).  ``policy(params, x, key) -> action``.  Serves ``k * m`` samples.
    """

    level = "parameter"

    def __init__(self, problem: Problem, inst):
        self._p, self._inst = problem, inst

    def query(self, key, params, policy: Callable) -> ParameterFeedback:
        lead = jax.tree_util.tree_leaves(params)[0].shape
        k, m = lead[0], lead[1]
        k_ctx, k_act = jax.random.split(key)
        x, hidden = self._p.draw(self._inst, k_ctx, k)
        act_keys = jax.random.split(k_act, (k, m))

        def one_context(p_k, x_k, h_k, keys_k):
            def one_param(p, key_):
                a = policy(p, x_k[None], key_)
                return self._p.reward(a, jax.tree_util.tree_map(lambda h: h[None], h_k))[0]

            return jax.vmap(one_param)(p_k, keys_k)

        reward = jax.vmap(one_context)(params, x, hidden, act_keys)
        return ParameterFeedback(obs=x, reward=reward, samples=k * m)

    def returns(self, policy: Callable, thetas, pstate, key, horizon: int = 1,
                visited: bool = False) -> Returns:
        """The episodic oracles' parameter-level call, for a bandit (H = 1): ``thetas``
        (2N, ...) are N +/- pairs, row k and row N + k scored on context k (the authors'
        ARS); ``policy(theta, x, key)`` (``pstate`` is already bound into it).  The
        returns come back in the rows' order; ``visited`` gives the N contexts."""
        n = jax.tree_util.tree_leaves(thetas)[0].shape[0]
        if horizon != 1 or n % 2:
            raise ValueError(f"a bandit scores +/- pairs at H = 1, not {n} rows at H = {horizon}")
        pairs = jax.tree_util.tree_map(
            lambda a: jnp.swapaxes(a.reshape((2, n // 2) + a.shape[1:]), 0, 1), thetas)
        fb = self.query(key, pairs, policy)
        return Returns(jnp.concatenate([fb.reward[:, 0], fb.reward[:, 1]]),
                       (fb.obs, None) if visited else None, fb.samples)
