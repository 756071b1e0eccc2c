"""Figures of the theory experiments."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..plots import _save, finish, plt

NAMES = {"ogd": "OGD (full information)", "bgd": "BGD (parameter space)",
         "rsas": "random search in action space"}


def plot_regret(curves: pd.DataFrame, summary: pd.DataFrame, out: Path,
                target: float) -> list[Path]:
    paths = []
    learners = list(dict.fromkeys(curves.method))
    dims = sorted(curves.dim.unique())
    cmap = plt.get_cmap("viridis")
    colors = {d: cmap(i / max(len(dims) - 1, 1)) for i, d in enumerate(dims)}
    # regret vs T, one panel per learner
    fig, axes = plt.subplots(1, len(learners), figsize=(4.2 * len(learners), 3.8), dpi=110,
                             squeeze=False)
    for ax, m in zip(axes[0], learners):
        for d in dims:
            g = curves[(curves.method == m) & (curves.dim == d)
                       & (curves.metric == "regret_played")]
            mean = g.groupby("samples").value.mean()
            fit = summary[(summary.fit == "regret vs T") & (summary.method == m)
                          & (summary.metric == "regret_played") & (summary.dim == d)]
            lab = f"d = {d}" + (f": slope {fit.measured.iloc[0]:.2f}" if len(fit) else "")
            ax.plot(mean.index, mean.values, marker="o", ms=3, color=colors[d], label=lab)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(NAMES.get(m, m), fontsize=9)
        ax.set_xlabel("rounds T")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("regret of the played points (mean over seeds)")
    fig.tight_layout()
    paths.append(_save(fig, out / "regret-vs-T.png"))
    # regret at the largest T vs d
    T_max = curves.samples.max()
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=110)
    for m in learners:
        g = curves[(curves.method == m) & (curves.samples == T_max)
                   & (curves.metric == "regret_played")]
        mean = g.groupby("dim").value.mean()
        fit = summary[(summary.fit == "regret at T_max vs d") & (summary.method == m)
                      & (summary.metric == "regret_played")]
        lab = NAMES.get(m, m) + (f": slope {fit.measured.iloc[0]:.2f}" if len(fit) else "")
        ax.plot(mean.index, mean.values, marker="o", label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    finish(fig, ax, "dimension d", f"regret at T = {T_max:,} (played)")
    paths.append(_save(fig, out / "regret-vs-d.png"))
    # rounds to reach the target average regret vs d
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=110)
    from .fit import first_crossing

    for m in learners:
        xs, ys = [], []
        for d in dims:
            g = curves[(curves.method == m) & (curves.dim == d)
                       & (curves.metric == "regret_played")]
            mean = g.groupby("samples").value.mean()
            r = first_crossing(mean.index.to_numpy(float), mean.values / mean.index, target)
            xs.append(d)
            ys.append(r)
        ys = np.asarray(ys, float)
        ok = np.isfinite(ys)
        line, = ax.plot(np.asarray(xs)[ok], ys[ok], marker="o", label=NAMES.get(m, m))
        if (~ok).any():
            ax.scatter(np.asarray(xs)[~ok], [T_max] * int((~ok).sum()), marker="^",
                       facecolors="white", edgecolors=line.get_color(), zorder=3)
    ax.axhline(T_max, color="gray", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    finish(fig, ax, "dimension d",
           f"rounds to average regret {target:g}\n(hollow triangle: not within T_max)")
    paths.append(_save(fig, out / "rounds-vs-d.png"))
    return paths


def plot_norms(df: pd.DataFrame, out: Path) -> list[Path]:
    """Heat maps of log10(MSE parameter / MSE action) over (d, H), one per rho, with
    the line H m = d; positive (red) = action space has the smaller error."""
    from .norms import ratio_table

    rhos = sorted(df.rho.unique())
    m = int(df.action_dim.iloc[0])
    fig, axes = plt.subplots(1, len(rhos), figsize=(5.0 * len(rhos), 4.2), dpi=110,
                             squeeze=False)
    for ax, rho in zip(axes[0], rhos):
        tab = ratio_table(df, rho)
        ds, hs = tab.index.to_numpy(float), tab.columns.to_numpy(float)
        v = tab.to_numpy(float)
        lim = max(np.nanmax(np.abs(v)), 1e-9)
        im = ax.pcolormesh(np.arange(len(hs) + 1), np.arange(len(ds) + 1), v, cmap="RdBu_r",
                           vmin=-min(lim, 6), vmax=min(lim, 6), shading="flat")
        for i in range(len(ds)):
            for j in range(len(hs)):
                ax.text(j + 0.5, i + 0.5, f"{v[i, j]:.1f}", ha="center", va="center",
                        fontsize=6)
        # the line H m = d in cell coordinates (log-interpolated positions)
        xs = np.interp(np.log(ds / m), np.log(hs), np.arange(len(hs))) + 0.5
        ax.plot(xs, np.arange(len(ds)) + 0.5, "k--", lw=1.2, label="H m = d")
        ax.set_xticks(np.arange(len(hs)) + 0.5, [f"{int(h)}" for h in hs])
        ax.set_yticks(np.arange(len(ds)) + 0.5, [f"{int(d)}" for d in ds])
        ax.set_xlabel("horizon H")
        ax.set_ylabel("state dimension d")
        ax.set_title(f"log10 MSE(parameter) / MSE(action), rho = {rho:g}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    return [_save(fig, out / "estimator-norms.png")]


def plot_dims(per_seed: pd.DataFrame, summary: pd.DataFrame, out: Path, fraction: float,
              budget: float) -> list[Path]:
    """Median samples to ``fraction`` of the initial loss against d (log-log), per
    method, with the seeds as dots; unreached seeds as hollow triangles at the budget."""
    from ..plots import COLORS, LABELS

    fig, ax = plt.subplots(figsize=(5.6, 4.2), dpi=110)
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
