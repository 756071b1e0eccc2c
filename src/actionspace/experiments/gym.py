"""Experiment ``gym``: ARS, REINFORCE and ExAct on any gymnasium environment.

    actionspace run gym --env Pendulum-v1 --methods ars_v1t,reinforce --seeds 3

The environment is a registered gymnasium id, ``package.module:Class`` or
``path/to/file.py:Class`` (a ``gymnasium.Env`` subclass); it needs 1-D Box observation
and action spaces.  The class may instead be a JAX episodic problem
(``problems.episodic.Episodic`` with ``obs_dim``, ``action_dim``, ``horizon`` and
``make_instance``): then each update and evaluation runs compiled, through its
``JaxOracle`` (every method but the filtered ARS V2 / V2-t, which need the visited
states).  The policy is
linear, a = K [(x - mean) / std, 1] (the filter for ARS V2 / V2-t, the 1 unless
``run.bias=false``), and the estimators are those of ``estimators/episodic.py``, the
same code the compiled LQR loop runs; the environment steps on the host
(``problems/gym.py``).  One sample = one environment step inside an episode.

Stop rule: environments with an exact expected cost (``policy_cost`` and
``optimal_cost``, as ``actionspace/LQR-v0`` has) are run like ``run lqr``: J(K) before
every update, stop within ``threshold`` of J* ("reached") or at the budget
("censored").  Every other environment runs to the budget, and the current policy's
mean return over ``eval_episodes`` fixed-seed episodes (not counted) is recorded every
``eval_every`` samples; with ``run.target_return`` (Mania et al.'s benchmark) the run
stops once that mean reaches it ("reached": samples and training episodes to it are
recorded) or at the budget ("censored").  ``run.reward_shift`` is subtracted from every
training step's reward (Mania et al.'s shift; evaluations are not shifted).  A non-finite
policy or return is "diverged".

A run in progress is checkpointed every ``run.checkpoint_every`` seconds (default 60; 0:
never) and when it is stopped by an error or Ctrl-C, in ``partial/``: the estimator's
state, the curve so far, the best policy and the sample count.  Rerunning the command
continues it exactly where it stopped (every update's keys and episode seeds depend only
on the seed and the update's index); the checkpoint goes once the run is written.

Outputs in ``--out``: ``runs/gym-ENV-HH/PROTOCOL/METHOD/seedS-HASH.json`` (curve, status,
the trained policy: gain, filter and bias, loadable with :func:`load_policy`),
``curves.csv``, ``runs.csv``, ``summary.csv`` and ``gym.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..config import (
    KEY_ALG,
    KEY_ENV,
    KEY_EVAL,
    KEY_INSTANCE,
    ConfigError,
    _choice,
    _positive,
    check_budget,
    coerce,
    config_hash,
    validate_run_parts,
)
from ..envs.make import EnvFactory, JaxEpisodicEnv, _check_spaces, env_code, make_env
from ..estimators.episodic import LinearPolicy
from ..methods import METHODS, build_episodic, methods_in
from ..pipeline import Checkpoint, Spec, run_plan
from ..policy import linear_action, policy_bytes
from ..problems.gym import EnvList, GymOracle
from ..problems.protocols import EpisodicProtocol
from ..settings import (
    check_tuning_seeds,
    code_identity,
    horizon_values,
    load_run_preset,
    resolve_episodic,
)
from ..stats import bootstrap_ci
from ..store import Store, atomic_write_bytes, atomic_write_text, check_out_dir
from .base import Experiment

RUN_KEYS = ("bias", "eval_every", "eval_episodes", "threshold", "budget_per_step",
            "target_return", "reward_shift", "eval_updates", "explode", "checkpoint_every")
EXPERIMENT = "gym"  # its name in the registry (experiments/) and in stored runs
GYM = Experiment("gym", "episodic", "grid", "return", True, False, None, None,
                 per_horizon_presets=True,
                 preset_keys=frozenset({"budget", "seeds", "methods", "eval_every",
                                        "eval_episodes", "bias", "threshold", "horizon",
                                        "horizons", "budget_per_step"}))
EXPLODE = 1000.0  # run.explode's default (runs stored before it was a setting are judged by it)


@dataclass(frozen=True)
class GymConfig:
    env: str
    horizon: int
    protocol_name: str
    protocol: EpisodicProtocol
    methods: dict[str, Any]
    seeds: tuple[int, ...]
    env_kwargs: dict = field(default_factory=dict)
    budget: int = 100_000
    eval_every: int = 5000
    eval_episodes: int = 5
    bias: bool = True
    threshold: float = 0.05
    num_envs: int | None = None  # episodes stepped at once (None: one update's batch)
    vector: str = "sync"  # "sync": one process; "async": one process per member (spawn)
    # Mania et al.'s benchmark: stop once an evaluation's mean return reaches this
    target_return: float | None = None
    # subtracted from every training step's reward (not from evaluations): Mania et al.'s
    # "shift", 1 on Hopper, which stops a random policy from living long for the bonus
    reward_shift: float = 0.0
    # evaluate every this many updates instead of every eval_every samples (Mania et al.'s
    # schedule: every 10 iterations, whatever the episodes' lengths)
    eval_updates: int | None = None
    # a return below R0 - explode max(1, |R0|) (R0: the initial policy's) is "diverged"
    explode: float = EXPLODE
    # seconds between checkpoints of a run in progress (0: none); changes no number, so
    # it is not part of the config hash
    checkpoint_every: float = 60.0

    def validate(self) -> None:

        check_budget(self.budget)
        _positive("horizon", self.horizon, integer=True)
        _positive("run.eval_every", self.eval_every, integer=True)
        _positive("run.eval_episodes", self.eval_episodes, integer=True)
        _positive("run.threshold", self.threshold)
        if not isinstance(self.bias, bool):
            raise ConfigError("run.bias", self.bias, "true or false")
        if self.num_envs is not None:
            _positive("num-envs", self.num_envs, integer=True)
        _choice("vector", self.vector, ("sync", "async"))
        if self.eval_updates is not None:
            _positive("run.eval_updates", self.eval_updates, integer=True)
        _positive("run.explode", self.explode)
        if isinstance(self.checkpoint_every, bool) or not isinstance(
                self.checkpoint_every, int | float) or not self.checkpoint_every >= 0 \
                or not math.isfinite(self.checkpoint_every):
            raise ConfigError("run.checkpoint_every", self.checkpoint_every,
                              "seconds between checkpoints: a number >= 0 (0: none)")
        for k in ("target_return", "reward_shift"):
            v = getattr(self, k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v)):
                raise ConfigError(f"run.{k}", v, "a finite number")
        validate_run_parts(self.methods, self.seeds, self.protocol)
        for name, hp in self.methods.items():
            est = build_episodic(name, hp, self.protocol, compiled=False)
            if est.samples_per_update(self.horizon) > self.budget:
                raise ConfigError("budget", self.budget,
                                  f"{name} needs up to {est.samples_per_update(self.horizon)} "
                                  f"samples per update at H = {self.horizon}")

    def method_config(self, method: str) -> dict[str, Any]:
        return {**code_identity(method), **env_code(self.env), "experiment": EXPERIMENT,
                "env": self.env,
                "env_kwargs": self.env_kwargs, "horizon": self.horizon,
                "protocol_name": self.protocol_name,
                "protocol": dataclasses.asdict(self.protocol), "method": method,
                "hyperparameters": dataclasses.asdict(self.methods[method]),
                "budget": self.budget, "eval_every": self.eval_every,
                "eval_episodes": self.eval_episodes, "bias": self.bias,
                "threshold": self.threshold,
                # only when set: the runs stored before these existed keep their hash
                **({"target_return": self.target_return}
                   if self.target_return is not None else {}),
                **({"reward_shift": self.reward_shift} if self.reward_shift else {}),
                **({"eval_updates": self.eval_updates} if self.eval_updates else {}),
                **({"explode": self.explode} if self.explode != EXPLODE else {})}

    @property
    def experiment_id(self) -> str:
        slug = re.sub(r"[^A-Za-z0-9.]+", "-", self.env).strip("-")
        return f"gym-{slug}-H{self.horizon}"


def gym_config(env: str, env_kwargs: dict | str | None = None, horizon: int | None = None,
               methods: Sequence[str] | str | None = None,
               seeds: int | Sequence[int] | None = None, budget: int | None = None,
               protocol: str = "faithful", sets: Sequence[str] = (), preset: str = "gym",
               num_envs: int | None = None, vector: str = "sync") -> GymConfig:
    """Resolve the gym preset, the environment and ``--set`` overrides into a config."""

    if not isinstance(env, str) or not env:
        raise ConfigError("env", env, "a gymnasium id (e.g. Pendulum-v1) or module:Class")
    if isinstance(env_kwargs, str):
        try:
            env_kwargs = json.loads(env_kwargs)
        except json.JSONDecodeError as e:
            raise ConfigError("env-kwargs", env_kwargs, f"not JSON: {e}") from None
    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise ConfigError("env-kwargs", env_kwargs, "a JSON object of keyword arguments")
    p, hps, proto, sets_run = resolve_episodic(preset, GYM, EpisodicProtocol, protocol,
                                               methods, methods_in("episodic"), sets,
                                               RUN_KEYS)
    exp = p.get("experiment", {})
    run = {**{k: exp[k] for k in RUN_KEYS if k in exp}, **sets_run}
    types = {"bias": "bool", "eval_every": "int", "eval_episodes": "int", "threshold": "float",
             "budget_per_step": "int", "target_return": "float", "reward_shift": "float",
             "eval_updates": "int", "explode": "float", "checkpoint_every": "float"}
    run = {k: (v if types[k] == "bool" else coerce(f"run.{k}", types[k], v))
           for k, v in run.items()}
    # the follow-up's budget: so many environment steps per step of the horizon
    per_step = run.pop("budget_per_step", None)
    if per_step is not None:
        _positive("run.budget_per_step", per_step, integer=True)
    n = seeds if seeds is not None else exp.get("seeds", 3)
    if isinstance(n, int) and not isinstance(n, bool):
        _positive("seeds", n, integer=True)
        seed_list = tuple(range(n))
    else:
        seed_list = tuple(int(s) for s in n)
        if not seed_list:
            raise ConfigError("seeds", list(n), "name at least one seed")
    e = make_env(env, env_kwargs)
    try:
        h = horizon if horizon is not None else exp.get("horizon")
        if h is None:
            h = getattr(e.spec, "max_episode_steps", None) if e.spec is not None else None
            h = h or getattr(e.unwrapped, "horizon", None)
        if h is None:
            raise ConfigError("horizon", None, f"{env} has no episode limit: give --horizon")
        _check_spaces(env, e)
        hps = horizon_values(p, int(h), hps, f"preset {preset}")  # a tuned preset's H values
        check_tuning_seeds(seed_list, p.get("tuning"))
        if isinstance(e, JaxEpisodicEnv):

            compiled = methods_in("episodic", compiled=True)
            for m in hps:
                if m not in compiled:
                    raise ConfigError("methods", m, "needs the visited states (a gymnasium "
                                      "env); a JAX episodic problem runs: "
                                      + ", ".join(compiled))
    finally:
        e.close()
    cfg = GymConfig(env=env, env_kwargs=dict(env_kwargs or {}),
                    horizon=coerce("horizon", "int", h), protocol_name=protocol,
                    protocol=proto, methods=hps, seeds=seed_list,
                    budget=coerce("budget", "int", budget if budget is not None
                                  else per_step * int(h) if per_step is not None
                                  else exp.get("budget", 100_000)),
                    num_envs=num_envs, vector=vector, **run)
    cfg.validate()
    return cfg


def gym_horizons(preset: str = "gym", horizons: Sequence[int] | None = None) -> list[int] | None:
    """The horizons of a sweep: ``horizons`` if given, else the preset's
    ``[experiment] horizons`` (None: no sweep, one run per method and seed)."""

    if horizons is None:
        horizons = load_run_preset(preset, GYM, EpisodicProtocol).get(
            "experiment", {}).get("horizons")
        if horizons is None:
            return None
    hs = [coerce("horizons", "int", h) for h in horizons]
    if not hs or any(h < 1 for h in hs) or len(set(hs)) != len(hs):
        raise ConfigError("horizons", list(horizons), "distinct positive integers")
    return sorted(hs)


# ---------------------------------------------------------------------------------------
# One run


def _vector_maker(cfg: GymConfig, factory: EnvFactory) -> Callable[[int], Any]:
    import gymnasium as gym


    def make_vec(n: int):
        if cfg.vector == "async":
            # spawn, never fork: forking a process that has JAX loaded can hang forever
            return gym.vector.AsyncVectorEnv([factory] * n, context="spawn")
        return EnvList([factory] * n)  # sync: gymnasium's SyncVectorEnv, minus its overhead

    return make_vec


def _exact_cost(env, cfg: GymConfig):
    """(J(K) function, J*) when the environment has exact costs and the policy is a
    plain state feedback (no bias), else None."""
    u = env.unwrapped
    if cfg.bias or getattr(u, "action_bound", None) is not None or not (
            hasattr(u, "policy_cost") and hasattr(u, "optimal_cost")):
        return None
    if any(m in ("ars_v2", "ars_v2t") for m in cfg.methods):
        return None
    return u.policy_cost, float(u.optimal_cost)


def run_one(cfg: GymConfig, method: str, seed: int, oracle=None, env=None,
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
        "experiment": EXPERIMENT, "experiment_id": cfg.experiment_id,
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

    def __init__(self, store_root: str | Path, cfg: GymConfig, method: str, seed: int,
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


def checkpoint_id(cfg: GymConfig, method: str, seed: int) -> str:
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


def _compiled_runner(problem, est, policy, cfg: GymConfig, key_instance):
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


def policy_path(out: str | Path, rec: dict) -> Path:
    """Where ``run gym`` keeps a run's policies: OUT/policies/METHOD-seedSEED-HASH.npz."""
    return Path(out) / "policies" / f"{rec['method']}-seed{rec['seed']}-{rec['config_hash']}.npz"


def write_policy(out: str | Path, cfg: GymConfig, rec: dict) -> Path:
    """The run's final and best policies as one ``.npz`` (``actionspace.policy``)."""

    pol, bp = rec["policy"], rec.get("best_policy") or rec["policy"]
    values = [v for v in rec["values"] if v is not None]

    def pair(p):
        return np.asarray(p["gain"]), None if p["filter"] is None else tuple(p["filter"])

    data = policy_bytes(
        final=pair(pol), best=pair(bp), bias=bool(pol["bias"]), metric=rec["metric"],
        env_id=cfg.env, env_kwargs=cfg.env_kwargs, horizon=cfg.horizon,
        method=rec["method"], seed=rec["seed"], config=rec["config"],
        final_value=rec["values"][-1] if rec["values"] and rec["values"][-1] is not None
        else math.nan, final_samples=rec["samples_used"],
        best_value=bp.get("value", values[-1] if values else math.nan),
        best_samples=bp.get("samples", rec["samples_used"]))
    path = policy_path(out, rec)
    atomic_write_bytes(path, data)
    return path


def load_policy(path: str | Path) -> Callable[[np.ndarray], np.ndarray]:
    """The trained policy of a run file: ``act(obs) -> action`` (NumPy), as evaluated."""
    rec = json.loads(Path(path).read_text())
    pol = rec["policy"]
    K = np.asarray(pol["gain"], np.float64)
    ps = None if pol["filter"] is None else tuple(np.asarray(v) for v in pol["filter"])
    return lambda obs: linear_action(K, np.asarray(obs, np.float64), ps, pol["bias"])


# ---------------------------------------------------------------------------------------
# The sweep


def _gym_job(payload: dict) -> list[dict]:
    """Worker: one (method, seed) run, checkpointed under ``out``; its record."""
    return [run_one(payload["cfg"], payload["method"], payload["seed"],
                    store_root=payload.get("out"))]


class _Gym(Spec):
    """``run gym`` in the pipeline: a job is one (method, seed) run at one horizon, stepped
    on the host (``run_one``), its checkpoint named by :func:`checkpoint_id`."""

    worker = "actionspace.experiments.gym:_gym_job"

    def experiment_id(self, cfg, point):
        return cfg.experiment_id

    def method_config(self, cfg, method, point):
        return cfg.method_config(method)

    def group_key(self, run):
        return run.key

    def job_key(self, runs):
        return checkpoint_id(runs[0].cfg, runs[0].method, runs[0].seed)

    def payload(self, runs, out):
        r = runs[0]
        return {"cfg": r.cfg, "method": r.method, "seed": r.seed, "out": out}

    def describe(self, runs):
        r = runs[0]
        return f"{_tag(r.cfg)}{r.method} seed {r.seed}"

    def skipped(self, out, run, store):
        rec = json.loads(store.run_path(*run.key).read_text())
        if not policy_path(out, rec).exists():  # a run from before policy files
            write_policy(out, run.cfg, rec)

    def started(self, out, runs):
        r = runs[0]
        if r.cfg.checkpoint_every and Checkpoint(out, self.job_key(runs)).exists():
            return f"{self.describe(runs)}: continues from its checkpoint"
        return None

    def written(self, out, run, rec):
        write_policy(out, run.cfg, rec)

    def done(self, runs, records):
        rec = records[0]
        last = next((v for v in reversed(rec["values"]) if v is not None), math.nan)
        return (f"{self.describe(runs)}: {rec['status']}, {rec['samples_used']:,} samples, "
                f"{rec['metric']} {last:.4g}, {rec['wall_s']:.1f}s")


PIPELINE = _Gym()
_TAGGED: set = set()  # the configs of a sweep over horizons: their lines say which H


def _tag(cfg) -> str:
    return f"H = {cfg.horizon} " if id(cfg) in _TAGGED else ""


def run_gym(cfg: GymConfig, out: str | Path, log: Callable[[str], None] | None = None,
            executor: str = "inline", workers: int | None = None,
            ray_address: str | None = None) -> pd.DataFrame:
    """Every (method, seed) not yet finished in ``out``; tables and the figure; summary.

    Each (method, seed) is one job of the sweep engine (``executor``: inline, processes,
    ray); a run is written as soon as it returns, so an interruption loses at most the
    runs in flight, and rerunning the same command resumes."""
    _run_configs([cfg], out, log, executor, workers, ray_address)
    return summary_table(Store(Path(out)), cfg)


def _run_configs(cfgs: Sequence[GymConfig], out: str | Path, log, executor: str,
                 workers: int | None, ray_address: str | None) -> None:
    """The jobs of every config in ``cfgs`` (one per horizon, say) in ONE sweep: one
    pool of workers for all of them, so no pool is started per horizon and none waits on
    its last job before the next horizon's start; the longest runs go first, so the
    pool's last jobs are short ones.  Each job is the same (config, method, seed) run
    wherever and whenever it runs."""
    for cfg in cfgs:
        cfg.validate()
    out = check_out_dir(out)
    _TAGGED.clear()
    if len(cfgs) > 1:
        _TAGGED.update(id(c) for c in cfgs)
    run_plan(PIPELINE, cfgs, out, executor=executor, workers=workers,
             ray_address=ray_address, log=log, title="gym")
    store = Store(out)
    atomic_write_text(out / "summary.csv", summary_table(store).to_csv(index=False))
    plot_gym(out)


# ---------------------------------------------------------------------------------------
# A sweep over horizons: the follow-up paper's experiment


def run_gym_horizons(cfgs: Sequence[GymConfig], out: str | Path,
                     log: Callable[[str], None] | None = None, executor: str = "inline",
                     workers: int | None = None, ray_address: str | None = None
                     ) -> tuple[pd.DataFrame, list[dict]]:
    """Every config (one per horizon H, same environment) into one ``out``; then
    ``horizons.csv`` (per method and H: the final evaluation return over seeds, mean
    and 95% bootstrap interval), ``crossover.csv`` (``crossover``) and
    ``horizons.png``.  Returns (the table, the crossover rows)."""
    if len({c.env for c in cfgs}) != 1:
        raise ConfigError("env", sorted({c.env for c in cfgs}), "one environment per sweep")
    for c in cfgs:
        if log:
            log(f"== H = {c.horizon}: budget {c.budget:,} steps, {len(c.seeds)} seeds")
    _run_configs(cfgs, out, log, executor, workers, ray_address)  # one sweep for all H
    out = Path(out)
    store = Store(out)
    summary = pd.concat([summary_table(store, c) for c in cfgs], ignore_index=True)
    table = horizon_table(summary)
    e = make_env(cfgs[0].env, cfgs[0].env_kwargs)
    try:
        obs, act = e.observation_space.shape[0], e.action_space.shape[0]
    finally:
        e.close()
    cross = crossover(table, obs + int(cfgs[0].bias), act)
    atomic_write_text(out / "horizons.csv", table.to_csv(index=False))
    atomic_write_text(out / "crossover.csv", pd.DataFrame(cross).to_csv(index=False))
    plot_horizons(table, out / "horizons.png", cfgs[0].env, cross)
    return table, cross


def horizon_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (method, H): seeds, mean final evaluation, its 95% bootstrap interval, the
    median, and the runs that diverged (left out of the mean, counted here)."""

    rows = []
    for (m, h), g in summary.groupby(["method", "horizon"]):
        ok = g.final[np.isfinite(g.final) & (g.status != "diverged")].to_numpy(float)
        mean, lo, hi = bootstrap_ci(ok)
        rows.append({"method": m, "horizon": int(h), "seeds": len(g), "mean": mean,
                     "ci_lo": lo, "ci_hi": hi,
                     "median": float(np.median(ok)) if ok.size else math.nan,
                     "diverged": int(len(g) - ok.size)})
    return pd.DataFrame(rows).sort_values(["method", "horizon"], ignore_index=True)


def crossover(table: pd.DataFrame, inputs: int, actions: int) -> list[dict]:
    """For each (parameter-space, action-space) pair of methods in ``table``: H*, the
    first horizon of the sweep where the parameter-space method's mean return is above
    the action-space one's (None: never), whether it stays above at every longer H,
    and H* x m beside d = inputs x m, the gain's parameter count (the paper's thesis:
    parameter space wins once H m is past d).  Means alone can cross by chance: at the
    longest H the two means are given with ``apart_at_last`` (their 95% intervals do not
    overlap) when the table has ``ci_lo`` / ``ci_hi``."""

    methods = list(dict.fromkeys(table.method))
    par = [m for m in methods if METHODS[m].space == "parameter"]
    actn = [m for m in methods if METHODS[m].space == "action"]
    rows = []
    for p in par:
        for a in actn:
            tp = table[table.method == p].set_index("horizon")["mean"]
            ta = table[table.method == a].set_index("horizon")["mean"]
            hs = sorted(set(tp.index) & set(ta.index))
            ahead = [h for h in hs if tp[h] > ta[h]]
            h_star = ahead[0] if ahead else None
            stays = h_star is not None and all(tp[h] > ta[h] for h in hs if h >= h_star)
            last = hs[-1] if hs else None
            apart = None
            if last is not None and {"ci_lo", "ci_hi"} <= set(table.columns) and \
                    math.isfinite(tp[last]) and math.isfinite(ta[last]):
                rp = table[(table.method == p) & (table.horizon == last)].iloc[0]
                ra = table[(table.method == a) & (table.horizon == last)].iloc[0]
                apart = bool(rp.ci_lo > ra.ci_hi or ra.ci_lo > rp.ci_hi)
            rows.append({"parameter_method": p, "action_method": a,
                         "horizons": " ".join(map(str, hs)), "H_star": h_star,
                         "stays_ahead": stays, "m": actions, "H_star_m": None if h_star is None
                         else h_star * actions, "d": inputs * actions, "last_H": last,
                         "parameter_mean_last": None if last is None else float(tp[last]),
                         "action_mean_last": None if last is None else float(ta[last]),
                         "apart_at_last": apart})
    return rows


def plot_horizons(table: pd.DataFrame, path: Path, env: str, cross: list[dict]) -> Path:
    """Final return against H, per method: mean over seeds and its 95% interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for i, (m, g) in enumerate(table.groupby("method", sort=False)):
        div = int(g.diverged.sum()) if "diverged" in g else 0
        gone = [int(h) for h, d, n in zip(g.horizon, g.get("diverged", 0 * g.seeds), g.seeds,
                                          strict=True) if d == n]
        note = f"; {div} of {int(g.seeds.sum())} runs diverged, left out" if div else ""
        note += f"; all at H = {', '.join(map(str, gone))}" if gone else ""
        ax.plot(g.horizon, g["mean"], "o-", color=f"C{i}",
                label=f"{m} ({int(g.seeds.max())} seeds{note})")
        ax.fill_between(g.horizon, g.ci_lo, g.ci_hi, color=f"C{i}", alpha=0.2)
    for r in cross:
        if r["H_star"] is not None:
            ax.axvline(r["H_star"], color="grey", lw=0.8, ls="--")
    ax.set_xlabel("horizon H (episode length; budget and evaluation scale with it)")
    ax.set_ylabel("final return (mean, 95% interval)")
    ax.set_title(f"{env}: exploring in parameter or in action space")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def exploded(value: float, initial: float, factor: float) -> bool:
    """A return more than ``factor`` x max(1, |R0|) below the initial policy's R0: the
    gain has grown until its actions' costs swamp every reward (an unbounded action space
    with a quadratic action cost, as MuJoCo's tasks have).  Recorded as diverged."""
    return value < initial - factor * max(1.0, abs(initial))


def summary_table(store: Store, cfg: GymConfig | None = None) -> pd.DataFrame:
    rows = []
    for r in store.read_runs():
        if r.get("experiment") != EXPERIMENT:
            continue
        c = r["config"]
        if cfg is not None and (r["experiment_id"] != cfg.experiment_id
                                or r["protocol"] != cfg.protocol_name
                                or r["method"] not in cfg.methods or r["seed"] not in cfg.seeds
                                or r["config_hash"] != config_hash(
                                    cfg.method_config(r["method"]))):
            continue
        vals = [v for v in r["values"] if v is not None]
        status = r["status"]
        if status != "diverged" and r["metric"] == "return" and len(vals) > 1 and any(
                exploded(v, vals[0], c.get("explode", EXPLODE)) for v in vals[1:]):
            status, vals = "diverged", vals[:1]  # stored before the rule: judged by it
        rows.append({"env": c["env"], "horizon": c["horizon"], "protocol": r["protocol"],
                     "method": r["method"], "seed": r["seed"], "status": status,
                     "metric": r["metric"],
                     "final": vals[-1] if vals and status != "diverged" else math.nan,
                     "samples_used": r["samples_used"], "updates": r["updates"],
                     "samples_to_threshold": r["samples_to_threshold"],
                     "episodes": r.get("episodes", math.nan),
                     "episodes_to_threshold": r.get("episodes_to_threshold"),
                     "wall_s": r["wall_s"], "config_hash": r["config_hash"]})
    cols = ["env", "horizon", "protocol", "method", "seed", "status", "metric", "final",
            "samples_used", "updates", "samples_to_threshold", "episodes",
            "episodes_to_threshold", "wall_s", "config_hash"]
    return pd.DataFrame(rows, columns=cols).sort_values(["env", "protocol", "method", "seed"],
                                                        ignore_index=True)


def plot_gym(root: str | Path) -> Path | None:
    """``gym.png``: each seed's curve (thin) and the mean of the seeds' curves, linearly
    interpolated onto common sample counts (thick), per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    df = Store(root).curves()
    df = df[df["experiment"] == EXPERIMENT] if not df.empty else df
    if not df.empty and "horizon" in df and df["horizon"].nunique() > 1:
        df = df[df["horizon"] == df["horizon"].max()]  # a sweep: horizons.png has them all
    if df.empty:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for i, (method, g) in enumerate(df.groupby("method", sort=False)):
        color = f"C{i}"
        # the samples every seed reached: beyond, a mean would drop seeds silently
        grid = np.linspace(0, g.groupby("seed")["samples"].max().min(), 200)
        curves = []
        for _, s in g.groupby("seed"):
            s = s.dropna(subset=["value"]).sort_values("samples")
            ax.plot(s["samples"], s["value"], color=color, lw=0.6, alpha=0.35)
            inside = grid <= s["samples"].max()
            c = np.full(grid.shape, np.nan)
            c[inside] = np.interp(grid[inside], s["samples"], s["value"])
            curves.append(c)
        with warnings.catch_warnings():  # where every seed diverged the mean is a gap
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(np.stack(curves), 0)
        ax.plot(grid, mean, color=color, lw=2, label=f"{method} ({len(curves)} seeds)")
    metric = df["metric"].iloc[0]
    ax.set_xlabel("environment steps")
    ax.set_ylabel("J(K)" if metric == "cost" else "mean evaluation return")
    env = str(df["env"].iloc[0])
    env = Path(env.split(":")[0]).name + ":" + env.split(":")[-1] if ".py:" in env else env
    ax.set_title(f"{env}, H = {int(df['horizon'].iloc[0])} "
                 f"({df['protocol'].iloc[0]})")
    if metric == "cost":
        ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    path = root / "gym.png"
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
