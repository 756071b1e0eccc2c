"""The paper's LQG system as a JAX episodic problem: ``run gym`` and ``compare`` on it
with any policy class, every update and evaluation compiled.

    actionspace run gym --env actionspace.problems.lqg_task:LQGTask \
        --env-kwargs '{"dim": 100, "horizon": 40}' --policy mlp:16 --methods ars_v1t,exact

The system is ``actionspace/LQR-v0``'s (``envs/lqr.LQREnv``) for the same ``seed`` and
protocol, that is the ``lqr`` experiment's, and the same for every run seed.  The reward
is -(x'Qx + a'Ra); ``optimal_cost`` is J* at ``horizon`` (the Riccati recursion) with the
process noise's cost included whatever the protocol says (a sampled return pays it), so
a run's return is comparable with -J*: ``run.target_return = -(1 + 0.05) J*`` stops a run
within 5% of the optimum, as ``run lqr`` does with the exact J(K) of a linear gain (an
MLP has no exact J, so here every policy is judged by its evaluation episodes).

The paper starts every learner from the gain K0 = 0.01 (1, ..., 1), whose cost is
far from J* (656 against 41.3 for the default system, the process noise's cost
included), while the zero policy is within 0.02% of J*: started at zero, as ``run gym``
starts every policy class, there would be nothing to learn.  So the environment adds the
paper's feedback to every action, a_env = a + K0 x (``start="paper"``, the default): the
policy learns the residual, every policy class starts where the paper's gain does, and a
linear policy's problem is the paper's exactly (its K is the paper's K - K0; ARS's,
REINFORCE's and ExAct's updates do not depend on that shift).  ``start="zero"`` drops it.
"""

from __future__ import annotations

from ..config import LQR_SEEDS, ConfigError
from ..envs.lqr import LQREnv
from .lqr import LQRProblem, optimal_costs


class LQGTask(LQRProblem):
    """LQG for ``run gym``: sizes, ``horizon``, ``make_instance`` (the one system)."""

    def __init__(self, dim: int = 100, action_dim: int = 1, horizon: int = 40,
                 seed: int = LQR_SEEDS[0], protocol: str = "faithful", start: str = "paper"):
        if start not in ("paper", "zero"):
            raise ConfigError("start", start, "paper (actions added to K0 x, the paper's "
                                              "starting gain) or zero")
        env = LQREnv(dim=dim, action_dim=action_dim, horizon=horizon, seed=seed,
                     protocol=protocol)
        self.start = start
        super().__init__(env.protocol.policy_cost, env.protocol.cost_noise)
        self.obs_dim, self.action_dim, self.horizon = env.dim, env.action_dim, horizon
        self.system = env.system
        # the sampled returns pay the process noise: J* with it, under either protocol
        self.optimal_cost = float(optimal_costs(self.system, horizon, True)[-1])

    def make_instance(self, key):
        return self.system

    def step(self, sys, x, a, xi):
        if self.start == "paper":  # the policy's action on top of the paper's K0 x
            a = a + x @ sys.K0.T
        return super().step(sys, x, a, xi)
