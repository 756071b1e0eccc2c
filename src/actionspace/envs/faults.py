"""Faults of an environment, named: what the episodic interface needs of a gymnasium
environment, checked where the runner and ``eval`` step it, and one line saying which
environment, which call, which step and what was wrong when it does not hold.

The interface: ``reset(seed=s)`` returns ``(observation, info)``; ``step(a)`` returns
``(observation, reward, terminated, truncated, info)``; an observation has the shape of
``observation_space``; a reward is one number; both are finite.  A non-finite value the
environment returns for a finite policy is its fault, not the method diverging.

NumPy only (``eval`` acts without JAX)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import RunFault


class EnvFault(RunFault):
    """The environment broke the episodic interface (a raise, a wrong shape, an old-API
    return, a non-finite value)."""


def _what(value: Any) -> str:
    if isinstance(value, tuple):
        return f"a tuple of {len(value)}"
    shape = np.shape(value) if isinstance(value, np.ndarray | list | float | int) else None
    return f"{type(value).__name__}" + (f" of shape {shape}" if shape else "")


def raised(err: BaseException | None) -> str:
    """``raised TypeName: the message's first line`` (``failed`` without an error)."""
    if err is None:
        return "failed"
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return f"raised {type(err).__name__}" + (f": {text}" if text else "")


def reset_fault(name: str, seed: int, out: Any, err: BaseException | None,
                obs_shape: tuple) -> EnvFault:
    """The fault of a ``reset(seed=...)`` that raised ``err`` or returned ``out``."""
    where = f"{name}: reset(seed={int(seed)})"
    if err is not None and out is None:
        return EnvFault(f"{where} {raised(err)}")
    if not (isinstance(out, tuple) and len(out) == 2):
        return EnvFault(f"{where} returned {_what(out)}; gymnasium's reset returns "
                        "(observation, info) (the old gym API returned the observation alone)")
    return obs_fault(where, "returned", out[0], obs_shape) or EnvFault(
        f"{where} returned a value the runner could not store ({raised(err)})" if err else
        f"{where} failed")


def step_fault(name: str, t: int, seed: int, out: Any, err: BaseException | None,
               obs_shape: tuple) -> EnvFault:
    """The fault of step ``t`` of the episode from ``reset(seed=seed)``: the step raised
    ``err`` (``out`` None) or returned ``out``, which could not be read."""
    where = f"{name}: step {int(t)} of the episode from reset(seed={int(seed)})"
    if out is None:
        return EnvFault(f"{where} {raised(err)}")
    if not (isinstance(out, tuple) and len(out) == 5):
        old = " (the old gym API: observation, reward, done, info)" if (
            isinstance(out, tuple) and len(out) == 4) else ""
        return EnvFault(f"{where} returned {_what(out)}{old}; gymnasium's step returns "
                        "(observation, reward, terminated, truncated, info)")
    fault = obs_fault(where, "returned", out[0], obs_shape)
    if fault is not None:
        return fault
    if np.ndim(out[1]) != 0 and np.size(out[1]) != 1:
        return EnvFault(f"{where} returned a reward of shape {np.shape(out[1])}; a reward is "
                        "one number")
    return EnvFault(f"{where} returned what the runner could not read"
                    + (f" ({raised(err)})" if err is not None else ""))


def obs_fault(where: str, verb: str, obs: Any, obs_shape: tuple) -> EnvFault | None:
    """None if ``obs`` has the observation space's shape, else its fault."""
    try:
        shape = np.shape(obs)
    except ValueError:  # a ragged list
        shape = None
    if shape != tuple(obs_shape):
        return EnvFault(f"{where} {verb} an observation of shape {shape}; its "
                        f"observation_space has shape {tuple(obs_shape)}")
    return None


def check_reset(env, seed: int, name: str, obs_shape: tuple) -> np.ndarray:
    """``env.reset(seed=seed)``'s observation, checked (shape, finite)."""
    out = None
    try:
        out = env.reset(seed=int(seed))
        obs, _ = out
    except Exception as err:  # noqa: BLE001  (the environment's own code)
        raise reset_fault(name, seed, out, err, obs_shape) from err
    fault = obs_fault(f"{name}: reset(seed={int(seed)})", "returned", obs, obs_shape)
    if fault is not None:
        raise fault
    obs = np.asarray(obs, np.float64)
    if not np.isfinite(obs).all():
        raise EnvFault(f"{name}: reset(seed={int(seed)}) returned a non-finite observation "
                       f"{_first_bad(obs)}")
    return obs


def check_step(env, action, name: str, t: int, seed: int, obs_shape: tuple):
    """``env.step(action)`` read as (observation, reward, terminated, truncated), checked
    (the shapes; a finite observation and reward after a finite action)."""
    out = None
    try:
        out = env.step(action)
        obs, r, term, trunc, _ = out
        reward = float(r)
    except Exception as err:  # noqa: BLE001  (the environment's own code)
        raise step_fault(name, t, seed, out, err, obs_shape) from err
    fault = obs_fault(f"{name}: step {t} of the episode from reset(seed={int(seed)})",
                      "returned", obs, obs_shape)
    if fault is not None:
        raise fault
    obs = np.asarray(obs, np.float64)
    if not (np.isfinite(obs).all() and np.isfinite(reward)) and np.isfinite(
            np.asarray(action, np.float64)).all():
        raise nonfinite_fault(name, t, int(seed), obs, reward)
    return obs, reward, bool(term), bool(trunc)


def _first_bad(x: np.ndarray) -> str:
    i = int(np.argmax(~np.isfinite(x.reshape(-1))))
    return f"(component {i} is {x.reshape(-1)[i]})"


def nonfinite_fault(name: str, t: int, seed: int, obs: np.ndarray | None,
                    reward: float | None) -> EnvFault:
    where = f"{name}: step {int(t)} of the episode from reset(seed={int(seed)})"
    if reward is not None and not np.isfinite(reward):
        return EnvFault(f"{where} returned the reward {reward} for a finite action")
    return EnvFault(f"{where} returned a non-finite observation {_first_bad(obs)} for a "
                    "finite action")


def check_episodes(name: str, seeds, xs: np.ndarray, rs: np.ndarray, alive: np.ndarray,
                   first: np.ndarray, action_at) -> None:
    """After a batch of episodes: every state visited (xs, (H, n, d)) and every reward
    (rs, (H, n)) while alive is finite, else the first that is not is the environment's
    fault if the action of that step (``action_at(t)``: the (n, m) actions at step t,
    recomputed) was finite; a non-finite action is the method's (its divergence is for
    the stop rules).  Cheap when all is finite (three vectorised checks)."""
    if np.isfinite(rs).all() and np.isfinite(xs).all() and np.isfinite(first).all():
        return
    if not np.isfinite(first).all():
        i = int(np.argmax(~np.isfinite(first).all(axis=1)))
        raise EnvFault(f"{name}: reset(seed={int(seeds[i])}) returned a non-finite "
                       f"observation {_first_bad(first[i])}")
    live = alive > 0
    bad_r = live & ~np.isfinite(rs)
    bad_x = live & ~np.isfinite(xs).all(axis=2)
    # a state at step t came from step t - 1; a reward at step t from step t
    steps = [(t, i, "reward") for t, i in zip(*np.nonzero(bad_r), strict=True)]
    steps += [(t - 1, i, "obs") for t, i in zip(*np.nonzero(bad_x), strict=True)]
    if not steps:
        return  # only rows past an episode's end: never read
    t, i, kind = min(steps)
    if t < 0:  # the first state: reset's
        raise EnvFault(f"{name}: reset(seed={int(seeds[i])}) returned a non-finite "
                       f"observation {_first_bad(xs[0, i])}")
    if not np.isfinite(action_at(t)[i]).all():
        return  # the method's action: not the environment's fault
    if kind == "reward":
        raise nonfinite_fault(name, t, int(seeds[i]), None, float(rs[t, i]))
    raise nonfinite_fault(name, t, int(seeds[i]), xs[t + 1, i], None)
