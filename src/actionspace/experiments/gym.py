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
the trained policy: gain, filter and bias, loadable with ``policy.policy_of_run``),
``curves.csv``, ``runs.csv``, ``summary.csv`` and ``gym.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd

from ..cliargs import common_flags, int_list, integer, policy_flags, set_flag
from ..cliargs import log as cli_log
from ..config import (
    ConfigError,
    _choice,
    _positive,
    check_budget,
    coerce,
    index_seeds,
    load_preset,
    tuning_seeds_index,
    validate_run_parts,
)
from ..envs.make import JaxEpisodicEnv, _check_spaces, check_horizon, env_code, make_env
from ..host import check_host_sizes, check_policy, checkpoint_id, run_one
from ..methods import build_episodic, methods_in
from ..pipeline import Checkpoint, Spec, run_plan
from ..policy import policy_path, write_policy
from ..policyspec import parse_policies, parse_policy, policy_code
from ..problems.protocols import EpisodicProtocol
from ..settings import (
    check_tuning_seeds,
    code_identity,
    horizon_values,
    load_run_preset,
    resolve_episodic,
    run_protocol,
)
from ..stoprules import EXPLODE
from ..store import Store, atomic_write_text, check_out_dir, expect_metrics
from ..sweep import Progress
from .base import Experiment
from .daxis import crossover_d_sentence
from .daxis import run_gym_policies as _run_policies
from .gymsummary import EXPERIMENT, summary_table
from .horizons import (
    crossover,
    crossover_sentence,
    horizon_table,
    never_improved,
    plot_gym,
    plot_horizons,
)

RUN_KEYS = ("bias", "eval_every", "eval_episodes", "threshold", "budget_per_step",
            "target_return", "reward_shift", "eval_updates", "explode", "checkpoint_every",
            "budget_rule", "policy", "eval_filter")
BUDGET_RULES = ("worst_case", "used")
EVAL_FILTERS = ("updated", "rollout")
# EXPERIMENT ("gym"): its name in the registry (experiments/) and in stored runs
expect_metrics(EXPERIMENT, "return", "cost")  # cost: an environment with exact costs


@dataclass(frozen=True)
class GymConfig:
    """One ``run gym`` config at one horizon: the environment, the methods, the seeds, the
    budget and the run's settings (``run.KEY``); ``host.run_one`` runs a (method, seed)."""

    experiment: ClassVar[str] = EXPERIMENT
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
    # the policy class (``policyspec``): "linear", "mlp:W1,W2,..." or "FILE.py:NAME"
    policy: str = "linear"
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
    # when a run stops for its budget: "worst_case" before an update whose worst case
    # (every episode H steps) would pass it, so no run passes the budget; "used" once the
    # steps used reach it, as the follow-up's MuJoCo code (`timesteps >= max_num_steps`):
    # the last update may pass it by less than one update, and on an environment whose
    # episodes end early no run stops while most of its budget is left
    budget_rule: str = "worst_case"
    # the input filter of an ARS V2 / V2-t evaluation (and saved policy): "updated", with
    # the last update's states pushed, or "rollout", the snapshot that update's rollouts
    # used (Mania et al.'s code evaluates before it syncs the filters)
    eval_filter: str = "updated"

    def validate(self) -> None:
        check_budget(self.budget)
        _positive("horizon", self.horizon, integer=True)
        _positive("run.eval_every", self.eval_every, integer=True)
        _positive("run.eval_episodes", self.eval_episodes, integer=True)
        _positive("run.threshold", self.threshold)
        if not isinstance(self.bias, bool):
            raise ConfigError("run.bias", self.bias, "true or false")
        if parse_policy(self.policy, "run.policy").text != self.policy:
            raise ConfigError("run.policy", self.policy, "give it as parse_policy writes it: "
                              f"{parse_policy(self.policy).text!r}")
        if self.num_envs is not None:
            _positive("num-envs", self.num_envs, integer=True)
        _choice("vector", self.vector, ("sync", "async"))
        _choice("run.budget_rule", self.budget_rule, BUDGET_RULES)
        _choice("run.eval_filter", self.eval_filter, EVAL_FILTERS)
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
        if self.eval_filter != "updated" and not any(map(self.filtered, self.methods)):
            raise ConfigError("run.eval_filter", self.eval_filter,
                              "a choice for methods with an observation filter (ars_v2, "
                              f"ars_v2t); none of {', '.join(self.methods)} has one: leave "
                              "it \"updated\"")
        for name, hp in self.methods.items():
            est = build_episodic(name, hp, self.protocol, compiled=False)
            if est.samples_per_update(self.horizon) > self.budget:
                raise ConfigError("budget", self.budget,
                                  f"{name} needs up to {est.samples_per_update(self.horizon)} "
                                  f"samples per update at H = {self.horizon}")

    def filtered(self, method: str) -> bool:
        """Whether ``method``'s policy applies an observation filter (ARS V2, V2-t)."""
        return bool(getattr(build_episodic(method, self.methods[method], self.protocol,
                                           compiled=False), "use_filter", False))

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
                **({"explode": self.explode} if self.explode != EXPLODE else {}),
                **({"budget_rule": self.budget_rule}
                   if self.budget_rule != "worst_case" else {}),
                **({"eval_filter": self.eval_filter}
                   if self.eval_filter != "updated" and self.filtered(method) else {}),
                **({"policy": self.policy, **policy_code(self.policy)}
                   if self.policy != "linear" else {})}

    @property
    def experiment_id(self) -> str:
        slug = re.sub(r"[^A-Za-z0-9.]+", "-", self.env).strip("-")
        pol = parse_policy(self.policy).slug
        return f"gym-{slug}-H{self.horizon}" + (f"-{pol}" if pol else "")


def gym_config(env: str, env_kwargs: dict | str | None = None, horizon: int | None = None,
               methods: Sequence[str] | str | None = None,
               seeds: int | Sequence[int] | None = None, budget: int | None = None,
               protocol: str | None = None, sets: Sequence[str] = (), preset: str = "gym",
               num_envs: int | None = None, vector: str = "sync",
               policy: str | None = None) -> GymConfig:
    """Resolve the gym preset, the environment and ``--set`` overrides into a config
    (``protocol`` None: ``settings.run_protocol``)."""
    protocol = run_protocol(protocol, preset)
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
             "eval_updates": "int", "explode": "float", "checkpoint_every": "float",
             "budget_rule": "str", "policy": "str", "eval_filter": "str"}
    run = {k: (v if types[k] == "bool" else coerce(f"run.{k}", types[k], v))
           for k, v in run.items()}
    if policy is not None:
        run["policy"] = policy
    if "policy" in run:
        run["policy"] = parse_policy(run["policy"], "policy").text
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
        check_horizon(env, e, h)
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
    obs_dim, act_dim = e.observation_space.shape[0], e.action_space.shape[0]
    check_policy(cfg, obs_dim, act_dim)
    if not isinstance(e, JaxEpisodicEnv):
        check_host_sizes(cfg, obs_dim, act_dim)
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
        path, legacy = policy_path(out, rec), policy_path(out, rec, legacy=True)
        if not path.exists() and legacy.exists():  # named before names had the horizon
            legacy.replace(path)
        elif not path.exists():  # a run from before policy files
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
            ray_address: str | None = None, bar: Progress | None = None) -> pd.DataFrame:
    """Every (method, seed) not yet finished in ``out``; tables and the figure; summary.

    Each (method, seed) is one job of the sweep engine (``executor``: inline, processes,
    ray); a run is written as soon as it returns, so an interruption loses at most the
    runs in flight, and rerunning the same command resumes.  ``bar``: a progress bar of
    a larger whole (``compare``) that these runs advance."""
    _run_configs([cfg], out, log, executor, workers, ray_address, bar)
    return summary_table(Store(Path(out)), cfg)


def _run_configs(cfgs: Sequence[GymConfig], out: str | Path, log, executor: str,
                 workers: int | None, ray_address: str | None,
                 bar: Progress | None = None) -> None:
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
             ray_address=ray_address, log=log, title="gym", bar=bar)
    store = Store(out)
    atomic_write_text(out / "summary.csv", summary_table(store).to_csv(index=False))
    plot_gym(out)


# ---------------------------------------------------------------------------------------
# A sweep over horizons: the follow-up paper's experiment


def run_gym_horizons(cfgs: Sequence[GymConfig], out: str | Path,
                     log: Callable[[str], None] | None = None, executor: str = "inline",
                     workers: int | None = None, ray_address: str | None = None,
                     bar: Progress | None = None) -> tuple[pd.DataFrame, list[dict]]:
    """Every config (one per horizon H, same environment) into one ``out``; then
    ``horizons.csv`` (per method and H: the final evaluation return over seeds, mean
    and 95% bootstrap interval), ``crossover.csv`` (``crossover``) and
    ``horizons.png``.  Returns (the table, the crossover rows)."""
    if len({c.env for c in cfgs}) != 1:
        raise ConfigError("env", sorted({c.env for c in cfgs}), "one environment per sweep")
    for c in cfgs:
        if log:
            log(f"== H = {c.horizon}: budget {c.budget:,} steps, {len(c.seeds)} seeds")
    _run_configs(cfgs, out, log, executor, workers, ray_address, bar)  # one sweep, all H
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


def action_size(env: str, env_kwargs: dict | str | None) -> int:
    """m, the size of the environment's actions (``env_kwargs`` a dict or JSON)."""
    kw = json.loads(env_kwargs) if isinstance(env_kwargs, str) else env_kwargs
    e = make_env(env, kw)
    try:
        return int(e.action_space.shape[0])
    finally:
        e.close()


def run_gym_policies(cfgs: Sequence[GymConfig], out: str | Path, **kw):
    """A sweep over policy classes (and horizons): ``daxis.run_gym_policies``."""
    return _run_policies(cfgs, out, _run_configs, lambda store, c: summary_table(
        store, c, policies=True), action_size(cfgs[0].env, cfgs[0].env_kwargs), **kw)


# ---------------------------------------------------------------------------------------
# The command line


def _flags(p) -> None:
    p.add_argument("--env", required=True, metavar="ID|module:Class|file.py:Class",
                   help="a registered gymnasium id (e.g. Pendulum-v1, actionspace/LQR-v0) or "
                        "your own gymnasium.Env class (or JAX episodic problem)")
    p.add_argument("--env-kwargs", default=None, metavar="JSON",
                   help='keyword arguments for the environment, e.g. \'{"dim": 10}\'')
    h = p.add_mutually_exclusive_group()
    h.add_argument("--horizon", type=integer, default=None,
                   help="episode length H (default: the environment's limit)")
    h.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="a sweep over horizons (horizons.csv, crossover.csv, horizons.png)")
    policy_flags(p, "the policy class (default linear; run.policy): an MLP with tanh hidden "
                    "layers of these widths, or your own (init, apply) pair",
                 "a sweep over policy classes, an MLP's widths joined by x (policies.csv, "
                 "crossover-d.csv, map.png); with --horizons too")
    p.add_argument("--num-envs", type=integer, default=None,
                   help="episodes stepped at once (default: one update's batch); results do "
                        "not depend on it")
    p.add_argument("--vector", choices=["sync", "async"], default=None,
                   help="step the episodes in this process (sync, default) or one spawned "
                        "process each (async: for slow environments)")
    common_flags(p, methods="ars_v1t, reinforce, exact",
                 seeds_help="a count (seeds 0, 1, 2, ...) or a comma list of seeds (default 3)",
                 budget="environment steps per run (default 100000)", out="results/gym")
    set_flag(p, ", ".join(RUN_KEYS))


def _sweep_end(table, cross, sentence, files, out, log) -> int:
    """A sweep's table and crossover sentences printed, the files it wrote logged."""
    print(table.to_string(index=False))
    for r in cross:
        print(sentence(r))
    if log:
        log("wrote " + ", ".join(f"{out}/{f}" for f in files)
            + f", {out}/summary.csv, {out}/runs/ and {out}/policies/")
    return 0


def _command(args) -> int:
    preset = args.preset or "gym"
    sweep = None if args.horizon is not None else gym_horizons(
        preset, None if args.horizons is None else int_list("--horizons", args.horizons))
    kw = dict(methods=args.methods, seeds=args.seeds, budget=args.budget,
              protocol=args.protocol, sets=args.sets, preset=preset,
              num_envs=args.num_envs, vector=args.vector or "sync", policy=args.policy)
    out = args.out or "results/gym"
    log = cli_log(args.quiet)
    ex = dict(executor=args.executor, workers=args.workers, ray_address=args.ray_address)
    if args.policies is not None:  # the d axis, at one horizon or a sweep of them
        kw.pop("policy")
        cfgs = [gym_config(args.env, args.env_kwargs, h, policy=pol.text, **kw)
                for pol in parse_policies(args.policies) for h in (sweep or [args.horizon])]
        return _sweep_end(*run_gym_policies(cfgs, out, log=log, **ex), crossover_d_sentence,
                          ("policies.csv", "crossover-d.csv", "map.png"), out, log)
    if sweep is not None:  # every config is checked before the first run starts
        cfgs = [gym_config(args.env, args.env_kwargs, h, **kw) for h in sweep]
        return _sweep_end(*run_gym_horizons(cfgs, out, log=log, **ex), crossover_sentence,
                          ("horizons.csv", "crossover.csv", "horizons.png"), out, log)
    cfg = gym_config(args.env, args.env_kwargs, args.horizon, **kw)
    summary = run_gym(cfg, out, log=log, **ex)
    for line in never_improved(Store(out).curves(), cfg, preset) if log else ():
        log(line)
    cols = ["method", "seed", "status", "metric", "final", "samples_used",
            "samples_to_threshold"]
    print(summary[cols].to_string(index=False))
    if log:
        log(f"wrote {out}/summary.csv, {out}/curves.csv, {out}/runs/ and {out}/gym.png")
    return 0


def _tune_flags(p) -> None:
    p.add_argument("--env", required=True, metavar="ID|module:Class|file.py:Class",
                   help="the environment (as for `run gym`)")
    p.add_argument("--env-kwargs", default=None, metavar="JSON",
                   help="keyword arguments for the environment")
    p.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="tune at each of these horizons (default: the preset's, or the "
                        "environment's limit)")
    policy_flags(p, "tune for this policy class (tuned.toml records it)",
                 "tune each of these policy classes on its own, in OUT/POLICY/ (each with "
                 "its tuned.toml); OUT/tuning.csv joins their tables")


def _tune_configs(env=None, env_kwargs=None, horizons=None, methods=None, seeds=3,
                  threshold=None, protocol="faithful", sets=(), preset=None, policy=None,
                  **_):
    hs = gym_horizons(preset or "gym", int_list("--horizons", horizons)
                      if isinstance(horizons, str) else horizons) or [None]
    return [gym_config(env, env_kwargs, h, methods=methods, seeds=list(seeds),
                       protocol=protocol, sets=sets, preset=preset or "gym", budget=threshold,
                       policy=policy)
            for h in hs]


def family(env: str) -> str:
    """Swimmer-v5 -> Swimmer (the follow-up's grids are per environment, not version)."""
    return env.rsplit(":", 1)[-1].split("/")[-1].split("-v")[0]


def _grid_tables(source: str, cfg) -> tuple[dict, str]:
    """The follow-up's tuning scripts' grids for the environment's family."""
    known = load_preset("grids").get(source, {}).get("gym", {})
    fam = family(cfg.env)
    if fam not in known:
        raise ConfigError("grid", source, f"the follow-up's scripts have grids for "
                          f"{', '.join(sorted(known)) or 'no environment'} only, not "
                          f"{cfg.env}: give a FILE.toml")
    return known[fam], f"the follow-up's {fam} grids"


GYM = Experiment("gym", "episodic", "grid", "return", True, False, None, 3,
                 per_horizon_presets=True,
                 preset_keys=frozenset({"budget", "seeds", "methods", "horizon",
                                        "horizons", *RUN_KEYS}),
                 flags=_flags, command=_command, tune_flags=_tune_flags,
                 seed_pool=index_seeds, tuning_pool=tuning_seeds_index,
                 tune_configs=_tune_configs, grid_tables=_grid_tables,
                 tuning_compares_preset=False,
                 summary="ARS, REINFORCE and ExAct on any gymnasium environment (or JAX "
                         "episodic problem of yours)")
