"""Statistics a reviewer expects: bootstrap intervals, the interquartile mean.

Every interval here is a percentile bootstrap over seeds (runs), 95% unless asked,
from a fixed generator seed so a report is reproducible.  For a difference between two
groups the resampling is *stratified*: each group (a method, a protocol) is resampled
within itself, so each keeps its own number of runs (Agarwal et al. 2021, "Deep RL at
the edge of the statistical precipice"; rliable's stratified bootstrap).  With
``paired=True`` the two groups are the same seeds and are resampled together.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

N_BOOT = 5_000
LEVEL = 0.95


def iqm(x, axis=None):
    """Interquartile mean: the mean of the middle 50% of the values (25% trimmed at each
    end, scipy's ``trim_mean``; rliable's IQM); along ``axis`` if given."""
    from scipy.stats import trim_mean  # scipy on first use: the CLI starts without it

    x = np.asarray(x, dtype=float)
    if axis is not None:
        return trim_mean(x, 0.25, axis=axis)
    return float(trim_mean(x, 0.25)) if x.size else float("nan")


def _along_rows(stat: Callable, v: np.ndarray) -> np.ndarray:
    """``stat`` of every row of ``v`` at once when it takes ``axis`` (mean, median, std,
    iqm), else row by row."""
    try:
        return np.asarray(stat(v, axis=1))
    except TypeError:
        return np.apply_along_axis(stat, 1, v)


def _interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    a = (1 - level) / 2
    lo, hi = np.quantile(samples, [a, 1 - a])
    return float(lo), float(hi)


def bootstrap_ci(x, stat: Callable = np.mean, n_boot: int = N_BOOT, level: float = LEVEL,
                 seed: int = 0) -> tuple[float, float, float]:
    """(statistic, lo, hi) of ``stat`` over the runs ``x``."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    r = np.random.default_rng(seed)
    idx = r.integers(0, x.size, size=(n_boot, x.size))
    return (float(stat(x)),) + _interval(_along_rows(stat, x[idx]), level)


def diff_ci(a, b, stat: Callable = np.mean, paired: bool = False, n_boot: int = N_BOOT,
            level: float = LEVEL, seed: int = 0) -> tuple[float, float, float]:
    """(stat(b) - stat(a), lo, hi): stratified (each group resampled within itself) or,
    with ``paired``, the same resampled seeds for both."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")
    r = np.random.default_rng(seed)
    if paired:
        if a.size != b.size:
            raise ValueError("paired groups must have the same runs")
        idx = r.integers(0, a.size, size=(n_boot, a.size))
        ia = ib = idx
    else:
        ia = r.integers(0, a.size, size=(n_boot, a.size))
        ib = r.integers(0, b.size, size=(n_boot, b.size))

    boot = _along_rows(stat, b[ib]) - _along_rows(stat, a[ia])
    return (float(stat(b) - stat(a)),) + _interval(boot, level)


def summary(x) -> dict:
    """Mean, std (population, as the paper's band), 95% bootstrap interval of the mean,
    IQM and its interval, over the finite runs ``x``."""
    x = np.asarray(x, dtype=float)
    m, lo, hi = bootstrap_ci(x)
    q, qlo, qhi = bootstrap_ci(x, stat=iqm)
    return {"n": int(x.size), "mean": m, "std": float(np.std(x)) if x.size else float("nan"),
            "ci_lo": lo, "ci_hi": hi, "iqm": q, "iqm_lo": qlo, "iqm_hi": qhi}


def mean_spread(x, k: int, n_boot: int = N_BOOT, level: float = LEVEL,
                seed: int = 0) -> tuple[float, float]:
    """The central ``level`` interval of the mean of ``k`` runs drawn from a population
    like ``x``: a two-stage bootstrap that first resamples ``x`` itself (our own runs
    are a sample too) and then draws ``k`` runs from that resample.  Its spread is about
    sqrt(var/k + var/len(x)) for light tails, and it keeps the skew of heavy-tailed runs,
    where a few seeds carry the mean (the normal rule "within 2 sqrt(2) standard
    errors" is symmetric and calls such a mean far)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan"), float("nan")
    r = np.random.default_rng(seed)
    pop = x[r.integers(0, x.size, size=(n_boot, x.size))]
    draws = np.take_along_axis(pop, r.integers(0, x.size, size=(n_boot, k)), axis=1)
    return _interval(draws.mean(axis=1), level)
