"""Faults of a user's environment stop the run with one line naming the environment, the
call, the step and what was wrong (exit 2, no traceback unless --debug), leave no
checkpoint behind, and are told apart from a method that diverges."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actionspace.cli import main
from actionspace.config import RunFault
from actionspace.envs.faults import EnvFault, check_episodes
from actionspace.problems.gym import EnvList

ENV = f"{Path(__file__).resolve().parent / 'envs' / 'faulty.py'}:Faulty"
SAYS = {"step_raises": r"step 4 of the episode from reset\(seed=\d+\) raised ValueError: "
                       "the simulator lost its state",
        "step_old_api": r"step 4 .* returned a tuple of 4 \(the old gym API",
        "obs_shape": r"step 4 .* returned an observation of shape \(4,\); its "
                     r"observation_space has shape \(3,\)",
        "obs_nan": r"step 4 .* returned a non-finite observation \(component 0 is nan\) "
                   "for a finite action",
        "reward_inf": r"step 4 .* returned the reward inf for a finite action",
        "reward_array": r"step 4 .* returned a reward of shape \(2,\); a reward is one number",
        "reset_raises": r"reset\(seed=\d+\) raised RuntimeError: the simulator did not start",
        "reset_old_api": r"reset\(seed=\d+\) returned ndarray of shape \(3,\); gymnasium's "
                         r"reset returns \(observation, info\)",
        "reset_obs_shape": r"reset\(seed=\d+\) returned an observation of shape \(5,\)",
        "reset_nan": r"reset\(seed=\d+\) returned a non-finite observation"}


def _run(out, fault, train_only, *extra):
    kw = json.dumps({"fault": fault, "train_only": train_only})
    return main(["run", "gym", "--env", ENV, "--env-kwargs", kw, "--horizon", "20",
                 "--seeds", "1", "--methods", "ars_v1t", "--budget", "2000", "--quiet",
                 "--out", str(out), *extra])


def test_every_fault_of_the_environment_is_one_line_and_leaves_no_checkpoint(
        tmp_path, capsys):
    import re

    assert _run(tmp_path / "fine", "none", False) == 0
    capsys.readouterr()
    # the same --out with a setting changed: two runs, told apart by that setting
    assert _run(tmp_path / "fine", "none", False, "--set", "ars_v1t.step_size=0.3") == 0
    for table in ("summary.csv", "curves.csv"):
        df = pd.read_csv(tmp_path / "fine" / table)
        assert sorted(df["hp.step_size"].unique()) == [0.03, 0.3], table
    assert len(list((tmp_path / "fine" / "policies").glob("ars_v1t-H20-seed0-*.npz"))) == 2
    capsys.readouterr()
    # met first by the evaluation episodes (the runner's own loop) or by the training
    # episodes (the oracle's), for every kind of fault
    for train_only in (False, True):
        for fault, says in SAYS.items():
            out = tmp_path / f"{fault}-{train_only}"
            assert _run(out, fault, train_only) == 2, fault
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and err[0].startswith("actionspace: error: "), err
            assert f"{ENV}: " in err[0] and re.search(says, err[0]), (fault, err[0])
            assert not (out / "partial").exists() and not list(out.rglob("seed*.json"))
    with pytest.raises(EnvFault, match="lost its state"):  # --debug: the traceback
        _run(tmp_path / "debug", "step_raises", True, "--debug")


def test_the_oracle_loop_names_the_fault_and_a_diverged_action_is_the_methods():
    env = EnvList([lambda: _faulty("step_old_api")], name="mine")
    xs, rs, alive = np.zeros((20, 1, 3)), np.zeros((20, 1)), np.zeros((20, 1))
    with pytest.raises(EnvFault, match=r"mine: step 4 of the episode from reset\(seed=7\)"):
        env.episodes([7], lambda t, x, c: np.zeros((1, 1)), None, 0.0, xs, rs, alive)
    with pytest.raises(EnvFault, match=r"mine: step 4 of the episodes? from"):
        env.reset([7])
        for t in range(6):
            env.step(np.zeros((1, 1)), t, [7])
    assert issubclass(EnvFault, RunFault)
    # a non-finite state after a finite action is the environment's; after a non-finite
    # action (the method diverged) it is not: the stop rules judge that run
    xs, rs, alive = np.zeros((3, 1, 2)), np.zeros((3, 1)), np.ones((3, 1))
    xs[2, 0, 1] = np.nan
    finite = lambda t: np.zeros((1, 1))  # noqa: E731
    with pytest.raises(EnvFault, match=r"step 1 of the episode from reset\(seed=9\) returned "
                                       r"a non-finite observation \(component 1 is nan\)"):
        check_episodes("e", [9], xs, rs, alive, xs[0], finite)
    check_episodes("e", [9], xs, rs, alive, xs[0], lambda t: np.full((1, 1), np.inf))
    alive[2] = 0  # past the episode's end: never read
    check_episodes("e", [9], xs, rs, alive, xs[0], finite)


def _faulty(fault):
    from importlib.util import module_from_spec, spec_from_file_location

    path = Path(__file__).resolve().parent / "envs" / "faulty.py"
    spec = spec_from_file_location("faulty_env", path)
    mod = module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.Faulty(fault=fault)


def test_settings_that_cannot_mean_what_they_say_are_refused(tmp_path, capsys):
    for argv, says in (
            (["--env", "Pendulum-v1", "--horizon", "1000"],
             "Pendulum-v1 ends every episode after 200 steps"),
            (["--env", "Pendulum-v1", "--num-envs", "100000"],
             "num-envs = 100000: at most 40 episodes run at once"),
            (["--env", ENV, "--horizon", "10000000000", "--budget", "1000000000000000"],
             "GiB of memory")):
        assert main(["run", "gym", *argv, "--methods", "ars_v1t", "--seeds", "1",
                     "--quiet", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err
    assert not list(tmp_path.rglob("*.json"))


def test_an_exact_replay_mismatch_is_one_line(tmp_path, capsys):
    kw = json.dumps({"unseeded": True})
    for method in ("exact", "exact_coord"):
        assert main(["run", "gym", "--env", ENV, "--env-kwargs", kw, "--horizon", "20",
                     "--seeds", "1", "--methods", method, "--budget", "2000", "--quiet",
                     "--out", str(tmp_path / method)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "ExAct replays need an environment whose reset" in err[0]
        assert not (tmp_path / method / "partial").exists()
