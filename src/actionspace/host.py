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

from .config import KEY_ALG, KEY_ENV, KEY_EVAL, KEY_INSTANCE, config_hash
from .envs.make import EnvFactory, JaxEpisodicEnv
from .estimators.episodic import LinearPolicy
from .methods import build_episodic
from .pipeline import Checkpoint
from .policy import linear_action
from .problems.gym import EnvList, GymOracle
from .stoprules import exploded


def _vector_maker(cfg, factory: EnvFactory) -> Callable[[int], Any]:
    import gymnasium as gym


    def make_vec(n: int):
        if cfg.vector == "async":
            # spawn, never fork: forking a process that has JAX loaded can hang forever
            return gym.vector.AsyncVectorEnv([factory] * n, context="spawn")
        return EnvList([factory] * n)  # sync: gymnasium's SyncVectorEnv, minus its overhead

    return make_vec


def _exact_cost(env, cfg):
    """(J(K) function, J*) when the environment has exact costs and the policy is a
    plain state feedback (no bias), else None."""
    u = env.unwrapped
    if cfg.bias or getattr(u, "action_bound", None) is not None or not (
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
    import jax
    import jax.numpy as jnp


    factory = EnvFactory(cfg.env, cfg.env_kwargs)
    own_env = env is None
    env = env or factory()
    d, m = env.observation_space.shape[0], env.action_space.shape[0]
    policy = LinearPolicy(bias=cfg.bias)
    est = build_episodic(method, cfg.methods[method], cfg.protocol, policy, compiled=False)
    per = est.samples_per_update(cfg.horizon)
    jax_problem = isinstance(env, JaxEpisodicEnv)
    own_oracle = oracle is None and not jax_problem
    if own_oracle:
        if hasattr(env.unwrapped, "system_arrays"):  # workers rebuild it without JAX
            factory = EnvFactory(cfg.env, {**cfg.env_kwargs,
                                           "system": env.unwrapped.system_arrays()})
        width = cfg.num_envs or est.samples_per_update(1)  # one update's episodes
        oracle = GymOracle(_vector_maker(cfg, factory), width, d, m, cfg.env,
                           reward_shift=cfg.reward_shift)
    K0 = np.zeros((m, d + int(cfg.bias)))
    k0 = getattr(env.unwrapped, "K0", None)
    if k0 is not None and np.shape(k0) == (m, d):
        K0[:, :d] = k0
    exact = _exact_cost(env, cfg)
    key = jax.random.key(int(seed))
    k_env, k_alg = jax.random.fold_in(key, KEY_ENV), jax.random.fold_in(key, KEY_ALG)
    eval_seeds = GymOracle.seeds(jax.random.fold_in(key, KEY_EVAL), cfg.eval_episodes)
    state = est.init(jnp.asarray(K0))

    if jax_problem:  # compiled updates and evaluations through the problem's JaxOracle
        step, evaluate_jax = _compiled_runner(env.problem, est, policy, cfg,
                                              jax.random.fold_in(key, KEY_INSTANCE))
    else:
        def step(state, ka, ke):
            return est.update(state, oracle, ka, ke, cfg.horizon)

    def evaluate(state) -> float:
        if jax_problem:
            return float(evaluate_jax(est.gain(state), jax.random.fold_in(key, KEY_EVAL)))
        K = np.asarray(est.gain(state))
        if exact is not None:
            return float(exact[0](K))
        ps = est.pstate(state) if hasattr(est, "pstate") else None
        ps = None if ps is None else tuple(np.asarray(v) for v in ps)
        return float(np.mean(_episode_returns(env, K, ps, policy, eval_seeds, cfg.horizon)))

    samples, values = [], []
    lower = exact is not None  # an exact cost: lower is better; a return: higher
    best = {"value": math.nan, "samples": 0, "K": None, "ps": None}

    def keep_best(v: float) -> None:
        if math.isfinite(v) and (best["K"] is None or (v < best["value"] if lower
                                                       else v > best["value"])):
            ps_ = est.pstate(state) if hasattr(est, "pstate") else None
            best.update(value=v, samples=used, K=np.asarray(est.gain(state)),
                        ps=None if ps_ is None else tuple(np.asarray(x) for x in ps_))

    used, e, status, reached_at, reached_episodes = 0, 0, "finished", None, None
    blown_value, elapsed, resumes, next_eval = None, 0.0, 0, 0
    ckpt = None
    if store_root is not None and cfg.checkpoint_every > 0:
        ckpt = RunCheckpoint(store_root, cfg, method, seed)
        part = ckpt.load(state)
        if part is not None:
            state, meta, samples, values, best_arrays = part
            used, e, next_eval = meta["used"], meta["e"], meta["next_eval"]
            elapsed, resumes = meta["elapsed"], meta["resumes"] + 1
            best.update(value=meta["best_value"], samples=meta["best_samples"],
                        K=best_arrays[0], ps=best_arrays[1])
            if oracle is not None:
                oracle.check_steps, oracle._checked = meta["check_steps"], meta["checked"]

    def blown(v: float) -> bool:
        """Non-finite, or (a return) exploded below the initial policy's."""
        return not math.isfinite(v) or (exact is None and bool(values) and values[0] is not None
                                        and exploded(v, values[0], cfg.explode))
    episodes = est.samples_per_update(1)  # training episodes per update
    t0 = time.time() - elapsed
    last_save = time.monotonic()
    snap = None
    try:
        while True:
            if ckpt is not None:  # the loop's state between updates: consistent
                snap = ckpt.snapshot(state, used, e, next_eval, samples, values, best,
                                     oracle, time.time() - t0, resumes)
                if time.monotonic() - last_save >= cfg.checkpoint_every:
                    ckpt.save(snap)
                    last_save = time.monotonic()
            due = e % cfg.eval_updates == 0 if cfg.eval_updates else used >= next_eval
            if exact is not None or due:
                v = evaluate(state)
                samples.append(used)
                bad = blown(v)
                values.append(None if bad else v)
                keep_best(v)
                next_eval = (used // cfg.eval_every + 1) * cfg.eval_every
                if bad:
                    status, blown_value = "diverged", v
                    break
                if exact is not None and abs(v - exact[1]) / exact[1] < cfg.threshold:
                    status, reached_at = "reached", used
                    break
                if cfg.target_return is not None and v >= cfg.target_return:
                    status, reached_at, reached_episodes = "reached", used, e * episodes
                    break
            if used + per > cfg.budget:
                status = "censored" if exact is not None or cfg.target_return is not None \
                    else "finished"
                break
            state, n = step(state, *_update_keys(k_alg, k_env, e))
            used += int(n)
            e += 1
            leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]
            if not all(np.isfinite(x).all() for x in leaves
                       if np.issubdtype(x.dtype, np.floating)):
                samples.append(used)
                values.append(None)
                status = "diverged"
                break
        if status == "finished" and samples[-1] != used:
            samples.append(used)  # the final policy
            v = evaluate(state)
            bad = blown(v)
            values.append(None if bad else v)
            keep_best(v)
            if bad:
                status, blown_value = "diverged", v
    except BaseException:  # an error or Ctrl-C: keep the last state between updates
        if snap is not None:
            ckpt.save(snap)
        raise
    finally:  # an error or Ctrl-C also ends the vector env's worker processes
        if own_oracle and oracle is not None:
            oracle.close()
        if own_env:
            env.close()
    K = np.asarray(est.gain(state))
    ps = est.pstate(state) if hasattr(est, "pstate") else None
    mcfg = cfg.method_config(method)
    return {
        "experiment": cfg.experiment, "experiment_id": cfg.experiment_id,
        "coords": {"env": cfg.env, "horizon": cfg.horizon},
        "protocol": cfg.protocol_name, "method": method, "seed": int(seed),
        "config_hash": config_hash(mcfg), "config": mcfg, "status": status,
        "metric": "cost" if exact is not None else "return",
        "samples": samples, "values": values, "samples_used": used, "updates": e,
        "diverged_at": used if status == "diverged" else None,
        "diverged_value": blown_value,
        "samples_to_threshold": reached_at, "samples_per_update": per,
        "episodes": e * episodes, "episodes_to_threshold": reached_episodes,
        "optimal_cost": exact[1] if exact is not None else None,
        "policy": {"gain": K.tolist(), "bias": cfg.bias,
                   "filter": None if ps is None else [np.asarray(v).tolist() for v in ps]},
        "best_policy": None if best["K"] is None else {
            "gain": best["K"].tolist(), "value": best["value"], "samples": best["samples"],
            "filter": None if best["ps"] is None else [v.tolist() for v in best["ps"]]},
        "check_steps": 0 if oracle is None else oracle.check_steps,
        "wall_s": time.time() - t0, "resumes": resumes,
    }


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
                 resumes) -> tuple:
        """What :meth:`save` writes, taken between updates (a tuple of references: it is
        taken at every update).  The lists are only appended to, so their lengths now mark
        this point; ``best``'s entries are replaced, never changed in place."""
        return (state, used, e, next_eval, samples, len(samples), values, len(values),
                best["value"], best["samples"], best["K"], best["ps"],
                None if oracle is None else (oracle.check_steps,
                                             getattr(oracle, "_checked", False)),
                elapsed, resumes)

    def save(self, snap) -> None:
        (state, used, e, next_eval, samples, ns, values, nv, best_value, best_samples, K, ps,
         check, elapsed, resumes) = snap
        samples, values = samples[:ns], values[:nv]
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]
        extra = [] if K is None else [np.asarray(K)] + ([] if ps is None else list(ps))
        meta = {"next": int(e), "used": int(used), "e": int(e), "next_eval": int(next_eval),
                "best_value": float(best_value), "best_samples": int(best_samples),
                "check_steps": 0 if check is None else int(check[0]),
                "checked": False if check is None else bool(check[1]),
                "elapsed": float(elapsed), "resumes": int(resumes),
                "n_state": len(leaves), "best": len(extra)}
        self.ckpt.save(leaves + extra, [(np.asarray(values, np.float64),
                                         np.asarray(samples, np.int64))], meta)

    def load(self, template):
        """(state, counters, samples, values, (best K, best filter)) or None."""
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
        extra = leaves[n:]
        best = (extra[0] if extra else None, tuple(extra[1:]) if len(extra) > 1 else None)
        return (state, meta, [int(x) for x in samples], [float(v) for v in values], best)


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


def _episode_returns(env, K, pstate, policy, seeds, horizon) -> list[float]:
    """Returns of the deterministic policy K on one environment (evaluation; not counted)."""
    out = []
    for s in seeds:
        x, _ = env.reset(seed=int(s))
        total = 0.0
        for _ in range(horizon):
            a = linear_action(K, np.asarray(x, np.float64), pstate, policy.bias)
            x, r, term, trunc, _ = env.step(a.astype(env.action_space.dtype))
            total += float(r)
            if term or trunc:
                break
        out.append(total)
    return out
