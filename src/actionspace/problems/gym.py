"""Any gymnasium environment as an episodic problem: the oracles, host side.

:class:`GymOracle` answers the same three calls as the JAX oracle
(``problems/episodic.py``): ``returns`` (parameter level), ``rollouts`` (action level)
and ``replays`` (ExAct), by stepping a gymnasium vector environment.  The policy and
the estimator's per-step terms are the estimator's own JAX functions, compiled once;
only the environment steps on the host.

* One episode per proposed policy or trajectory, from ``reset(seed=s)`` with seeds
  drawn from the update's environment key, so a run is a pure function of its seed
  (and the environment's own determinism).
* An episode ends when the environment says terminated or truncated, or after the
  run's horizon H.  One sample = one step inside an episode, counted here; the steps a
  vector environment takes after one of its members has ended (it keeps stepping all of
  them) are thrown away, not counted.
* Episodes run ``num_envs`` at a time; the policy is always evaluated on the full batch
  (rows of episodes not in this chunk are zeros and discarded), so the random draws and
  the results do not depend on ``num_envs``.
* ExAct replays its base rollout's actions from ``reset(seed=s)`` with the base's seed
  (common random numbers).  Every replay's start state is compared with the base's; a
  mismatch stops the run with :class:`ReplayError` naming the environment.  Before the
  first replay, :meth:`GymOracle.check_replay` also replays a whole episode of the
  current policy and compares every state (those steps are reported, not counted as
  learning samples).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import rng
from ..config import RunFault
from ..envs.faults import EnvFault, check_episodes, check_reset, raised, step_fault
from .episodic import Replays, Returns

# compiled functions by (function, static arguments, generator), for every oracle of the
# process: the functions are the estimators' bound methods (``methods.build_episodic``
# returns one estimator per configuration) and module functions, so a second run of a
# configuration compiles nothing
_COMPILED: dict[Any, Any] = {}


class ReplayError(RunFault):
    """A replay from the same seed did not meet the same states."""


class EnvList:
    """Environments stepped one after another in this process: the calls of gymnasium's
    ``SyncVectorEnv`` that the oracle makes (``reset(seed=[...])``, ``step(actions)``,
    ``single_action_space``, ``close``) without its per-call bookkeeping (infos, autoreset
    masks, which cost more than a MuJoCo step at N = 1), and a member whose episode has
    ended is not stepped again until the next reset (its row keeps its last state, with
    reward 0 and terminated).  Every episode the oracle runs starts with a reset, so no
    autoreset is needed, and the states, rewards and counts are those of the vector env.
    """

    def __init__(self, fns: list[Callable[[], Any]], name: str = "the environment"):
        self.envs = [f() for f in fns]
        self.name = name  # in the faults' lines
        self.single_action_space = self.envs[0].action_space
        self.single_observation_space = self.envs[0].observation_space
        self.obs_shape = tuple(self.single_observation_space.shape)
        self.num_envs = len(self.envs)
        self._done = np.zeros(self.num_envs, bool)
        self._obs = None

    def reset(self, seed):
        self._obs = np.array([check_reset(e, s, self.name, self.obs_shape)
                              for e, s in zip(self.envs, seed, strict=True)], np.float64)
        self._done[:] = False
        return self._obs.copy(), {}

    def step(self, actions, t: int = 0, seeds=None):
        n = self.num_envs
        r, term, trunc = np.zeros(n), self._done.copy(), np.zeros(n, bool)
        for i, env in enumerate(self.envs):
            if self._done[i]:
                continue
            out = None
            try:
                out = env.step(actions[i])
                o, r[i], term[i], trunc[i], _ = out
                if getattr(o, "shape", self.obs_shape) != self.obs_shape:
                    raise ValueError("shape")
                self._obs[i] = o
            except Exception as err:  # noqa: BLE001  (the environment's own code)
                seed = -1 if seeds is None else seeds[i]
                raise step_fault(self.name, t, seed, out, err, self.obs_shape) from err
            self._done[i] = term[i] or trunc[i]
        return self._obs.copy(), r, term, trunc, {}

    def episodes(self, seeds, act, stop, shift: float, xs, rs, alive_all) -> np.ndarray:
        """The oracle's episodes when every member runs one of them (``GymOracle.
        _episodes`` with a single chunk): the same states, rewards and flags as its loop
        over :meth:`step`, written straight into ``xs`` (H, n, d), ``rs`` (H, n) and
        ``alive_all`` (H, n), without the small arrays that loop makes every step
        (BENCHMARKS.md, MuJoCo section).  Returns the first states (n, d)."""
        H, n = rs.shape
        first, _ = self.reset(seeds)
        space = self.single_action_space
        shape, dtype = (n,) + space.shape, space.dtype
        chunk, alive, live = np.arange(n), np.ones(n, bool), list(range(n))
        oshape = self.obs_shape
        x = first.copy()  # the current states; a member whose episode has ended keeps its last
        for t in range(H):
            if stop is not None and stop(t, chunk, alive, alive_all):
                break
            xs[t] = x
            alive_all[t] = alive
            # the policy reads the stored row, which is never written again (x is)
            a = np.asarray(act(t, xs[t], chunk), np.float64).reshape(shape).astype(
                dtype, copy=False)
            for i in tuple(live):
                out = None
                try:  # free unless it raises; a fault is diagnosed then, not every step
                    out = self.envs[i].step(a[i])
                    o, r, term, trunc, _ = out
                    if getattr(o, "shape", oshape) != oshape:
                        raise ValueError("shape")
                    x[i] = o
                    rs[t, i] = float(r) - shift if shift else r
                except Exception as err:  # noqa: BLE001  (the environment's own code)
                    raise step_fault(self.name, t, seeds[i], out, err, oshape) from err
                if term or trunc:
                    alive[i] = False
                    live.remove(i)
            if not live:
                break
        return first

    def close(self) -> None:
        for env in self.envs:
            env.close()


class GymOracle:
    """The episodic oracles of a gymnasium vector environment.

    ``make_vec(n)`` returns a vector environment with n members (called once per
    distinct chunk size); ``env_id`` names the environment in errors."""

    def __init__(self, make_vec: Callable[[int], Any], num_envs: int, obs_dim: int,
                 action_dim: int, env_id: str, reward_shift: float = 0.0):
        self.make_vec, self.num_envs = make_vec, num_envs
        self.reward_shift = float(reward_shift)  # subtracted from every step's reward
        self.obs_dim, self.action_dim, self.env_id = obs_dim, action_dim, env_id
        self._vecs: dict[int, Any] = {}
        self._jit = _COMPILED  # shared by every oracle: the estimators' functions, compiled once
        self.check_steps = 0  # environment steps spent on replay checks (not samples)
        self._checked = False

    # ---------------------------------------------------------------------------------
    def close(self) -> None:
        for v in self._vecs.values():
            v.close()
        self._vecs.clear()

    def _vec(self, n: int):
        if n not in self._vecs:
            self._vecs[n] = self.make_vec(n)
        return self._vecs[n]

    def _compiled(self, fn, *static):
        key = (fn, static, rng.current())
        if key not in self._jit:
            self._jit[key] = jax.jit(fn, static_argnums=static)
        return self._jit[key]

    @staticmethod
    def seeds(key, n: int) -> np.ndarray:
        """n episode seeds from the environment key of one update (one compiled call:
        the same integers as the op-by-op draw, without its dispatch cost per update)."""
        return np.asarray(_seeds(key, n), np.int64)

    @staticmethod
    def seed_fn(key, n: int):
        """The same seeds as :meth:`seeds`, as a traceable function (an estimator's
        compiled call can draw them with its own numbers, :meth:`ARS.host_update`)."""
        return jax.random.randint(key, (n,), 0, 2**31 - 1)

    def _episodes(self, seeds: np.ndarray, horizon: int, act: Callable,
                  stop: Callable | None = None):
        """Run len(seeds) episodes, ``num_envs`` at a time.

        ``act(t, obs_full, chunk)`` gets the (n, d) states of every episode (zeros where
        not in ``chunk``) and returns (n, m) actions; ``stop(t, chunk, alive, alive_all)``
        (optional; ``alive``: this chunk's running episodes) ends the chunk at step t.
        Returns states (H, n, d), rewards (H, n), alive (H, n) (1 while the episode
        runs) and the first states (n, d).  A fault of the environment (``envs/faults``)
        raises :class:`EnvFault`; so does a non-finite state or reward after a finite
        action."""
        xs, rs, alive_all, first = self._stepped(seeds, horizon, act, stop)
        everyone = np.arange(len(seeds))
        check_episodes(self.env_id, seeds, xs, rs, alive_all, first,
                       lambda t: np.asarray(act(t, xs[t], everyone), np.float64))
        return xs, rs, alive_all, first

    def _stepped(self, seeds, horizon, act, stop):
        n, H = len(seeds), int(horizon)
        xs = np.zeros((H, n, self.obs_dim))
        rs = np.zeros((H, n))
        alive_all = np.zeros((H, n))
        first = np.zeros((n, self.obs_dim))
        k = min(self.num_envs, n)
        vec = self._vec(k)
        if k == n and isinstance(vec, EnvList):  # one chunk, stepped by EnvList itself
            first = vec.episodes([int(s) for s in seeds], act, stop, self.reward_shift,
                                 xs, rs, alive_all)
            return xs, rs, alive_all, first
        try:
            return self._chunks(vec, k, seeds, H, act, stop, xs, rs, alive_all, first)
        except EnvFault:
            raise
        except _VecFault as err:  # a vector env's own error (async: raised in its worker)
            raise EnvFault(f"{self.env_id}: {err} {raised(err.__cause__)}") from err.__cause__

    def _chunks(self, vec, k, seeds, H, act, stop, xs, rs, alive_all, first):
        n = len(seeds)
        for lo in range(0, n, k):
            chunk = np.arange(lo, min(lo + k, n))
            rows = slice(lo, lo + len(chunk))  # the chunk's rows (a slice: cheap to write)
            pad = np.concatenate([seeds[chunk], np.repeat(seeds[chunk[-1:]], k - len(chunk))])
            obs = _vec_call(vec.reset, lambda: f"reset(seed={[int(s) for s in seeds[chunk]]})",  # noqa: B023
                            seed=[int(s) for s in pad])[0]
            obs = np.asarray(obs, np.float64)[:len(chunk)]
            first[rows] = obs
            alive = np.ones(len(chunk), bool)
            whole = len(chunk) == n  # every episode in this chunk: no copies, no padding
            full = None if whole else np.zeros((n, self.obs_dim))
            space = vec.single_action_space
            shape, dtype = (k,) + space.shape, space.dtype
            shift = self.reward_shift
            for t in range(H):
                if stop is not None and stop(t, chunk, alive, alive_all):
                    break
                if not whole:
                    full[:] = 0.0
                    full[rows] = obs
                xs[t, rows] = obs
                alive_all[t, rows] = alive
                a = np.asarray(act(t, obs if whole else full, chunk), np.float64)
                if not whole:
                    a = np.concatenate([a[rows], np.zeros((k - len(chunk),) + a.shape[1:])])
                obs, r, term, trunc, _ = _vec_call(
                    vec.step, lambda: f"step {t} of the episodes from reset(seed="  # noqa: B023
                    f"{[int(s) for s in seeds[chunk]]})",  # noqa: B023  (read at once)
                    a.reshape(shape).astype(dtype, copy=False))
                obs = np.asarray(obs, np.float64)[:len(chunk)]
                r = np.asarray(r, np.float64)[:len(chunk)]
                rs[t, rows] = np.where(alive, r - shift if shift else r, 0.0)
                alive &= ~(np.asarray(term)[:len(chunk)] | np.asarray(trunc)[:len(chunk)])
                if not alive.any():
                    break
        return xs, rs, alive_all, first

    # parameter level -------------------------------------------------------------------
    def returns(self, policy, thetas, pstate, key, horizon, visited: bool = False) -> Returns:
        """One episode of each deterministic policy ``policy(thetas, x, pstate)``."""
        n = jax.tree_util.tree_leaves(thetas)[0].shape[0]
        return self.returns_seeded(policy, thetas, pstate, self.seeds(key, n), horizon,
                                   visited)

    def returns_seeded(self, policy, thetas, pstate, seeds, horizon,
                       visited: bool = False) -> Returns:
        """:meth:`returns` with the episodes' reset seeds given (``seed_fn`` of the key)."""
        host = getattr(policy, "numpy", None)  # the same map in NumPy, where it has one
        if host is not None:
            thetas_np = np.asarray(thetas)
            ps = None if pstate is None else tuple(np.asarray(v) for v in pstate)

            def act(t, full, chunk):
                return host(thetas_np, full, ps)
        else:
            f = self._compiled(policy)

            def act(t, full, chunk):
                return f(thetas, full, pstate)
        xs, rs, alive, _ = self._episodes(np.asarray(seeds, np.int64), horizon, act)
        # NumPy arrays: the estimator's compiled step takes them as they are (a jnp.asarray
        # here costs more than a MuJoCo step)
        vis = (xs.reshape(-1, self.obs_dim), alive.reshape(-1)) if visited else None
        return Returns(rs.sum(0), vis, int(alive.sum()))

    # action level ---------------------------------------------------------------------
    def _draws(self, draw, args: tuple, static: tuple, horizon: int) -> np.ndarray:
        """``draw(*args, t, *static)`` for t = 0 .. H-1 in one compiled call (the draws
        are pure functions of (key, t), so these are exactly the per-step values)."""
        key = ("draws", draw, static, horizon, rng.current())
        if key not in self._jit:
            def all_steps(*a):
                return jax.vmap(lambda t: draw(*a, t, *static))(jnp.arange(horizon))

            self._jit[key] = jax.jit(all_steps)
        return np.asarray(self._jit[key](*args))

    def rollouts(self, draw, act, observe, acc, params, key_act, key, n: int, horizon):
        """n episodes of the learner's stochastic policy; ``observe`` folds the stored
        steps afterwards, in step order (the same terms the JAX oracle streams).  The
        learner's noise for every step is drawn up front, in one call."""
        H = int(horizon)
        eps = self._draws(draw, (params, key_act), (n,), H)  # (H, n, m)
        f = self._compiled(act)
        xs, rs, alive, _ = self._episodes(self.seeds(key, n), H,
                                          lambda t, full, chunk: f(params, full, eps[t]))
        fold = self._compiled(_fold_steps, 0)
        acc = fold(observe, params, acc, jnp.asarray(xs), jnp.asarray(eps), jnp.asarray(rs),
                   jnp.asarray(alive))
        return acc, int(alive.sum())

    # replay level ---------------------------------------------------------------------
    def check_replay(self, base, params, key, horizon) -> None:
        """Two episodes of ``base`` from one seed must visit the same states."""
        seed = self.seeds(key, 1)
        f = self._compiled(base)
        runs = [self._episodes(seed, horizon, lambda t, full, chunk: f(params, full))
                for _ in range(2)]
        (x1, _, a1, _), (x2, _, a2, _) = runs
        self.check_steps += int(a1.sum() + a2.sum())
        if not (np.array_equal(a1, a2) and np.array_equal(x1 * a1[..., None], x2 * a2[..., None])):
            t = int(np.argmax(np.any((x1 != x2).reshape(x1.shape[0], -1), axis=1)))
            raise ReplayError(
                f"{self.env_id}: two episodes from reset(seed={int(seed[0])}) with the same "
                f"actions differ at step {t}; ExAct replays need an environment whose "
                "reset(seed=...) fixes its start and all of its noise (use ARS or REINFORCE "
                "here)")
        self._checked = True

    def replays(self, base, draw, perturb, observe, acc, params, nrep: int, key, horizon,
                common: bool) -> Replays:
        """A base episode of ``base(params, x)`` and ``nrep`` replays from its seed
        (``common``) or their own; replays end when the base episode ends."""
        if not self._checked:
            self.check_replay(base, params, key, horizon)
        seeds = self.seeds(key, nrep + 1)
        if common:
            seeds = np.full(nrep + 1, seeds[0])
        fp = self._compiled(perturb)
        both = self._compiled(_base_and_replays, 0, 1)  # one compiled call a step
        H = int(horizon)
        deltas = self._draws(draw, (params,), (), H)  # (H, N, m)
        base_x = np.zeros((H, 1, self.obs_dim))
        base_a = np.zeros((H, 1, self.action_dim))

        def act(t, full, chunk):
            out = np.zeros((nrep + 1, self.action_dim))
            if chunk[0] == 0:  # the base runs in the first chunk, in step with its replays
                x = full[:1]
                a, rep = both(base, perturb, params, deltas[t], x, full[1:])
                a = np.asarray(a)
                base_x[t], base_a[t] = x, a
            else:
                x, a = base_x[t], base_a[t]
                rep = fp(params, deltas[t], x, a, full[1:])
            out[0] = a[0]
            out[1:] = np.asarray(rep)
            return out

        def stop(t, chunk, alive_chunk, alive_all):  # the replays end with the base
            if chunk[0] == 0:
                return not alive_chunk[0]
            return t >= alive_all[:, 0].sum()

        xs, rs, alive, first = self._episodes(seeds, H, act, stop)
        if common and not np.array_equal(first[1:], np.broadcast_to(first[0], first[1:].shape)):
            bad = int(np.argmax(np.any(first[1:] != first[0], axis=1))) + 1
            raise ReplayError(
                f"{self.env_id}: replay {bad} from reset(seed={int(seeds[0])}) started at a "
                "different state than its base rollout; ExAct needs a deterministic reset")
        T = int(alive[:, 0].sum())
        alive[T:] = 0.0
        rs = rs * alive
        fold = self._compiled(_fold_base, 0)
        acc = fold(observe, params, acc, jnp.asarray(deltas), jnp.asarray(base_x), T)
        return Replays(jnp.asarray(rs[:, 0].sum()), jnp.asarray(rs[:, 1:].sum(0)), acc,
                       int(alive.sum()))


_seeds = jax.jit(GymOracle.seed_fn, static_argnums=1)


class _VecFault(Exception):
    """A vector environment's call raised (``__cause__``); ``str``: which call."""


def _vec_call(fn, what: Callable[[], str], *args, **kwargs):
    """``fn(*args, **kwargs)``; if it raises, a :class:`_VecFault` saying ``what()``."""
    try:
        return fn(*args, **kwargs)
    except Exception as err:  # noqa: BLE001  (the environment's own code, in its workers)
        raise _VecFault(what()) from err



def _base_and_replays(base, perturb, params, delta, x, y):
    """The base's action at its state x and the replays' perturbed actions at theirs, y."""
    a = base(params, x)
    return a, perturb(params, delta, x, a, y)


def _fold_steps(observe, params, acc, xs, auxs, rs, alive):
    """acc <- observe(params, acc, t, x_t, aux_t, r_t, alive_t) for t = 0, 1, ..."""
    def body(t, a):
        return observe(params, a, t, xs[t], auxs[t], rs[t], alive[t])

    return lax.fori_loop(0, xs.shape[0], body, acc)


def _fold_base(observe, params, acc, deltas, xs, T):
    def body(t, a):
        return observe(params, a, deltas[t], xs[t])

    return lax.fori_loop(0, T, body, acc)
