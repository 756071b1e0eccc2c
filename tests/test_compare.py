"""`actionspace compare`: tune on tuning seeds, evaluate on the evaluation seeds, verdict;
resumes to the same verdict; refuses what cannot be compared before any work."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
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


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """One comparison, shared: (its folder, the verdict table, the files written)."""
    root = tmp_path_factory.mktemp("compare")
    table, paths = compare(ENV, root / "c", **_kw(root))
    return root / "c", table, paths


def test_compare_tunes_evaluates_and_gives_a_verdict_that_resumes(compared, tmp_path):
    out, table, paths = compared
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
    # tuned.toml alone reruns it: the methods, seeds, budget, run.* values and the budget
    # rule are in its [experiment] (compare.toml, which it builds on)
    tuned = out / "tune" / "tuned.toml"
    assert 'budget_rule = "used"' in tuned.read_text()
    # under the protocol it was tuned under (compare's default, corrected), unless told
    assert gym_config(ENV, horizon=10, preset=str(tuned)).protocol_name == "corrected"
    assert gym_config(ENV, horizon=10, preset=str(tuned),
                      protocol="faithful").protocol_name == "faithful"
    assert "Protocol `corrected` (docs/protocol.md; REINFORCE's baseline `batch_mean`)" in md
    assert 'reinforce_baseline = "batch_mean"' in (out / "compare.toml").read_text()
    again = run_gym(gym_config(ENV, horizon=10, preset=str(tuned)), tmp_path / "rerun")
    mine = ev[ev.horizon == 10].sort_values(["method", "seed"]).final.to_numpy()
    np.testing.assert_array_equal(again.sort_values(["method", "seed"]).final.to_numpy(), mine)
    # resumed: nothing reruns, the same verdict bit for bit
    before = {p: p.stat().st_mtime_ns for p in (out / "eval" / "runs").rglob("*.json")}
    table2, _ = compare(ENV, out, **_kw(out.parent))
    assert table2.equals(table) and (out / "verdict.md").read_text() == md
    assert {p: p.stat().st_mtime_ns for p in (out / "eval" / "runs").rglob("*.json")} == before
    assert sorted((out / "tune" / "jobs").glob("*.json")) == jobs


def test_the_verdict_page_renders_whole_in_a_browser(compared, browser):
    out, _, _ = compared
    probe, shot = browser(out / "verdict.html")
    assert probe["images"] >= 1 and probe["broken"] == []
    assert probe["scrollWidth"] <= probe["clientWidth"]  # nothing wider than 1280 px
    img = plt.imread(shot)
    assert img.shape[:2] == (900, 1280) and img[..., :3].std() > 0.01  # not a blank page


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
    idle = summary.assign(final=[-1e-9 * (s + 1) for s in range(5)] + [0.0] * 5)
    (g,) = gap_rows(verdict_table(idle), idle)  # both at the do-nothing return: no winner
    assert "tie: the difference, " in g["sentence"] and "below 1e-06 of the returns' scale" \
        in g["sentence"]
    solved = summary.assign(final=1000.0)  # both at the task's ceiling on every seed
    (g,) = gap_rows(verdict_table(solved), solved)
    assert g["sentence"] == ("at H = 15, parameter and action space tie: both reach 1000 on "
                             "every seed")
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


def test_the_default_grid_is_sized_from_the_budget():
    from actionspace.experiments.sizing import TuningStage
    from actionspace.tune.grids import sized_grid

    cfg = gym_config(ENV, horizon=10, methods=["ars_v1t", "reinforce"], seeds=5, budget=2000)
    ars, rf = cfg.methods["ars_v1t"], cfg.methods["reinforce"]  # N = 20, 10 trajectories
    g = sized_grid(ars, 0, 2 * 20 * 100, 100_000)  # H = 100: 10 updates leave N <= 25
    assert g["num_directions"] == [1, 4, 20] and len(g["step_size"]) == 5 == \
        len(g["perturbation"])
    g = sized_grid(ars, 0, 2 * 20 * 1000, 100_000)  # H = 1000: N <= 5
    assert g["num_directions"] == [1, 2, 5]
    assert sized_grid(ars, 4, 2 * 20 * 1000, 100_000) == {
        "step_size": [0.009, 0.03, 0.09], "num_directions": [5]}
    assert "num_directions" not in sized_grid(ars, 0, 40_000, 100_000, {"num_top_directions"})
    assert sized_grid(rf, 2, 10 * 1000, 100_000) == {"lr": [0.0005, 0.005, 0.05],
                                                    "trajectories": [3, 10]}
    # compare takes the finest level whose tuning runs get a fifth of the budget or more
    def stage(cap, widen=0):
        return TuningStage([cfg], (10000,), "default", [], cap, widen=widen)

    s = stage(10 ** 9)
    assert len(s.grid["ars_v1t"]["step_size"]) == 5 and s.steps == 2000
    s = stage(20_000)  # coarser: 3 step sizes x 3 perturbations x 2 direction counts
    assert s.grid["ars_v1t"]["perturbation"] == [0.002, 0.02, 0.2] and 400 <= s.steps < 2000
    s = stage(8000)
    assert s.cap == 8000 and 400 <= s.steps < 2000 and len(s.grid["ars_v1t"]["step_size"]) == 3
    assert s.runs * s.steps <= 8000
    s = stage(8000, widen=2)  # a quarter kept for widening: the first round gets 6,000
    assert s.runs * s.steps <= 6000
    # a chosen point at the top of the step sizes and of the counts: one value beyond each
    chosen = {"step_size": max(s.grid["ars_v1t"]["step_size"]),
              "num_directions": max(s.grid["ars_v1t"]["num_directions"]),
              "perturbation": 0.02}
    grid, added = s.widened({"plans": [{"method": "ars_v1t", "chosen": chosen}]})
    assert grid["ars_v1t"]["step_size"][-1] == pytest.approx(chosen["step_size"] * 10)
    assert added[0].startswith("ars_v1t step_size") and \
        grid["reinforce"] == s.grid["reinforce"]


def test_one_progress_bar_spans_the_tuning_and_the_evaluation():
    """compare's bar: its totals made up front, the finished work skipped (done, not in
    the rate), each stage's jobs advancing the same bar, which no stage closes."""
    from actionspace.sweep import Job, Progress, execute

    bar = Progress("compare", enabled=False, total_runs=5, total_samples=500)
    bar.skip(1, 100)
    for key in ("tuning", "evaluation"):
        execute([Job(key, "math:sqrt", 4.0, runs=2, samples=200)], lambda j, r: None,
                "inline", progress=bar)
    assert (bar.done_runs, bar.done_samples, bar.run_samples) == (5, 500, 400)


def test_the_default_grid_widens_where_the_chosen_point_sits_at_its_edge(tmp_path):
    """compare --grid default: sized from the budget (here its coarsest level, 3 step
    sizes), widened at the edge its chosen point sits at, reusing every tuning run (each
    stored by what it runs); resumed, nothing is run again."""
    import tomllib

    kw = dict(horizons=[5], methods=["ars_v1t"], seeds=2, tuning_seeds=1, budget=200,
              tuning_budget=300, sets=["run.eval_episodes=2"], widen=1)
    lines = []
    compare(ENV, tmp_path / "w", log=lines.append, **kw)
    assert "widening the grid at its edges (ars_v1t step_size 0.0027): 1 more tuning " \
        "run(s)" in lines
    grid = tomllib.loads((tmp_path / "w" / "tune" / "grid.toml").read_text())
    assert grid["ars_v1t"]["step_size"] == [0.0027, 0.009, 0.03, 0.09]
    jobs = sorted((tmp_path / "w" / "tune" / "jobs").glob("*.json"))
    assert len(jobs) == 4  # the 3 first points, reused, and the one beyond
    again = []
    compare(ENV, tmp_path / "w", log=again.append, **kw)
    assert sorted((tmp_path / "w" / "tune" / "jobs").glob("*.json")) == jobs
    assert tomllib.loads((tmp_path / "w" / "tune" / "grid.toml").read_text()) == grid
    assert not any("job(s) in" in x for x in again)  # no tuning job ran


def test_a_method_that_learned_nothing_is_named_not_sent_to_an_edge(tmp_path):
    from types import SimpleNamespace

    from actionspace.experiments.compare import _edges, _flat

    rows = [{"experiment": "gym", "metric": "return", "method": m, "seed": s, "samples": x,
             "value": v, "horizon": 5, "config_hash": m}
            for s in (0, 1) for m, vals in (("ars_v1t", (1.0, 2.0, 3.0)),
                                           ("exact", (1.0, 1.0, 0.5)))
            for x, v in zip((0, 10, 20), vals)]
    pd.DataFrame(rows).to_csv(tmp_path / "curves.csv", index=False)
    flat = _flat(tmp_path / "curves.csv", [SimpleNamespace(horizon=5, methods={
        "ars_v1t": None, "exact": None})])
    assert flat == {("exact", 5): 1.0}
    tuning = {"plans": [{"method": m, "horizon": 5, "edges": ["step_size = 2 (largest of 3)"]}
                        for m in ("ars_v1t", "exact")]}
    assert _edges(tuning, skip=set(flat)) == ["ars_v1t at H = 5: step_size = 2 (largest of 3)"]
    assert _flat(tmp_path / "none.csv", []) == {}
