"""The follow-up's horizon sweep, read: per method and H the final return over seeds, and
where exploring in parameter space overtakes exploring in action space (H*)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..methods import METHODS
from ..stats import bootstrap_ci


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
    overlap) when the table has ``ci_lo`` / ``ci_hi`` and both have two seeds or more
    (``seeds_at_last``: the fewer of the two; with one seed it is None)."""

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
            apart, seeds = None, None
            if last is not None:
                rp = table[(table.method == p) & (table.horizon == last)].iloc[0]
                ra = table[(table.method == a) & (table.horizon == last)].iloc[0]
                seeds = int(min(rp.seeds, ra.seeds)) if "seeds" in table else None
            # an interval needs two seeds a side: one seed's "interval" is a point
            if last is not None and {"ci_lo", "ci_hi"} <= set(table.columns) and \
                    math.isfinite(tp[last]) and math.isfinite(ta[last]) and (
                        seeds is None or seeds >= 2):
                apart = bool(rp.ci_lo > ra.ci_hi or ra.ci_lo > rp.ci_hi)
            rows.append({"parameter_method": p, "action_method": a,
                         "horizons": " ".join(map(str, hs)), "H_star": h_star,
                         "stays_ahead": stays, "m": actions, "H_star_m": None if h_star is None
                         else h_star * actions, "d": inputs * actions, "last_H": last,
                         "parameter_mean_last": None if last is None else float(tp[last]),
                         "action_mean_last": None if last is None else float(ta[last]),
                         "apart_at_last": apart, "seeds_at_last": seeds})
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


def crossover_sentence(r: dict) -> str:
    """One row of crossover.csv in words."""
    where = (f"H* = {r['H_star']} (H* m = {r['H_star_m']}, "
             + ("stays ahead" if r["stays_ahead"] else "not ahead at every longer H")
             + ")") if r["H_star"] is not None else "never ahead in this sweep"
    nan = [m for m, v in ((r["parameter_method"], r["parameter_mean_last"]),
                          (r["action_method"], r["action_mean_last"]))
           if v is not None and not math.isfinite(v)]
    one = r.get("seeds_at_last") is not None and r["seeds_at_last"] < 2 and \
        r["parameter_mean_last"] is not None
    gap = f"; at H = {r['last_H']}: every run of {' and '.join(nan)} diverged" if nan \
        else (f"; at H = {r['last_H']}: {r['parameter_mean_last']:.4g} against "
              f"{r['action_mean_last']:.4g}, one seed: no interval to tell them apart") \
        if one else "" if r["apart_at_last"] is None else (
        f"; at H = {r['last_H']}: {r['parameter_mean_last']:.4g} against "
        f"{r['action_mean_last']:.4g}, 95% intervals "
        + ("apart" if r["apart_at_last"] else "overlap"))
    return (f"{r['parameter_method']} against {r['action_method']}: {where}; "
            f"d = {r['d']} parameters{gap}")
