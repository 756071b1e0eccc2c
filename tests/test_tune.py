"""Tuning and the sweep engine: grids, seeds, selection, vectorised points, executors,
resume after a killed worker."""

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from actionspace.config import (
    LQR_SEEDS,
    LQR_TUNING_SEEDS,
    TUNING_SEEDS,
    ConfigError,
    evaluation_seeds,
    lqr_seeds,
    with_values,
)
from actionspace.estimators.action import ReinforceParams
from actionspace.estimators.parameter import ARSParams, top_b_step
from actionspace.experiments.bandit import _instance_key, make_problem, run_config
from actionspace.experiments.linreg import linreg_config
from actionspace.methods import METHODS, get_method
from actionspace.train import Runner, seed_key, stack_instances
from actionspace.tune import expand, load_grid, select, structure, tune, tuning_seeds

DIM = 6
GRID = """
[ars]
step_size = [0.01, 0.03]
num_directions = [4, 8]
num_top_directions = [4]
perturbation = [0.02]
"""


def pkey(m):
    return METHODS[m].preset_key


# --------------------------------------------------------------------------------------
# grids


def test_paper_and_code_grids_expand_with_b_at_most_n():
    g = load_grid("paper", "linreg", ["ars_v2t"])["ars_v2t"]
    pts, skipped = expand("ars_v2t", ARSParams(), g)
    assert (len(pts), skipped) == (475, 150)  # Table I: 625 combinations, b > N skipped
    assert all(p.num_top_directions <= p.num_directions for p in pts)
    assert len({structure(p) for p in pts}) == 5  # one compiled program per N
    g = load_grid("paper", "lqr", ["ars_v1t"])["ars_v1t"]
    pts, skipped = expand("ars_v1t", ARSParams(), g)
    assert (len(pts), skipped) == (112, 32)  # Table V
    g = load_grid("code", "mnist", ["ars_v2t"])["ars_v2t"]
    pts, skipped = expand("ars_v2t", ARSParams(), g)
    assert (len(pts), skipped) == (72, 9)  # tune_hyperparams_ars_mnist.sh
    g = load_grid("paper", "linreg", ["reinforce"])["reinforce"]
    assert [p.lr for p in expand("reinforce", ReinforceParams(), g)[0]][:3] == [0.1, 0.08, 0.05]
    # ARS V2 uses every direction: b follows N, so b's values collapse
    pts, skipped = expand("ars_v2", ARSParams(), {"num_directions": [10, 50],
                                                  "num_top_directions": [5, 10, 50]})
    assert [(p.num_directions, p.num_top_directions) for p in pts] == [(10, 10), (50, 50)]
    assert skipped == 0


def test_grid_errors_name_the_setting(tmp_path):
    with pytest.raises(ConfigError, match="grid ars_v2t.step_size"):
        expand("ars_v2t", ARSParams(), {"step_size": [-1.0]})
    with pytest.raises(ConfigError, match="unknown key"):
        expand("ars_v2t", ARSParams(), {"stepsize": [0.1]})
    with pytest.raises(ConfigError, match="no table for reinforce"):
        load_grid("paper", "mnist", ["reinforce"])
    bad = tmp_path / "g.toml"
    bad.write_text("[ars]\nstep_size = 0.1\n")
    with pytest.raises(ConfigError, match="non-empty list"):
        load_grid(str(bad), "linreg", ["ars_v2t"])
    with pytest.raises(ConfigError, match="allowed: paper, code"):
        load_grid("table1", "linreg", ["ars_v2t"])
    bad.write_text("[ars]\nstep_size = [0.1]\n[nosuch]\nstep_size = [0.1]\n")
    with pytest.raises(ConfigError, match=r"\[nosuch\] names no method"):
        load_grid(str(bad), "linreg", ["ars_v2t"])


# --------------------------------------------------------------------------------------
# seeds


def test_tuning_seeds_are_disjoint_from_evaluation_seeds(tmp_path):
    assert tuning_seeds("linreg", None) == TUNING_SEEDS
    assert tuning_seeds("lqr", None) == LQR_TUNING_SEEDS[:2]  # Table V: 2 seeds
    five = tuning_seeds("linreg", 5)
    assert five[:3] == TUNING_SEEDS and not set(five) & set(evaluation_seeds(200))
    five = tuning_seeds("lqr", 5)
    assert five[:3] == LQR_TUNING_SEEDS and len(set(five)) == 5
    assert not set(five) & set(lqr_seeds(100))
    with pytest.raises(ConfigError, match="Q30"):
        tuning_seeds("linreg", [283, 5488])
    # a lone number is a count: 5488 (an evaluation seed) is not 5,488 tuning seeds
    with pytest.raises(ConfigError, match="write it with a comma"):
        tuning_seeds("linreg", 5488)
    with pytest.raises(ConfigError, match="Q30"):
        tuning_seeds("lqr", [LQR_SEEDS[3]])
    # a tuned preset refuses its own tuning seeds as evaluation seeds
    from importlib import resources

    text = resources.files("actionspace.presets").joinpath("linreg.toml").read_text()
    preset = tmp_path / "tuned.toml"
    preset.write_text(text + "\n[tuning]\nseeds = [7151]\n")
    with pytest.raises(ConfigError, match="Q30"):
        linreg_config(10, ["ars_v2t"], 2, preset=str(preset))
    assert linreg_config(10, ["ars_v2t"], [5488], preset=str(preset)).seeds == (5488,)


# --------------------------------------------------------------------------------------
# selection


def _table():
    return pd.DataFrame({
        "grid_index": [0, 1, 2, 3, 4, 5, 6],
        "in_grid": [True, True, True, True, True, True, False],
        "seed_a": [1.0, 0.25, 0.5, 0.01, 0.5, 0.0, 0.125],
        "seed_b": [1.0, 0.75, 0.5, 0.01, 0.5, np.nan, 0.125],
        "n_diverged": [0, 0, 0, 1, 0, 0, 0]})


def test_selection_rule_ties_and_divergence():
    t = select(_table(), ["seed_a", "seed_b"], higher_is_better=False).set_index("grid_index")
    # 1, 2 and 4 tie at 0.5; 2 and 4 have std 0 < 1's 0.25; 2 precedes 4 in the grid
    assert t.chosen.sum() == 1 and t.loc[2, "chosen"]
    assert list(t.loc[[2, 4, 1, 0], "rank"]) == [1, 2, 3, 4]
    assert t.loc[1, "tied_with_chosen"] and t.loc[4, "tied_with_chosen"]
    # the diverged point (3) and the one with a non-finite seed (5) rank last, no score
    assert set(t.loc[[3, 5], "rank"]) == {5, 6} and t.loc[[3, 5], "score"].isna().all()
    assert t.loc[3, "any_diverged"] and t.loc[5, "any_diverged"]
    # a point outside the grid (the paper's, added for comparison) is never chosen
    assert not t.loc[6, "chosen"] and t.loc[6, "rank"] == 1
    up = select(_table(), ["seed_a", "seed_b"], higher_is_better=True).set_index("grid_index")
    assert up.loc[0, "chosen"] and up.loc[0, "rank"] == 1
    none = _table().assign(n_diverged=1)
    assert not select(none, ["seed_a", "seed_b"], False).chosen.any()


# --------------------------------------------------------------------------------------
# vectorised grid points are the same runs


def test_tuning_md_says_which_way_the_preset_differs():
    """A preset setting outside the grid that scores better than the chosen point is
    called better (it was called worse), for a loss and for an accuracy; a chosen value
    at the edge of its grid is named."""
    from actionspace.tune import Plan
    from actionspace.tune.tables import plan_entry, summary_markdown

    for higher, paper_score in ((False, 14.8), (True, 0.9)):
        chosen_score = 15.05 if not higher else 0.8
        points = [ARSParams(step_size=0.01), ARSParams(step_size=0.03), ARSParams()]
        plan = Plan("ars_v2t", None, None, ARSParams(), points, [True, True, False], 0)
        t = pd.DataFrame({"grid_index": [0, 1, 2], "in_grid": [True, True, False],
                          "is_paper": [False, False, True], "n_diverged": [0, 0, 0],
                          "seed_a": [chosen_score, chosen_score * (1.1 if not higher
                                                                   else 0.5), paper_score],
                          "samples_used": [10, 10, 10],
                          **{k: [getattr(p, k) for p in points]
                             for k in ("step_size", "num_directions", "num_top_directions",
                                       "perturbation")}})
        e = plan_entry(plan, select(t, ["seed_a"], higher), 1, higher)
        assert e["chosen"]["step_size"] == 0.01 and e["paper_better"]
        md = summary_markdown({"experiment": "linreg", "criterion": "c", "tuning_seeds": [1],
                               "tie_rule": "t", "tuning_samples": 30, "runs": 3, "grid": "g",
                               "plans": [e]})
        assert "better than the chosen one" in md and "worse" not in md
        assert "step_size = 0.01 (smallest of 2)" in md


def test_masked_top_b_equals_the_slice():
    r = np.random.default_rng(0)
    rp = jnp.asarray(np.round(r.normal(size=9), 1))  # rounded: ties in the ranking
    rm = jnp.asarray(np.round(r.normal(size=9), 1))
    d = jnp.asarray(r.normal(size=(9, 5)))
    key = jax.random.key(3)
    for b in (1, 4, 9):
        for one in (False, True):
            minus = rm[0] if one else rm
            for k in (None, key):
                want = top_b_step(rp, minus, d, b, True, k, one)
                got = top_b_step(rp, minus, d, jnp.int32(b), True, k, one)
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_points_runner_equals_separate_runs():
    cfg = linreg_config(DIM, ["ars_v2t", "reinforce"], [5488, 7151], 2_000)
    problem = make_problem(cfg)
    insts = [problem.make_instance(_instance_key(cfg, s)) for s in cfg.seeds]
    keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
    grid = np.array([0, 1_000, 2_000])
    cases = {"ars_v2t": {"step_size": [0.01, 0.05], "perturbation": [0.02, 0.04],
                         "num_top_directions": [10, 5]},
             "reinforce": {"lr": [0.03, 0.1], "exploration_std": [0.5, 0.3]}}
    for m, vals in cases.items():
        spec, base = get_method(m), cfg.methods[m]
        per = 20 if m == "ars_v2t" else 512
        r = Runner(problem, None, None, cfg.divergence_factor,
                   build=lambda h, spec=spec, base=base: spec.build(
                       problem, with_values(base, h), cfg.protocol))
        pts = {k: np.array(v) for k, v in vals.items()}
        metric, samples, _ = r.run(stack_instances(insts), keys, grid, per, points=pts)
        assert metric.shape == (2, 2, 3)
        for p in range(2):
            hp = with_values(base, {k: v[p] for k, v in vals.items()})
            est, opt = spec.build(problem, hp, cfg.protocol)
            one, s1, _ = Runner(problem, est, opt, cfg.divergence_factor).run(
                stack_instances(insts), keys, grid, per)
            np.testing.assert_allclose(metric[:, p], one, rtol=1e-9)
            assert (samples[:, p] == s1).all()


def test_lqr_points_loop_equals_separate_loops():
    from actionspace.experiments.lqr import build_systems, lqr_config, make_loop, seed_keys
    from actionspace.methods import build_episodic as build_learner

    cfg = lqr_config([5], 4, None, ["ars_v1t"], [1, 2], 4_000)
    kds = seed_keys(cfg.seeds)
    systems, js, _, _ = build_systems(kds, 4, 1, cfg.protocol, 5)
    base = cfg.methods["ars_v1t"]
    vals = {"step_size": [0.03, 0.01], "perturbation": [0.02, 0.03],
            "num_top_directions": [10, 5]}
    loop = make_loop(None, cfg.protocol, 4_000 // 200 + 1, None,
                     build=lambda h: build_learner("ars_v1t", with_values(base, h),
                                                   cfg.protocol))
    got = loop(systems, js[:, 4], kds, 5, 4_000,
               points={k: np.array(v) for k, v in vals.items()})
    for p in range(2):
        hp = with_values(base, {k: v[p] for k, v in vals.items()})
        one = make_loop(build_learner("ars_v1t", hp, cfg.protocol), cfg.protocol,
                        4_000 // 200 + 1, None)(systems, js[:, 4], kds, 5, 4_000)
        for a, b in zip(got, one):
            np.testing.assert_allclose(np.asarray(a)[p], np.asarray(b), rtol=1e-9)


# --------------------------------------------------------------------------------------
# executors, tuned preset, resume


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid.toml"
    path.write_text(GRID)
    return str(path)


def _tune(out, grid_file, executor, **kw):
    return tune("linreg", out, dim=DIM, grid=grid_file, threshold=800, executor=executor,
                workers=2, points_per_job=1, progress=False, **kw)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_executors_give_identical_tables(tmp_path, grid_file):
    import ray

    tables = {}
    for ex in ("inline", "processes", "ray"):
        if ex == "ray":
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            _tune(tmp_path / ex, grid_file, ex)
        finally:
            if ex == "ray":
                ray.shutdown()
        tables[ex] = (tmp_path / ex / "tuning.csv").read_text()
        assert len(list((tmp_path / ex / "jobs").glob("*.json"))) == 5  # 4 + the paper's
    assert tables["inline"] == tables["processes"] == tables["ray"]
    # `run` through the pool writes the same curves as inline
    cfg = linreg_config(DIM, ["sgd", "ars_v2t"], 2, 2_000, grid_points=4)
    run_config(cfg, tmp_path / "run-inline")
    run_config(cfg, tmp_path / "run-pool", executor="processes", workers=2)
    a = pd.read_csv(tmp_path / "run-inline" / "curves.csv")
    b = pd.read_csv(tmp_path / "run-pool" / "curves.csv")
    pd.testing.assert_frame_equal(a, b)

    # the chosen setting as a preset: `run --preset` uses it and refuses the tuning seeds
    preset = tmp_path / "inline" / "tuned.toml"
    chosen = pd.read_csv(tmp_path / "inline" / "tuning.csv").query("chosen").iloc[0]
    cfg = linreg_config(DIM, ["ars_v2t"], 2, preset=str(preset))
    hp = cfg.methods["ars_v2t"]
    assert (hp.step_size, hp.num_directions) == (chosen.step_size, chosen.num_directions)
    assert tomllib.loads(preset.read_text())["tuning"]["seeds"] == list(TUNING_SEEDS)
    with pytest.raises(ConfigError, match="Q30"):
        linreg_config(DIM, ["ars_v2t"], [283], preset=str(preset))


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"spawn_main" in cmd:
            out.append(int(d.name))
    return out


def test_resume_after_a_killed_worker(tmp_path, grid_file):
    exe = [sys.executable, "-m", "actionspace.cli"]
    out = tmp_path / "killed"
    cmd = exe + ["tune", "linreg", "--dim", str(DIM), "--grid", grid_file, "--threshold",
                 "20000", "--executor", "processes", "--workers", "1", "--points-per-job",
                 "1", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    jobs = out / "jobs"
    t0 = time.time()
    while not (jobs.exists() and any(jobs.glob("*.json"))):
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < 120
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert workers
    for w in workers:
        os.kill(w, 9)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    assert "rerun" in err or "run the same command again" in err
    done = len(list(jobs.glob("*.json")))
    assert 1 <= done < 5  # killed mid-sweep: some jobs finished, not all
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert len(list(jobs.glob("*.json"))) == 5
    # the same tables as one uninterrupted run
    whole = tmp_path / "whole"
    tune("linreg", whole, dim=DIM, grid=grid_file, threshold=20000, executor="inline",
         points_per_job=1, progress=False)
    assert (out / "tuning.csv").read_text() == (whole / "tuning.csv").read_text()
    assert (out / "tuned.toml").read_text().split("command")[0] == \
        (whole / "tuned.toml").read_text().split("command")[0]


def test_cli_tune_rejects_bad_input_before_work(tmp_path, capsys):
    from actionspace.cli import main

    assert main(["tune", "linreg", "--grid", "nope", "--out", str(tmp_path)]) == 2
    assert "allowed: paper, code" in capsys.readouterr().err
    assert main(["tune", "linreg", "--tuning-seeds", "5488,283", "--out", str(tmp_path)]) == 2
    assert "Q30" in capsys.readouterr().err
    assert main(["tune", "mnist", "--executor", "inline", "--ray-address", "auto",
                 "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "jobs").exists()
    capsys.readouterr()
    # regret runs in this process (one vmapped pass): it has no --executor to set
    assert main(["run", "regret", "--executor", "processes", "--out", str(tmp_path)]) == 2
    assert "unrecognized arguments: --executor" in capsys.readouterr().err


def test_a_damaged_tuning_job_is_set_aside_and_redone(tmp_path, grid_file, capsys):
    out = tmp_path / "t"
    first = _tune(out, grid_file, "inline")
    jobs = sorted((out / "jobs").glob("*.json"))
    jobs[0].write_bytes(jobs[0].read_bytes()[:50])  # truncated
    rec = json.loads(jobs[1].read_text())
    rec["key"] = "another job"
    jobs[1].write_text(json.dumps(rec))
    capsys.readouterr()
    again = _tune(out, grid_file, "inline")
    err = capsys.readouterr().err
    assert err.count("moved to") == 2 and "Traceback" not in err
    assert len(list((out / "damaged" / "jobs").glob("*.json"))) == 2
    pd.testing.assert_frame_equal(first, again)


# --------------------------------------------------------------------------------------
# tune gym


def test_the_followups_mujoco_grids_tie_b_to_n():
    from actionspace.estimators.episodic import ExActParams
    from actionspace.gymtune import grid_points, load_gym_grid

    g = load_gym_grid("code", "Swimmer-v5", ["ars_v1t", "exact_coord"])
    for m, base in (("ars_v1t", ARSParams()), ("exact_coord", ExActParams())):
        pts = grid_points(m, base, g[m])
        assert len(pts) == 5 * 3 * 4  # tune_mujoco_*.py: steps x directions x perturbations
        assert all(p.num_top_directions == p.num_directions for p in pts)
    with pytest.raises(ConfigError, match="HalfCheetah, Swimmer only"):
        load_gym_grid("code", "Pendulum-v1", ["ars_v1t"])


def test_tune_gym_chooses_per_horizon_and_run_gym_applies_it(tmp_path):
    from actionspace.experiments.gym import gym_config
    from actionspace.gymtune import tune_gym

    grid = tmp_path / "g.toml"
    grid.write_text("[ars]\nstep_size = [0.001, 0.05]\n")
    out = tmp_path / "t"
    kw = dict(horizons=[2, 3], methods=["ars_v1t"], grid=str(grid), seeds=2, budget=40,
              sets=["run.eval_episodes=2", "ars_v1t.num_directions=2",
                    "ars_v1t.num_top_directions=2"])
    t = tune_gym("Pendulum-v1", out, **kw)
    assert len(t) == 4 and set(t.horizon) == {2, 3}
    assert t.groupby("horizon").chosen.sum().eq(1).all()
    assert {"seed_10000", "seed_10001", "score", "rank"} <= set(t.columns)
    runs = sorted((out / "jobs").glob("*.json"))
    assert len(runs) == 8  # 2 horizons x 2 points x 2 tuning seeds
    again = tune_gym("Pendulum-v1", out, **kw)  # everything stored: nothing reruns
    assert sorted((out / "jobs").glob("*.json")) == runs and again.equals(t)
    tuned = str(out / "tuned.toml")
    from actionspace.experiments.gym import gym_horizons

    assert gym_horizons(tuned, None) == [2, 3]  # the preset runs the horizons it tuned
    for h in (2, 3):
        best = t[(t.horizon == h) & t.chosen].iloc[0]
        cfg = gym_config("Pendulum-v1", horizon=h, methods=["ars_v1t"], preset=tuned, budget=40)
        assert cfg.methods["ars_v1t"].step_size == best.step_size
    with pytest.raises(ConfigError, match="Q30"):
        gym_config("Pendulum-v1", horizon=2, methods=["ars_v1t"], preset=tuned, budget=40,
                   seeds=[10_001])
    with pytest.raises(ConfigError, match="evaluation seeds"):
        tune_gym("Pendulum-v1", tmp_path / "u", **{**kw, "seeds": [1, 2]})
