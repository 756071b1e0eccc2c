"""The claims table: one row per claim of the paper, decided from this run's data.

Each claim is an inequality between groups of runs (methods, dimensions, horizons) or
a measured exponent against the theory's.  Our number is a difference of means (or an
exponent) with a 95% bootstrap interval (:mod:`actionspace.stats`), and the verdict is

- ``holds``: the interval lies on the claimed side of 0 (or of the bound);
- ``fails``: it lies on the other side;
- ``undetermined``: it includes 0, there are too few runs, or the data cannot decide
  because runs did not finish: a run censored at the budget (or diverged) counts at the
  budget, so a group's mean is then a *lower bound* on its true cost.  A claim "X needs
  fewer samples than Y" can be confirmed only if X has no such runs, and refuted only
  if Y has none.  Censored runs are counted and shown, never averaged as if finished.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from .stats import diff_ci

VERDICTS = ("holds", "fails", "undetermined")


@dataclass
class Verdict:
    estimate: float
    lo: float
    hi: float
    verdict: str
    note: str = ""


def less(smaller, larger, incomplete_smaller: int = 0, incomplete_larger: int = 0,
         paired: bool = False, what: tuple[str, str] = ("X", "Y"),
         incomplete_is: str = "high") -> Verdict:
    """Is mean(smaller) < mean(larger)?  Estimate: mean(larger) - mean(smaller).

    ``incomplete_*``: runs of that group that were censored at the budget or diverged.
    ``incomplete_is = "high"`` (a cost: samples, loss): such a run's true value is higher
    than recorded, or unknown and bad; ``"low"`` (a score: accuracy): lower."""
    if incomplete_is == "low":  # mirror: -larger < -smaller with the roles swapped
        v = less(-np.asarray(larger, float), -np.asarray(smaller, float), incomplete_larger,
                 incomplete_smaller, paired, (what[1], what[0]))
        return v
    a, b = np.asarray(smaller, float), np.asarray(larger, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    x, y = what
    if a.size < 2 or b.size < 2:
        return Verdict(math.nan, math.nan, math.nan, "undetermined",
                       f"fewer than 2 finished runs ({x}: {a.size}, {y}: {b.size})")
    est, lo, hi = diff_ci(a, b, paired=paired and a.size == b.size)
    if lo > 0:
        if incomplete_smaller:
            return Verdict(est, lo, hi, "undetermined",
                           f"{x} has {incomplete_smaller} censored or diverged run(s): its "
                           "mean is a lower bound")
        return Verdict(est, lo, hi, "holds",
                       f"{y} has {incomplete_larger} censored or diverged run(s) (a lower "
                       "bound: the margin is larger)" if incomplete_larger else "")
    if hi < 0:
        if incomplete_larger:
            return Verdict(est, lo, hi, "undetermined",
                           f"{y} has {incomplete_larger} censored or diverged run(s): its "
                           "mean is a lower bound")
        return Verdict(est, lo, hi, "fails")
    return Verdict(est, lo, hi, "undetermined", "the 95% interval includes 0")


def order(groups: Sequence[tuple[str, Sequence[float], int]], paired: bool = False,
          incomplete_is: str = "high") -> Verdict:
    """groups[0] < groups[1] < ...: every adjacent pair by :func:`less`.

    Holds if every pair holds, fails if any pair fails; the estimate is the pair with
    the smallest lower bound (the weakest link)."""
    pairs = [(ga[0], gb[0], less(ga[1], gb[1], ga[2], gb[2], paired, (ga[0], gb[0]),
                                 incomplete_is))
             for ga, gb in zip(groups, groups[1:])]
    verdicts = [v.verdict for _, _, v in pairs]
    final = "fails" if "fails" in verdicts else (
        "holds" if all(v == "holds" for v in verdicts) else "undetermined")
    weakest = min(pairs, key=lambda p: -math.inf if math.isnan(p[2].lo) else p[2].lo)[2]
    note = "; ".join(f"{a} < {b}: {_fmt(v)} {v.verdict}" + (f" ({v.note})" if v.note else "")
                     for a, b, v in pairs)
    return Verdict(weakest.estimate, weakest.lo, weakest.hi, final, note)


def at_most(measured: float, lo: float, hi: float, bound: float, tol: float = 0.0) -> Verdict:
    """A measured exponent against the theory's upper bound (with a tolerance)."""
    if not math.isfinite(measured):
        return Verdict(measured, lo, hi, "undetermined", "not measured")
    top = hi if math.isfinite(hi) else measured
    bot = lo if math.isfinite(lo) else measured
    if top <= bound + tol:
        return Verdict(measured, lo, hi, "holds")
    if bot > bound + tol:
        return Verdict(measured, lo, hi, "fails")
    return Verdict(measured, lo, hi, "undetermined", "the 95% interval contains the bound")


def near(measured: float, lo: float, hi: float, target: float, tol: float) -> Verdict:
    """A measured value against a predicted one: within ``tol``."""
    if not math.isfinite(measured):
        return Verdict(measured, lo, hi, "undetermined", "not measured")
    bot = lo if math.isfinite(lo) else measured
    top = hi if math.isfinite(hi) else measured
    if bot >= target - tol and top <= target + tol:
        return Verdict(measured, lo, hi, "holds")
    if top < target - tol or bot > target + tol:
        return Verdict(measured, lo, hi, "fails")
    return Verdict(measured, lo, hi, "undetermined", f"the interval reaches past ±{tol:g}")


def _fmt(v: Verdict) -> str:
    if not math.isfinite(v.estimate):
        return "n/a"
    if math.isfinite(v.lo):
        return f"{v.estimate:.3g} [{v.lo:.3g}, {v.hi:.3g}]"
    return f"{v.estimate:.3g}"


def row(claim: str, experiment: str, protocol: str, paper: str, measure: str,
        v: Verdict) -> dict:
    return {"claim": claim, "experiment": experiment, "protocol": protocol, "paper": paper,
            "measure": measure, **asdict(v)}


def markdown(df: pd.DataFrame) -> str:
    """The claims table as Markdown: our number with its 95% interval, and the verdict."""
    if df.empty:
        return "(no claims: the experiments they need were not run)"
    lines = ["| claim | protocol | paper | ours (95% interval) | verdict | note |",
             "|---|---|---|---|---|---|"]
    for r in df.itertuples():
        ours = _fmt(Verdict(r.estimate, r.lo, r.hi, r.verdict))
        mark = {"holds": "**holds**", "fails": "**fails**"}.get(r.verdict, r.verdict)
        lines.append(f"| {r.claim} | {r.protocol} | {r.paper} | {r.measure}: {ours} | {mark} "
                     f"| {r.note} |")
    counts = df.verdict.value_counts()
    lines += ["", "Verdicts: " + ", ".join(f"{counts.get(v, 0)} {v}" for v in VERDICTS) + "."]
    return "\n".join(lines)
