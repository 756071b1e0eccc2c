"""The host backend of the runner: one episodic run stepped on the host (a gymnasium
environment), with the same estimators, oracle calls and key purposes as the compiled
backend (``train.py``), and the host forms of its stop rules."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .config import (
    KEY_ALG,
    KEY_ENV,
    KEY_EVAL,
    KEY_INSTANCE,
    KEY_POLICY,
    ConfigError,
    RunFault,
    check_memory,
    config_hash,
)
from .envs.faults import check_reset, check_step
from .envs.make import EnvFactory, JaxEpisodicEnv
from .estimators.policies import LinearPolicy, make_policy
from .methods import build_episodic
from .pipeline import Checkpoint, run_record
from .policyspec import check_policy_memory, linear_action
from .problems.gym import EnvList, GymOracle
from .stoprules import diverged


def _vector_maker(cfg, factory: EnvFactory) -> Callable[[int], Any]:
    import gymnasium as gym


    def make_vec(n: int):
        if cfg.vector == "async":
            # spawn, never fork: forking a process that has JAX loaded can hang forever
            return gym.vector.AsyncVectorEnv([factory] * n, context="spawn")
        # sync: gymnasium's SyncVectorEnv, minus its overhead
        return EnvList([factory] * n, name=cfg.env)

    return make_vec


def _exact_cost(env, cfg):
    """(J(K) function, J*) when the environment has exact costs and the policy is a
    plain state feedback (no bias), else None."""
    u = env.unwrapped
    if cfg.bias or cfg.policy != "linear" or getattr(u, "action_bound", None) is not None or not (
            hasattr(u, "policy_cost") and hasattr(u, "optimal_cost")):
        return None
    if any(m in ("ars_v2", "ars_v2t") for m in cfg.methods):
        return None
    return u.policy_cost, float(u.optimal_cost)


def run_one(cfg, method: str, seed: int, oracle=None, env=None,
            store_root: str | Path | None = None) -> dict[str, Any]:
    """One (method, seed) run: the run record (not yet written).  With ``store_root``
    (a results folder) the run is checkpointed there while in progress (``partial/``,
    every ``cfg.checkpoint_every`` seconds and when an error or Ctrl-C stops it) and
    continues from its checkpoint if one is there."""
    run = HostRun(cfg, method, seed, oracle, env)
    ckpt = None
    if store_root is not None and cfg.checkpoint_every > 0:
        ckpt = RunCheckpoint(store_root, cfg, method, seed)
        run.resume(ckpt)
    try:
        run.loop(ckpt)
        run.final()
    except RunFault:  # the environment's fault (say): resuming would meet it again
        if ckpt is not None:
            ckpt.drop()
        raise
    except BaseException:  # an error or Ctrl-C: keep the last state between updates
        if run.snap is not None:
            ckpt.save(run.snap)
        raise
    finally:  # an error or Ctrl-C also ends the vector env's worker processes
        run.close()
    return run.record()


class HostRun:
    """The state of one host-stepped run: the environment and its oracle, the estimator
    and its state, the curve so far, the best policy, the counters.  ``loop`` runs the
    updates under the stop rules' host forms: evaluate every ``eval_every`` samples (or
    ``eval_updates`` updates; before every update where the environment has an exact
    cost), stop on divergence, at the threshold of an exact cost or a target return, or
    at the budget (``budget_rule``: before an update whose worst case would pass it, or
    once the steps used reach it)."""

    def __init__(self, cfg, method: str, seed: int, oracle=None, env=None):
        self.cfg, self.method, self.seed = cfg, method, int(seed)
        factory = EnvFactory(cfg.env, cfg.env_kwargs)
        self.own_env = env is None
        self.env = env = env or factory()
        d, m = env.observation_space.shape[0], env.action_space.shape[0]
        self.policy = make_policy(cfg.policy, d, m, cfg.bias)
        est = build_episodic(method, cfg.methods[method], cfg.protocol, self.policy,
                             compiled=False)
        self.est, self.per = est, est.samples_per_update(cfg.horizon)
        self.jax_problem = isinstance(env, JaxEpisodicEnv)
        self.own_oracle = oracle is None and not self.jax_problem
        if self.own_oracle:
            if hasattr(env.unwrapped, "system_arrays"):  # workers rebuild it without JAX
                factory = EnvFactory(cfg.env, {**cfg.env_kwargs,
                                               "system": env.unwrapped.system_arrays()})
            width = cfg.num_envs or est.samples_per_update(1)  # one update's episodes
            oracle = GymOracle(_vector_maker(cfg, factory), width, d, m, cfg.env,
                               reward_shift=cfg.reward_shift)
        self.oracle = oracle
        self.exact = _exact_cost(env, cfg)
        self.key = key = jax.random.key(self.seed)
        K0 = _initial_params(self.policy, env, d, m, jax.random.fold_in(key, KEY_POLICY))
        self.k_env, self.k_alg = jax.random.fold_in(key, KEY_ENV), jax.random.fold_in(key, KEY_ALG)
        self.eval_seeds = GymOracle.seeds(jax.random.fold_in(key, KEY_EVAL), cfg.eval_episodes)
        self.state = est.init(jnp.asarray(K0))
        if self.jax_problem:  # compiled updates and evaluations through its JaxOracle
            self._step, self._evaluate_jax = _compiled_runner(
                env.problem, est, self.policy, cfg, jax.random.fold_in(key, KEY_INSTANCE))
        else:
            self._step = lambda state, ka, ke: est.update(state, oracle, ka, ke, cfg.horizon)
        # an estimator with a host form of its update makes update e's keys inside its own
        # compiled calls (the same numbers, fewer dispatches per update)
        self._fast = getattr(est, "host_update", None) if not self.jax_problem and hasattr(
            oracle, "returns_seeded") else None
        self.samples, self.values = [], []
        self.lower = self.exact is not None  # an exact cost: lower is better; a return: higher
        self.best = {"value": math.nan, "samples": 0, "K": None, "ps": None}
        self.used, self.e, self.status = 0, 0, "finished"
        self.reached_at = self.reached_episodes = self.blown_value = None
        self.elapsed, self.resumes, self.next_eval = 0.0, 0, 0
        self.episodes = est.samples_per_update(1)  # training episodes per update
        self.snap = None
        # run.eval_filter = "rollout": the filter the last update's rollouts applied, which
        # evaluations and saved policies use instead of the state's (None: the state's)
        self.lag_filter = cfg.eval_filter == "rollout" and bool(
            getattr(est, "use_filter", False))
        self.eval_ps = None

    def evaluate(self, state) -> float:
        est = self.est
        if self.jax_problem:
            return float(self._evaluate_jax(est.gain(state),
                                            jax.random.fold_in(self.key, KEY_EVAL)))
        K = np.asarray(est.gain(state))
        if self.exact is not None:
            return float(self.exact[0](K))
        ps = self._eval_pstate(state)
        return float(np.mean(episode_returns(self.env, K, ps, self.policy, self.eval_seeds,
                                              self.cfg.horizon, self.cfg.env)))

    def _pstate(self, state):
        ps = self.est.pstate(state) if hasattr(self.est, "pstate") else None
        return None if ps is None else tuple(np.asarray(v) for v in ps)

    def _eval_pstate(self, state):
        """The filter the evaluated (and saved) policy applies (``run.eval_filter``)."""
        return self.eval_ps if self.eval_ps is not None else self._pstate(state)

    def keep_best(self, v: float) -> None:
        best = self.best
        if math.isfinite(v) and (best["K"] is None or (v < best["value"] if self.lower
                                                       else v > best["value"])):
            best.update(value=v, samples=self.used, K=np.asarray(self.est.gain(self.state)),
                        ps=self._eval_pstate(self.state))

    def blown(self, v: float) -> bool:
        """The divergence rule (``stoprules``): non-finite, or (a return) exploded below
        the initial policy's."""
        values = self.values
        ref = values[0] if self.exact is None and values and values[0] is not None else None
        return bool(diverged(v, ref, None if ref is None else self.cfg.explode, True, 1.0))

    def resume(self, ckpt) -> None:
        part = ckpt.load(self.state)
        if part is None:
            return
        self.state, meta, self.samples, self.values, best_arrays, self.eval_ps = part
        self.used, self.e, self.next_eval = meta["used"], meta["e"], meta["next_eval"]
        self.elapsed, self.resumes = meta["elapsed"], meta["resumes"] + 1
        self.best.update(value=meta["best_value"], samples=meta["best_samples"],
                         K=best_arrays[0], ps=best_arrays[1])
        if self.oracle is not None:
            self.oracle.check_steps, self.oracle._checked = meta["check_steps"], meta["checked"]

    def _evaluate_now(self) -> bool:
        """Evaluate the current policy; True when a stop rule ends the run."""
        cfg, used = self.cfg, self.used
        v = self.evaluate(self.state)
        self.samples.append(used)
        bad = self.blown(v)
        self.values.append(None if bad else v)
        self.keep_best(v)
        self.next_eval = (used // cfg.eval_every + 1) * cfg.eval_every
        if bad:
            self.status, self.blown_value = "diverged", v
        elif self.exact is not None and abs(v - self.exact[1]) / self.exact[1] < cfg.threshold:
            self.status, self.reached_at = "reached", used
        elif cfg.target_return is not None and v >= cfg.target_return:
            self.status, self.reached_at = "reached", used
            self.reached_episodes = self.e * self.episodes
        else:
            return False
        return True

    def loop(self, ckpt) -> None:
        cfg = self.cfg
        self.t0 = time.time() - self.elapsed
        last_save = time.monotonic()
        while True:
            if ckpt is not None:  # the loop's state between updates: consistent
                self.snap = ckpt.snapshot(self.state, self.used, self.e, self.next_eval,
                                          self.samples, self.values, self.best, self.oracle,
                                          time.time() - self.t0, self.resumes, self.eval_ps)
                if time.monotonic() - last_save >= cfg.checkpoint_every:
                    ckpt.save(self.snap)
                    last_save = time.monotonic()
            due = self.e % cfg.eval_updates == 0 if cfg.eval_updates else \
                self.used >= self.next_eval
            if (self.exact is not None or due) and self._evaluate_now():
                return
            if (self.used + self.per > cfg.budget) if cfg.budget_rule == "worst_case" \
                    else self.used >= cfg.budget:
                self.status = "censored" if self.exact is not None or \
                    cfg.target_return is not None else "finished"
                return
            if self.lag_filter:  # the snapshot this update's rollouts apply (bind: pstate)
                self.eval_ps = self._pstate(self.state)
            self.state, n = self.update(self.e)
            self.used += int(n)
            self.e += 1
            leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(self.state)]
            if not all(np.isfinite(x).all() for x in leaves
                       if np.issubdtype(x.dtype, np.floating)):
                self.samples.append(self.used)
                self.values.append(None)
                self.status = "diverged"
                return

    def update(self, e: int):
        """Update ``e``: (the new state, the samples it drew), with update e's keys
        fold_in(k_alg, e) and fold_in(k_env, e)."""
        if self._fast is not None:
            return self._fast(self.state, self.oracle, self.k_alg, self.k_env, e,
                              self.cfg.horizon)
        return self._step(self.state, *_update_keys(self.k_alg, self.k_env, e))

    def final(self) -> None:
        """The final policy's evaluation, where the last one was earlier."""
        if self.status == "finished" and self.samples[-1] != self.used:
            self.samples.append(self.used)
            v = self.evaluate(self.state)
            bad = self.blown(v)
            self.values.append(None if bad else v)
            self.keep_best(v)
            if bad:
                self.status, self.blown_value = "diverged", v

    def close(self) -> None:
        if self.own_oracle and self.oracle is not None:
            self.oracle.close()
        if self.own_env:
            self.env.close()

    def record(self) -> dict[str, Any]:
        cfg, best, status = self.cfg, self.best, self.status
        K, ps = np.asarray(self.est.gain(self.state)), self._eval_pstate(self.state)
        mcfg = cfg.method_config(self.method)
        return run_record(
            cfg.experiment, cfg.experiment_id, cfg.protocol_name, self.method, self.seed,
            mcfg, config_hash(mcfg), status=status,
            metric="cost" if self.exact is not None else "return", samples=self.samples,
            values=self.values, samples_used=self.used, wall_s=time.time() - self.t0,
            coords={"env": cfg.env, "horizon": cfg.horizon}, updates=self.e,
            diverged_at=self.used if status == "diverged" else None,
            diverged_value=self.blown_value, samples_to_threshold=self.reached_at,
            samples_per_update=self.per, episodes=self.e * self.episodes,
            episodes_to_threshold=self.reached_episodes,
            optimal_cost=self.exact[1] if self.exact is not None else None,
            policy={**_params_record(self.policy, K), "bias": cfg.bias,
                    "filter": None if ps is None else [v.tolist() for v in ps]},
            best_policy=None if best["K"] is None else {
                **_params_record(self.policy, best["K"]), "value": best["value"],
                "samples": best["samples"],
                "filter": None if best["ps"] is None else [v.tolist() for v in best["ps"]]},
            policy_dim=int(K.size),
            check_steps=0 if self.oracle is None else self.oracle.check_steps,
            resumes=self.resumes)


class RunCheckpoint:
    """The checkpoint of one (method, seed) gym run in progress, ``partial/ID.npz``
    (:class:`~actionspace.pipeline.Checkpoint`): the estimator state's leaves, the curve so
    far, the best policy and the loop's counters.  Its identity is the run's config hash,
    method and seed; it is used only if that and its leaf shapes are the run's, else it is
    set aside."""

    def __init__(self, store_root: str | Path, cfg, method: str, seed: int,
                 name: str | None = None):
        self.method, self.seed = method, int(seed)
        self.chash = config_hash(cfg.method_config(method))
        self.ckpt = Checkpoint(store_root, name or checkpoint_id(cfg, method, seed),
                               {"config_hash": self.chash, "method": method,
                                "seed": self.seed})

    def snapshot(self, state, used, e, next_eval, samples, values, best, oracle, elapsed,
                 resumes, eval_ps=None) -> tuple:
        """What :meth:`save` writes, taken between updates (a tuple of references: it is
        taken at every update).  The lists are only appended to, so their lengths now mark
        this point; ``best``'s entries are replaced, never changed in place."""
        return (state, used, e, next_eval, samples, len(samples), values, len(values),
                best["value"], best["samples"], best["K"], best["ps"],
                None if oracle is None else (oracle.check_steps,
                                             getattr(oracle, "_checked", False)),
                elapsed, resumes, eval_ps)

    def save(self, snap) -> None:
        (state, used, e, next_eval, samples, ns, values, nv, best_value, best_samples, K, ps,
         check, elapsed, resumes, eval_ps) = snap
        samples, values = samples[:ns], values[:nv]
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]
        extra = [] if K is None else [np.asarray(K)] + ([] if ps is None else list(ps))
        lag = [] if eval_ps is None else [np.asarray(v) for v in eval_ps]
        meta = {"next": int(e), "used": int(used), "e": int(e), "next_eval": int(next_eval),
                "best_value": float(best_value), "best_samples": int(best_samples),
                "check_steps": 0 if check is None else int(check[0]),
                "checked": False if check is None else bool(check[1]),
                "elapsed": float(elapsed), "resumes": int(resumes),
                "n_state": len(leaves), "best": len(extra), "eval_ps": len(lag)}
        self.ckpt.save(leaves + extra + lag, [(np.asarray(values, np.float64),
                                         np.asarray(samples, np.int64))], meta)

    def drop(self) -> None:
        self.ckpt.drop()

    def load(self, template):
        """(state, counters, samples, values, (best K, best filter), the evaluations'
        filter or None) or None."""
        want = [np.shape(x) for x in jax.tree_util.tree_leaves(template)]

        def check(meta, leaves, outputs):
            got = [np.shape(x) for x in leaves[:meta.get("n_state", -1)]]
            if got != want or len(outputs) != 1:
                return "its state does not have the estimator's shapes"
            return None

        part = self.ckpt.load(check)
        if part is None:
            return None
        meta, leaves, [(values, samples)] = part
        n = meta["n_state"]
        treedef = jax.tree_util.tree_structure(template)
        state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x) for x in leaves[:n]])
        nb, nl = meta.get("best", len(leaves) - n), meta.get("eval_ps", 0)
        extra, lag = leaves[n:n + nb], leaves[n + nb:n + nb + nl]
        best = (extra[0] if extra else None, tuple(extra[1:]) if len(extra) > 1 else None)
        return (state, meta, [int(x) for x in samples], [float(v) for v in values], best,
                tuple(lag) or None)


def checkpoint_id(cfg, method: str, seed: int) -> str:
    """The name of a gym run's checkpoint under ``partial/``."""
    return (f"{cfg.experiment_id}-{cfg.protocol_name}-{method}-seed{int(seed)}-"
            f"{config_hash(cfg.method_config(method))}")


def _update_keys(k_alg, k_env, e: int):
    """The algorithm and environment keys of update e, in one compiled call."""
    global _KEYS_JIT
    if _KEYS_JIT is None:
        import jax

        _KEYS_JIT = jax.jit(lambda ka, ke, i: (jax.random.fold_in(ka, i),
                                                 jax.random.fold_in(ke, i)))
    return _KEYS_JIT(k_alg, k_env, e)


_KEYS_JIT = None


def _compiled_runner(problem, est, policy, cfg, key_instance):
    """(update, evaluate) of a JAX episodic problem: one compiled update from the
    problem's oracle, and the mean return of ``eval_episodes`` episodes of the
    deterministic policy (not counted)."""
    import jax
    import jax.numpy as jnp

    inst = problem.make_instance(key_instance)
    H, E = cfg.horizon, cfg.eval_episodes

    @jax.jit
    def update(state, inst, ka, ke):
        return est.update(state, problem.oracle(inst), ka, ke, H)

    @jax.jit
    def evaluate(K, inst, key):
        gains = jnp.broadcast_to(K, (E,) + K.shape)
        return jnp.mean(problem.oracle(inst).returns(policy.apply_each, gains, None, key,
                                                     H).returns)

    return (lambda state, ka, ke: update(state, inst, ka, ke),
            lambda K, key: evaluate(K, inst, key))


def _initial_params(policy, env, d: int, m: int, key) -> np.ndarray:
    """The starting parameters: the linear gain at zero (or the environment's ``K0``,
    the LQR gain), any other policy from its ``init`` with the run's policy key."""
    if not isinstance(policy, LinearPolicy):
        return np.asarray(policy.init(key), np.float64)
    K0 = np.zeros((m, d + int(policy.bias)))
    k0 = getattr(env.unwrapped, "K0", None)
    if k0 is not None and np.shape(k0) == (m, d):
        K0[:, :d] = k0
    return K0


def _params_record(policy, K) -> dict:
    """A policy's parameters in a run record: the linear gain as ``gain`` (as stored
    always), any other as its ``spec`` and flat ``params``."""
    if isinstance(policy, LinearPolicy):
        return {"gain": K.tolist()}
    return {"spec": policy.spec.text, "obs_dim": policy.obs_dim, "act_dim": policy.act_dim,
            "params": np.asarray(K).ravel().tolist()}


def episode_returns(env, K, pstate, policy, seeds, horizon, name: str) -> list[float]:
    """Returns of the deterministic policy K on one environment (evaluation; not counted)."""
    out = []
    linear = isinstance(policy, LinearPolicy)
    shape, dtype = env.observation_space.shape, env.action_space.dtype
    for s in seeds:
        x = check_reset(env, s, name, shape)
        total = 0.0
        for t in range(horizon):
            a = linear_action(K, x, pstate, policy.bias) if linear else \
                policy.numpy_each(K[None], x[None], pstate)[0]
            x, r, term, trunc = check_step(env, a.astype(dtype), name, t, s, shape)
            total += r
            if term or trunc:
                break
        out.append(total)
    return out


def check_policy(cfg, d: int, m: int) -> None:
    """Build the run's policy (a file of yours is called once here) and refuse, before
    any work, a d whose per-update arrays cannot fit in memory."""
    pol = make_policy(cfg.policy, d, m, cfg.bias)
    dim = m * (d + int(cfg.bias)) if isinstance(pol, LinearPolicy) else pol.dim
    rows = max(build_episodic(name, hp, cfg.protocol, compiled=False).samples_per_update(1)
               for name, hp in cfg.methods.items())
    check_policy_memory(pol.spec, dim, rows)


def check_host_sizes(cfg, d: int, m: int) -> None:
    """Refuse, before any work, what the host oracle cannot do as asked: a ``--num-envs``
    wider than any oracle call of these methods (say what is used), and arrays of one
    call's episodes (states, rewards, noise: about (2 d + m + 4) floats a step) that
    cannot fit in memory."""
    H = cfg.horizon
    widest = 0
    for name, hp in cfg.methods.items():
        n = build_episodic(name, hp, cfg.protocol, compiled=False).samples_per_update(1)
        widest = max(widest, n)
        check_memory(0, 8.0 * n * H * (2 * d + m + 4), 1, "horizon",
                     f"{H} ({name}: {n} episodes of H steps in one call, observations of "
                     f"{d})")
    if cfg.num_envs is not None and cfg.num_envs > widest:
        raise ConfigError("num-envs", cfg.num_envs, f"at most {widest} episodes run at once "
                          f"here (the widest update of {', '.join(cfg.methods)}): give at "
                          f"most {widest}, or leave it out (one update's episodes at once)")
