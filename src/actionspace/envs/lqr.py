"""The paper's LQG system as a ``gymnasium.Env`` (``actionspace/LQR-v0``).

The system (A, B, Q, R, noise, start distribution, K0) is the one the ``lqr``
experiment builds for the same ``seed`` and protocol, so J* and J(K) here are the
experiment's exact numbers.  An episode is ``horizon`` steps:

    reset:  x_1 ~ N(1/sqrt(d) 1, I/d)            (or ``options={"state": x}``)
    step:   reward = -(x'Qx + a'Ra),  x' = A x + B a + xi,  xi ~ N(0, noise_var I)

``info`` of a step holds ``cost`` and the ``noise`` xi drawn, so a step can be replayed
exactly elsewhere (a test checks it against the JAX system).  Randomness comes from
``self.np_random`` (seeded by ``reset(seed=...)``), the system from the constructor's
``seed``, or from ``system=`` (the arrays of :meth:`LQREnv.system_arrays`): then the
environment needs no JAX at all, which keeps the worker processes of a vector
environment light.  Reset with the same seed replays the same start and the same noise.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..config import KEY_INSTANCE, LQR_SEEDS, ConfigError, load_preset, replace_fields
from ..problems.protocols import LQRProtocol


def _protocol(protocol) -> LQRProtocol:
    if isinstance(protocol, LQRProtocol):
        protocol.validate()
        return protocol
    if protocol not in ("faithful", "corrected"):
        raise ConfigError("protocol", protocol, "allowed: faithful, corrected, or an "
                                                "LQRProtocol")
    p = replace_fields(LQRProtocol(), load_preset("lqr")["protocol"][protocol], "protocol")
    p.validate()
    return p


def _jax():
    """JAX and the LQG system's JAX module, imported on first use: an environment built
    from ``system=`` arrays steps without them."""
    import jax

    from ..problems import lqr

    return jax, lqr


SYSTEM_KEYS = ("A", "B", "Q", "R", "K0", "m0", "noise_std", "s0_std")


class LQREnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, dim: int = 100, action_dim: int = 1, horizon: int = 40,
                 seed: int = LQR_SEEDS[0], protocol: str | LQRProtocol = "faithful",
                 system: dict | None = None, action_bound: float | None = None):
        """``action_bound`` b (default None: the true, unbounded problem) makes the action
        space the box [-b, b]^m and clips every action into it before it acts and is
        costed.  Libraries that need a bounded space (Stable-Baselines3's ``check_env``,
        sb3-contrib's ARS) then accept the environment.  Clipping changes the problem:
        a policy whose actions leave the box is no longer linear in effect, so
        ``policy_cost`` and ``optimal_cost`` (which are the unclipped system's) no longer
        give its cost, and ``run gym`` then evaluates by episodes instead of stopping at
        5% of J*.  With b far above the actions a good policy takes the two coincide."""
        for name, v in (("dim", dim), ("action_dim", action_dim), ("horizon", horizon)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(name, v, "must be a positive integer")
        self.protocol = _protocol(protocol)
        self.seed_ = seed
        if system is None:
            system = self._build(seed, dim, action_dim, self.protocol)
        missing = [k for k in SYSTEM_KEYS if k not in system]
        if missing:
            raise ConfigError("system", sorted(system), "missing " + ", ".join(missing))
        self.A, self.B, self.Q, self.R, self.K0, self.m0 = (
            np.asarray(system[k], np.float64) for k in ("A", "B", "Q", "R", "K0", "m0"))
        self.noise_std = float(system["noise_std"])
        self.s0_std = float(system["s0_std"])
        dim, action_dim = self.B.shape
        self.horizon, self.dim, self.action_dim = horizon, dim, action_dim
        self._optimal_cost: float | None = None
        self._system = None
        if action_bound is not None and not (isinstance(action_bound, (int, float))
                                             and not isinstance(action_bound, bool)
                                             and 0 < action_bound < np.inf):
            raise ConfigError("action_bound", action_bound, "a positive finite number, or "
                                                            "None for the unbounded problem")
        self.action_bound = None if action_bound is None else float(action_bound)
        b = np.inf if action_bound is None else self.action_bound
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        self.action_space = spaces.Box(-b, b, (action_dim,), np.float64)
        self._x: np.ndarray | None = None
        self._t = 0

    @staticmethod
    def _build(seed, dim, action_dim, protocol) -> dict:
        jax, lqr = _jax()
        key = jax.random.fold_in(jax.random.key(int(seed)), KEY_INSTANCE)
        sysn = lqr.make_system(key, dim, action_dim, protocol)
        return {k: np.asarray(getattr(sysn, k)) for k in SYSTEM_KEYS}

    def system_arrays(self) -> dict:
        """The system as plain arrays: ``LQREnv(system=env.system_arrays(), ...)`` is the
        same environment, built without JAX."""
        return {"A": self.A, "B": self.B, "Q": self.Q, "R": self.R, "K0": self.K0,
                "m0": self.m0, "noise_std": self.noise_std, "s0_std": self.s0_std}

    @property
    def system(self):
        """The JAX system (``problems.lqr.LQRSystem``) of these arrays (built once)."""
        if self._system is None:
            self._system = _jax()[1].system_from_arrays(self.system_arrays())
        return self._system

    @property
    def optimal_cost(self) -> float:
        """J*(horizon), the optimal non-stationary policy's expected cost (Riccati)."""
        if self._optimal_cost is None:
            problem = _jax()[1].LQRProblem.of(self.protocol)
            self._optimal_cost = float(problem.optimal_costs(self.system, self.horizon)[-1])
        return self._optimal_cost

    def policy_cost(self, K) -> float:
        """J(K), the exact expected cost of a = K x over ``horizon`` steps (the
        experiment's formula under this protocol)."""
        jax, lqr = _jax()
        K = jax.numpy.asarray(np.asarray(K, np.float64).reshape(self.action_dim, self.dim))
        p = lqr.LQRProblem.of(self.protocol)  # the protocol's J(K), through the compiled one
        return float(lqr.policy_cost_jit(self.system, K, self.horizon, p.cross,
                                         p.noise_in_cost))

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
        if self.action_bound is not None:
            a = np.clip(a, -self.action_bound, self.action_bound)
        x = self._x
        cost = float(x @ self.Q @ x + a @ self.R @ a)
        xi = self.noise_std * self.np_random.standard_normal(self.dim)
        self._x = self.A @ x + self.B @ a + xi
        self._t += 1
        truncated = self._t >= self.horizon
        return self._x.copy(), -cost, False, truncated, {"cost": cost, "noise": xi}
