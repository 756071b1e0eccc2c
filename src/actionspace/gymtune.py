"""``actionspace tune gym``: a grid search per horizon and method on tuning seeds.

    actionspace tune gym --env Swimmer-v5 --preset followup --horizons 5,15 --grid code
    actionspace run gym --env Swimmer-v5 --preset results/tune-gym/tuned.toml

The follow-up tuned every method at every horizon (PROTOCOL 5C.1); so does this.  For
each H, each method and each point of its grid, one ``run gym`` run per tuning seed, on
the run's own protocol and budget (the preset's, e.g. 1e4 x H steps).  A point's score
is the mean over the tuning seeds of the final evaluation return (their criterion,
highest wins); divergence and ties as in ``tune.select``: a point with a diverged seed
is never chosen, equal scores go to the smaller spread, then to grid order.  Tuning
seeds are disjoint from the evaluation seeds (Q30): by default 10,000, 10,001, ...,
which no ``run gym`` default uses, and ``run gym --preset tuned.toml`` refuses them.

Grids: ``--grid code`` is the follow-up's tuning scripts' grid for the environment's
family (Swimmer, HalfCheetah: ``[code.gym.FAMILY.KEY]`` in ``presets/grids.toml``), or a
``FILE.toml`` of ``[KEY]`` tables of value lists (KEY a method or its preset key, ars,
exact, reinforce).  A table that lists ``num_directions`` without
``num_top_directions`` ties b to N at every point, as their scripts did.

Outputs in ``--out``: ``runs/`` (one JSON per run, so a rerun skips what is done),
``tuning.csv`` (every H, method and point: per-seed values, score, rank, chosen),
``tuning.md`` and ``tuned.toml``: the base preset plus ``[horizons.H.METHOD]`` tables of
the chosen values, which ``run gym`` applies to its runs at that H, and ``[tuning]``; its
``[experiment] horizons`` are the tuned ones, so ``run gym --preset tuned.toml`` runs
exactly those.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from .config import ConfigError, config_hash, load_preset
from .store import atomic_write_text, check_out_dir

GYM_TUNING_SEEDS = tuple(10_000 + i for i in range(100))


def tuning_seeds(seeds: int | Sequence[int] | None, evaluation: Sequence[int]) -> tuple[int, ...]:
    """``seeds`` (a count: the first of 10,000, 10,001, ...; or a list), checked disjoint
    from the ``evaluation`` seeds (Q30)."""
    from .tune import check_disjoint

    if seeds is None:
        seeds = 3
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if not 1 <= seeds <= len(GYM_TUNING_SEEDS):
            raise ConfigError("tuning_seeds", seeds, f"a count from 1 to {len(GYM_TUNING_SEEDS)}"
                              " or a list of seeds")
        chosen = GYM_TUNING_SEEDS[:seeds]
    else:
        chosen = tuple(int(s) for s in seeds)
        if not chosen or len(set(chosen)) != len(chosen):
            raise ConfigError("tuning_seeds", list(seeds), "name distinct seeds, at least one")
    check_disjoint(chosen, evaluation, "tuning_seeds", "evaluation")
    return chosen


def family(env: str) -> str:
    """Swimmer-v5 -> Swimmer (the follow-up's grids are per environment, not version)."""
    return env.rsplit(":", 1)[-1].split("/")[-1].split("-v")[0]


def load_gym_grid(grid: str, env: str, methods: Sequence[str]) -> dict[str, dict[str, list]]:
    """method -> {field: values} from the follow-up's grids (``code``) or a TOML file."""
    from .methods import METHODS
    from .tune import grid_tables

    if grid == "code":
        fam = family(env)
        known = load_preset("grids").get("code", {}).get("gym", {})
        if fam not in known:
            raise ConfigError("grid", grid, f"the follow-up's scripts have grids for "
                              f"{', '.join(sorted(known))} only, not {env}: give a FILE.toml")
        tables, where = known[fam], f"the follow-up's {fam} grids"
    elif grid.endswith(".toml"):
        if not Path(grid).exists():
            raise ConfigError("grid", grid, "no such file")
        tables, where = load_preset(grid), grid
    else:
        raise ConfigError("grid", grid, "allowed: code, or a FILE.toml")
    return grid_tables(tables, where, grid, methods, lambda m: METHODS[m].preset_key)


def grid_points(method: str, base, fields: dict[str, list]) -> list[Any]:
    """The grid's points on top of ``base`` (b tied to N when only N is listed)."""
    from .tune import expand

    tie = "num_directions" in fields and "num_top_directions" not in fields and \
        hasattr(base, "num_top_directions")
    if tie:  # b <= N holds for every N while expanding; b = N afterwards
        base = dataclasses.replace(base, num_top_directions=1)
    points, _ = expand(method, base, fields)
    if tie:
        tied = []
        for hp in points:
            hp = dataclasses.replace(hp, num_top_directions=hp.num_directions)
            if hp not in tied:
                tied.append(hp)
        points = tied
    return points


def _job(payload: dict) -> dict:
    """Worker: one tuning run (its record)."""
    from .experiments.gym import run_one

    return run_one(payload["cfg"], payload["method"], payload["seed"])


def tune_gym(env: str, out: str | Path, *, env_kwargs: dict | str | None = None,
             horizons: Sequence[int] | None = None, methods: Sequence[str] | str | None = None,
             grid: str = "code", seeds: int | Sequence[int] | None = None,
             budget: int | None = None,
             protocol: str = "faithful", sets: Sequence[str] = (), preset: str = "gym",
             executor: str = "inline", workers: int | None = None,
             ray_address: str | None = None, log: Callable[[str], None] | None = None,
             command: str = "") -> pd.DataFrame:
    """Tune every method at every horizon; write the tables and ``tuned.toml``."""
    from .experiments.gym import gym_config, gym_horizons
    from .sweep import Job, check_executor, execute
    from .tune import select

    say = log or (lambda s: None)
    check_executor(executor, workers, ray_address)
    hs = gym_horizons(preset, horizons) or [None]
    probe = gym_config(env, env_kwargs, hs[0], methods=methods, protocol=protocol, sets=sets,
                       preset=preset, budget=budget)  # every setting checked before any work
    chosen_seeds = tuning_seeds(seeds, probe.seeds)
    cfgs = [gym_config(env, env_kwargs, h, methods=methods, seeds=list(chosen_seeds),
                       protocol=protocol, sets=sets, preset=preset, budget=budget) for h in hs]
    fields = load_gym_grid(grid, env, list(probe.methods))
    points = {m: grid_points(m, probe.methods[m], f) for m, f in fields.items()}
    for m, pts in points.items():
        if not pts:
            raise ConfigError("grid", grid, f"no valid point for {m}")
    out = check_out_dir(out)
    runs_dir = out / "runs"
    jobs, done = [], {}
    for cfg in cfgs:
        for m, pts in points.items():
            for i, hp in enumerate(pts):
                c = dataclasses.replace(cfg, methods={m: hp})
                chash = config_hash(c.method_config(m))
                for s in chosen_seeds:
                    key = f"H{cfg.horizon}-{m}-p{i}-seed{s}-{chash}"
                    path = runs_dir / f"{key}.json"
                    if path.exists():
                        done[key] = json.loads(path.read_text())
                        continue
                    jobs.append(Job(key, "actionspace.gymtune:_job",
                                    {"cfg": c, "method": m, "seed": s}, samples=c.budget))
    jobs.sort(key=lambda j: -j.samples)  # the longest runs first: the pool's last are short
    say(f"tune gym {env}: {len(hs)} horizon(s), "
        + ", ".join(f"{m} {len(p)} points" for m, p in points.items())
        + f", {len(chosen_seeds)} tuning seeds: {len(jobs)} runs to do, {len(done)} done")
    runs_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()

    def write(job, rec):
        atomic_write_text(runs_dir / f"{job.key}.json", json.dumps(rec))
        done[job.key] = rec
        say(f"{job.key}: {rec['status']}, final {_final(rec):.4g}, {rec['wall_s']:.1f}s")

    execute(jobs, write, "inline" if len(jobs) <= 1 else executor, workers, ray_address,
            progress=False, title="tune gym")
    rows = []
    for cfg in cfgs:
        for m, pts in points.items():
            for i, hp in enumerate(pts):
                c = dataclasses.replace(cfg, methods={m: hp})
                chash = config_hash(c.method_config(m))
                recs = [done[f"H{cfg.horizon}-{m}-p{i}-seed{s}-{chash}"] for s in chosen_seeds]
                row = {"horizon": cfg.horizon, "method": m, "grid_index": i, "in_grid": True,
                       **dataclasses.asdict(hp),
                       "n_diverged": sum(r["status"] == "diverged" for r in recs),
                       "samples": sum(r["samples_used"] for r in recs),
                       "wall_s": sum(r["wall_s"] for r in recs)}
                row.update({f"seed_{s}": _final(r) for s, r in zip(chosen_seeds, recs,
                                                                     strict=True)})
                rows.append(row)
    table = pd.DataFrame(rows)
    seed_cols = [f"seed_{s}" for s in chosen_seeds]
    parts = [select(g.reset_index(drop=True), seed_cols, higher_is_better=True)
             for _, g in table.groupby(["horizon", "method"], sort=False)]
    table = pd.concat(parts, ignore_index=True)
    atomic_write_text(out / "tuning.csv", table.to_csv(index=False))
    cost = {"runs": len(table) * len(chosen_seeds), "samples": int(table.samples.sum()),
            "run_s": float(table.wall_s.sum()), "this_call_s": time.time() - t0}
    done_hs = [c.horizon for c in cfgs]
    summary = {"env": env, "horizons": done_hs, "grid": grid,
               "tuning_seeds": list(chosen_seeds), "protocol": protocol, "command": command,
               "criterion": "the mean over tuning seeds of the final evaluation return "
                            "(highest wins)", "cost": cost,
               "chosen": {f"{h}/{m}": _chosen(table, h, m, probe.methods[m])
                          for h in done_hs for m in points}}
    atomic_write_text(out / "tuning.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "tuning.md", _markdown(summary, table))
    _write_preset(out / "tuned.toml", preset, summary, list(points))
    say(f"wrote {out}/tuning.csv, tuning.md, tuning.json and tuned.toml: {cost['runs']} runs, "
        f"{cost['samples']:,} samples, {cost['run_s']:.0f} s of runs")
    return table


def _final(rec: dict) -> float:
    vals = [v for v in rec["values"] if v is not None]
    return vals[-1] if vals and rec["status"] != "diverged" else math.nan


def _chosen(table: pd.DataFrame, h: int, m: str, base) -> dict | None:
    g = table[(table.horizon == h) & (table.method == m) & table.chosen]
    if g.empty:
        return None
    r = g.iloc[0]
    from .tune import _py

    names = [f.name for f in dataclasses.fields(base)]
    return {"values": {k: _py(r[k]) for k in names}, "score": float(r["score"]),
            "score_std": float(r["score_std"])}


def _markdown(s: dict, table: pd.DataFrame) -> str:
    lines = [f"# Tuning `run gym` on {s['env']}", "",
             f"Grid `{s['grid']}`, tuning seeds {', '.join(map(str, s['tuning_seeds']))}, "
             f"protocol {s['protocol']}; criterion: {s['criterion']}.", "",
             f"Cost: {s['cost']['runs']} runs, {s['cost']['samples']:,} environment steps, "
             f"{s['cost']['run_s']:.0f} s of run time (apart from the evaluation sweep).", "",
             "| H | method | chosen | score (std over seeds) | points |", "|---|---|---|---|---|"]
    for key, c in s["chosen"].items():
        h, m = key.split("/")
        n = int(((table.horizon == int(h)) & (table.method == m)).sum())
        if c is None:
            lines.append(f"| {h} | {m} | none (every point diverged) | | {n} |")
            continue
        vals = ", ".join(f"{k} {v}" for k, v in c["values"].items())
        lines.append(f"| {h} | {m} | {vals} | {c['score']:.4g} ({c['score_std']:.3g}) | {n} |")
    if s["command"]:
        lines += ["", f"Command: `{s['command']}`"]
    return "\n".join(lines) + "\n"


def _write_preset(path: Path, preset: str, s: dict, methods: list[str]) -> None:
    import tomli_w

    p = copy.deepcopy(load_preset(preset))
    tables: dict[str, dict] = {}
    for key, c in s["chosen"].items():
        h, m = key.split("/")
        if c is not None:
            tables.setdefault(h, {})[m] = c["values"]
    p["horizons"] = tables
    if None not in s["horizons"]:  # `run gym --preset tuned.toml` runs the tuned horizons
        p.setdefault("experiment", {})["horizons"] = list(s["horizons"])
    p["tuning"] = {"seeds": s["tuning_seeds"], "grid": s["grid"], "criterion": s["criterion"],
                   "protocol": s["protocol"], "tuning_samples": s["cost"]["samples"],
                   "command": s["command"], "methods": methods}
    head = ("# Written by `actionspace tune gym`: the base preset, with the values chosen at\n"
            "# each horizon in [horizons.H.METHOD] (applied by `run gym` to its runs at that\n"
            "# H) and [tuning]; `run gym --preset` refuses its tuning seeds.\n")
    atomic_write_text(path, head + tomli_w.dumps(p))


