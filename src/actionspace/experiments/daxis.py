"""The paper's d axis on any task: ``run gym --policies linear,mlp:8,mlp:32`` (and
``--horizons``) runs every method with every policy class at every horizon, then reads
where exploring in action space overtakes exploring in parameter space as the policy
grows.

The paper's argument: a parameter-space method's error grows with d, the number of
policy parameters, an action-space method's with H m (the horizon times the action
size).  So at a fixed H, as the policy grows, the action-space method should pull
ahead somewhere near d = H m.  Outputs, beside the runs:

* ``policies.csv``: per (method, policy, d, H) the seeds, mean final return, its 95%
  bootstrap interval, the median and the runs that diverged;
* ``crossover-d.csv``: per parameter-space / action-space pair and H, d* (the smallest
  d of the sweep where the action-space mean is ahead; empty: never), whether it stays
  ahead at every larger d, H m beside it, and whether the 95% intervals are apart at
  the largest d;
* ``map.png``: the (H, d) plane, each cell coloured by the method ahead there, with a
  mark where the best parameter-space and best action-space methods' intervals are
  apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..methods import METHODS
from ..stats import bootstrap_ci
from ..store import Store, atomic_write_text
from ..sweep import Progress
from .horizons import finals, short_env


def policy_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (method, policy, d, H): seeds, mean final return, its 95% bootstrap interval,
    median, diverged (left out of the mean); with a target (``run.target_return``) also
    the runs that reached it and their median samples to it."""
    rows = []
    target = "samples_to_threshold" in summary and summary.status.eq("reached").any()
    for (m, pol, d, h), g in summary.groupby(["method", "policy", "d", "horizon"]):
        ok = finals(g)
        mean, lo, hi = bootstrap_ci(ok)
        rows.append({"method": m, "policy": pol, "d": int(d), "horizon": int(h),
                     "seeds": len(g), "mean": mean, "ci_lo": lo, "ci_hi": hi,
                     "median": float(np.median(ok)) if ok.size else math.nan,
                     "diverged": int(len(g) - ok.size)})
        if target:
            hit = g.samples_to_threshold[g.status == "reached"].astype(float)
            rows[-1].update(reached=int(hit.size), median_samples_to_target=float(
                np.median(hit)) if hit.size else math.nan)
    return pd.DataFrame(rows).sort_values(["horizon", "method", "d"], ignore_index=True)


def _apart(a, b) -> bool | None:
    if a.seeds < 2 or b.seeds < 2 or not (math.isfinite(a["mean"]) and math.isfinite(b["mean"])):
        return None
    return bool(a.ci_lo > b.ci_hi or b.ci_lo > a.ci_hi)


def crossover_d(table: pd.DataFrame, actions: int) -> list[dict]:
    """For each (parameter-space, action-space) pair and horizon: d*, the smallest d
    where the action-space mean is ahead (None: never), whether it stays ahead at every
    larger d, H m, and the means and ``apart_at_largest`` (95% intervals apart, two
    seeds a side or more) at the largest d of the sweep."""
    methods = list(dict.fromkeys(table.method))
    par = [m for m in methods if METHODS[m].space == "parameter"]
    act = [m for m in methods if METHODS[m].space == "action"]
    rows = []
    for h, t in table.groupby("horizon"):
        for p in par:
            for a in act:
                tp = t[t.method == p].set_index("d")
                ta = t[t.method == a].set_index("d")
                ds = sorted(set(tp.index) & set(ta.index))
                if not ds:
                    continue
                ahead = [d for d in ds if ta.loc[d, "mean"] > tp.loc[d, "mean"]]
                d_star = ahead[0] if ahead else None
                stays = d_star is not None and all(
                    ta.loc[d, "mean"] > tp.loc[d, "mean"] for d in ds if d >= d_star)
                top = ds[-1]
                rows.append({
                    "horizon": int(h), "parameter_method": p, "action_method": a,
                    "ds": " ".join(map(str, ds)), "d_star": d_star, "stays_ahead": stays,
                    "H_m": int(h) * actions,
                    "policy_at_d_star": None if d_star is None else str(ta.loc[d_star,
                                                                             "policy"]),
                    "largest_d": top, "parameter_mean_largest": float(tp.loc[top, "mean"]),
                    "action_mean_largest": float(ta.loc[top, "mean"]),
                    "apart_at_largest": _apart(tp.loc[top], ta.loc[top])})
    return rows


def crossover_d_sentence(r: dict) -> str:
    """One row of crossover-d.csv in words."""
    where = (f"action space ahead from d* = {r['d_star']} ({r['policy_at_d_star']}; "
             f"H m = {r['H_m']}, " + ("stays ahead" if r["stays_ahead"] else
                                     "not ahead at every larger d") + ")") \
        if r["d_star"] is not None else "parameter space ahead at every d of the sweep"
    apart = {None: "one seed a side or a diverged method: no interval", True: "95% "
             "intervals apart", False: "95% intervals overlap"}[r["apart_at_largest"]]
    return (f"H = {r['horizon']}, {r['parameter_method']} against {r['action_method']}: "
            f"{where}; at d = {r['largest_d']}: {r['parameter_mean_largest']:.4g} against "
            f"{r['action_mean_largest']:.4g}, {apart}")


def plot_map(table: pd.DataFrame, path: Path, env: str) -> Path:
    """The (H, d) plane: each cell coloured by the method with the highest mean there,
    its name written in, and a black frame where the best parameter-space and the best
    action-space method's 95% intervals are apart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    hs = sorted(table.horizon.unique())
    cells = table[["policy", "d"]].drop_duplicates().sort_values("d")
    methods = sorted(table.method.unique())
    colour = {m: f"C{i}" for i, m in enumerate(methods)}
    fig, ax = plt.subplots(figsize=(max(6.0, 3.6 + 1.3 * len(hs)), 1.5 + 0.6 * len(cells)),
                           dpi=110)
    for i, h in enumerate(hs):
        for j, pol in enumerate(cells.policy):
            t = table[(table.horizon == h) & (table.policy == pol)]
            t = t[np.isfinite(t["mean"])]
            if t.empty:
                continue
            best = t.loc[t["mean"].idxmax()]
            bp = t[t.method.map(lambda m: METHODS[m].space == "parameter")]
            ba = t[t.method.map(lambda m: METHODS[m].space == "action")]
            apart = None if bp.empty or ba.empty else _apart(
                bp.loc[bp["mean"].idxmax()], ba.loc[ba["mean"].idxmax()])
            ax.add_patch(Rectangle((i, j), 1, 1, color=colour[best.method], alpha=0.55))
            if apart:
                ax.add_patch(Rectangle((i + 0.04, j + 0.06), 0.92, 0.88, fill=False, lw=2,
                                       ec="black"))
            ax.text(i + 0.5, j + 0.5, f"{best.method}\n{best['mean']:.3g}", ha="center",
                    va="center", fontsize=7)
    ax.set_xlim(0, len(hs))
    ax.set_ylim(0, len(cells))
    ax.set_xticks(np.arange(len(hs)) + 0.5, [str(h) for h in hs])
    ax.set_yticks(np.arange(len(cells)) + 0.5,
                  [f"{p} (d = {d:,})" for p, d in zip(cells.policy, cells.d, strict=True)])
    ax.set_xlabel("horizon H")
    ax.set_title(f"{short_env(env)}: which exploration is ahead\n(framed: best parameter- and "
                 "action-space intervals apart)", fontsize=9)
    ax.legend(handles=[Patch(color=colour[m], alpha=0.55, label=f"{m} ({METHODS[m].space})")
                       for m in methods], fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def run_gym_policies(cfgs: Sequence, out: str | Path, run_configs: Callable,
                     summary_table: Callable, actions: int,
                     log: Callable[[str], None] | None = None,
                     bar: Progress | None = None, **ex) -> tuple[pd.DataFrame, list[dict]]:
    """Every config (one per policy and horizon, one environment, ``actions`` the size
    of its actions) in one sweep (``run_configs``, gym's), then ``policies.csv``,
    ``crossover-d.csv`` and ``map.png``.  Returns (the table, the crossover rows)."""
    for c in cfgs:
        if log:
            log(f"== {c.policy}, H = {c.horizon}: budget {c.budget:,} steps, "
                f"{len(c.seeds)} seeds")
    run_configs(cfgs, out, log, ex.get("executor", "inline"), ex.get("workers"),
                ex.get("ray_address"), bar)
    out = Path(out)
    store = Store(out)
    summary = pd.concat([summary_table(store, c) for c in cfgs], ignore_index=True)
    table = policy_table(summary)
    cross = crossover_d(table, actions)
    atomic_write_text(out / "policies.csv", table.to_csv(index=False))
    atomic_write_text(out / "crossover-d.csv", pd.DataFrame(cross).to_csv(index=False))
    plot_map(table, out / "map.png", cfgs[0].env)
    return table, cross
