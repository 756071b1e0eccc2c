"""Exponent fits with bootstrap intervals over seeds, and threshold crossings."""

from __future__ import annotations

import math

import numpy as np


def slope(x, y) -> float:
    """Least-squares slope of log y on log x (points with y > 0)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def _slopes(x, ys) -> np.ndarray:
    """``slope(x, y)`` for every row y of ``ys``, in closed form where a row is all
    positive and finite (the usual case), by ``slope`` otherwise."""
    x, ys = np.asarray(x, float), np.asarray(ys, float)
    if not np.all(x > 0) or len(x) < 2:
        return np.array([slope(x, y) for y in ys])
    lx = np.log(x) - np.log(x).mean()
    clean = np.all((ys > 0) & np.isfinite(ys), axis=1)
    out = np.empty(len(ys))
    ly = np.log(np.where(clean[:, None], ys, 1.0))
    out[clean] = ((ly - ly.mean(axis=1, keepdims=True)) @ lx / (lx @ lx))[clean]
    out[~clean] = [slope(x, y) for y in ys[~clean]]
    return out


def bootstrap_slope(x, values, n_boot: int = 1000, seed: int = 0, stat=None):
    """Slope of log(mean over seeds) on log x, with a 95% percentile interval from
    resampling the seeds (rows of ``values``, shape (seeds, len(x))) with replacement.

    ``stat(x, mean_curve)`` replaces the slope (e.g. a fit of a derived quantity)."""
    values = np.asarray(values, float)
    f = stat or slope
    point = f(x, values.mean(axis=0))
    r = np.random.default_rng(seed)
    n = values.shape[0]
    # one (n_boot, n) draw is the same stream as n_boot draws of n
    means = values[r.integers(0, n, (n_boot, n))].mean(axis=1)
    boots = _slopes(x, means) if stat is None else np.array([f(x, m) for m in means])
    boots = boots[np.isfinite(boots)]
    if len(boots) == 0 or n < 2:
        return point, math.nan, math.nan
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return point, float(lo), float(hi)


def first_crossing(x, y, level: float) -> float:
    """The first x where y falls to ``level``, log-log interpolated between grid points;
    NaN if y never gets there (censored at the last x)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    below = np.nonzero(y <= level)[0]
    if len(below) == 0:
        return math.nan
    i = below[0]
    if i == 0:
        return float(x[0])
    lx0, lx1, ly0, ly1 = np.log(x[i - 1]), np.log(x[i]), np.log(y[i - 1]), np.log(y[i])
    frac = (np.log(level) - ly0) / (ly1 - ly0)
    return float(np.exp(lx0 + frac * (lx1 - lx0)))
