"""Making the environment a run names: a gymnasium id, ``package.module:Class`` or
``path/to/file.py:Class``, without importing JAX (``actionspace eval`` acts with NumPy)."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np

from ..config import KEY_INSTANCE, ConfigError
from ..plugins import load_object, source_digest


class EnvFactory:
    """Makes the environment ``spec`` with ``kwargs``; picklable, so spawned workers of
    an async vector environment can call it.  ``actionspace/...`` ids import
    ``actionspace.envs`` (no JAX) first."""

    def __init__(self, spec: str, kwargs: dict | None = None):
        self.spec, self.kwargs = spec, dict(kwargs or {})

    def __call__(self):
        import gymnasium as gym

        if self.spec.startswith("actionspace/"):
            importlib.import_module("actionspace.envs")
        cls = env_class(self.spec)
        if cls is not None:
            obj = cls(**self.kwargs)
            return JaxEpisodicEnv(obj) if not isinstance(obj, gym.Env) else obj
        quiet_mujoco_deprecations(self.spec)
        return gym.make(self.spec, **self.kwargs)


# MuJoCo warnings about gymnasium's own model files that change nothing here: mujoco >= 3.3
# prints the first at every compile of HalfCheetah, Hopper, Walker2d, ... (their XML sets
# ``settotalmass``), once per environment made, thousands of lines in a sweep's log
KNOWN_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def quiet_mujoco_deprecations(spec: str) -> None:
    """Before making a gymnasium MuJoCo environment: drop MuJoCo's warnings of
    KNOWN_MUJOCO_WARNINGS; every other warning is passed on (to the handler that was
    installed, else printed as MuJoCo prints it).  Installed once per process."""
    import sys

    if spec.startswith("actionspace/") or ":" in spec or (
            "mujoco" not in sys.modules and importlib.util.find_spec("mujoco") is None):
        return
    import mujoco

    prev = mujoco.get_mju_user_warning()
    if getattr(prev, "_actionspace", False):
        return

    def handler(msg: str) -> None:
        if any(k in msg for k in KNOWN_MUJOCO_WARNINGS):
            return
        if prev is not None:
            prev(msg)
        else:
            print(f"WARNING: {msg}", file=sys.stderr, flush=True)

    handler._actionspace = True
    mujoco.set_mju_user_warning(handler)


class JaxEpisodicEnv:
    """A JAX episodic problem (``problems.episodic.Episodic`` with ``obs_dim``,
    ``action_dim``, ``horizon`` and ``make_instance(key)``) as the runner sees it: its
    spaces and sizes.  Its updates and evaluations run compiled, through its
    ``JaxOracle``, not on the host."""

    spec = None

    def __init__(self, problem):
        from gymnasium import spaces

        for attr in ("obs_dim", "action_dim", "make_instance"):
            if not hasattr(problem, attr):
                raise ConfigError("env", type(problem).__name__,
                                  f"a JAX episodic problem needs {attr}")
        self.problem, self.unwrapped = problem, self
        self.horizon = getattr(problem, "horizon", None)
        self.observation_space = spaces.Box(-np.inf, np.inf, (problem.obs_dim,), np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, (problem.action_dim,), np.float64)
        self._inst = self._x = self._k_xi = None
        self._t = 0

    # one episode at a time on the host, as gymnasium's reset / step, for ``eval`` (a run
    # trains and evaluates compiled, through the problem's JaxOracle)
    def for_run(self, seed: int) -> None:
        """Episodes on the instance the run of seed ``seed`` trained on (``make_instance``
        of its instance key)."""
        import jax

        key = jax.random.fold_in(jax.random.key(int(seed)), KEY_INSTANCE)
        self._inst = self.problem.make_instance(key)

    def reset(self, seed: int | None = None, options=None):
        """The start state of the episode from key(seed), drawn as the JAX oracle draws
        one rollout's: (start key, noise key) = split(key)."""
        import jax

        if self._inst is None:
            self.for_run(0)
        k_x1, self._k_xi = jax.random.split(jax.random.key(0 if seed is None else int(seed)))
        self._x = self.problem.reset(self._inst, k_x1, 1)
        self._t = 0
        return np.asarray(self._x[0], np.float64), {}

    def step(self, action):
        import jax.numpy as jnp

        a = jnp.asarray(np.asarray(action, np.float64).reshape(1, -1))
        xi = self.problem.noise(self._inst, self._k_xi, self._t, 1)
        self._x, r = self.problem.step(self._inst, self._x, a, xi)
        self._t += 1
        done = self.horizon is not None and self._t >= self.horizon
        return np.asarray(self._x[0], np.float64), float(np.asarray(r).reshape(-1)[0]), \
            False, done, {}

    def close(self) -> None:
        pass


def env_class(spec: str):
    """The class ``package.module:Class`` names, or None for a gymnasium id."""
    import gymnasium as gym

    if ":" not in spec or not spec.rsplit(":", 1)[1].isidentifier():
        return None  # an id, or gymnasium's own "module:env-id" form
    cls = load_object(spec, "env")
    mod, name = spec.rsplit(":", 1)
    # a JAX episodic problem's module imported actionspace.problems.episodic itself: this
    # module stays free of JAX (``actionspace eval`` acts with NumPy)
    episodic = sys.modules.get("actionspace.problems.episodic")
    kinds = (gym.Env,) + (() if episodic is None else (episodic.Episodic,))
    if not (isinstance(cls, type) and issubclass(cls, kinds)):
        raise ConfigError("env", spec, f"{mod}.{name} is not a gymnasium.Env subclass (nor "
                          "an actionspace Episodic problem)")
    return cls


def env_code(spec: str) -> dict[str, str]:
    """``{"env_code": DIGEST}`` for an environment class of yours (the SHA-256 of its
    file), so that editing it reruns its runs; ``{}`` for a gymnasium id or a class of
    actionspace's own."""

    cls = env_class(spec)
    digest = None if cls is None else source_digest(cls)
    return {} if digest is None else {"env_code": digest}


def make_env(spec: str, kwargs: dict | None = None):
    """The environment, or a one-line error naming ``env``."""
    import gymnasium as gym

    try:
        return EnvFactory(spec, kwargs)()
    except ConfigError:
        raise
    except gym.error.DependencyNotInstalled as e:
        extra = " (pip install 'actionspace[mujoco]')" if "mujoco" in str(e).lower() else ""
        raise ConfigError("env", spec, f"needs a package that is not installed{extra}: "
                                       f"{e}") from None
    except gym.error.Error as e:
        raise ConfigError("env", spec, f"gymnasium cannot make it: {e}") from None
    except TypeError as e:
        raise ConfigError("env-kwargs", json.dumps(kwargs or {}), str(e)) from None


def _check_spaces(spec: str, env) -> None:
    from gymnasium import spaces

    for what, space in (("observation", env.observation_space), ("action", env.action_space)):
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ConfigError("env", spec, f"needs a 1-D Box {what} space (a linear policy); "
                              f"it has {space}")


def check_horizon(env: str, e, h) -> None:
    """A horizon beyond the environment's own episode limit would be recorded but never
    reached: refused, with the way to lift the limit."""
    limit = getattr(e.spec, "max_episode_steps", None) if e.spec is not None else None
    if limit is not None and isinstance(h, int | float) and h > limit:
        raise ConfigError("horizon", h, f"{env} ends every episode after {limit} steps (its "
                          f"TimeLimit): give at most {limit}, or lift the limit with --env-kwargs "
                          f"'{{\"max_episode_steps\": {int(h)}}}'")
