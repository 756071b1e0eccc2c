"""Figures in the paper's style (PROTOCOL 0.3 and 2.9).

Mean over seeds at each sample count, with a band of one population standard
deviation clipped to the per-x min and max over seeds.  A seed that diverged is not
averaged as if it were a number: from its divergence on, the line is the mean of the
seeds still running (drawn dashed, so a mean over fewer seeds is never mistaken for the
whole), an ``x`` on the top edge marks each divergence (at its sample count), and the
legend says "n of N diverged".  Several configs of one method (a sweep) get line styles
of their own and labels saying what differs.  Losses are drawn on a log y axis by
default (so SGD's and Newton's small losses are visible), accuracies on a linear one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .config import ConfigError

# the authors' colours: ars red, reinforce blue, sgd green, n_reinforce black, newton magenta
COLORS = {"ars_v2t": "tab:red", "ars_v2": "salmon", "ars_v1t": "darkred", "ars_v1": "orange",
          "reinforce": "tab:blue", "sgd": "tab:green", "natural_reinforce": "black",
          "newton": "magenta", "ars_v1t_onepoint": "indianred", "exact": "tab:purple",
          "exact_onepoint": "plum"}
LABELS = {"ars_v2t": "ARS V2-t", "ars_v2": "ARS V2", "ars_v1t": "ARS V1-t", "ars_v1": "ARS V1",
          "reinforce": "REINFORCE", "sgd": "SGD", "natural_reinforce": "natural REINFORCE",
          "newton": "Newton", "ars_v1t_onepoint": "ARS V1-t one-point", "exact": "ExAct",
          "exact_onepoint": "ExAct one-point"}
METRIC_LABELS = {"test_loss": "test squared loss", "accuracy": "test accuracy"}


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display), imported on first use: the
    command line and the pool workers start without it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def band_stats(wide: np.ndarray) -> dict[str, np.ndarray]:
    """Per-x mean, std (ddof 0), and the clipped band of PROTOCOL 0.3 over seed rows."""
    mean = wide.mean(axis=0)
    std = wide.std(axis=0)
    lo = np.maximum(wide.min(axis=0), mean - std)
    hi = np.minimum(wide.max(axis=0), mean + std)
    return {"mean": mean, "std": std, "lo": lo, "hi": hi}


YSCALES = ("log", "linear")
FIGURE_FORMATS = (".png", ".pdf", ".svg")
_STYLES = ("-", "--", "-.", ":")


def survivor_stats(vals: np.ndarray) -> dict[str, np.ndarray]:
    """``band_stats`` over the seeds still finite at each x (rows: seeds), and their count."""
    ok = np.isfinite(vals)
    n = ok.sum(axis=0)
    safe = np.where(ok, vals, 0.0)
    mean = np.where(n > 0, safe.sum(axis=0) / np.maximum(n, 1), np.nan)
    std = np.sqrt(np.where(n > 0, (np.where(ok, vals - mean, 0.0) ** 2).sum(axis=0)
                           / np.maximum(n, 1), np.nan))
    lo = np.maximum(np.where(ok, vals, np.inf).min(axis=0), mean - std)
    hi = np.minimum(np.where(ok, vals, -np.inf).max(axis=0), mean + std)
    return {"mean": mean, "std": std, "lo": lo, "hi": hi, "n": n}


def plot_curves(df: pd.DataFrame, path: str | Path, title: str = "", xscale: str = "log",
                ylim: tuple[float, float] | None = None, yscale: str | None = None) -> Path:
    """One panel: every (method, config) in ``df`` (one experiment and protocol).

    ``yscale`` None: log for losses, linear for accuracies."""
    fig, ax = pyplot().subplots(figsize=(6.4, 4.6), dpi=110)
    groups = list(df.groupby(["method", "config_hash"], sort=False))
    settings = [c for c in df.columns if c.startswith(("hp.", "protocol.", "run."))]
    metric = df["metric"].iloc[0] if len(df) else ""
    higher = metric == "accuracy"
    yscale = yscale or ("linear" if higher else "log")
    marks = []  # (x, color) of each divergence, drawn at the top edge
    starts, lows = [], []
    seen: dict[str, int] = {}
    for (method, _), g in groups:
        wide = g.pivot_table(index="seed", columns="samples", values="value", dropna=False)
        x = wide.columns.to_numpy(dtype=float)
        vals = wide.to_numpy(dtype=float)
        n_seeds = vals.shape[0]
        bad = ~np.isfinite(vals)
        k = seen[method] = seen.get(method, -1) + 1  # this method's k-th config
        color = COLORS.get(method, None)
        style = _STYLES[k % len(_STYLES)]
        label = LABELS.get(method, method) + _what_differs(df[df["method"] == method], g,
                                                           settings)
        n_div = int(bad.any(axis=1).sum())
        if n_div:
            label += f" ({n_div} of {n_seeds} diverged" + (
                "; dashed: mean of the rest)" if n_div < n_seeds else ")")
        st = survivor_stats(vals)
        whole = st["n"] == n_seeds  # every seed still running
        pos = x > 0 if xscale == "log" else np.ones_like(x, dtype=bool)
        show = pos & (st["n"] > 0)
        if show.any():
            first = int(np.argmax(show))
            starts.append(st["hi"][first])
            lows.append(np.nanmin(np.where(show & (st["lo"] > 0), st["lo"], np.nan))
                        if (show & (st["lo"] > 0)).any() else np.nan)
            full = show & whole
            part = show & ~whole
            if part.any() and full.any():  # join the survivors' line to the last full point
                part[int(np.flatnonzero(full)[-1])] = True
            ax.plot(np.where(full, x, np.nan), np.where(full, st["mean"], np.nan), color=color,
                    label=label, lw=1.8, ls=style)
            if part.any():
                ax.plot(np.where(part, x, np.nan), np.where(part, st["mean"], np.nan),
                        color=color, lw=1.2, ls="--" if style == "-" else style, alpha=0.8,
                        label=None if full.any() else label)
            ax.fill_between(x[show], st["lo"][show], st["hi"][show], color=color,
                            alpha=0.2 if k == 0 else 0.1, lw=0)
        else:
            ax.plot([], [], color=color, label=label, ls=style)
        for row in vals:
            rb = ~np.isfinite(row)
            if rb.any():
                marks.append((x[int(np.argmax(rb))], color))
    _y_axis(ax, yscale, ylim, starts, lows, higher)
    top = ax.get_ylim()[1]
    for xm, color in marks:
        ax.plot([xm], [top], marker="x", color=color, ms=9, mew=2, clip_on=False)
    ax.set_xscale(xscale)
    ax.set_xlabel("samples")
    ax.set_ylabel(METRIC_LABELS.get(metric, metric))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    pyplot().close(fig)
    return path


def _y_axis(ax, yscale: str, ylim, starts: list, lows: list, higher: bool) -> None:
    """The y axis of a curves panel: a loss plot keeps to the learning curves (not a
    diverging one); a log axis shows plain numbers (0.3, 20), 2s and 5s on short ranges."""
    ax.set_yscale(yscale)
    if ylim is None and starts and not higher:
        top = 1.25 * max(v for v in starts if np.isfinite(v)) if any(
            np.isfinite(v) for v in starts) else None
        finite_lows = [v for v in lows if np.isfinite(v)]
        bottom = 0.0 if yscale == "linear" else (0.5 * min(finite_lows) if finite_lows
                                                 else None)
        if top is not None and (bottom is None or bottom < top):
            ylim = (bottom, top)
    if ylim:
        ax.set_ylim(*ylim)
    if yscale == "log":
        lo_y, hi_y = ax.get_ylim()
        short = lo_y > 0 and hi_y / lo_y < 300
        ticker = pyplot().matplotlib.ticker
        ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(ticker.FuncFormatter(
            lambda v, _: f"{v:g}" if short and f"{v:.0e}"[0] in "25" else ""))


def _what_differs(method_rows: pd.DataFrame, g: pd.DataFrame, settings: list[str]) -> str:
    """`` (step_size=0.1, ...)``: the settings in which this line's config differs from the
    method's other lines in the panel (empty when the method has one line)."""
    if method_rows["config_hash"].nunique() < 2:
        return ""
    parts = []
    for c in settings:
        vals = method_rows[c].astype(str).unique()
        if len(vals) > 1:
            v = g[c].iloc[0]
            parts.append(f"{c.split('.', 1)[1]}=" + (f"{v:g}" if isinstance(v, float) else str(v)))
    return f" ({', '.join(parts)})" if parts else f" [{g['config_hash'].iloc[0][:6]}]"


def check_figure_options(yscale: str | None = None, out: str | Path | None = None) -> None:
    """Bad figure options are refused before any work."""

    if yscale is not None and yscale not in YSCALES:
        raise ConfigError("yscale", yscale, "allowed: " + ", ".join(YSCALES))
    if out is not None and Path(out).suffix.lower() not in FIGURE_FORMATS:
        raise ConfigError("out", str(out), "a figure file ending in "
                          + ", ".join(FIGURE_FORMATS))


def figure_paths(root: Path, names: list[str], out: str | Path | None) -> list[Path]:
    """Where each figure goes: ``root/NAME.png``, or ``out`` (its suffix picks PNG, PDF or
    SVG) when there is one figure, ``OUT-STEM-NAME.SUFFIX`` beside it when there are more."""
    if out is None:
        return [root / f"{n}.png" for n in names]
    out = Path(out)
    if len(names) == 1:
        return [out]
    return [out.with_name(f"{out.stem}-{n}{out.suffix}") for n in names]


# ---------------------------------------------------------------------------------------
# LQG (PROTOCOL 5A.6): samples to within 5% of J* against the horizon


def plot_lqr_samples(agg: pd.DataFrame, path: str | Path, title: str = "",
                     budget: int | None = None) -> Path:
    """Mean +- standard error of the samples to threshold against H, log y.

    Where some runs did not reach the threshold they enter at the budget, so the mean
    is a lower bound: such points are hollow and the legend counts the censored runs."""
    fig, ax = pyplot().subplots(figsize=(6.4, 4.6), dpi=110)
    for method, g in agg.groupby("method", sort=False):
        g = g.sort_values("horizon")
        color = COLORS.get(method)
        n_cens = int(g["n_censored"].sum() + g["n_diverged"].sum())
        n_runs = int(g["n"].sum())
        label = LABELS.get(method, method)
        if n_cens:
            label += f" ({n_cens}/{n_runs} runs not reached)"
        h, m, se = (g[c].to_numpy(float) for c in ("horizon", "mean", "se"))
        ax.plot(h, m, color=color, lw=1.6, label=label)
        ax.fill_between(h, np.maximum(m - se, 1), m + se, color=color, alpha=0.2, lw=0)
        full = ~g["mean_is_lower_bound"].to_numpy(bool)
        ax.scatter(h[full], m[full], color=color, s=22, zorder=3)
        ax.scatter(h[~full], m[~full], facecolors="white", edgecolors=color, s=30, zorder=3)
    if budget:
        ax.axhline(budget, color="gray", ls=":", lw=1)
        ax.text(ax.get_xlim()[0], budget, " budget", va="bottom", fontsize=7, color="gray")
    ax.set_yscale("log")
    finish(fig, ax, "horizon H", "samples to within 5% of J* (env steps)", title)
    return _save(fig, path)


def plot_lqr_costs(curves: pd.DataFrame, path: str | Path, title: str = "",
                   threshold: float = 0.05) -> Path:
    """(J(K) - J*) / J* before every update against samples for one H; one thin line per
    seed (each ends where it reached the threshold, ran out of budget or diverged)."""
    fig, ax = pyplot().subplots(figsize=(6.4, 4.6), dpi=110)
    for method, g in curves.groupby("method", sort=False):
        color = COLORS.get(method)
        first = True
        for _, r in g.groupby("seed"):
            gap = (r["value"].to_numpy(float) - r["optimal_cost"].to_numpy(float)) \
                / r["optimal_cost"].to_numpy(float)
            x = r["samples"].to_numpy(float)
            ok = np.isfinite(gap) & (gap > 0)
            ax.plot(x[ok], gap[ok], color=color, lw=0.9, alpha=0.7,
                    label=LABELS.get(method, method) if first else None)
            first = False
    ax.axhline(threshold, color="gray", ls="--", lw=1)
    step = curves.loc[curves["samples"] > 0, "samples"]
    ax.set_xscale("symlog", linthresh=float(step.min()) if len(step) else 1.0)
    ax.set_xlim(left=0)  # sample counts are never negative
    ax.set_yscale("log")
    finish(fig, ax, "samples (env steps; symlog: K0 is at 0)", "(J(K) - J*) / J*", title, 8)
    return _save(fig, path)


def finish(fig, ax, xlabel: str, ylabel: str, title: str = "", legend: int = 7) -> None:
    """Labels, a log-scale grid, the legend and a tight layout."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=legend)
    fig.tight_layout()


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    pyplot().close(fig)
    return path


