"""The paper's LQG system as a ``gymnasium.Env`` (``actionspace/LQR-v0``).

The system (A, B, Q, R, noise, start distribution, K0) is the one the ``lqr``
experiment builds for the same ``seed`` and protocol, so J* and J(K) here are the
experiment's exact numbers.  An episode is ``horizon`` steps:

    reset:  x_1 ~ N(1/sqrt(d) 1, I/d)            (or ``options={"state": x}``)
    step:   reward = -(x'Qx + a'Ra),  x' = A x + B a + xi,  xi ~ N(0, noise_var I)

``info`` of a step holds ``cost`` and the ``noise`` xi drawn, so a step can be replayed
exactly elsewhere (a test checks it against the JAX system).  Randomness comes from
``self.np_random`` (seeded by ``reset(seed=...)``), the system from the constructor's
``seed``.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from ..config import LQR_SEEDS, LQRProtocol, load_preset, replace_fields


def _protocol(protocol) -> LQRProtocol:
    if isinstance(protocol, LQRProtocol):
        protocol.validate()
        return protocol
    from ..config import ConfigError

    if protocol not in ("faithful", "corrected"):
        raise ConfigError("protocol", protocol, "allowed: faithful, corrected, or an "
                                                "LQRProtocol")
    p = replace_fields(LQRProtocol(), load_preset("lqr")["protocol"][protocol], "protocol")
    p.validate()
    return p


class LQREnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, dim: int = 100, action_dim: int = 1, horizon: int = 40,
                 seed: int = LQR_SEEDS[0], protocol: str | LQRProtocol = "faithful"):
        from ..config import ConfigError
        from ..lqr.experiment import KEY_SYSTEM
        from ..lqr.system import make_system, optimal_costs

        for name, v in (("dim", dim), ("action_dim", action_dim), ("horizon", horizon)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(name, v, "must be a positive integer")
        self.protocol = _protocol(protocol)
        key = jax.random.fold_in(jax.random.key(int(seed)), KEY_SYSTEM)
        self.system = make_system(key, dim, action_dim, self.protocol)
        sysn = jax.tree_util.tree_map(np.asarray, self.system)
        self.A, self.B, self.Q, self.R = sysn.A, sysn.B, sysn.Q, sysn.R
        self.K0 = sysn.K0
        self.noise_std = float(sysn.noise_std)
        self.m0, self.s0_std = sysn.m0, float(sysn.s0_std)
        self.horizon, self.dim, self.action_dim = horizon, dim, action_dim
        noise = self.protocol.cost_noise == "included"
        self.optimal_cost = float(optimal_costs(self.system, horizon, noise)[-1])
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, (action_dim,), np.float64)
        self._x: np.ndarray | None = None
        self._t = 0

    def policy_cost(self, K) -> float:
        """J(K), the exact expected cost of a = K x over ``horizon`` steps (the
        experiment's formula under this protocol)."""
        from ..lqr.system import policy_cost

        K = jnp.asarray(np.asarray(K, np.float64).reshape(self.action_dim, self.dim))
        p = self.protocol
        return float(policy_cost(self.system, K, self.horizon, p.policy_cost == "exact",
                                 p.cost_noise == "included"))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "state" in options:
            x = np.asarray(options["state"], np.float64).reshape(self.dim)
        else:
            x = self.m0 + self.s0_std * self.np_random.standard_normal(self.dim)
        self._x, self._t = x, 0
        return x.copy(), {}

    def step(self, action):
        if self._x is None:
            raise RuntimeError("call reset() before step()")
        if self._t >= self.horizon:
            raise RuntimeError(f"the episode ended after {self.horizon} steps: call reset()")
        a = np.asarray(action, np.float64).reshape(self.action_dim)
        x = self._x
        cost = float(x @ self.Q @ x + a @ self.R @ a)
        xi = self.noise_std * self.np_random.standard_normal(self.dim)
        self._x = self.A @ x + self.B @ a + xi
        self._t += 1
        truncated = self._t >= self.horizon
        return self._x.copy(), -cost, False, truncated, {"cost": cost, "noise": xi}
