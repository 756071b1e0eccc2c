"""`actionspace compare`: tune on tuning seeds, evaluate on the evaluation seeds, verdict;
resumes to the same verdict; refuses what cannot be compared before any work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actionspace import compare
from actionspace.cli import main
from actionspace.config import ConfigError
from actionspace.experiments.compare import gap_rows, verdict_table
from actionspace.experiments.gym import gym_config, run_gym
from actionspace.experiments.horizons import never_improved

ENV = f"{Path(__file__).resolve().parents[1] / 'examples' / 'point_mass.py'}:PointMass"
SETS = ["run.eval_episodes=2", "ars_v1t.num_directions=2", "ars_v1t.num_top_directions=2",
        "reinforce.trajectories=2"]


def _kw(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text("[ars]\nstep_size = [0.005, 0.05]\n[reinforce]\nlr = [0.005, 0.05]\n")
    return dict(horizons=[5, 10], methods=["ars_v1t", "reinforce"], seeds=2, tuning_seeds=1,
                budget=600, grid=str(grid), sets=SETS)


def test_compare_tunes_evaluates_and_gives_a_verdict_that_resumes(tmp_path):
    out = tmp_path / "c"
    table, paths = compare(ENV, out, **_kw(tmp_path))
    assert set(zip(table.horizon, table.method)) == {(h, m) for h in (5, 10)
                                                     for m in ("ars_v1t", "reinforce")}
    assert (table.groupby("horizon")["rank"].min() == 1).all() and (table.seeds == 2).all()
    assert {p.name for p in paths} == {"verdict.csv", "verdict.md", "verdict.html", "gaps.csv"}
    md = (out / "verdict.md").read_text()
    assert "## The verdict" in md and "(ars_v1t against reinforce)" in md
    assert md.count("- At H = ") == 2 and "Tuned on seeds 10000" in md
    html = (out / "verdict.html").read_text()
    assert html.count('src="data:image/png;base64,') >= 1 and 'src="eval/' not in html
    # the tuning never saw an evaluation seed; the chosen settings rerun the evaluation
    jobs = sorted((out / "tune" / "jobs").glob("*.json"))
    assert len(jobs) == 2 * 2 * 2  # 2 methods x 2 points x 2 horizons, 1 tuning seed
    ev = pd.read_csv(out / "eval" / "summary.csv")
    assert set(ev.seed) == {0, 1}
    again = run_gym(gym_config(ENV, horizon=10, methods=["ars_v1t", "reinforce"], seeds=2,
                               budget=600, sets=SETS, preset=str(out / "tune" / "tuned.toml")),
                    tmp_path / "rerun")
    mine = ev[ev.horizon == 10].sort_values(["method", "seed"]).final.to_numpy()
    np.testing.assert_array_equal(again.sort_values(["method", "seed"]).final.to_numpy(), mine)
    # resumed: nothing reruns, the same verdict bit for bit
    before = {p: p.stat().st_mtime_ns for p in (out / "eval" / "runs").rglob("*.json")}
    table2, _ = compare(ENV, out, **_kw(tmp_path))
    assert table2.equals(table) and (out / "verdict.md").read_text() == md
    assert {p: p.stat().st_mtime_ns for p in (out / "eval" / "runs").rglob("*.json")} == before
    assert sorted((out / "tune" / "jobs").glob("*.json")) == jobs


def test_compare_refuses_before_any_work(tmp_path, capsys):
    kw = _kw(tmp_path)
    with pytest.raises(ConfigError, match="tuning-budget"):
        compare(ENV, tmp_path / "a", **{**kw, "tuning_budget": 10})
    with pytest.raises(ConfigError, match="evaluation seeds"):
        compare(ENV, tmp_path / "b", **{**kw, "tuning_seeds": [0]})
    with pytest.raises(ConfigError, match="env"):
        compare("NoSuchEnv-v3", tmp_path / "c", **kw)
    assert not list(tmp_path.rglob("*.json"))
    assert main(["compare", "--env", "CartPole-v1", "--out", str(tmp_path / "d")]) == 2
    assert "1-D Box" in capsys.readouterr().err


def test_the_verdict_reads_intervals_and_seeds():
    rows = [("ars_v1t", s, 10.0 + s) for s in range(5)] + [("exact", s, 1.0 + s) for s in range(5)]
    summary = pd.DataFrame([{"horizon": 15, "method": m, "seed": s, "final": f,
                             "status": "finished"} for m, s, f in rows])
    (g,) = gap_rows(verdict_table(summary), summary)
    assert g["parameter_method"] == "ars_v1t" and g["difference"] == pytest.approx(9.0)
    assert g["sentence"].startswith("at H = 15, parameter space ahead by 9") and \
        g["sentence"].endswith("the intervals are apart")
    flipped = summary.assign(method=summary.method.map({"ars_v1t": "exact",
                                                        "exact": "ars_v1t"}))
    (g,) = gap_rows(verdict_table(flipped), flipped)
    assert g["difference"] == pytest.approx(-9.0) and g["ci_hi"] < 0
    lead = g["sentence"].split("[")[1].split("]")[0].split(", ")
    assert g["sentence"].startswith("at H = 15, action space ahead by 9 [") and \
        0 < float(lead[0]) < 9 < float(lead[1])  # the lead's interval, not the signed one
    close = summary.assign(final=[1.0, 5, 2, 8, 3, 2.0, 4, 1, 7, 3])
    (g,) = gap_rows(verdict_table(close), close)
    assert "not separated at 5 seeds; about" in g["sentence"]
    one = summary[summary.seed == 0]
    (g,) = gap_rows(verdict_table(one), one)
    assert g["sentence"].endswith("one seed, no interval to tell them apart")


def test_run_gym_says_when_a_method_never_improved():
    class Cfg:
        methods, env = {"ars_v1t": None, "reinforce": None}, "Pendulum-v1"

    curves = pd.DataFrame([{"experiment": "gym", "metric": "return", "method": m, "seed": 0,
                            "config_hash": m, "samples": x, "value": v}
                           for m, vals in (("ars_v1t", [-10, -12, -11]),
                                           ("reinforce", [-10, -8, -5]))
                           for x, v in zip((0, 100, 200), vals)])
    (line,) = never_improved(curves, Cfg, "gym")
    assert line.startswith("ars_v1t never improved on its starting return (-10) while "
                           "reinforce did") and "actionspace compare --env Pendulum-v1" in line
    assert never_improved(curves, Cfg, "mine.toml") == []  # a preset of yours: not said


def test_exact_is_left_out_with_a_note_where_replays_cannot_meet_the_same_states(tmp_path):
    from actionspace.experiments.compare import _replayable

    faulty = f"{Path(__file__).resolve().parent / 'envs' / 'faulty.py'}:Faulty"
    kept, notes = _replayable(faulty, {"unseeded": True}, ["ars_v1t", "exact"], 20)
    assert kept == ["ars_v1t"] and "exact left out" in notes[0]
    assert _replayable(faulty, {}, ["ars_v1t", "exact"], 20) == (["ars_v1t", "exact"], [])
    with pytest.raises(ConfigError, match="ExAct's replays need a reset"):
        compare(faulty, tmp_path / "x", env_kwargs={"unseeded": True}, methods=["exact"],
                horizons=[20], seeds=2, budget=2000)
    assert not list(tmp_path.rglob("*.json"))
