"""``actionspace tune EXPERIMENT``: one grid search for every experiment, on tuning seeds,
vectorised where the experiment compiles, resumable.

PROTOCOL 1.7 / 2.8 / 5A.6 / 5C.1: every setting of a grid (Table I, Table V, the authors'
and the follow-up's script grids, a log-spaced default, or a user TOML) is run on
tuning seeds that are disjoint from the evaluation seeds (Q30, enforced; ``grids.py``),
for each plan: a method at each point of the experiment's axis (a horizon; ``run gym``
and ``run lqr`` tune each H on its own, as the follow-up did), and scored by the
experiment's criterion:

- a grid stop (linreg, mnist, a bandit of yours, gym): the mean over tuning seeds of the
  metric after ``threshold`` samples (the last update that fits), or of the final
  evaluation return; the better direction is the experiment's;
- a threshold stop (LQG): the mean over tuning seeds of the samples to within 5% of
  J*, a run that never reaches it counted at the budget (a lower bound, flagged).

Ties and divergence are explicit (``tables.select``): a setting with any diverged seed
ranks below every setting without one (and is never chosen); equal scores go to the
smaller spread over seeds, then to grid order.  Compiled experiments run every grid
point that differs only in fields that change no shape (``traced``) in one compiled
program, vmapped over points and seeds; a host-stepped environment runs a job per
(point, seed).  Each job is stored as it finishes (``jobs/KEY.json``), so a rerun redoes
only what is missing and writes the same tables.

Outputs in ``--out``: ``tuning.csv`` (every plan and point: per-seed values, score,
rank, chosen), ``tuning.json`` and ``tuning.md`` (the selection, the tuning budget, the
chosen values beside the preset's, and any chosen value at the edge of its grid), and
``tuned.toml``: the base preset with the chosen settings, which ``actionspace run
--preset`` applies (per dimension, per horizon) and whose ``[tuning]`` seeds it refuses
as evaluation seeds.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ..cliargs import command_line, executor_flags, integer, plugin_flag
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError, config_hash, parse_sets
from ..experiments import experiment as experiment_spec
from ..experiments.bandit import n_params as model_params
from ..policyspec import check_sweep_sets, parse_policies
from ..store import atomic_write_text, check_out_dir
from ..sweep import Job, Progress, check_executor, execute
from .grids import (
    GRID_SOURCES,
    check_disjoint,
    default_grid,
    expand,
    grid_tables,
    load_grid,
    structure,
    traced,
    tuning_seeds,
)
from .jobs import WORKERS, read_job
from .tables import TIE_RULE, plan_entry, plan_table, select, summary_markdown, write_tuned_preset

__all__ = ["GRID_SOURCES", "check_disjoint", "default_grid", "expand", "grid_tables",
           "load_grid", "select", "structure", "traced", "tune", "tune_command", "tune_flags",
           "tune_gym", "tune_policies", "tuning_seeds"]

JOB_MEMORY = 1 << 30  # bytes of perturbed parameters one job may hold (sets points per job)


def _backend(spec) -> str:
    """How the experiment's runs compute: one compiled program over points and seeds
    (``bandit``: a grid stop; ``threshold``: LQG's loop) or one host loop a run."""
    if spec.kind == "bandit":
        return "bandit"
    return "threshold" if spec.stop == "threshold" else "host"


@dataclasses.dataclass
class Plan:
    """One method at one point of the axis: its grid points on its tuning config."""

    method: str
    horizon: int | None
    cfg: Any  # the experiment's config, with this method alone
    paper: Any  # the preset's setting
    points: list[Any]
    in_grid: list[bool]
    skipped: int


def _horizon(cfg) -> int | None:
    if hasattr(cfg, "horizons"):  # LQG: one horizon per tuning config
        return cfg.horizons[0]
    return getattr(cfg, "horizon", None)


def plans(spec, configs: list, grid: str, sets: Sequence) -> list[Plan]:
    """Every (method, horizon) plan: the grid expanded on the config's setting, the
    preset's setting added (for comparison) where the experiment scores it."""
    out = []
    for cfg in configs:
        grids = load_grid(grid, spec, list(cfg.methods), cfg, bases=cfg.methods)
        for section, key, value in [s for s in sets if isinstance(s, tuple)] + parse_sets(
                [s for s in sets if not isinstance(s, tuple)]):
            if section in grids and key in grids[section]:
                raise ConfigError(f"--set {section}.{key}", value,
                                  f"{key} is searched by this grid ({grids[section][key]}): a "
                                  "--set would replace the preset's point, which the table "
                                  "compares against; change the grid instead (--grid "
                                  "FILE.toml)")
        for m, paper in cfg.methods.items():
            points, skipped = expand(m, paper, grids[m])
            if not points:
                raise ConfigError("grid", grid, f"no valid point for {m}")
            in_grid = [True] * len(points)
            if spec.tuning_compares_preset and paper not in points:
                points.append(paper)
                in_grid.append(False)
            one = dataclasses.replace(cfg, methods={m: paper})
            out.append(Plan(m, _horizon(cfg), one, paper, points, in_grid, skipped))
    return out


def _identity(spec, plan: Plan, payload: dict) -> dict:
    """Everything that determines a job's numbers (its store key hashes this)."""
    cfg = plan.cfg
    if _backend(spec) == "host":
        return {"config": payload["cfg"].method_config(plan.method), "seeds": payload["seeds"]}
    if _backend(spec) == "threshold":
        base = cfg.method_config(plan.method, plan.horizon)
    else:
        base = cfg.method_config(plan.method)
    base.pop("hyperparameters", None)
    return {"config": base, "seeds": list(cfg.seeds), "threshold": payload["threshold"],
            "structure": payload["structure"], "points": payload["points"]}


def _points_per_job(spec, plan: Plan, hp, n_seeds: int) -> int:
    width = getattr(hp, "num_directions", None) or getattr(hp, "batch_size", 1)
    if _backend(spec) == "threshold":
        n_params = plan.cfg.dim * plan.cfg.action_dim * 4
    else:
        n_params = model_params(plan.cfg)
    per_run = max(1, width * n_params * 16)
    return max(1, int(JOB_MEMORY // (per_run * n_seeds)))


def jobs(spec, plan: Plan, threshold: int, points_per_job: int | None) -> list[Job]:
    """The plan's jobs: the host backend a job per (point, seed); a compiled one a job per
    slice of the points that share a structure (one compiled program each)."""
    n_seeds = len(plan.cfg.seeds)
    out = []
    if _backend(spec) == "host":
        for i, hp in enumerate(plan.points):
            c = dataclasses.replace(plan.cfg, methods={plan.method: hp})
            for s in plan.cfg.seeds:
                payload = {"cfg": c, "method": plan.method, "seeds": [s], "indices": [i]}
                # named by what it runs, not by where in the grid: a widened grid reuses it
                key = f"H{plan.horizon}-{plan.method}-seed{s}-" \
                      f"{config_hash(_identity(spec, plan, payload))}"
                out.append(Job(key, WORKERS["host"], payload, runs=1, samples=c.budget))
        return out
    groups: dict[tuple, list[int]] = {}
    for i, hp in enumerate(plan.points):
        groups.setdefault(structure(hp), []).append(i)
    for members in groups.values():
        hp0 = plan.points[members[0]]
        per_job = points_per_job or _points_per_job(spec, plan, hp0, n_seeds)
        for c in range(0, len(members), per_job):
            idx = members[c:c + per_job]
            payload = {"cfg": plan.cfg, "method": plan.method, "threshold": threshold,
                       "horizon": plan.horizon, "indices": idx,
                       "points": [{k: getattr(plan.points[i], k) for k in traced(hp0)}
                                  for i in idx],
                       "structure": dict(structure(hp0)), "seeds": list(plan.cfg.seeds)}
            key = f"{plan.method}-{config_hash(_identity(spec, plan, payload))}"
            out.append(Job(key, WORKERS[_backend(spec)], payload, runs=len(idx) * n_seeds,
                           samples=len(idx) * n_seeds * threshold))
    return out


def _criterion(spec, threshold: int, horizon: int | None) -> str:
    if _backend(spec) == "threshold":
        return (f"mean over tuning seeds of the samples to within 5% of J* at H = {horizon} "
                f"(budget {threshold:,}; a run that does not reach it counts at the budget)")
    if _backend(spec) == "host":
        return "the mean over tuning seeds of the final evaluation return (highest wins)"
    what = f"test {spec.metric} (" + ("higher" if spec.higher_is_better else "lower") + \
        " wins)"
    if spec.metric == "loss":
        what = "test loss (lower wins)"
    return f"mean over tuning seeds of the {what} after {threshold:,} samples"


def _check_args(executor, workers, ray_address, threshold, points_per_job) -> None:
    check_executor(executor, workers, ray_address)
    if threshold is not None and (not isinstance(threshold, int) or isinstance(threshold, bool)
                                  or threshold < 1):
        raise ConfigError("threshold", threshold, "must be a positive integer of samples")
    if points_per_job is not None and (not isinstance(points_per_job, int)
                                       or points_per_job < 1):
        raise ConfigError("points_per_job", points_per_job, "must be a positive integer")


def tune(experiment, out: str | Path, *, methods: Sequence[str] | str | None = None,
         grid: str | None = None, tuning_seeds: int | Sequence[int] | None = None,
         threshold: int | None = None, protocol: str = "faithful", sets: Sequence = (),
         preset: str | None = None, executor: str = "processes", workers: int | None = None,
         ray_address: str | None = None, points_per_job: int | None = None,
         progress: bool | Progress = True, log: Callable[[str], None] | None = None,
         command: str = "", check_only: bool = False, **coords) -> pd.DataFrame | None:
    """Tune ``experiment`` (a name, "file.py:Class" or an Experiment): run the grid
    (skipping finished jobs in ``out``), select, write the outputs; returns
    ``tuning.csv``'s table.  ``coords`` are the experiment's own settings (``dim``,
    ``horizon`` or ``horizons``, ``env``, ``env_kwargs``); ``threshold`` the samples of
    each tuning run (default: 100,000; LQG its budget; gym its preset's budget).
    ``tuned.toml`` is written when every plan chose a setting without divergence.
    ``progress``: a bar of these jobs, or a ``Progress`` of a larger whole to advance.
    ``check_only``: refuse bad settings as a real call would, then return None (no work,
    nothing written)."""
    say = log or (lambda s: None)
    spec = experiment if hasattr(experiment, "tune_configs") else experiment_spec(experiment)
    if spec.tune_configs is None:
        raise ConfigError("experiment", spec.name, "is not tunable")
    _check_args(executor, workers, ray_address, threshold, points_per_job)
    seeds = globals()["tuning_seeds"](spec, tuning_seeds)
    grid = grid or ("code" if _backend(spec) == "host" else "paper")
    cfgs = spec.tune_configs(methods=methods, seeds=seeds, threshold=threshold,
                             protocol=protocol, sets=sets, preset=preset, **coords)
    budget = cfgs[0].budget
    plan_list = plans(spec, cfgs, grid, sets)
    if check_only:
        return None
    out = check_out_dir(out)
    all_jobs, plan_of = [], {}
    for plan in plan_list:
        for job in jobs(spec, plan, budget, points_per_job):
            all_jobs.append(job)
            plan_of[job.key] = plan
        at = "" if plan.horizon is None else f" at H = {plan.horizon}"
        say(f"{plan.method}{at}: {sum(plan.in_grid)} grid points ({plan.skipped} skipped: "
            f"b > N), {len({structure(hp) for hp in plan.points})} compiled group(s), "
            f"{len(seeds)} tuning seeds ({', '.join(map(str, seeds))}), {budget:,} samples "
            "each")
    finished = {j.key: read_job(out, out / "jobs" / f"{j.key}.json", j.key,
                                len(j.payload["indices"]), len(j.payload["seeds"]))
                for j in all_jobs}
    for j in all_jobs:  # a job found finished stands at its point's place in this grid
        if finished[j.key] is not None:
            finished[j.key]["indices"] = j.payload["indices"]
    todo = [j for j in all_jobs if finished[j.key] is None]
    if len(todo) < len(all_jobs):
        say(f"{len(all_jobs) - len(todo)} of {len(all_jobs)} jobs already finished, skipped")
    shared = isinstance(progress, Progress)
    if shared:
        for j in all_jobs:
            if finished[j.key] is not None:
                progress.skip(j.runs, j.samples, j.key)

    def store(job: Job, result: dict) -> None:
        record = {"key": job.key, "method": job.payload["method"],
                  "horizon": plan_of[job.key].horizon, "indices": job.payload["indices"],
                  "seeds": job.payload["seeds"], "result": result}
        atomic_write_text(out / "jobs" / f"{job.key}.json", json.dumps(record))
        finished[job.key] = json.loads(json.dumps(record))  # as a rerun would read it

    t0 = time.time()
    todo.sort(key=lambda j: -j.samples)  # stable: the longest first, the pool's last short
    host = _backend(spec) == "host"
    execute(todo, store, "inline" if host and len(todo) <= 1 else executor, workers,
            ray_address, progress if shared else progress and not host,
            title=f"tune {spec.name}")
    wall = time.time() - t0
    if todo:
        say(f"{len(todo)} job(s) in {wall:.1f}s ({executor})")
    return _finish(spec, out, plan_list, all_jobs, plan_of, finished, seeds, budget, grid,
                   protocol, preset, command, wall, coords, say)


def _finish(spec, out, plan_list, all_jobs, plan_of, finished, seeds, budget, grid, protocol,
            preset, command, wall, coords, say) -> pd.DataFrame:
    per_h = _backend(spec) == "host"
    tables = []
    for plan in plan_list:
        results = [finished[j.key] for j in all_jobs if plan_of[j.key] is plan]
        tables.append(plan_table(plan, results, _backend(spec) == "threshold", per_h,
                                 spec.higher_is_better))
    table = pd.concat(tables, ignore_index=True)
    atomic_write_text(out / "tuning.csv", table.to_csv(index=False))
    horizons = list(dict.fromkeys(p.horizon for p in plan_list))
    swept = len(horizons) > 1 or bool(coords.get("horizons"))
    entries = [plan_entry(p, t, len(seeds), spec.higher_is_better)
               for p, t in zip(plan_list, tables)]
    summary = {
        "experiment": spec.name, "env": coords.get("env"),
        "dim": getattr(plan_list[0].cfg, "dim", None) if spec.kind != "episodic" or
        _backend(spec) == "threshold" else None,
        "horizon": horizons[0] if len(horizons) == 1 else None,
        "horizons": horizons, "swept": swept, "protocol": protocol, "grid": grid,
        "tuning_seeds": list(seeds), "threshold": budget,
        "criterion": _criterion(spec, budget, horizons[0]), "tie_rule": TIE_RULE,
        "command": command, "wall_s": wall, "tuning_samples": int(table["samples_used"].sum()),
        "runs": int(sum(e["runs"] for e in entries)), "plans": entries}
    policy = getattr(plan_list[0].cfg, "policy", "linear")
    if policy != "linear":  # the settings were tuned for this policy class
        summary["policy"] = policy
    if len(horizons) == 1:  # one choice per method: keyed by method, as before
        summary["methods"] = {e["method"]: e for e in entries}
    atomic_write_text(out / "tuning.json", json.dumps(summary, indent=1, default=str))
    atomic_write_text(out / "tuning.md", summary_markdown(summary))
    if all(e["chosen"] is not None for e in entries):
        base = spec.name if spec.problem is None or ":" not in spec.name else None
        write_tuned_preset(out / "tuned.toml", spec, summary, plan_list, preset, base)
        say(f"wrote {out / 'tuned.toml'}")
    else:
        say("some method had no setting without divergence: tuned.toml not written")
    for line in summary_markdown(summary).splitlines():
        if line.startswith("|") or line.startswith("- "):
            say(line)
    return table


def tune_policies(experiment, out: str | Path, policies: Sequence[str] | str, *,
                  log: Callable[[str], None] | None = None, **kw) -> pd.DataFrame:
    """:func:`tune` once per policy class (the d axis of PROTOCOL 5C.1's per-horizon
    tuning): ``OUT/POLICY/`` holds each class's tuning.csv, tuning.md and tuned.toml (for
    ``run gym --preset OUT/POLICY/tuned.toml``); ``OUT/tuning.csv`` their rows with a
    ``policy`` column, ``OUT/tuning.md`` an index.  Every class's settings are checked
    before any class is tuned.  Returns the joined table."""
    specs = parse_policies(policies)
    if kw.get("policy") is not None:
        raise ConfigError("policy", kw["policy"], "--policies names the policies; leave "
                                                  "--policy out")
    kw.pop("policy", None)
    check_sweep_sets(kw.get("sets", ()))
    for sp in specs:  # a file of yours that does not load stops here, before any work
        tune(experiment, out, policy=sp.text, check_only=True, **kw)
    out = check_out_dir(out)
    tables, lines = [], ["# Tuning per policy class", ""]
    for sp in specs:
        sub = out / (sp.slug or "linear")
        if log:
            log(f"=== policy {sp.text}: {sub}")
        t = tune(experiment, sub, policy=sp.text, log=log, **kw)
        tables.append(t.assign(policy=sp.text)[["policy", *t.columns]])
        rerun = (f"; `actionspace run gym --preset {sub / 'tuned.toml'}` runs it"
                 if (sub / "tuned.toml").exists() else "; no tuned.toml (a method diverged "
                                                       "at every point)")
        lines.append(f"- `{sp.text}`: [{sub.name}/tuning.md]({sub.name}/tuning.md){rerun}")
    table = pd.concat(tables, ignore_index=True)
    atomic_write_text(out / "tuning.csv", table.to_csv(index=False))
    atomic_write_text(out / "tuning.md", "\n".join(lines + [""]))
    return table


def tune_gym(env: str, out: str | Path, *, env_kwargs: dict | str | None = None,
             horizons: Sequence[int] | None = None, methods: Sequence[str] | str | None = None,
             grid: str = "code", seeds: int | Sequence[int] | None = None,
             budget: int | None = None, protocol: str = "faithful", sets: Sequence = (),
             preset: str = "gym", executor: str = "inline", workers: int | None = None,
             ray_address: str | None = None, log: Callable[[str], None] | None = None,
             command: str = "") -> pd.DataFrame:
    """``tune("gym", ...)`` under its older name: every method at every horizon of
    ``env`` (``budget``: each tuning run's environment steps)."""
    return tune("gym", out, env=env, env_kwargs=env_kwargs, horizons=horizons,
                methods=methods, grid=grid, tuning_seeds=seeds, threshold=budget,
                protocol=protocol, sets=sets, preset=preset, executor=executor,
                workers=workers, ray_address=ray_address, progress=False, log=log,
                command=command)


# --------------------------------------------------------------------------------------
# The command line: `actionspace tune EXPERIMENT`


def tune_flags(p, spec) -> None:
    """The flags every tunable experiment takes (its own come from ``spec.tune_flags``)."""
    host = _backend(spec) == "host"
    p.add_argument("--methods", default=None,
                   help="comma list (default: ars_v2t; lqr: ars_v1t; gym: the preset's); "
                        "linreg's paper grid also has reinforce (the learning rates of "
                        "PROTOCOL 2.8)")
    p.add_argument("--grid", default=None, metavar="paper|code|default|FILE.toml",
                   help="paper = Tables I / V; code = the authors' tuning scripts (gym: the "
                        "follow-up's); default = x 0.1 ... 10 around each method's setting; "
                        "or a TOML file with one [METHOD] table of value lists (default: "
                        + ("code" if host else "paper") + ")")
    p.add_argument("--tuning-seeds", type=seeds_arg, default=None,
                   help="a count (283, 457, 623, ...; lqr: 52205065, 64019225, ...; gym: "
                        "10000, 10001, ...) or a comma list; never evaluation seeds")
    p.add_argument("--threshold", type=integer, default=None,
                   help="samples per tuning run (default 100000; gym: the preset's budget); "
                        "lqr: the censoring budget")
    if spec.protocols:
        p.add_argument("--protocol", default="faithful", choices=["faithful", "corrected"])
    p.add_argument("--set", dest="sets", action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="as for `run`: protocol.FIELD, run.KEY, "
                                                     "or a non-gridded METHOD.KEY")
    p.add_argument("--preset", default=None, metavar="FILE.toml",
                   help="the base preset (default: the shipped one)")
    if not host:
        p.add_argument("--points-per-job", type=integer, default=None,
                       help="grid points per job (default: as many as fit in 1 GiB of "
                            "perturbed parameters)")
    executor_flags(p)
    plugin_flag(p)
    p.add_argument("--out", default=None, help="output directory (default results/tune-"
                                                f"{Path(spec.name.split(':')[0]).stem})")
    p.add_argument("--quiet", action="store_true", help="no progress display or log lines")


COMMON = ("methods", "grid", "tuning_seeds", "threshold", "protocol", "sets", "preset",
          "points_per_job", "executor", "workers", "ray_address", "plugins", "out", "quiet",
          "command", "experiment", "spec")


def tune_command(args) -> int:
    """``actionspace tune EXPERIMENT``."""
    spec = args.spec
    out = args.out or f"results/tune-{Path(spec.name.split(':')[0]).stem}"
    coords = {k: v for k, v in vars(args).items() if k not in COMMON}
    policies = coords.pop("policies", None)
    run = tune if policies is None else functools.partial(tune_policies, policies=policies)
    run(spec, out, methods=args.methods, grid=args.grid, tuning_seeds=args.tuning_seeds,
         threshold=args.threshold, protocol=getattr(args, "protocol", "faithful"),
         sets=args.sets, preset=args.preset, executor=args.executor, workers=args.workers,
         ray_address=args.ray_address, points_per_job=getattr(args, "points_per_job", None),
         progress=not args.quiet, log=cli_log(args.quiet), command=command_line(), **coords)
    print(f"{out}/tuning.md")
    return 0
