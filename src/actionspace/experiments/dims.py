"""Experiment ``linreg-dims``: the paper's thesis as one curve.

Linear regression at several d: the samples SGD, REINFORCE and ARS V2-t need to bring
the test loss below ``fraction`` of its value at 0 samples, per seed (the first
evaluation point at or below it; censored at the budget if none), and per method the
slope of log(samples) against log(d) with a 95% bootstrap interval over seeds (on the
median, over the dimensions where more than half of the seeds reached the fraction; if
a larger d has most seeds censored, the growth to it is at least log(budget / last
median) / log(d ratio), reported as ``slope_lower_bound_past_censoring``).
The runs are ordinary ``linreg`` runs (presets of the nearest d, the chosen protocol)
stored under ``out/linreg``; finished runs are reused.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..cliargs import int_list, integer, progress_display
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError
from ..plots import COLORS, LABELS, _save, finish, pyplot
from ..store import Store, atomic_write_text, check_out_dir
from ..theory.fit import slope
from .bandit import run_config
from .base import Experiment
from .linreg import linreg_config


def plot_dims(per_seed: pd.DataFrame, summary: pd.DataFrame, out: Path, fraction: float,
              budget: float) -> list[Path]:
    """Median samples to ``fraction`` of the initial loss against d (log-log), per
    method, with the seeds as dots; unreached seeds as hollow triangles at the budget."""

    fig, ax = pyplot().subplots(figsize=(5.6, 4.2), dpi=110)
    for m, g in per_seed.groupby("method"):
        color = COLORS.get(m)
        ok = g.status == "reached"
        cens, div = g.status == "censored", g.status == "diverged"
        ax.scatter(g.dim[ok], g.samples[ok], color=color, s=8, alpha=0.5)
        if cens.any():
            ax.scatter(g.dim[cens], [budget] * int(cens.sum()), marker="^", facecolors="white",
                       edgecolors=color, s=24, zorder=3)
        if div.any():
            ax.scatter(g.dim[div], [budget] * int(div.sum()), marker="x", color=color, s=30,
                       zorder=3)
        med = g.assign(v=np.where(ok, g.samples, np.inf)).groupby("dim").v.median()
        med[~np.isfinite(med.values)] = np.nan  # a gap in the line, not a jump over it
        fin = np.ones(len(med), bool)
        row = summary[summary.method == m]
        lab = LABELS.get(m, m)
        if len(row) and np.isfinite(row.slope_vs_d.iloc[0]):
            r = row.iloc[0]
            lab += f": slope {r.slope_vs_d:.2f} [{r.lo:.2f}, {r.hi:.2f}]"
        ax.plot(med.index[fin], med.values[fin], color=color, marker="o", label=lab)
    ax.axhline(budget, color="gray", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    finish(fig, ax, "dimension d", f"samples to {fraction:g} x the initial test loss",
           "linear regression: samples against d (median over seeds)\n"
           "triangle: not reached within the budget; x: diverged")
    return [_save(fig, out / "linreg-dims.png")]


DIMS = (10, 30, 100, 300, 1000)
METHODS = ("sgd", "reinforce", "ars_v2t")


def samples_to_fraction(curves: pd.DataFrame, fraction: float) -> pd.DataFrame:
    """One row per (method, dim, seed): the first evaluated sample count whose loss is
    at most ``fraction`` times the loss at 0, or censored."""
    rows = []
    for (m, d, s), g in curves.groupby(["method", "dim", "seed"]):
        g = g.sort_values("samples")
        v = g["value"].to_numpy(float)
        x = g["samples"].to_numpy(float)
        start = v[0]
        hit = np.nonzero(np.isfinite(v) & (v <= fraction * start))[0]
        diverged = bool((g["status"] == "diverged").any()) if "status" in g else False
        rows.append({"method": m, "dim": int(d), "seed": int(s), "initial_loss": start,
                     "samples": float(x[hit[0]]) if len(hit) else math.nan,
                     "status": "reached" if len(hit) else ("diverged" if diverged
                                                           else "censored"),
                     "budget": float(x[-1])})
    return pd.DataFrame(rows)


def fit_dims(per_seed: pd.DataFrame, n_boot: int = 1000, seed: int = 0) -> pd.DataFrame:
    """Per method: median samples per d (censored runs at +inf), and the slope of
    log(median) on log(d) with a bootstrap interval over seeds."""
    rows = []
    r = np.random.default_rng(seed)
    for m, g in per_seed.groupby("method"):
        wide = g.pivot_table(index="seed", columns="dim", values="samples", dropna=False)
        dims = wide.columns.to_numpy(float)
        vals = np.where(np.isfinite(wide.to_numpy(float)), wide.to_numpy(float), np.inf)

        def fit(v, dims=dims):
            med = np.median(v, axis=0)
            ok = np.isfinite(med)
            return slope(dims[ok], med[ok]) if ok.sum() >= 2 else math.nan

        est = fit(vals)
        n = vals.shape[0]
        boots = np.array([fit(vals[r.integers(0, n, n)]) for _ in range(n_boot)])
        boots = boots[np.isfinite(boots)]
        lo, hi = (np.percentile(boots, [2.5, 97.5]) if len(boots) and n > 1
                  else (math.nan, math.nan))
        med = np.median(vals, axis=0)
        # a d whose median is censored after the last reached one bounds the slope below:
        # samples there exceed the budget
        lower = math.nan
        reached = [j for j in range(len(dims)) if np.isfinite(med[j])]
        if reached:
            last = reached[-1]
            later = [j for j in range(last + 1, len(dims))
                     if not np.isfinite(med[j]) and (g[g.dim == dims[j]].status == "censored")
                     .sum() > len(g[g.dim == dims[j]]) / 2]
            if later:
                j = later[0]
                budget = float(g["budget"].max())
                lower = math.log(budget / med[last]) / math.log(dims[j] / dims[last])
        statuses = g.groupby("dim").status.agg(lambda s: ",".join(
            f"{k} {v}" for k, v in s.value_counts().items()))
        rows.append({"method": m, "slope_vs_d": est, "lo": float(lo), "hi": float(hi),
                     "slope_lower_bound_past_censoring": lower,
                     "statuses": "; ".join(f"d={int(d)}: {v}" for d, v in statuses.items()),
                     "dims_fitted": ",".join(str(int(d)) for d, v in zip(dims, med)
                                             if np.isfinite(v)),
                     **{f"median_d{int(d)}": (float(v) if np.isfinite(v) else math.nan)
                        for d, v in zip(dims, med)},
                     **{f"reached_d{int(d)}": int(np.isfinite(vals[:, j]).sum())
                        for j, d in enumerate(dims)}})
    return pd.DataFrame(rows)


def run_dims(out: str | Path, dims: Sequence[int] = DIMS, methods: Sequence[str] = METHODS,
             seeds: int | Sequence[int] = 10, budget: int = 300_000,
             protocol: str = "corrected", fraction: float = 0.1,
             log: Callable[[str], None] | None = None, progress=None) -> pd.DataFrame:
    if not 0 < fraction < 1:
        raise ConfigError("fraction", fraction, "must be in (0, 1)")
    if not dims or any(not isinstance(d, int) or d < 1 for d in dims):
        raise ConfigError("dims", list(dims), "positive integers")
    out = check_out_dir(out)
    say = log or (lambda s: None)
    cfgs = [linreg_config(d, list(methods), seeds, budget, protocol, grid="log",
                          grid_points=100) for d in dims]  # all validated before any work
    for cfg in cfgs:
        say(f"== linreg-dims d = {cfg.dim} ({protocol}; preset d = {cfg.extra['preset_dim']})")
        run_config(cfg, out / "linreg", progress=progress, log=log)
    curves = Store(out / "linreg").curves()
    curves = curves[(curves.protocol == protocol) & curves.dim.isin(list(dims))
                    & curves.method.isin(list(methods))
                    & (curves.samples <= budget)]
    per_seed = samples_to_fraction(curves, fraction)
    atomic_write_text(out / "samples_to_fraction.csv", per_seed.to_csv(index=False))
    summary = fit_dims(per_seed)
    summary.insert(1, "fraction", fraction)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))

    for p in plot_dims(per_seed, summary, out, fraction, budget):
        say(f"wrote {p}")
    return summary


# ---------------------------------------------------------------------------------------
# The command line


def _flags(p) -> None:
    p.add_argument("--dims", default=None, metavar="D1,D2,...",
                   help="dimensions (default 10,30,100,300,1000)")
    p.add_argument("--fraction", type=float, default=None,
                   help="samples to this fraction of the initial test loss (default 0.1)")
    p.add_argument("--methods", default=None,
                   help="comma list of methods (default sgd,reinforce,ars_v2t)")
    p.add_argument("--seeds", type=seeds_arg, default=None,
                   help="a count (the paper's evaluation seeds) or a comma list (default 10)")
    p.add_argument("--budget", type=integer, default=None,
                   help="samples per run (default 300000)")
    p.add_argument("--protocol", default=None, choices=["faithful", "corrected"],
                   help="default corrected (the exact expected loss: a clean threshold)")
    p.add_argument("--out", default=None, help="output directory (default results/linreg-dims)")
    p.add_argument("--quiet", action="store_true", help="no progress display or log lines")


def _command(args) -> int:
    out = args.out or "results/linreg-dims"
    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else METHODS
    dims = int_list("--dims", args.dims) if args.dims else DIMS
    log = cli_log(args.quiet)
    with progress_display(not args.quiet) as prog:
        summary = run_dims(out, dims, methods, 10 if args.seeds is None else args.seeds,
                           300_000 if args.budget is None else args.budget,
                           args.protocol or "corrected",
                           args.fraction if args.fraction is not None else 0.1, log=log,
                           progress=prog)
    print(summary.to_string(index=False, float_format=lambda v: f"{v:,.3g}"))
    return 0


DIMS_EXPERIMENT = Experiment(
    "linreg-dims", "theory", "cells", "samples", False, False, None, None, flags=_flags,
    command=_command, summary="the paper's thesis as one curve: samples to a fraction of "
                              "the initial loss on linear regression, against d")
