"""The published-number checks: our curves at the sample counts the authors' figures give
numbers for (``presets/published.toml``, read off their PNGs), and the gaps explained."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..stats import mean_spread
from .claims import _per_seed_at

# reading error of the numbers in presets/published.toml (PROTOCOL section 7)
READ_TOLERANCE = {"linreg": 0.3, "mnist": 0.01}


# seeds behind each published mean (PROTOCOL 0.2)
PUBLISHED_SEEDS = 10

# an evaluation this close to a published sample count (relative) stands for it
GRID_TOLERANCE = 0.02


def read_at(g: pd.DataFrame, x: float, tol: float = 0.0) -> tuple[np.ndarray | None, str]:
    """Each seed's value at sample count ``x``, read from the run's own evaluations:
    at an evaluation within ``GRID_TOLERANCE`` of ``x``, or interpolated between the two
    around it where the mean curve changes between them by no more than its seeds'
    spread (std) there or ``tol`` (the reading error: an interpolation is off by less
    than the change).  Where it changes more, a straight line across the step is a
    guess, not a measurement: (None, why it is not measured)."""
    xs = np.sort(g["samples"].unique().astype(float))
    close = xs[np.abs(xs - x) <= GRID_TOLERANCE * x]
    if close.size:
        return _per_seed_at(g, float(close[np.argmin(np.abs(close - x))])), ""
    below, above = xs[xs < x], xs[xs > x]
    if not below.size or not above.size:
        return None, f"not measured: no evaluation around {x:,.0f} samples"
    a, b = float(below[-1]), float(above[0])
    va, vb = _per_seed_at(g, a), _per_seed_at(g, b)
    va, vb = va[np.isfinite(va)], vb[np.isfinite(vb)]
    if not va.size or not vb.size:  # every seed had diverged at a or at b: no curve to
        return _per_seed_at(g, x), ""  # read across; the values at x say diverged
    change = abs(float(np.mean(vb)) - float(np.mean(va)))
    spread = max(float(np.std(va, ddof=1)), float(np.std(vb, ddof=1))) \
        if min(va.size, vb.size) > 1 else 0.0
    if change <= max(spread, tol):
        return _per_seed_at(g, x), ""
    return None, (f"not measured: the run evaluates at {a:,.0f} and {b:,.0f} samples, "
                  f"where its mean changes by {change:.3g}, more than its seeds' spread "
                  f"({spread:.3g}) and the reading error ({tol:g}); evaluate at {x:,.0f} "
                  "to compare")


# known reasons a published curve is not what a faithful run gives (PROTOCOL sections 2,
# 7 and 9); a row off the published number without one is flagged "unexplained"
KNOWN_GAPS = {
    ("linreg", 1000, "sgd"): "the code's SGD learning rate (0.1) diverges at d = 1000; "
                             "the published curve matches 0.01 (PROTOCOL 2.9)",
    ("linreg", None, "reinforce"): "the PNGs predate the final REINFORCE learning rates "
                                   "(then 0.01; PROTOCOL D16)",
    ("linreg", None, "natural_reinforce"): "the PNGs predate natural REINFORCE's decaying "
                                           "step (then a constant KL radius 0.01; D16)",
    ("mnist", None, None): "the built-in data are 4,000 training / 1,000 test images, "
                           "not 60,000 / 10,000, and this run has fewer seeds",
}


def published_rows(df: pd.DataFrame, pub: dict, experiment: str, dim: int | None,
                   builtin: bool = True) -> list:
    """Ours beside each published number at the same sample count.  A published number
    is a mean over the authors' PUBLISHED_SEEDS seeds of per-seed values that can be
    heavy-tailed (a few seeds far above the rest), so it is judged against the spread of
    such means: near = inside the central 95% of PUBLISHED_SEEDS-seed means resampled
    from our seeds (``stats.mean_spread``, which resamples our seeds first, so our own
    sampling error counts too), widened by the reading error of the PNGs.  ``builtin``
    (MNIST): the runs used the built-in subset, a known reason for a gap.  Ours is read
    off the run's evaluations (``read_at``): a published point the grid does not reach
    honestly is "not measured", with the reason."""

    tol = READ_TOLERANCE[experiment]
    budget = float(df["samples"].max())
    rows = []
    for m in [k for k in pub if isinstance(pub[k], list) and k != "samples"]:
        g = df[df.method == m]
        if g.empty:
            continue
        for x, v in zip(pub["samples"], pub[m]):
            if x > budget or not math.isfinite(v):
                continue
            vals, unmeasured = read_at(g, x, tol)
            ok = vals[np.isfinite(vals)] if vals is not None else np.array([])
            mean = float(ok.mean()) if len(ok) else math.nan
            se = float(ok.std(ddof=1) / math.sqrt(len(ok))) if len(ok) > 1 else math.nan
            lo, hi = mean_spread(ok, PUBLISHED_SEEDS)
            near = math.isfinite(mean) and lo - tol <= v <= hi + tol
            keys = [(experiment, dim, m), (experiment, None, m)] + (
                [(experiment, None, None)] if builtin else [])
            reason = next((KNOWN_GAPS[k] for k in keys if k in KNOWN_GAPS), "")
            rows.append({"experiment": experiment, "dim": dim, "method": m, "samples": x,
                         "published": v, "ours": mean, "se": se, "n": len(ok),
                         "spread_lo": lo, "spread_hi": hi,
                         "diverged": 0 if vals is None else int(np.sum(~np.isfinite(vals))),
                         "near": unmeasured or ("yes" if near else
                                                ("no: " + (reason or "unexplained")))})
    return rows
