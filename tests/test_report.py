"""`reproduce` builds its report from a tiny run: every figure exists and is referenced."""

import json
import re
import shutil

import matplotlib.pyplot as plt
import pandas as pd
import pytest

from actionspace.report import reproduce
from actionspace.report.claims import lqr_checks, mean_at, ordering_check


@pytest.fixture(scope="module")
def first_report(tmp_path_factory):
    """The folder of one tiny reproduce, and a copy of its first report.html (the test
    below reruns parts of it in the same folder)."""
    root = tmp_path_factory.mktemp("report")
    out = root / "r"
    reproduce(out, protocol="faithful", sizes={6: (2, 3000)}, mnist=(2, 5000),
                     mnist_points=5, lqr=(2, (3, 6)), lqr_dim=5, lqr_budget=3000,
                     lqr_methods=("ars_v1t", "reinforce", "exact"),
                     theory={"regret": dict(dims=(3, 6), rounds=(1000, 2000), seeds=2),
                             "norms": dict(dims=(4, 8), horizons=(4, 8), seeds=(0,), draws=20),
                             "dims": dict(dims=(6, 12), seeds=2, budget=3000)},
                     effects={"linreg": (6, 2, 3000)},
                     effect_fields={"linreg": ["loss", "test_set", "reinforce_score"]},
                     command="test")
    (root / "first").mkdir()
    shutil.copy(out / "report.html", root / "first" / "report.html")
    return out, root / "first" / "report.html"


def test_reproduce_builds_the_report(first_report):
    tmp_path, _ = first_report
    path = tmp_path / "report.md"
    text = path.read_text()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert figures == ["linreg-d6-faithful.png", "mnist-faithful.png", "lqr-faithful.png",
                       "lqr-cost-H3-faithful.png", "regret-vs-T.png", "regret-vs-d.png",
                       "rounds-vs-d.png", "estimator-norms.png", "linreg-dims.png"]
    for f in figures:
        assert (tmp_path / f).stat().st_size > 1000
    # the HTML is self-contained: every figure embedded, none referenced by file name
    html = (tmp_path / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') == len(figures)
    assert not any(f'src="{f}"' in html for f in figures)
    summary = pd.read_csv(tmp_path / "summary.csv")
    lin = summary[summary.experiment == "linreg"]
    assert set(lin.method) == {"sgd", "newton", "reinforce", "natural_reinforce", "ars_v2t"}
    assert set(summary[summary.experiment == "mnist"].method) == {"sgd", "reinforce", "ars_v2t"}
    assert (summary.seeds == 2).all()
    assert {"mean_ci_lo", "mean_ci_hi", "final_iqm", "iqm_ci_lo"} <= set(summary.columns)
    assert "Versions:" in text and "## Final metrics" in text and "Command: `test`" in text
    assert "ARS V2-t < REINFORCE < SGD" in text
    assert "| SGD (published) | 0.8 |" in text  # PROTOCOL 7: 0.80 at 5,000 samples
    assert "REINFORCE needs fewer samples than ARS V1-t for every H <= 40" in text
    assert "K = 0 is already within" in text
    lqr = pd.read_csv(tmp_path / "lqr" / "summary.csv")
    assert len(lqr) == 3 * 2 * 2 and set(lqr.horizon) == {3, 6}
    # claims: one row each, computed here; the protocol effects of the two fields flipped
    claims = pd.read_csv(tmp_path / "claims.csv")
    assert {"SGD > REINFORCE > ARS V2-t in test accuracy",
            "H = 3: REINFORCE needs fewer samples than ARS V1-t"} <= set(claims.claim)
    assert set(claims.verdict) <= {"holds", "fails", "undetermined"}
    fails = claims[claims.verdict == "fails"]
    assert fails.note.str.startswith("why: ").all()  # every failing claim says why
    assert "## Claims of the paper, checked on this run" in text
    assert "## Published numbers: near or not" in text  # MNIST's 5,000-sample point
    assert set(pd.read_csv(tmp_path / "published_check.csv").method) <= {
        "sgd", "reinforce", "ars_v2t"}
    # the all-faithful baseline is the main d = 6 run (same config hash): not rerun; ARS
    # never reads reinforce_score, so only REINFORCE is rerun for that flip
    assert len(list((tmp_path / "effects" / "linreg").rglob("seed*.json"))) == 2 * 2 * 2 + 2
    eff = pd.read_csv(tmp_path / "protocol_effects.csv")
    assert list(eff.field) == ["test_set", "loss", "reinforce_score"]
    loss = eff[eff.field == "loss"].iloc[0]  # the half of Q11 cancels in the ratio
    assert abs(loss.effect - 1) < 1e-6 and not loss.matters.startswith("yes")
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["command"] == "test" and prov["seeds"]["lqr"][0] == 77402712
    # every stored run's recorded time, however many passes made them (a rerun keeps it)
    walls = [json.loads(p.read_text())["wall_s"] for p in tmp_path.rglob("seed*.json")
             if "runs" in p.parts]
    assert len(walls) > 20 and abs(prov["runs_wall_s"] - sum(walls)) < 1e-6
    assert "the runs stored in this directory recorded" in text
    # rerun (theory and effects left out): every run is reused, the claims are the same
    runs = sorted(p.stat().st_mtime_ns for p in (tmp_path / "linreg").rglob("seed*.json"))
    reproduce(tmp_path, protocol="faithful", sizes={6: (2, 3000)}, mnist=(2, 5000),
              mnist_points=5, lqr=(2, (3, 6)), lqr_dim=5, lqr_budget=3000,
              lqr_methods=("ars_v1t", "reinforce", "exact"), theory={},
              effects={}, command="test")
    again = pd.read_csv(tmp_path / "claims.csv")
    keep = claims.experiment != "theory"
    pd.testing.assert_frame_equal(again, claims[keep].reset_index(drop=True))
    assert sorted(p.stat().st_mtime_ns for p in (tmp_path / "linreg").rglob("seed*.json")) \
        == runs
    # one part alone (--only mnist): its runs reused, its claims and published points only
    mnist_claims = claims[claims.experiment == "mnist"].reset_index(drop=True)
    path = reproduce(tmp_path, protocol="faithful", mnist=(2, 5000), mnist_points=5,
                     effects={}, command="test", only=("mnist",))
    text = path.read_text()
    assert re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text) == ["mnist-faithful.png"]
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "claims.csv"), mnist_claims)
    assert set(pd.read_csv(tmp_path / "published_check.csv").experiment) == {"mnist"}
    assert set(pd.read_csv(tmp_path / "summary.csv").experiment) == {"mnist"}
    assert json.loads((tmp_path / "provenance.json").read_text())["only"] == ["mnist"]


def test_the_report_renders_whole_in_a_browser(first_report, browser):
    probe, shot = browser(first_report[1])
    assert probe["images"] == 9 and probe["broken"] == []  # every figure loaded
    assert probe["scrollWidth"] <= probe["clientWidth"]  # nothing wider than 1280 px
    img = plt.imread(shot)
    assert img.shape[:2] == (900, 1280) and img[..., :3].std() > 0.01


def test_lqr_checks_on_hand_made_tables():
    def agg(rows):
        return pd.DataFrame([{"method": m, "horizon": h, "n": 10, "n_reached": nr,
                              "mean": mean, "se": se, "median": med}
                             for m, h, nr, mean, se, med in rows])

    good = agg([("reinforce", 10, 10, 100, 5, 90), ("ars_v1t", 10, 10, 500, 5, 480),
                ("reinforce", 160, 7, 9e4, 9e3, float("nan")),
                ("ars_v1t", 160, 10, 2e4, 1e3, 2e4)])
    checks = lqr_checks(good)
    assert checks[0].startswith("REINFORCE needs fewer samples than ARS V1-t") and \
        ": holds; by median: holds" in checks[0]
    assert "REINFORCE 3 of 20" in checks[1] and "REINFORCE 5 / 9,000" in checks[1]
    assert "failing in some run: holds" in checks[2]
    bad = agg([("reinforce", 10, 10, 600, 5, 600), ("ars_v1t", 10, 10, 500, 5, 480),
               ("reinforce", 160, 10, 1e3, 9, 1e3), ("ars_v1t", 160, 10, 2e4, 1e3, 2e4)])
    checks = lqr_checks(bad)
    assert ": does not hold; by median: does not hold" in checks[0]
    assert "failing in some run: does not hold" in checks[2]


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


def test_reproduce_from_python_records_a_command_to_copy(tmp_path):
    import shlex

    from actionspace.cli import build_parser
    from actionspace.report.parts import reproduce_command

    cmd = reproduce_command(False, "both", tmp_path / "my out", True, "processes")
    assert cmd.startswith("actionspace reproduce --paper")
    args = build_parser().parse_args(shlex.split(cmd)[1:])  # it parses as written
    assert args.paper and args.tune and args.out == str(tmp_path / "my out")
    assert args.executor == "processes" and args.protocol == "both"
