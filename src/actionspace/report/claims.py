"""The report's claim rules: each claim of the paper (and of its appendix's theory) set
beside ours with its interval, judged holds / fails / undetermined (``actionspace.claims``
holds the verdict primitives)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from .. import claims
from ..config import load_preset
from ..plots import LABELS
from ..stats import diff_ci


def _per_seed_at(df: pd.DataFrame, samples: float):
    """Each seed's curve value at ``samples`` (linear interpolation; NaN where the curve
    is not finite there), or None if the curves stop before ``samples``."""
    wide = df.pivot_table(index="seed", columns="samples", values="value", dropna=False)
    x = wide.columns.to_numpy(dtype=float)
    if samples > x.max():
        return None
    return np.array([np.interp(samples, x, row) for row in wide.to_numpy(dtype=float)])


def mean_at(df: pd.DataFrame, samples: float) -> tuple[float, float, int]:
    """Mean and std over seeds of the curve value at ``samples`` (linear interpolation)."""
    vals = _per_seed_at(df, samples)
    if vals is None:
        return math.nan, math.nan, 0
    if not np.all(np.isfinite(vals)):
        return math.nan, math.nan, int(np.sum(np.isfinite(vals)))
    return float(vals.mean()), float(vals.std()), len(vals)


def ordering_check(df: pd.DataFrame, samples: float, order: list[str]) -> str:
    """'holds' if the mean metrics at ``samples`` are increasing in ``order``."""
    means = []
    for m in order:
        g = df[df.method == m]
        if g.empty:
            return f"not run ({m} missing)"
        means.append(mean_at(g, samples)[0])
    if not all(math.isfinite(v) for v in means):
        return "undetermined (budget too small or a run diverged)"
    text = " < ".join(f"{LABELS.get(m, m)} {v:.3g}" for m, v in zip(order, means))
    ok = all(a < b for a, b in zip(means, means[1:]))
    return ("holds: " if ok else "does not hold: ") + text


def lqr_checks(agg: pd.DataFrame, ars: str = "ars_v1t", rf: str = "reinforce") -> list[str]:
    """The paper's LQG claims (section III-C), each computed from the aggregate table."""
    out = []
    a = agg[agg.method == ars].set_index("horizon")
    r = agg[agg.method == rf].set_index("horizon")
    hs = sorted(set(a.index) & set(r.index))
    if not hs:
        return ["LQG checks: not run (ARS V1-t or REINFORCE missing)"]
    small = [h for h in hs if h <= 40]
    if small:
        ok = all(r.loc[h, "mean"] < a.loc[h, "mean"] for h in small)
        okm = all(_lt(r.loc[h, "median"], a.loc[h, "median"]) for h in small)
        out.append(f"REINFORCE needs fewer samples than ARS V1-t for every H <= 40 (mean, "
                   f"censored at the budget): {'holds' if ok else 'does not hold'}; by "
                   f"median: {'holds' if okm else 'does not hold'} ("
                   + "; ".join(f"H = {h}: {r.loc[h, 'mean']:,.0f} vs {a.loc[h, 'mean']:,.0f}"
                               for h in small) + ")")
    hi = hs[-1]
    out.append("Spread across seeds (standard error, unreached runs at the budget) by H = "
               + " / ".join(str(h) for h in hs) + ": REINFORCE "
               + " / ".join(f"{r.loc[h, 'se']:,.0f}" for h in hs) + "; ARS V1-t "
               + " / ".join(f"{a.loc[h, 'se']:,.0f}" for h in hs)
               + f"; runs not reaching 5% over all H: REINFORCE "
               f"{int(r['n'].sum() - r['n_reached'].sum())} of {int(r['n'].sum())}, ARS V1-t "
               f"{int(a['n'].sum() - a['n_reached'].sum())} of {int(a['n'].sum())}")
    ahead = a.loc[hi, "mean"] < r.loc[hi, "mean"]
    hit = r.loc[hi, "n_reached"] < r.loc[hi, "n"]
    out.append(f"At H = {hi}, ARS V1-t ahead of REINFORCE or REINFORCE failing in some run: "
               f"{'holds' if (ahead or hit) else 'does not hold'} (ARS "
               f"{a.loc[hi, 'mean']:,.0f}, REINFORCE {r.loc[hi, 'mean']:,.0f}, REINFORCE "
               f"reached {int(r.loc[hi, 'n_reached'])}/{int(r.loc[hi, 'n'])})")
    for m in agg.method.unique():
        if m in (ars, rf):
            continue
        g = agg[agg.method == m].set_index("horizon")
        out.append(f"{LABELS.get(m, m)} reaches 5% in "
                   + ", ".join(f"{int(g.loc[h, 'n_reached'])}/{int(g.loc[h, 'n'])} at H = {h}"
                               for h in g.index))
    return out


def _lt(x: float, y: float) -> bool:
    """x < y where NaN (a median unknown because of censoring) is +infinity."""
    x = math.inf if math.isnan(x) else x
    y = math.inf if math.isnan(y) else y
    return x < y


def values_at(df: pd.DataFrame, method: str, x: float):
    """Per-seed values of ``method``'s curve at ``x`` samples (linear interpolation):
    (finite values, runs without a finite value there), or None if not run that far."""
    g = df[df.method == method]
    vals = None if g.empty else _per_seed_at(g, x)
    if vals is None:
        return None
    ok = np.isfinite(vals)
    return vals[ok], int((~ok).sum())


def _published_at(pub: dict, methods, x: float) -> str:
    xs = np.asarray(pub["samples"], dtype=float)
    parts = []
    for m in methods:
        if m not in pub:
            continue
        ys = np.asarray(pub[m], dtype=float)
        ok = np.isfinite(ys)
        if not ok.any() or x < xs[ok].min() or x > xs[ok].max():
            parts.append(f"{LABELS.get(m, m)} –")
            continue
        v = float(np.interp(x, xs[ok], ys[ok]))
        parts.append(f"{LABELS.get(m, m)} {'' if x in xs[ok] else '≈'}{v:.3g}")
    return ", ".join(parts) + f" (at {x:,.0f}; {pub['source']})"


def _order_claim(df, methods, x, higher: bool):
    """methods listed best first; the claim: each beats the next at ``x`` samples."""
    groups = []
    for m in (methods[::-1] if higher else methods):  # smallest value first
        got = values_at(df, m, x)
        if got is None:
            return None
        groups.append((LABELS.get(m, m), got[0], got[1]))
    # a diverged run's loss is high, its accuracy low: what its absence can hide
    return claims.order(groups, incomplete_is="low" if higher else "high")


def linreg_claims(df: pd.DataFrame, protocol: str) -> list[dict]:
    pub = load_preset("published")["linreg"]
    rows = []
    g = df[(df.protocol == protocol) & (df.dim == 100)]
    if not g.empty:
        x = min(30_000.0, float(g.samples.max()))
        v = _order_claim(g, ["sgd", "reinforce", "ars_v2t"], x, higher=False)
        if v is not None:
            rows.append(claims.row("d = 100: SGD < REINFORCE < ARS V2-t in test loss",
                                   "linreg", protocol,
                                   _published_at(pub["d100"], ["ars_v2t", "reinforce", "sgd"], x),
                                   f"loss difference of the closest pair at {x:,.0f}", v))
    g = df[(df.protocol == protocol) & (df.dim == 1000)]
    if not g.empty:
        x = min(100_000.0, float(g.samples.max()))
        rf, ars = values_at(g, "reinforce", x), values_at(g, "ars_v2t", x)
        if rf is not None and ars is not None:
            v = claims.less(rf[0], ars[0], rf[1], ars[1], what=("REINFORCE", "ARS V2-t"))
            rows.append(claims.row("d = 1000: REINFORCE < ARS V2-t in test loss", "linreg",
                                   protocol,
                                   _published_at(pub["d1000"], ["ars_v2t", "reinforce"], x),
                                   f"ARS - REINFORCE loss at {x:,.0f}", v))
    dims = sorted(int(d) for d in df[df.protocol == protocol].dim.unique())
    if len(dims) >= 2:
        lo_d, hi_d = dims[0], dims[-1]
        x = min(100_000.0, *(float(df[(df.protocol == protocol) & (df.dim == d)].samples.max())
                             for d in (lo_d, hi_d)))
        ratios = {}
        for d in (lo_d, hi_d):
            g = df[(df.protocol == protocol) & (df.dim == d)]
            end, start = values_at(g, "ars_v2t", x), values_at(g, "ars_v2t", 0)
            if end is None or start is None or len(end[0]) != len(start[0]):
                break
            ratios[d] = (end[0] / start[0], end[1])
        if len(ratios) == 2:
            v = claims.less(ratios[lo_d][0], ratios[hi_d][0], ratios[lo_d][1],
                            ratios[hi_d][1], what=(f"d = {lo_d}", f"d = {hi_d}"))
            pl, ph = pub.get(f"d{lo_d}"), pub.get(f"d{hi_d}")
            paper = "ARS loses most of its progress as d grows"
            if pl and ph:
                paper += (f" (loss at 1e5 / at the first point: d = {lo_d} "
                          f"{pl['ars_v2t'][-2] / pl['ars_v2t'][0]:.2g}, d = {hi_d} "
                          f"{ph['ars_v2t'][3] / ph['ars_v2t'][0]:.2g}; read off the PNGs)")
            rows.append(claims.row(f"ARS V2-t's final / initial loss grows from d = {lo_d} to "
                                   f"d = {hi_d}", "linreg", protocol, paper,
                                   f"difference of the ratio at {x:,.0f}", v))
    return rows


def why_fails(v: claims.Verdict, reason: str) -> claims.Verdict:
    """A failing verdict carries the reason we know for it (or says there is none)."""
    if v.verdict != "fails":
        return v
    why = f"why: {reason}"
    return dataclasses.replace(v, note=f"{why}; {v.note}" if v.note else why)


def mnist_claims(df: pd.DataFrame, protocol: str, builtin: bool = True) -> list[dict]:
    g = df[df.protocol == protocol]
    if g.empty:
        return []
    pub = load_preset("published")["mnist"]
    x = float(g.samples.max())
    v = _order_claim(g, ["sgd", "reinforce", "ars_v2t"], x, higher=True)
    if v is None:
        return []
    n = g.seed.nunique()
    v = why_fails(v, (
        "the built-in subset has 4,000 training images, a fifteenth of MNIST's, and SGD "
        "plateaus lower on it (the published 0.977 is on 60,000), while REINFORCE's bandit "
        f"feedback is less hurt; with {n} seed(s) this may also be the seeds: rerun on full "
        "MNIST with 10 seeds (`actionspace run mnist --mnist-dir DIR --seeds 10`) to decide")
        if builtin else f"not explained ({n} seed(s) on {g.experiment.iloc[0]} data)")
    return [claims.row("SGD > REINFORCE > ARS V2-t in test accuracy", "mnist", protocol,
                       _published_at(pub, ["sgd", "reinforce", "ars_v2t"], x),
                       f"accuracy difference of the closest pair at {x:,.0f}", v)]


def lqr_claims(summary: pd.DataFrame, protocol: str) -> list[dict]:
    s = summary[summary.protocol == protocol]
    if s.empty or not {"ars_v1t", "reinforce"} <= set(s.method):
        return []

    def group(m, h):
        g = s[(s.method == m) & (s.horizon == h)]
        return samples_or_budget(g), int((g.status != "reached").sum())

    rows = []
    hs = sorted(s.horizon.unique())
    for h in [h for h in hs if h <= 40]:
        (r, rc), (a, ac) = group("reinforce", h), group("ars_v1t", h)
        rows.append(claims.row(f"H = {h}: REINFORCE needs fewer samples than ARS V1-t", "lqr",
                               protocol, "REINFORCE consistently better for H <= 40 (no "
                               "numbers published)", "ARS - REINFORCE mean samples to 5%",
                               claims.less(r, a, rc, ac, what=("REINFORCE", "ARS V1-t"))))
    hi = hs[-1]
    if hi > 40:
        (r, rc), (a, ac) = group("reinforce", hi), group("ars_v1t", hi)
        v = claims.less(a, r, ac, rc, what=("ARS V1-t", "REINFORCE"))
        ref = load_preset("published")["lqr"]["authors_scripts"]
        v = why_fails(v, (
            f"the authors' own scripts, run unmodified on their 10 seeds, give ARS V1-t mean "
            f"{ref['h160_ars_mean']:,} (median {ref['h160_ars_median']:,}) and REINFORCE "
            f"mean {ref['h160_reinforce_mean']:,} (median {ref['h160_reinforce_median']:,}; "
            f"{ref['h160_reinforce_censored']} seed censored at "
            f"{ref['h160_reinforce_censored_at']:,} samples): the published reversal at "
            "H = 160 rests on that one censored seed, and by median REINFORCE is ahead in "
            "their code as in ours") if hi == 160 else "not explained")
        rows.append(claims.row(f"H = {hi}: ARS V1-t needs fewer samples than REINFORCE", "lqr",
                               protocol, "REINFORCE needs more samples than ARS only at H = "
                               "160", "REINFORCE - ARS mean samples to 5%", v))
    if len(hs) >= 2:
        (r0, _), (r1, rc1) = group("reinforce", hs[0]), group("reinforce", hs[-1])
        est, lo, up = diff_ci(r0, r1, stat=np.std)
        verdict = "holds" if lo > 0 else ("fails" if up < 0 else "undetermined")
        note = "" if verdict != "undetermined" else "the 95% interval includes 0"
        if rc1:
            note = (note + "; " if note else "") + (f"{rc1} run(s) at H = {hs[-1]} censored at "
                                                    "the budget (caps the spread)")
        rows.append(claims.row(f"REINFORCE's spread across seeds grows from H = {hs[0]} to "
                               f"H = {hs[-1]}", "lqr", protocol, "REINFORCE's variance grows "
                               "with H; ARS is stable", "std of samples to 5%, difference",
                               claims.Verdict(est, lo, up, verdict, note)))
    return rows


def theory_claims(regret: pd.DataFrame | None, norms: pd.DataFrame | None,
                  dims: pd.DataFrame | None) -> list[dict]:
    """The appendix's claims, from the regret, estimator-norms and linreg-dims tables."""
    rows = []
    if regret is not None and not regret.empty:
        rows += _regret_claims(regret)
    if norms is not None and not norms.empty:
        rows += _norms_claims(norms)
    if dims is not None and {"reinforce", "ars_v2t"} <= set(dims.method):
        rows.append(_dims_claim(dims))
    return rows


_LEARNERS = {"ogd": "OGD", "bgd": "BGD (parameter space)",
             "rsas": "random search in action space"}


def _regret_claims(regret: pd.DataFrame) -> list[dict]:
    rows, names = [], _LEARNERS
    r = regret[regret.metric == "regret_played"]
    vs_t = r[r.fit == "regret vs T"]
    if not vs_t.empty:
        dmax = vs_t.dim.astype(int).max()
        for m in ("bgd", "rsas"):
            g = vs_t[(vs_t.dim.astype(int) == dmax) & (vs_t.method == m)]
            if g.empty:
                continue
            x = g.iloc[0]
            v = why_fails(claims.at_most(x.measured, x.lo, x.hi, x.theory, 0.05),
                          "over these T the theorem's step size is so small that the "
                          "learner barely leaves w = 0, so its regret still grows almost "
                          "linearly; an O(T^0.75) bound describes large T, and the bound "
                          "itself, constants included, holds at every T (the 'below the "
                          "theorem's bound' row)")
            rows.append(claims.row(f"{names[m]}: regret grows at most as T^{x.theory:g} "
                                   f"(d = {dmax})", "theory", "–",
                                   f"O(T^{x.theory:g}) (appendix)",
                                   "exponent of regret in T", v))
    at_t = r[r.fit == "regret at T_max vs d"].set_index("method")
    if "rsas" in at_t.index:
        x = at_t.loc["rsas"]
        rows.append(claims.row(f"{names['rsas']}: regret at T = {int(x['at'][4:]):,} does "
                               "not grow with d", "theory", "–", "O(T^3/4), free of d",
                               "exponent of regret in d",
                               claims.near(x.measured, x.lo, x.hi, 0.0, 0.05)))
    if "bgd" in at_t.index:
        x = at_t.loc["bgd"]
        v = claims.Verdict(x.measured, x.lo, x.hi, "holds" if x.lo > 0 else (
            "fails" if x.hi < 0 else "undetermined"))
        rows.append(claims.row(f"{names['bgd']}: regret at T = {int(x['at'][4:]):,} grows "
                               "with d",
                               "theory", "–", "O(d^1/2 T^3/4)",
                               "exponent of regret in d", v))
    rounds = r[r.fit == "rounds to average regret vs d"].set_index("method")
    for m, target in (("bgd", None), ("rsas", 0.0)):
        if m not in rounds.index:
            continue
        x = rounds.loc[m]
        v = claims.at_most(x.measured, x.lo, x.hi, x.theory, 0.05) if target is None \
            else claims.near(x.measured, x.lo, x.hi, target, 0.05)
        rows.append(claims.row(f"{names[m]}: rounds to the regret target grow as "
                               + (f"at most d^{x.theory:g}" if target is None else
                                  "d^0"), "theory", "–",
                               "O(d^2 / eps^4)" if m == "bgd" else "O(1 / eps^4)",
                               "exponent of rounds in d", v))
    for m, g in regret.groupby("method"):
        worst = float(g.max_regret_over_bound.max())
        v = claims.Verdict(worst, math.nan, math.nan,
                           "holds" if worst <= 1 else "fails")
        rows.append(claims.row(f"{names.get(m, m)}: regret below the theorem's bound at "
                               "every T and d", "theory", "–", "the bound, constants "
                               "included", "max regret / bound", v))
    return rows


def _norms_claims(norms: pd.DataFrame) -> list[dict]:
    rows = []
    for x in norms[(norms.dim.astype(str) == "all") & (norms.rho == 1.0)].itertuples():
        rows.append(claims.row("The estimators' errors cross at H m = d (rho = 1)",
                               "theory", "–", "crossover H* = d / m (appendix B)",
                               "slope of log H* on log d",
                               claims.near(x.slope_log_Hstar_vs_log_d, math.nan, math.nan,
                                           1.0, 0.15)))
    return rows


def _dims_claim(dims: pd.DataFrame) -> dict:
    rf = dims[dims.method == "reinforce"].iloc[0]
    ars = dims[dims.method == "ars_v2t"].iloc[0]
    lb = ars.slope_lower_bound_past_censoring
    if math.isfinite(lb) and lb > rf.hi:
        v = claims.Verdict(lb - rf.slope_vs_d, math.nan, math.nan, "holds",
                           f"ARS censored past d = {ars.dims_fitted.split(',')[-1]}: its "
                           f"growth there is at least d^{lb:.2f}; REINFORCE d^"
                           f"{rf.slope_vs_d:.2f} [{rf.lo:.2f}, {rf.hi:.2f}]")
    elif rf.hi < ars.lo:
        v = claims.Verdict(ars.slope_vs_d - rf.slope_vs_d, math.nan, math.nan, "holds")
    elif rf.lo > ars.hi:
        v = claims.Verdict(ars.slope_vs_d - rf.slope_vs_d, math.nan, math.nan, "fails",
                           f"ARS d^{ars.slope_vs_d:.2f} [{ars.lo:.2f}, {ars.hi:.2f}], "
                           f"REINFORCE d^{rf.slope_vs_d:.2f} [{rf.lo:.2f}, {rf.hi:.2f}]")
    else:
        v = claims.Verdict(ars.slope_vs_d - rf.slope_vs_d, math.nan, math.nan,
                           "undetermined", "the slopes' 95% intervals overlap")
    return claims.row("Samples to 10% grow faster with d for ARS V2-t than for REINFORCE",
                      "theory", "corrected", "the paper's thesis (section III-B)",
                      "ARS - REINFORCE slope of log samples on log d", v)


def _finals(df: pd.DataFrame, method: str, chash: str) -> dict[int, float]:
    """{seed: the last value of its curve (NaN if it diverged)} for one config."""
    g = df[(df.method == method) & (df.config_hash == chash)]
    last = g.sort_values("samples").groupby("seed").value.last()
    return {int(s): float(v) for s, v in last.items()}


def samples_or_budget(g: pd.DataFrame) -> np.ndarray:
    """LQG samples to the threshold per run, a run that did not reach it at the budget
    (a lower bound on its true count)."""
    return np.where(g.status == "reached", g.samples_to_threshold, g.budget).astype(float)


def _lqr_finals(summary: pd.DataFrame, method: str, chash: str) -> dict[int, float]:
    g = summary[(summary.method == method) & (summary.config_hash == chash)]
    return {int(s): float(v) for s, v in zip(g.seed, samples_or_budget(g))}


def _complete(vals: dict, seeds) -> dict | None:
    """``vals`` ({method: {seed: value}}) if it holds every seed of every method, else None:
    runs with the same config hash and seed are the same runs (the hash covers the
    package version and code fingerprint, method, its settings, the protocol and the
    sizes)."""
    want = set(int(s) for s in seeds)
    return vals if all(set(v) >= want for v in vals.values()) else None
