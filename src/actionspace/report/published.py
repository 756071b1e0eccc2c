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
    (MNIST): the runs used the built-in subset, a known reason for a gap."""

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
            vals = _per_seed_at(g, x)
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
                         "near": "yes" if near else ("no: " + (reason or "unexplained"))})
    return rows
