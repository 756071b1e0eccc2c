"""Figures of the theory experiments."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..plots import _save, plt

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
    paths.append(_save(fig, out / "regret_vs_T.png"))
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
    ax.set_xlabel("dimension d")
    ax.set_ylabel(f"regret at T = {T_max:,} (played)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "regret_vs_d.png"))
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
    ax.set_xlabel("dimension d")
    ax.set_ylabel(f"rounds to average regret {target:g}\n(hollow triangle: not within T_max)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "rounds_vs_d.png"))
    return paths
