"""The claims table's logic, the bootstrap intervals and the IQM, on hand-made data."""

import math

import numpy as np
import pandas as pd
import pytest

from actionspace import claims, effects
from actionspace.report.claims import lqr_claims, mnist_claims, values_at
from actionspace.stats import bootstrap_ci, diff_ci, iqm, summary


def test_bootstrap_interval_of_a_mean_matches_the_normal_theory():
    x = np.random.default_rng(1).normal(3.0, 2.0, size=400)
    m, lo, hi = bootstrap_ci(x)
    se = x.std() / math.sqrt(x.size)
    assert m == pytest.approx(x.mean())
    assert lo == pytest.approx(m - 1.96 * se, abs=0.15 * se)
    assert hi == pytest.approx(m + 1.96 * se, abs=0.15 * se)
    # coverage on repeated samples of a known mean: about 95%
    r = np.random.default_rng(2)
    hits = sum(lo <= 0.0 <= hi for lo, hi in
               (bootstrap_ci(r.normal(0, 1, 30), n_boot=1000, seed=k)[1:] for k in range(200)))
    assert 180 <= hits <= 199
    # constant data: a degenerate interval at the constant
    assert bootstrap_ci([2.5] * 7) == (2.5, 2.5, 2.5)


def test_stratified_and_paired_differences():
    a, b = np.zeros(10), np.ones(6) * 2.0
    assert diff_ci(a, b) == (2.0, 2.0, 2.0)  # each group resampled within itself
    r = np.random.default_rng(0)
    base = r.normal(0, 5, 20)
    shifted = base + 1.0 + r.normal(0, 0.01, 20)
    est, lo, hi = diff_ci(base, shifted, paired=True)
    assert lo > 0.9 and hi < 1.1  # pairing removes the between-seed spread
    est, lo, hi = diff_ci(base, shifted)
    assert lo < 0 < hi  # unpaired, the same shift is lost in the spread
    with pytest.raises(ValueError):
        diff_ci([1.0, 2.0], [1.0], paired=True)


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5
    assert iqm([1, 1, 1, 1, 1, 1, 100, -100]) == 1.0  # outliers trimmed
    s = summary([1.0, 2.0, 3.0, 4.0])
    assert s["n"] == 4 and s["mean"] == 2.5 and s["ci_lo"] <= 2.5 <= s["ci_hi"]


def test_a_claim_that_holds_one_that_fails_and_censored_ones():
    fast, slow = [100.0, 110, 90, 105], [500.0, 520, 480, 510]
    assert claims.less(fast, slow).verdict == "holds"
    assert claims.less(slow, fast).verdict == "fails"
    # overlapping groups: the interval includes 0
    v = claims.less([1.0, 5, 3, 4], [2.0, 4, 3, 5])
    assert v.verdict == "undetermined" and "includes 0" in v.note
    # the group claimed smaller has runs censored at the budget: a lower bound, no verdict
    v = claims.less([100.0, 110, 1e5], [5e5, 5e5, 5e5], incomplete_smaller=1)
    assert v.verdict != "holds"
    v = claims.less(fast, slow, incomplete_smaller=1)
    assert v.verdict == "undetermined" and "lower bound" in v.note
    # censored runs on the larger side only make the margin larger: still holds
    v = claims.less(fast, slow, incomplete_larger=2)
    assert v.verdict == "holds" and "lower bound" in v.note
    # and cannot refute: the larger side's true mean may be higher still
    assert claims.less(slow, fast, incomplete_larger=1).verdict == "undetermined"
    # a score (accuracy): a diverged run of the worse group only widens the gap
    assert claims.less([0.1, 0.12, 0.11], [0.9, 0.91, 0.92], incomplete_smaller=1,
                       incomplete_is="low").verdict == "holds"
    assert claims.less([0.1, 0.12, 0.11], [0.9, 0.91, 0.92], incomplete_larger=1,
                       incomplete_is="low").verdict == "undetermined"
    assert claims.less([1.0], [2.0, 3.0]).verdict == "undetermined"
    # an ordering holds only if every adjacent pair does
    v = claims.order([("a", fast, 0), ("b", slow, 0), ("c", [900.0, 950, 920, 910], 0)])
    assert v.verdict == "holds" and "a < b" in v.note
    v = claims.order([("a", fast, 0), ("c", [900.0, 950, 920, 910], 0), ("b", slow, 0)])
    assert v.verdict == "fails"


def test_exponent_claims():
    assert claims.at_most(0.68, 0.67, 0.69, 0.75).verdict == "holds"
    assert claims.at_most(0.93, 0.92, 0.94, 0.75, tol=0.05).verdict == "fails"
    assert claims.at_most(0.78, 0.70, 0.86, 0.75, tol=0.05).verdict == "undetermined"
    assert claims.near(0.999, math.nan, math.nan, 1.0, 0.15).verdict == "holds"
    assert claims.near(0.64, math.nan, math.nan, 1.0, 0.15).verdict == "fails"
    assert claims.at_most(math.nan, math.nan, math.nan, 0.5).verdict == "undetermined"


def _curves(method_values: dict, samples=(0, 500, 1000)):
    rows = []
    for m, per_seed in method_values.items():
        for seed, vals in per_seed.items():
            for x, v in zip(samples, vals):
                rows.append({"protocol": "faithful", "method": m, "seed": seed, "samples": x,
                             "value": v, "dim": 784})
    return pd.DataFrame(rows)


def test_claims_from_hand_made_result_tables():
    df = _curves({"sgd": {1: [0.1, 0.9, 0.95], 2: [0.1, 0.92, 0.96], 3: [0.1, 0.9, 0.97]},
                  "reinforce": {1: [0.1, 0.5, 0.7], 2: [0.1, 0.5, 0.72], 3: [0.1, 0.4, 0.71]},
                  "ars_v2t": {1: [0.1, 0.2, 0.3], 2: [0.1, 0.2, float("nan")],
                              3: [0.1, 0.25, 0.31]}})
    vals, missing = values_at(df, "ars_v2t", 1000)
    assert len(vals) == 2 and missing == 1  # the diverged seed is counted, not averaged
    assert values_at(df, "sgd", 5000) is None
    (row,) = mnist_claims(df, "faithful")
    assert row["verdict"] == "holds" and "REINFORCE < SGD" in row["note"]
    bad = df.copy()
    bad.loc[bad.method == "sgd", "value"] = 0.05
    assert mnist_claims(bad, "faithful")[0]["verdict"] == "fails"
    # LQG: censored runs count at the budget and block a verdict they could change
    s = pd.DataFrame([{"protocol": "faithful", "method": m, "horizon": h, "seed": k,
                       "status": st, "samples_to_threshold": v, "budget": 1000}
                      for m, h, k, st, v in [
                          ("reinforce", 10, 0, "reached", 100), ("reinforce", 10, 1, "reached",
                                                                   120),
                          ("reinforce", 10, 2, "reached", 110), ("ars_v1t", 10, 0, "reached",
                                                                 400),
                          ("ars_v1t", 10, 1, "reached", 420), ("ars_v1t", 10, 2, "censored",
                                                               None),
                          ("reinforce", 160, 0, "censored", None),
                          ("reinforce", 160, 1, "reached", 300),
                          ("reinforce", 160, 2, "reached", 900),
                          ("ars_v1t", 160, 0, "reached", 200), ("ars_v1t", 160, 1, "reached",
                                                                210),
                          ("ars_v1t", 160, 2, "reached", 220)]])
    rows = {r["claim"]: r for r in lqr_claims(s, "faithful")}
    assert rows["H = 10: REINFORCE needs fewer samples than ARS V1-t"]["verdict"] == "holds"
    h160 = rows["H = 160: ARS V1-t needs fewer samples than REINFORCE"]
    assert h160["verdict"] == "holds"  # ARS has no censored run; REINFORCE's is a bound
    s2 = s.copy()
    s2.loc[(s2.method == "ars_v1t") & (s2.horizon == 160), "status"] = "censored"
    s2.loc[(s2.method == "reinforce") & (s2.horizon == 160), "samples_to_threshold"] = 50
    s2.loc[(s2.method == "reinforce") & (s2.horizon == 160), "status"] = "reached"
    h160 = {r["claim"]: r for r in lqr_claims(s2, "faithful")}[
        "H = 160: ARS V1-t needs fewer samples than REINFORCE"]
    # ARS censored everywhere: at least the budget, 1,000, against REINFORCE's 50: refuted
    assert h160["verdict"] == "fails"
    table = claims.markdown(pd.DataFrame(list(rows.values())))
    assert "**holds**" in table and "Verdicts:" in table


def test_protocol_effect_rows():
    fields = dict((f, (a, b)) for f, a, b in effects.quirks("linreg"))
    assert fields["loss"] == ("half", "full") and "noise_std" not in fields
    base = np.log(np.array([2.0, 2.0, 2.0]))
    row = effects.effect_row("linreg", "loss", "half", "full", base, base + np.log(2))
    assert row["effect"] == pytest.approx(2.0) and row["matters"] == "yes"
    row = effects.effect_row("linreg", "loss", "half", "full", base, base + 1e-15)
    assert row["matters"].startswith("negligible")
    noisy = np.log(np.array([1.0, 2.0, 4.0]))
    row = effects.effect_row("linreg", "loss", "half", "full", noisy, noisy[::-1])
    assert row["matters"].startswith("no")
    terms = effects.headline("mnist", {"reinforce": {1: 0.9, 2: 0.8}, "ars_v2t": {1: 0.5,
                                                                                  2: 0.4}})
    assert list(terms) == pytest.approx([0.4, 0.4])


def test_published_check_near_far_and_reasons():
    """Ours beside each published number: near within the reading error plus the
    standard errors; a far point gives its known reason or says unexplained."""
    from actionspace.report.published import published_rows
    from actionspace.report.render import _published_md

    def curves(method, values_by_seed):
        return pd.DataFrame([{"method": method, "seed": s, "samples": x, "value": v}
                             for s, vals in enumerate(values_by_seed)
                             for x, v in zip((0, 1000, 2000), vals)])

    pub = {"samples": [1000, 2000, 5000], "ars_v2t": [5.0, 2.0, 1.0],
           "sgd": [1.0, float("nan"), 0.5]}
    df = pd.concat([curves("ars_v2t", [[9, 5.1, 4.0], [9, 5.3, 4.2], [9, 4.9, 3.8]]),
                    curves("sgd", [[3, 1.1, 0.2]] * 3)])
    rows = {(r["method"], r["samples"]): r for r in published_rows(df, pub, "linreg", 1000)}
    assert set(rows) == {("ars_v2t", 1000), ("ars_v2t", 2000), ("sgd", 1000)}  # <= budget
    assert rows[("ars_v2t", 1000)]["near"] == "yes"  # 5.1 vs 5.0
    assert rows[("ars_v2t", 2000)]["near"] == "no: unexplained"  # 4.0 vs 2.0
    assert rows[("sgd", 1000)]["near"] == "yes"
    far = curves("sgd", [[3, 4.0, 0.2]] * 3)
    (row,) = [r for r in published_rows(far, pub, "linreg", 1000) if r["samples"] == 1000]
    assert row["near"].startswith("no: the code's SGD learning rate")  # a known gap
    text = _published_md(list(rows.values()))
    assert "2 of 3 published points that the runs measure" in text and \
        "linreg d = 1000, ARS V2-t" in text


def test_a_published_point_between_coarse_evaluations_is_not_measured():
    """MNIST SGD at 5,000 samples from a run evaluated every 10,000: the curve rises far
    more than its seeds' spread across that step, so a straight line there is no
    measurement; on a flat stretch, or at an evaluation within 2%, it is read."""
    from actionspace.report.published import published_rows, read_at
    from actionspace.report.render import _published_md

    df = pd.DataFrame([{"method": "sgd", "seed": s, "samples": x, "value": v + 0.01 * s}
                       for s in range(5) for x, v in ((0, 0.1), (10_000, 0.88),
                                                      (20_000, 0.93), (30_000, 0.935))])
    (row,) = published_rows(df, {"samples": [5000], "sgd": [0.8]}, "mnist", None)
    assert row["near"].startswith("not measured: the run evaluates at 0 and 10,000")
    assert not (row["ours"] == row["ours"])  # NaN: no number stands for it
    vals, why = read_at(df, 25_000)  # 0.93 -> 0.935, inside the seeds' spread
    assert why == "" and vals.mean() == pytest.approx(0.9325 + 0.02)
    vals, _ = read_at(df, 10_150)  # within 2% of an evaluation: read there
    assert vals.mean() == pytest.approx(0.88 + 0.02)
    assert "1 more are not measured" in _published_md([row])
    # the report's mean +- std table says "not measured" where the check does
    from actionspace.report.render import comparison_table
    table = comparison_table(df, {"samples": [5000, 25_000], "sgd": [0.8, 0.93]}, ["sgd"],
                             0.01)
    ours = next(r for r in table.splitlines() if r.startswith("| SGD (ours)"))
    assert ours.split("|")[2].strip() == "not measured"
    assert float(ours.split("|")[3].split("±")[0]) == pytest.approx(0.9525, abs=6e-4)
    near = comparison_table(df, {"samples": [10_150], "sgd": [0.9]}, ["sgd"], 0.01)
    ours = next(r for r in near.splitlines() if r.startswith("| SGD (ours)"))
    # a measured cell is the interpolated mean, as before: 0.88075 + 0.02, not 0.90
    assert float(ours.split("|")[2].split("±")[0]) == pytest.approx(0.90075, abs=6e-4)
    assert "not measured: the run has no evaluation near that count" in table
    # a run whose every seed diverged before the step is diverged there, not unmeasured:
    # the known gap names why (the code's SGD rate at d = 1000)
    blown = pd.DataFrame([{"method": "sgd", "seed": s, "samples": x, "value": v}
                          for s in range(3) for x, v in ((0, 5.0), (9_000, np.inf),
                                                         (12_000, np.nan))])
    (row,) = published_rows(blown, {"samples": [10_000], "sgd": [2.3]}, "linreg", 1000)
    assert row["near"].startswith("no: the code's SGD learning rate") and \
        row["diverged"] == 3 and "nan" not in row["near"]


def test_published_check_heavy_tails():
    """A published 10-seed mean that a few heavy-tailed seeds carry is near ours, though
    the symmetric normal rule (2 sqrt(2) standard errors) would call it far; a number
    outside every resampled mean is still far."""
    import numpy as np

    from actionspace.report.published import published_rows
    from actionspace.stats import mean_spread

    finals = [0.1] * 8 + [4.0, 14.0]
    mean, se = np.mean(finals), np.std(finals, ddof=1) / np.sqrt(len(finals))
    assert abs(6.5 - mean) > 0.3 + 2 * np.sqrt(2) * se  # the normal rule: far
    lo, hi = mean_spread(finals, 10)
    assert lo <= 0.1 + 1e-12 and 6.5 < hi + 0.3 and hi < 14.0
    df = pd.DataFrame([{"method": "ars_v2t", "seed": s, "samples": x, "value": v}
                       for s, f in enumerate(finals) for x, v in ((0, 20.0), (1000, f))])
    rows = published_rows(df, {"samples": [1000], "ars_v2t": [6.5]}, "linreg", 10)
    assert rows[0]["near"] == "yes" and rows[0]["spread_hi"] == hi
    far = published_rows(df, {"samples": [1000], "ars_v2t": [14.5]}, "linreg", 10)
    assert far[0]["near"] == "no: unexplained"


def test_a_failing_claim_says_why():
    import pandas as pd

    from actionspace.report.claims import lqr_claims, mnist_claims, why_fails

    v = claims.Verdict(-1.0, -2.0, -0.5, "fails", "a note")
    assert why_fails(v, "a reason").note == "why: a reason; a note"
    ok = claims.Verdict(1.0, 0.5, 2.0, "holds")
    assert why_fails(ok, "a reason") is ok
    rows = []
    for seed in range(4):
        rows.append({"protocol": "faithful", "method": "ars_v1t", "horizon": 160, "seed": seed,
                     "status": "reached", "samples_to_threshold": 10_000.0 + seed,
                     "budget": 100_000})
        rows.append({"protocol": "faithful", "method": "reinforce", "horizon": 160,
                     "seed": seed, "status": "reached", "samples_to_threshold": 1_000.0 + seed,
                     "budget": 100_000})
    (row,) = [r for r in lqr_claims(pd.DataFrame(rows), "faithful") if "H = 160" in r["claim"]]
    assert row["verdict"] == "fails" and "their code as in ours" in row["note"]
    acc = []
    for m, a in (("sgd", 0.90), ("reinforce", 0.95), ("ars_v2t", 0.5)):
        for seed in range(3):
            for x, v in ((0, 0.1), (1000, a + 0.001 * seed)):
                acc.append({"protocol": "faithful", "method": m, "seed": seed, "samples": x,
                            "value": v, "experiment": "mnist"})
    (row,) = mnist_claims(pd.DataFrame(acc), "faithful")
    assert row["verdict"] == "fails" and "built-in subset" in row["note"]
