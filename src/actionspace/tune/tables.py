"""What a tuning writes: the table of every grid point, the selection, ``tuning.md`` /
``tuning.json`` and ``tuned.toml``, one writer for every experiment."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..config import load_preset
from ..store import atomic_write_text
from .grids import edges

TIE_RULE = "any diverged seed ranks last; equal scores: smaller std, then grid order"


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


def plan_table(plan, results: list[dict], threshold_stop: bool, horizon_column: bool,
               higher_is_better: bool) -> pd.DataFrame:
    """Every point of one plan, a column per tuning seed, selected (:func:`select`)."""
    n, seeds = len(plan.points), plan.cfg.seeds
    value = np.full((n, len(seeds)), np.nan)
    used = np.zeros((n, len(seeds)), np.int64)
    diverged = np.zeros((n, len(seeds)), bool)
    censored = np.zeros((n, len(seeds)), bool)
    per = np.zeros(n, np.int64)
    wall = np.zeros(n)
    for rec in results:
        r = rec["result"]
        cols = [seeds.index(s) for s in rec.get("seeds", seeds)]
        for j, i in enumerate(rec["indices"]):
            per[i] = r["samples_per_update"][j]
            value[i, cols] = np.array(r["value"][j], dtype=float)
            used[i, cols] = r["samples"][j]
            diverged[i, cols] = r["diverged"][j]
            censored[i, cols] = r["censored"][j]
            wall[i] += r["wall_s"] / len(rec["indices"])
    rows = []
    for i, hp in enumerate(plan.points):
        row = ({"horizon": plan.horizon} if horizon_column else {})
        row.update({"method": plan.method, "grid_index": i, "in_grid": plan.in_grid[i],
                    "is_paper": hp == plan.paper})
        row.update(dataclasses.asdict(hp))
        row["samples_per_update"] = int(per[i])
        for k, s in enumerate(seeds):
            row[f"seed_{s}"] = value[i, k]
        row["n_diverged"] = int(diverged[i].sum())
        row["n_censored"] = int(censored[i].sum())
        row["samples_used"] = int(used[i].sum())
        if horizon_column:
            row["wall_s"] = float(wall[i])
        rows.append(row)
    return select(pd.DataFrame(rows), [f"seed_{s}" for s in seeds], higher_is_better,
                  lower_bound_col="n_censored" if threshold_stop else None)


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


def plan_entry(plan, t: pd.DataFrame, n_seeds: int, higher_is_better: bool) -> dict:
    """One plan's part of ``tuning.json``: the chosen point beside the preset's."""
    fields = [f.name for f in dataclasses.fields(plan.paper)]
    chosen = t[t.chosen]
    paper = t[t.is_paper].iloc[0] if t.is_paper.any() else None
    c = chosen.iloc[0] if len(chosen) else None
    entry = {
        "method": plan.method, "horizon": plan.horizon,
        "grid_points": int(t.in_grid.sum()), "skipped_b_gt_n": plan.skipped,
        "runs": int(t.in_grid.sum()) * n_seeds, "samples": int(t["samples_used"].sum()),
        "diverged_points": int((t.any_diverged & t.in_grid).sum()),
        "ties_with_chosen": int(t.tied_with_chosen.sum()),
        "chosen": None if c is None else {f: _py(c[f]) for f in fields},
        "chosen_score": None if c is None else _py(c["score"]),
        "chosen_score_std": None if c is None else _py(c["score_std"]),
        "edges": [] if c is None else edges(
            [p for p, g in zip(plan.points, plan.in_grid) if g],
            type(plan.paper)(**{f: _py(c[f]) for f in fields})),
        "paper": {f: _py(getattr(plan.paper, f)) for f in fields},
        "paper_scored": paper is not None,
        "paper_in_grid": bool(paper["in_grid"]) if paper is not None else False,
        "paper_rank": int(paper["rank"]) if paper is not None else None,
        "paper_score": _py(paper["score"]) if paper is not None else None,
    }
    if c is not None and entry["paper_score"] is not None:
        ps, cs = entry["paper_score"], entry["chosen_score"]
        entry["paper_loss"] = abs(ps - cs) / abs(cs) if cs else math.nan
        entry["paper_better"] = bool(ps > cs if higher_is_better else ps < cs)
    return entry


def summary_markdown(s: dict) -> str:
    title = s["experiment"] + (f" on {s['env']}" if s.get("env") else "") + (
        f", policy {s['policy']}" if s.get("policy") else "")
    lines = [f"# Tuning: {title}", "",
             f"- criterion: {s['criterion']}",
             f"- tuning seeds: {', '.join(map(str, s['tuning_seeds']))} (disjoint from the "
             "evaluation seeds)", f"- ties and divergence: {s['tie_rule']}",
             f"- tuning budget: {s['tuning_samples']:,} samples in all, {s['runs']:,} runs "
             f"(apart from the evaluation runs)", f"- grid: `{s['grid']}`", ""]
    for e in s["plans"]:
        at = "" if e["horizon"] is None else f" at H = {e['horizon']}"
        lines += [f"## {e['method']}{at}", "",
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
        if e["paper_scored"]:
            ps = "diverged" if e["paper_score"] is None else f"{e['paper_score']:.4g}"
            lines.append("| preset | " + " | ".join(f"{e['paper'][f]:g}" for f in fields)
                         + f" | {ps} | {e['paper_rank']}"
                         + ("" if e["paper_in_grid"] else " (not in the grid)") + " |")
        lines += [""] + _verdict_lines(e) + [""]
    if s.get("command"):
        lines += [f"Command: `{s['command']}`", ""]
    return "\n".join(lines)


def _verdict_lines(e: dict) -> list[str]:
    if e["chosen"] is None:
        return ["- every point had a diverged seed: nothing chosen"]
    out = []
    if e["paper_scored"]:
        if e["chosen"] == e["paper"]:
            out.append("- the chosen setting is the preset's (the paper's, for the shipped "
                       "presets)")
        elif "paper_loss" in e:
            how = "better" if e["paper_better"] else "worse"
            out.append(f"- the preset's setting is {e['paper_loss']:.1%} {how} than the "
                       f"chosen one under this criterion (rank {e['paper_rank']}"
                       + (", outside the grid)" if not e["paper_in_grid"] else ")"))
    if e["edges"]:
        out.append("- at the edge of the grid: " + "; ".join(e["edges"])
                   + " (a wider grid may find better)")
    return out


def write_tuned_preset(path: Path, spec, summary: dict, plans: list, preset: str | None,
                       base_preset: str) -> None:
    """The base preset with the chosen settings as method tables (``[dN.METHOD]`` per
    dimension, ``[horizons.H.METHOD]`` per horizon, else ``[methods.METHOD]``), plus
    ``[tuning]``; a per-horizon tuning also sets ``[experiment] horizons``."""
    import tomli_w

    p = copy.deepcopy(load_preset(preset or base_preset)) if (preset or base_preset) else {}
    per_h = spec.per_horizon_presets and any(e["horizon"] is not None for e in summary["plans"])
    for plan, e in zip(plans, summary["plans"]):
        chosen = e["chosen"]
        if chosen is None:
            continue
        if spec.per_dim_presets:
            d = plan.cfg.dim
            near = plan.cfg.extra.get("preset_dim", d)
            table = p.setdefault(f"d{d}", copy.deepcopy(p.get(f"d{near}", {})))
        elif per_h:
            table = p.setdefault("horizons", {}).setdefault(str(e["horizon"]), {})
        else:
            table = p.setdefault("methods", {})
        table[plan.method] = chosen
    if per_h and summary.get("swept"):  # `run --preset tuned.toml` runs these horizons
        p.setdefault("experiment", {})["horizons"] = summary["horizons"]
    if summary.get("policy"):  # and with the policy class they were tuned for
        p.setdefault("experiment", {})["policy"] = summary["policy"]
    p["tuning"] = {"seeds": summary["tuning_seeds"], "grid": summary["grid"],
                   "criterion": summary["criterion"], "threshold": summary["threshold"],
                   "protocol": summary["protocol"], "tuning_samples": summary["tuning_samples"],
                   "command": summary["command"],
                   "methods": list(dict.fromkeys(e["method"] for e in summary["plans"]))}
    if summary.get("dim") is not None:
        p["tuning"]["dim"] = summary["dim"]
    if summary.get("horizon") is not None:
        p["tuning"]["horizon"] = summary["horizon"]
    head = ("# Written by `actionspace tune`: the base preset with the chosen settings as\n"
            "# method tables. [tuning] records how; `actionspace run ... --preset` refuses\n"
            "# evaluation seeds that are in tuning.seeds.\n")
    atomic_write_text(path, head + tomli_w.dumps(_toml_safe(p)))


def _toml_safe(v: Any) -> Any:
    """None (a field left at its default) has no TOML form: leave such keys out."""
    if isinstance(v, dict):
        return {k: _toml_safe(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_toml_safe(x) for x in v]
    return v
