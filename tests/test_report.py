"""`reproduce` builds its report from a tiny run: every figure exists and is referenced."""

import re

import pandas as pd

from actionspace.report import mean_at, ordering_check, reproduce


def test_reproduce_builds_the_report(tmp_path):
    path = reproduce(tmp_path, protocol="faithful", sizes={6: (2, 3000)}, mnist=(2, 5000),
                     mnist_points=5)
    text = path.read_text()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert figures == ["linreg-d6-faithful.png", "mnist-faithful.png"]
    for f in figures:
        assert (tmp_path / f).stat().st_size > 1000
    summary = pd.read_csv(tmp_path / "summary.csv")
    lin = summary[summary.experiment == "linreg"]
    assert set(lin.method) == {"sgd", "newton", "reinforce", "natural_reinforce", "ars_v2t"}
    assert set(summary[summary.experiment == "mnist"].method) == {"sgd", "reinforce", "ars_v2t"}
    assert (summary.seeds == 2).all()
    assert "Versions:" in text and "## Final metrics" in text
    assert "ARS V2-t < REINFORCE < SGD" in text
    assert "| SGD (published) | 0.8 |" in text  # PROTOCOL 7: 0.80 at 5,000 samples


def _table(values):
    rows = []
    for method, seeds in values.items():
        for seed, curve in enumerate(seeds):
            for x, v in zip([0, 10, 20], curve):
                rows.append({"method": method, "seed": seed, "samples": x, "value": v})
    return pd.DataFrame(rows)


def test_mean_at_interpolates_and_refuses_diverged_or_out_of_range():
    df = _table({"a": [[4.0, 2.0, 0.0], [6.0, 4.0, 2.0]]})
    assert mean_at(df, 15)[0] == 2.0  # mean of 1.0 and 3.0
    assert mean_at(df, 15)[1] == 1.0
    nan_df = _table({"a": [[4.0, float("nan"), float("nan")], [6.0, 4.0, 2.0]]})
    assert mean_at(nan_df, 15)[2] == 1  # one finite seed: no mean is reported
    assert mean_at(df, 99)[2] == 0


def test_ordering_check():
    df = _table({"sgd": [[1, 1, 1]], "reinforce": [[2, 2, 2]], "ars_v2t": [[3, 3, 3]]})
    assert ordering_check(df, 10, ["sgd", "reinforce", "ars_v2t"]).startswith("holds")
    assert ordering_check(df, 10, ["ars_v2t", "sgd"]).startswith("does not hold")
    assert ordering_check(df, 10, ["sgd", "newton"]).startswith("not run")
