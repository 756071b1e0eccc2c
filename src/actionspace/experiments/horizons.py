"""gym's tables and figures: the follow-up's horizon sweep, read (per method and H the
final return over seeds, and where exploring in parameter space overtakes exploring in
action space, H*), the runs' figure, and the hint for a method that never improved."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..methods import METHODS
from ..stats import bootstrap_ci
from ..store import Store


def finals(runs: pd.DataFrame) -> np.ndarray:
    """The final returns of the runs that did not diverge (rows of summary.csv)."""
    return runs.final[np.isfinite(runs.final) & (runs.status != "diverged")].to_numpy(float)


def horizon_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (method, H): seeds, mean final evaluation, its 95% bootstrap interval, the
    median, and the runs that diverged (left out of the mean, counted here)."""

    rows = []
    for (m, h), g in summary.groupby(["method", "horizon"]):
        ok = finals(g)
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


def plot_gym(root: str | Path, experiment: str = "gym") -> Path | None:
    """``gym.png``: each seed's curve (thin) and the mean of the seeds' curves, linearly
    interpolated onto common sample counts (thick), per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    df = Store(root).curves()
    df = df[df["experiment"] == experiment] if not df.empty else df
    if not df.empty and "horizon" in df and df["horizon"].nunique() > 1:
        df = df[df["horizon"] == df["horizon"].max()]  # a sweep: horizons.png has them all
    if df.empty:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    settings = [c for c in df.columns if c.startswith(("hp.", "protocol.", "run."))]
    # one line per (method, config): runs that differ in a setting are labelled by it
    for i, ((method, _), g) in enumerate(df.groupby(["method", "config_hash"], sort=False)):
        color = f"C{i}"
        differs = ", ".join(f"{k.split('.', 1)[1]} = {g[k].iloc[0]}" for k in settings
                            if g[k].notna().any())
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
        seeds = "1 seed" if len(curves) == 1 else f"{len(curves)} seeds"
        ax.plot(grid, mean, color=color, lw=2,
                label=f"{method}{f' ({differs})' if differs else ''} ({seeds})")
    metric = df["metric"].iloc[0]
    ax.set_xlabel("environment steps")
    ax.set_ylabel("J(K)" if metric == "cost" else "mean evaluation return")
    env = short_env(str(df["env"].iloc[0]))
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


def short_env(env: str) -> str:
    """An environment's name in a figure: a file class as file.py:Class, not its path."""
    return Path(env.split(":")[0]).name + ":" + env.split(":")[-1] if ".py:" in env else env


def improved(curves: pd.DataFrame, methods) -> dict[str, tuple[bool, float, float]]:
    """method -> (whether its mean evaluation return ever rose above its start, the
    start, the best mean), for the ``methods`` with a finite start in ``curves``."""
    if curves.empty or "config_hash" not in curves:
        return {}
    c = curves[(curves.experiment == "gym") & (curves.metric == "return")]
    rose = {}
    for (m, _), g in c.groupby(["method", "config_hash"]):
        if m not in methods:
            continue
        mean = g.groupby("samples")["value"].mean().sort_index()
        if len(mean) > 1 and np.isfinite(mean.iloc[0]):
            rose[m] = (bool((mean.iloc[1:] > mean.iloc[0]).any()), mean.iloc[0], mean.max())
    return rose


def never_improved(curves: pd.DataFrame, cfg, preset: str) -> list[str]:
    """One line per method of ``cfg`` whose mean evaluation return never rose above its
    start while another method's did (untuned settings, most likely): it points at
    ``compare`` and ``tune``.  Nothing when a preset of the user's set them."""
    if preset != "gym":
        return []
    rose = improved(curves, cfg.methods)
    better = [m for m, (up, *_) in rose.items() if up]
    if not better:
        return []
    return [f"{m} never improved on its starting return ({start:.4g}) while {better[0]} did: "
            f"its settings are the gym preset's defaults, not tuned for {cfg.env}; "
            f"`actionspace compare --env {cfg.env}` tunes every method fairly first"
            for m, (up, start, _) in rose.items() if not up]
