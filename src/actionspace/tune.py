"""``actionspace tune``: the paper's grid searches on tuning seeds, vectorised, resumable.

PROTOCOL 1.7 / 2.8 / 5A.6: every setting of a grid (Table I, Table V, the authors'
script grids, the REINFORCE learning rates, or a user TOML) is run on tuning seeds that
are disjoint from the evaluation seeds (Q30, enforced), and scored by the paper's
criterion:

- linreg / mnist: the mean over tuning seeds of the test metric after ``threshold``
  samples (the last update that fits in the threshold), lower loss / higher accuracy
  wins;
- lqr: the mean over tuning seeds of the samples to reach within 5% of J* at H = 50,
  a run that never reaches it counted at the budget (a lower bound, flagged).

Ties and divergence are explicit: a setting with any diverged seed ranks below every
setting without one (and is never chosen); equal scores are broken by the smaller
spread over seeds, then by grid order.  Grid points that differ only in fields that
change no shape (step size, perturbation, learning rate: ``traced``) run in one
compiled program, vmapped over points and seeds: the ARS grid compiles once per
(N, b) pair.  Each job (a slice of one such group) is stored as it finishes, so a
rerun redoes only what is missing and writes the same tables.

Outputs in ``--out``: ``tuning.csv`` (every grid point, per-seed values, score, rank),
``tuned.toml`` (the chosen setting as a preset for ``actionspace run --preset``),
``tuning.json`` and ``tuning.md`` (the selection, the tuning budget in samples, and
the chosen values beside the paper's).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import rng
from .config import (
    LQR_TUNING_SEEDS,
    TUNING_SEEDS,
    ConfigError,
    config_hash,
    load_preset,
    parse_sets,
    replace_fields,
    validate_hp,
    with_values,
)
from .experiments import EXPERIMENTS
from .store import atomic_write_text, check_out_dir
from .sweep import Job, check_executor, execute

TUNE_EXPERIMENTS = ("linreg", "mnist", "lqr")
GRID_SOURCES = ("paper", "code")
DEFAULT_METHODS = {"linreg": ["ars_v2t"], "mnist": ["ars_v2t"], "lqr": ["ars_v1t"]}
# PROTOCOL 1.7, 2.8; Table V
DEFAULT_TUNING_SEEDS = {n: e.tuning_seeds for n, e in EXPERIMENTS.items() if e.tuning_seeds}
DEFAULT_THRESHOLD = 100_000
JOB_MEMORY = 1 << 30  # bytes of perturbed parameters one job may hold (sets points per job)


def _threshold(experiment: str) -> bool:
    """The experiment's runs stop at a threshold (samples to 5% of J*), not a budget."""
    return EXPERIMENTS[experiment].stop == "threshold"


# --------------------------------------------------------------------------------------
# Seeds


def tuning_seeds(experiment: str, seeds: int | Sequence[int] | None) -> tuple[int, ...]:
    """The first ``n`` tuning seeds (the authors', then a stream that cannot collide with
    the evaluation seeds), or an explicit list, checked disjoint from them (Q30)."""
    if seeds is None:
        seeds = DEFAULT_TUNING_SEEDS[experiment]
    lqr = _threshold(experiment)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ConfigError("tuning_seeds", seeds, "must be a positive count or a list")
        base = LQR_TUNING_SEEDS if lqr else TUNING_SEEDS
        out = list(base[:seeds])
        if lqr:  # RandomState(100).randint(1, 1e8) continued, as the authors drew them
            drawn = np.random.RandomState(100).randint(1, int(1e8), 4 * seeds + 8)
            for s in drawn[len(base):]:
                if len(out) >= seeds:
                    break
                if int(s) not in out:
                    out.append(int(s))
        else:  # evaluation seeds are floor(1e4 u) < 10,000: these never collide
            out += [10_000 + i for i in range(seeds - len(out))]
        chosen = tuple(out)
    else:
        chosen = tuple(int(s) for s in seeds)
        if not chosen:
            raise ConfigError("tuning_seeds", list(seeds), "name at least one seed")
        if len(set(chosen)) != len(chosen):
            raise ConfigError("tuning_seeds", list(seeds), "seeds must be distinct")
    check_disjoint(chosen, _evaluation_pool(lqr), "tuning_seeds", "evaluation")
    return chosen


_resolve_seeds = tuning_seeds  # tune()'s argument of the same name shadows it


def _evaluation_pool(lqr: bool) -> tuple[int, ...]:
    from .config import evaluation_seeds, lqr_seeds

    return lqr_seeds(100) if lqr else evaluation_seeds(100)


def _read_job(out: Path, path: Path, key: str) -> dict | None:
    """A finished tuning job's record, or None; a damaged one is set aside (and redone)."""
    from .store import Store

    def problem(record):
        if not isinstance(record, dict) or record.get("key") != key or not isinstance(
                record.get("result"), dict) or not isinstance(record.get("indices"), list):
            return "not this job's record"
        return None

    return Store(out).read_json(path, problem, "tuning job")


def check_disjoint(seeds: Sequence[int], others: Sequence[int], setting: str,
                   what: str) -> None:
    """Q30: tuning and evaluation seeds never overlap."""
    both = sorted(set(seeds) & set(others))
    if both:
        raise ConfigError(setting, list(seeds),
                          f"seeds {', '.join(map(str, both))} are {what} seeds; tuning and "
                          "evaluation seeds must be disjoint (PROTOCOL Q30)")


# --------------------------------------------------------------------------------------
# Grids


def load_grid(grid: str, experiment: str, methods: Sequence[str],
              preset_key: Callable[[str], str]) -> dict[str, dict[str, list]]:
    """method -> {field: candidate values} from ``paper`` / ``code`` or a TOML file."""
    if grid in GRID_SOURCES:
        tables = load_preset("grids").get(grid, {}).get(experiment, {})
        where = f"the {grid} grids for {experiment}"
    elif grid.endswith(".toml"):
        if not Path(grid).exists():
            raise ConfigError("grid", grid, "no such file")
        tables = load_preset(grid)
        where = grid
    else:
        raise ConfigError("grid", grid, "allowed: paper, code, or a FILE.toml")
    return grid_tables(tables, where, grid, methods, preset_key)


def grid_tables(tables: dict, where: str, grid: str, methods: Sequence[str],
                preset_key: Callable[[str], str]) -> dict[str, dict[str, list]]:
    """Each method's table of ``tables`` (its name, else its preset key), checked."""
    out = {}
    for m in methods:
        t = tables.get(m, tables.get(preset_key(m)))
        if t is None:
            have = ", ".join(sorted(tables)) or "none"
            raise ConfigError("grid", grid, f"{where} have no table for {m} (or "
                              f"{preset_key(m)}); tables there: {have}")
        for k, v in t.items():
            if not isinstance(v, list) or not v:
                raise ConfigError(f"grid {m}.{k}", v, "must be a non-empty list of values")
        out[m] = dict(t)
    return out


def expand(method: str, base, fields: dict[str, list]) -> tuple[list[Any], int]:
    """The cartesian product of ``fields`` on top of ``base``: (valid points, skipped).

    Random search with b > N is skipped and counted (the authors' scripts did the
    same); methods without top-b selection (ARS V1, V2) use b = N, so their b values
    collapse.  Any other invalid value is a ConfigError, before work starts."""
    names = list(fields)
    points, skipped, seen = [], 0, set()
    for combo in itertools.product(*(fields[n] for n in names)):
        hp = replace_fields(base, dict(zip(names, combo)), f"grid {method}")
        if hasattr(hp, "num_top_directions"):
            if method.startswith("ars") and not method.endswith("t"):
                hp = dataclasses.replace(hp, num_top_directions=hp.num_directions)
            elif hp.num_top_directions > hp.num_directions:
                skipped += 1
                continue
        try:
            validate_hp(hp, method)
        except ConfigError as err:  # name the grid as the source of the bad value
            raise ConfigError(f"grid {err.setting}", err.value, err.allowed) from None
        key = tuple(sorted(dataclasses.asdict(hp).items()))
        if key in seen:
            continue
        seen.add(key)
        points.append(hp)
    return points, skipped


def structure(hp) -> tuple:
    """The fields that change shapes: points agreeing on them share a compiled program
    (a method of your own without ``traced``: every field, one program per point)."""
    return tuple((k, v) for k, v in dataclasses.asdict(hp).items() if k not in traced(hp))


def traced(hp) -> tuple[str, ...]:
    """The fields of ``hp`` that change no shape (its ``traced`` class variable)."""
    return tuple(getattr(hp, "traced", ()))


# --------------------------------------------------------------------------------------
# Workers (run in any process: payloads and results are plain data)


_WORKER_CACHE: dict[str, Any] = {}


def _remember(key: str, value: Any, keep: int = 4) -> None:
    """Keep the last few groups' compiled programs in this (worker) process."""
    while len(_WORKER_CACHE) >= keep:
        _WORKER_CACHE.pop(next(iter(_WORKER_CACHE)))
    _WORKER_CACHE[key] = value


_POINT = "_point"  # the array of point indices: what the points map over when none is traced


def _point_arrays(points: list[dict], dtype) -> dict[str, np.ndarray]:
    """One array per traced field: integers as int32, reals in the problem's dtype (a
    float64 step size would promote a float32 model's arithmetic).  With no traced
    field (a method of your own), the points' indices."""
    if not points[0]:
        return {_POINT: np.arange(len(points), dtype=np.int32)}
    return {k: np.array([pt[k] for pt in points],
                        np.int32 if isinstance(points[0][k], int) else dtype)
            for k in points[0]}


def _values(base, hpv: dict):
    """``base`` with the traced values of one point (the index array left out)."""
    return with_values(base, {k: v for k, v in hpv.items() if k != _POINT})


def _bandit_job(p: dict) -> dict:
    """Every point of one structural group x every tuning seed, one compiled program."""
    import jax

    from .experiments.bandit import _instance_key, make_problem
    from .methods import get_method
    from .train import Runner, samples_per_update, seed_key, stack_instances

    cfg, method = p["cfg"], p["method"]
    t0 = time.time()
    with rng.use(cfg.rng):
        key = config_hash([cfg.method_config(method), list(cfg.seeds), p["structure"]])
        if key not in _WORKER_CACHE:  # jobs of one group in one worker share the program
            problem = make_problem(cfg)
            spec = get_method(method)
            base = dataclasses.replace(cfg.methods[method], **p["structure"])
            hp0 = with_values(base, p["points"][0])
            est0, _ = spec.build(problem, hp0, cfg.protocol)
            insts = [problem.make_instance(_instance_key(cfg, s)) for s in cfg.seeds]
            inst0 = problem.bind(problem.shared_data(), insts[0])
            per = samples_per_update(problem, est0, insts[0],
                                     problem.init_params(jax.random.key(0), inst0))
            runner = Runner(problem, None, None, cfg.divergence_factor,
                            build=lambda hpv: spec.build(problem, _values(base, hpv),
                                                         cfg.protocol))
            keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
            _remember(key, (problem, runner, stack_instances(insts), keys, per))
        problem, runner, insts, keys, per = _WORKER_CACHE[key]
        points = _point_arrays(p["points"], np.dtype(problem.dtype))
        grid = np.array([0, p["threshold"]], np.int64)
        metric, samples, carry = runner.run(insts, keys, grid, per, points=points)
    # outputs are (seeds, points, ...): store them point-major
    return {"initial": np.asarray(metric[..., 0]).T.tolist(),
            "value": np.asarray(metric[..., -1]).T.tolist(),
            "samples": np.asarray(samples[..., -1]).T.tolist(),
            "diverged": np.asarray(carry.diverged).T.tolist(),
            "samples_per_update": int(per), "wall_s": time.time() - t0}


def _lqr_job(p: dict) -> dict:
    """Samples to the threshold for every point of one group x every tuning seed."""
    import jax

    from .experiments.lqr import build_systems, make_loop, seed_keys
    from .methods import build_episodic as build_learner

    cfg, method, h = p["cfg"], p["method"], p["horizon"]
    t0 = time.time()
    with rng.use(cfg.rng):
        key = config_hash([cfg.method_config(method, h), list(cfg.seeds), p["structure"]])
        if key not in _WORKER_CACHE:
            base = dataclasses.replace(cfg.methods[method], **p["structure"])
            learner0 = build_learner(method, with_values(base, p["points"][0]), cfg.protocol)
            per = int(learner0.samples_per_update(h))
            kds = seed_keys(cfg.seeds)
            systems, j_star_all, _, _ = build_systems(kds, cfg.dim, cfg.action_dim,
                                                      cfg.protocol, h)
            loop = make_loop(None, cfg.protocol, cfg.budget // per + 1, cfg.divergence_factor,
                             build=lambda hpv: build_learner(method, _values(base, hpv),
                                                             cfg.protocol))
            _remember(key, (per, kds, systems, j_star_all, loop))
        per, kds, systems, j_star_all, loop = _WORKER_CACHE[key]
        points = _point_arrays(p["points"], np.dtype(np.float64))
        e, used, reached, bad, _, _ = jax.block_until_ready(
            loop(systems, j_star_all[:, h - 1], kds, h, cfg.budget, points=points))
    reached, bad, used = np.asarray(reached), np.asarray(bad), np.asarray(used)
    status = np.where(reached, "reached", np.where(bad, "diverged", "censored"))
    return {"status": status.tolist(), "samples": used.tolist(),
            "diverged": bad.tolist(), "samples_per_update": per, "wall_s": time.time() - t0}


# --------------------------------------------------------------------------------------
# Selection


def select(table: pd.DataFrame, seed_cols: Sequence[str], higher_is_better: bool,
           lower_bound_col: str | None = None) -> pd.DataFrame:
    """Score, rank and choose (PROTOCOL 1.7 / 2.8 / 5A.6), explicitly:

    - ``score`` = mean over the tuning seeds (``seed_cols``);
    - a point with any diverged seed (``n_diverged`` > 0, or a non-finite value) gets
      no score and ranks after every point that has one;
    - ties in score are broken by the smaller std over seeds, then by ``grid_index``;
    - ``chosen`` marks rank 1 among points with ``in_grid`` (the paper's setting is
      added to a grid that lacks it, for comparison only).
    """
    t = table.copy()
    vals = t[list(seed_cols)].to_numpy(dtype=float)
    bad = (t["n_diverged"].to_numpy() > 0) | ~np.all(np.isfinite(vals), axis=1)
    mean = np.where(bad, np.nan, np.nanmean(np.where(np.isfinite(vals), vals, np.nan), axis=1)
                    if vals.size else np.nan)
    std = np.where(bad, np.nan, np.std(vals, axis=1))
    t["score"], t["score_std"], t["any_diverged"] = mean, std, bad
    key = -mean if higher_is_better else mean
    order = np.lexsort((t["grid_index"].to_numpy(), np.nan_to_num(std, nan=np.inf),
                        np.nan_to_num(key, nan=np.inf), bad))
    # rank among the grid's points; a point added for comparison gets the rank it
    # would have (1 + the grid points ahead of it)
    in_grid = t["in_grid"].to_numpy(dtype=bool)
    rank = np.empty(len(t), np.int64)
    ahead = np.cumsum(in_grid[order]) - in_grid[order]
    rank[order] = ahead + 1
    t["rank"] = rank
    eligible = in_grid & ~bad
    t["chosen"] = False
    if eligible.any():
        best = t.index[eligible][np.argmin(rank[eligible])]
        t.loc[best, "chosen"] = True
    if lower_bound_col is not None:
        t["score_is_lower_bound"] = t[lower_bound_col].to_numpy() > 0
    t["tied_with_chosen"] = False
    if t["chosen"].any():
        c = t[t["chosen"]].iloc[0]
        t["tied_with_chosen"] = (t["score"] == c["score"]) & ~t["chosen"] & ~bad
    return t.sort_values("rank").reset_index(drop=True)


# --------------------------------------------------------------------------------------
# The driver


@dataclasses.dataclass
class _Plan:
    experiment: str
    method: str
    cfg: Any
    paper: Any  # the preset's (paper's) setting
    points: list[Any]
    in_grid: list[bool]
    skipped: int


def _plans(experiment, dim, horizon, methods, grid, seeds, threshold, protocol, sets,
           preset) -> list[_Plan]:
    from .experiments.bandit import _method_list, linreg_config, mnist_config
    from .experiments.lqr import lqr_config
    from .methods import METHODS

    def pkey(m):  # the preset table a method's grid comes from
        return METHODS[m].preset_key if m in METHODS else m

    if _threshold(experiment):
        methods = methods or DEFAULT_METHODS["lqr"]  # lqr_config splits a comma string
        cfg = lqr_config([horizon], dim, None, methods, seeds, threshold, protocol, sets,
                         preset=preset or "lqr")
    else:
        methods = _method_list(methods, DEFAULT_METHODS[experiment])
        if not EXPERIMENTS[experiment].per_dim_presets:
            cfg = mnist_config(methods, seeds, threshold, protocol, sets,
                               preset=preset or "mnist")
        else:
            cfg = linreg_config(dim, methods, seeds, threshold, protocol, sets,
                                preset=preset or "linreg")
    grids = load_grid(grid, experiment, list(cfg.methods), pkey)
    for section, key, value in parse_sets([s for s in sets if not isinstance(s, tuple)]) + [
            s for s in sets if isinstance(s, tuple)]:
        if section in grids and key in grids[section]:
            raise ConfigError(f"--set {section}.{key}", value,
                              f"{key} is searched by this grid ({grids[section][key]}): a "
                              "--set would replace the paper's point, which the table "
                              "compares against; change the grid instead (--grid FILE.toml)")
    plans = []
    for m, paper in cfg.methods.items():
        points, skipped = expand(m, paper, grids[m])
        in_grid = [True] * len(points)
        if paper not in points:
            points.append(paper)
            in_grid.append(False)
        one = dataclasses.replace(cfg, methods={m: paper})
        plans.append(_Plan(experiment, m, one, paper, points, in_grid, skipped))
    return plans


def _jobs(plan: _Plan, threshold: int, horizon: int, points_per_job: int | None) -> list[Job]:
    groups: dict[tuple, list[int]] = {}
    for i, hp in enumerate(plan.points):
        groups.setdefault(structure(hp), []).append(i)
    jobs = []
    n_seeds = len(plan.cfg.seeds)
    for members in groups.values():
        hp0 = plan.points[members[0]]
        per_job = points_per_job or _points_per_job(plan, hp0, n_seeds)
        for c in range(0, len(members), per_job):
            idx = members[c:c + per_job]
            payload = {"cfg": plan.cfg, "method": plan.method, "threshold": threshold,
                       "horizon": horizon, "indices": idx,
                       "points": [{k: getattr(plan.points[i], k) for k in traced(hp0)}
                                  for i in idx],
                       "structure": dict(structure(hp0))}
            fn = "actionspace.tune:_lqr_job" if _threshold(plan.experiment) \
                else "actionspace.tune:_bandit_job"
            key = f"{plan.method}-{config_hash(_job_identity(plan, payload))}"
            jobs.append(Job(key, fn, payload, runs=len(idx) * n_seeds,
                            samples=len(idx) * n_seeds * threshold))
    return jobs


def _job_identity(plan: _Plan, payload: dict) -> dict:
    """Everything that determines a job's numbers (its store key hashes this)."""
    cfg = plan.cfg
    if _threshold(plan.experiment):
        base = cfg.method_config(plan.method, payload["horizon"])
    else:
        base = cfg.method_config(plan.method)
    base.pop("hyperparameters", None)
    return {"config": base, "seeds": list(cfg.seeds), "threshold": payload["threshold"],
            "structure": payload["structure"], "points": payload["points"]}


def _points_per_job(plan: _Plan, hp, n_seeds: int) -> int:
    width = getattr(hp, "num_directions", None) or getattr(hp, "batch_size", 1)
    if _threshold(plan.experiment):
        n_params = plan.cfg.dim * plan.cfg.action_dim * 4
    else:
        from .experiments.bandit import n_params as model_params

        n_params = model_params(plan.cfg)
    per_run = max(1, width * n_params * 16)
    return max(1, int(JOB_MEMORY // (per_run * n_seeds)))


def tune(experiment: str, out: str | Path, *, dim: int | None = None, horizon: int = 50,
         methods: Sequence[str] | str | None = None, grid: str = "paper",
         tuning_seeds: int | Sequence[int] | None = None, threshold: int | None = None,
         protocol: str = "faithful", sets: Sequence[str] = (), preset: str | None = None,
         executor: str = "processes", workers: int | None = None,
         ray_address: str | None = None, points_per_job: int | None = None,
         progress: bool = True, log: Callable[[str], None] | None = None,
         command: str = "") -> pd.DataFrame:
    """Run the grid (skipping finished jobs in ``out``), select, write the outputs.

    Returns ``tuning.csv``'s table.  ``tuned.toml`` is written when some setting
    finished without divergence."""
    say = log or (lambda s: None)
    if experiment not in TUNE_EXPERIMENTS:
        raise ConfigError("experiment", experiment, "allowed: " + ", ".join(TUNE_EXPERIMENTS))
    check_executor(executor, workers, ray_address)
    if threshold is None:
        threshold = DEFAULT_THRESHOLD
    if not isinstance(threshold, int) or isinstance(threshold, bool) or threshold < 1:
        raise ConfigError("threshold", threshold, "must be a positive integer of samples")
    if points_per_job is not None and (not isinstance(points_per_job, int)
                                       or points_per_job < 1):
        raise ConfigError("points_per_job", points_per_job, "must be a positive integer")
    if _threshold(experiment):
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
            raise ConfigError("horizon", horizon, "must be a positive integer")
    elif EXPERIMENTS[experiment].per_dim_presets:
        dim = 100 if dim is None else dim
    seeds = _resolve_seeds(experiment, tuning_seeds)
    plans = _plans(experiment, dim, horizon, methods, grid, seeds, threshold, protocol, sets,
                   preset)
    out = check_out_dir(out)
    jobs_dir = out / "jobs"
    all_jobs, plan_of = [], {}
    for plan in plans:
        for job in _jobs(plan, threshold, horizon, points_per_job):
            all_jobs.append(job)
            plan_of[job.key] = plan
        n_groups = len({structure(hp) for hp in plan.points})
        say(f"{plan.method}: {sum(plan.in_grid)} grid points ({plan.skipped} skipped: b > N), "
            f"{n_groups} compiled group(s), {len(seeds)} tuning seeds "
            f"({', '.join(map(str, seeds))}), {threshold:,} samples each")
    finished = {j.key: _read_job(out, jobs_dir / f"{j.key}.json", j.key) for j in all_jobs}
    todo = [j for j in all_jobs if finished[j.key] is None]
    if len(todo) < len(all_jobs):
        say(f"{len(all_jobs) - len(todo)} of {len(all_jobs)} jobs already finished, skipped")

    def store(job: Job, result: dict) -> None:
        record = {"key": job.key, "method": job.payload["method"],
                  "indices": job.payload["indices"], "result": result}
        atomic_write_text(jobs_dir / f"{job.key}.json", json.dumps(record))
        finished[job.key] = json.loads(json.dumps(record))  # as a rerun would read it

    t0 = time.time()
    execute(todo, store, executor, workers, ray_address, progress, title=f"tune {experiment}")
    wall = time.time() - t0
    if todo:
        say(f"{len(todo)} job(s) in {wall:.1f}s ({executor})")
    tables = []
    for plan in plans:
        results = {}
        for job in all_jobs:
            if plan_of[job.key] is plan:
                results[job.key] = finished[job.key]
        tables.append(_plan_table(plan, results, threshold))
    table = pd.concat(tables, ignore_index=True)
    atomic_write_text(out / "tuning.csv", table.to_csv(index=False))
    summary = _summary(plans, table, seeds, threshold, grid, experiment, dim, horizon,
                       protocol, command, wall)
    atomic_write_text(out / "tuning.json", json.dumps(summary, indent=1, default=str))
    atomic_write_text(out / "tuning.md", summary_markdown(summary))
    if all(s["chosen"] is not None for s in summary["methods"].values()):
        write_tuned_preset(out / "tuned.toml", summary, plans, preset)
        say(f"wrote {out / 'tuned.toml'}")
    else:
        say("some method had no setting without divergence: tuned.toml not written")
    for line in summary_markdown(summary).splitlines():
        if line.startswith("|") or line.startswith("- "):
            say(line)
    return table


def _plan_table(plan: _Plan, results: dict, threshold: int) -> pd.DataFrame:
    n = len(plan.points)
    seeds = plan.cfg.seeds
    value = np.full((n, len(seeds)), np.nan)
    used = np.zeros((n, len(seeds)), np.int64)
    diverged = np.zeros((n, len(seeds)), bool)
    censored = np.zeros((n, len(seeds)), bool)
    per = np.zeros(n, np.int64)
    lqr = _threshold(plan.experiment)
    for rec in results.values():
        r = rec["result"]
        for j, i in enumerate(rec["indices"]):
            per[i] = r["samples_per_update"]
            diverged[i] = r["diverged"][j]
            used[i] = r["samples"][j]
            if lqr:
                st = np.array(r["status"][j])
                censored[i] = st == "censored"
                # censored runs count at the budget (a lower bound); diverged get none
                value[i] = np.where(st == "reached", used[i],
                                    np.where(st == "censored", plan.cfg.budget, np.nan))
            else:
                value[i] = np.array(r["value"][j], dtype=float)
    rows = []
    for i, hp in enumerate(plan.points):
        row = {"method": plan.method, "grid_index": i, "in_grid": plan.in_grid[i],
               "is_paper": hp == plan.paper}
        row.update(dataclasses.asdict(hp))
        row["samples_per_update"] = int(per[i])
        for k, s in enumerate(seeds):
            row[f"seed_{s}"] = value[i, k]
        row["n_diverged"] = int(diverged[i].sum())
        row["n_censored"] = int(censored[i].sum())
        row["samples_used"] = int(used[i].sum())
        rows.append(row)
    t = pd.DataFrame(rows)
    higher = EXPERIMENTS[plan.experiment].higher_is_better
    return select(t, [f"seed_{s}" for s in seeds], higher,
                  lower_bound_col="n_censored" if lqr else None)


def _criterion(experiment: str, threshold: int, horizon: int) -> str:
    if _threshold(experiment):
        return (f"mean over tuning seeds of the samples to within 5% of J* at H = {horizon} "
                f"(budget {threshold:,}; a run that does not reach it counts at the budget)")
    what = "test accuracy (higher wins)" if EXPERIMENTS[experiment].higher_is_better \
        else "test loss (lower wins)"
    return f"mean over tuning seeds of the {what} after {threshold:,} samples"


def _summary(plans, table, seeds, threshold, grid, experiment, dim, horizon, protocol,
             command, wall) -> dict:
    out = {"experiment": experiment, "dim": dim, "horizon": horizon if _threshold(experiment)
           else None, "protocol": protocol, "grid": grid, "tuning_seeds": list(seeds),
           "threshold": threshold, "criterion": _criterion(experiment, threshold, horizon),
           "tie_rule": "any diverged seed ranks last; equal scores: smaller std, then grid "
                       "order", "command": command, "wall_s": wall,
           "tuning_samples": int(table["samples_used"].sum()), "methods": {}}
    for plan in plans:
        t = table[table.method == plan.method]
        fields = [f.name for f in dataclasses.fields(plan.paper)]
        chosen = t[t.chosen]
        paper = t[t.is_paper].iloc[0]
        c = chosen.iloc[0] if len(chosen) else None
        entry = {
            "grid_points": int(t.in_grid.sum()), "skipped_b_gt_n": plan.skipped,
            "runs": int(t.in_grid.sum()) * len(seeds),
            "samples": int(t["samples_used"].sum()),
            "diverged_points": int((t.any_diverged & t.in_grid).sum()),
            "ties_with_chosen": int(t.tied_with_chosen.sum()),
            "chosen": None if c is None else {f: _py(c[f]) for f in fields},
            "chosen_score": None if c is None else _py(c["score"]),
            "paper": {f: _py(getattr(plan.paper, f)) for f in fields},
            "paper_in_grid": bool(paper["in_grid"]), "paper_rank": int(paper["rank"]),
            "paper_score": _py(paper["score"]),
        }
        if c is not None and math.isfinite(entry["paper_score"] or math.nan):
            ps, cs = entry["paper_score"], entry["chosen_score"]
            entry["paper_loss"] = abs(ps - cs) / abs(cs) if cs else math.nan
        out["methods"][plan.method] = entry
    return out


def _py(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return None if not np.isfinite(v) else float(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def summary_markdown(s: dict) -> str:
    lines = [f"# Tuning: {s['experiment']}", "",
             f"- criterion: {s['criterion']}",
             f"- tuning seeds: {', '.join(map(str, s['tuning_seeds']))} (disjoint from the "
             "evaluation seeds)", f"- ties and divergence: {s['tie_rule']}",
             f"- tuning budget: {s['tuning_samples']:,} samples in all", ""]
    for m, e in s["methods"].items():
        lines += [f"## {m}", "",
                  f"- {e['grid_points']} grid points ({e['skipped_b_gt_n']} skipped: b > N), "
                  f"{e['runs']} runs, {e['samples']:,} samples, {e['diverged_points']} "
                  f"point(s) with a diverged seed, {e['ties_with_chosen']} tie(s) with the "
                  "chosen score", ""]
        fields = list(e["paper"])
        lines.append("| | " + " | ".join(fields) + " | score | rank |")
        lines.append("|---|" + "---|" * (len(fields) + 2))
        if e["chosen"] is not None:
            lines.append("| chosen | " + " | ".join(f"{e['chosen'][f]:g}" for f in fields)
                         + f" | {e['chosen_score']:.4g} | 1 |")
        ps = "diverged" if e["paper_score"] is None else f"{e['paper_score']:.4g}"
        lines.append("| paper | " + " | ".join(f"{e['paper'][f]:g}" for f in fields)
                     + f" | {ps} | {e['paper_rank']}"
                     + ("" if e["paper_in_grid"] else " (not in the grid)") + " |")
        if e["chosen"] is not None:
            if e["chosen"] == e["paper"]:
                lines.append("- the chosen setting is the paper's")
            elif "paper_loss" in e:
                lines.append(f"- the paper's setting is {e['paper_loss']:.1%} worse than the "
                             f"chosen one under this criterion (rank {e['paper_rank']})")
        lines.append("")
    return "\n".join(lines)


def write_tuned_preset(path: Path, summary: dict, plans: list[_Plan],
                       preset: str | None) -> None:
    """The base preset with the chosen settings as method tables, plus [tuning]."""
    import tomli_w

    exp = summary["experiment"]
    p = copy.deepcopy(load_preset(preset or exp))
    for plan in plans:
        chosen = summary["methods"][plan.method]["chosen"]
        if EXPERIMENTS[exp].per_dim_presets:
            from .experiments.bandit import _nearest_preset_dim

            d = plan.cfg.dim
            table = p.setdefault(f"d{d}", copy.deepcopy(p[f"d{_nearest_preset_dim(p, d)}"]))
        else:
            table = p.setdefault("methods", {})
        table[plan.method] = chosen
    p["tuning"] = {"seeds": summary["tuning_seeds"], "grid": summary["grid"],
                   "criterion": summary["criterion"], "threshold": summary["threshold"],
                   "protocol": summary["protocol"], "tuning_samples": summary["tuning_samples"],
                   "command": summary["command"], "methods": list(summary["methods"])}
    if summary["dim"] is not None:
        p["tuning"]["dim"] = summary["dim"]
    if summary["horizon"] is not None:
        p["tuning"]["horizon"] = summary["horizon"]
    head = ("# Written by `actionspace tune`: the base preset with the chosen settings as\n"
            "# method tables. [tuning] records how; `actionspace run ... --preset` refuses\n"
            "# evaluation seeds that are in tuning.seeds.\n")
    atomic_write_text(path, head + tomli_w.dumps(p))
