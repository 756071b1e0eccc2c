"""examples/: a user's own environment, defined in the example file, run through the API
(the file's main) and through the CLI, with ARS, REINFORCE and ExAct."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "point_mass.py"


def _env(as_users_run_it: bool = False):
    """The subprocesses' environment: the suite's (XLA at optimization level 0, the
    shared compilation cache, tests/conftest.py), or, ``as_users_run_it``, XLA at its
    default level with a cache of its own."""
    if not as_users_run_it:
        return {**os.environ, "JAX_COMPILATION_CACHE_DIR": os.environ.get(
            "JAX_COMPILATION_CACHE_DIR", str(ROOT / ".cache" / "jax"))}
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
    return {**env, "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".cache" / "jax-default")}


def _check(out: Path, methods: set[str]) -> None:
    s = pd.read_csv(out / "summary.csv")
    assert set(s.method) == methods and set(s.status) == {"finished"}
    assert (s.samples_used <= 5000).all() and s.final.notna().all()
    assert (out / "gym.png").exists() and (out / "curves.csv").exists()


def test_example_through_the_api(tmp_path):
    subprocess.run([sys.executable, str(EXAMPLE), "--budget", "5000", "--seeds", "1",
                    "--out", str(tmp_path)], check=True, cwd=ROOT, env=_env(), timeout=300,
                   capture_output=True)
    _check(tmp_path, {"ars_v1t", "reinforce", "exact"})


def test_example_through_the_cli(tmp_path):
    """Run as a user runs it (XLA at its default optimization level)."""
    cli = Path(sys.executable).with_name("actionspace")
    subprocess.run([str(cli), "run", "gym", "--env", "examples/point_mass.py:PointMass",
                    "--methods", "ars_v1t,reinforce,exact", "--budget", "5000", "--seeds", "1",
                    "--set", "run.eval_every=500", "--out", str(tmp_path), "--quiet"],
                   check=True, cwd=ROOT, env=_env(as_users_run_it=True), timeout=300,
                   capture_output=True)
    _check(tmp_path, {"ars_v1t", "reinforce", "exact"})
    # the saved policies, evaluated by `actionspace eval` in a fresh process and by a
    # plain gymnasium loop here (NumPy reads the file), give the same returns
    subprocess.run([str(cli), "eval", str(tmp_path), "--episodes", "3", "--seed", "7",
                    "--which", "best", "--out", str(tmp_path / "eval.csv")],
                   check=True, cwd=ROOT, env=_env(), timeout=300, capture_output=True)
    ev = pd.read_csv(tmp_path / "eval.csv")
    assert len(ev) == 3 and set(ev.method) == {"ars_v1t", "reinforce", "exact"}
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location("point_mass_plain", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for row in ev.itertuples():
        with np.load(tmp_path / "policies" / row.file, allow_pickle=False) as z:
            K, horizon = z["best_gain"], int(z["horizon"])
            assert not z["best_obs_mean"].size and bool(z["bias"])
        env = module.PointMass()
        returns = []
        for i in range(3):
            x, _ = env.reset(seed=7 + i)
            total = 0.0
            for _ in range(horizon):
                x, r, term, trunc, _ = env.step(K @ np.append(x, 1.0))
                total += float(r)
                if term or trunc:
                    break
            returns.append(total)
        assert [float(v) for v in row.returns.split()] == returns


def test_jax_example_main(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("jax_drift_example",
                                                  ROOT / "examples" / "jax_drift.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--budget", "1000", "--seeds", "1", "--out", str(tmp_path)]) == 0
    s = pd.read_csv(tmp_path / "summary.csv")
    assert set(s.method) == {"ars_v1t", "reinforce", "exact"} and s.final.notna().all()


def test_own_method_through_the_api_and_the_cli_with_workers(tmp_path):
    """examples/hill_climb.py registers a method of its own: its main (the API, inline)
    and the CLI with --plugin on two spawned workers give the same curves; editing the
    file reruns its runs (their config carries the file's digest), not ARS's."""
    import json
    import shutil

    subprocess.run([sys.executable, str(ROOT / "examples" / "hill_climb.py"), "--budget",
                    "3000", "--seeds", "2", "--out", str(tmp_path / "api")], check=True,
                   cwd=ROOT, env=_env(), timeout=300, capture_output=True)
    plugin = tmp_path / "hill_climb.py"
    shutil.copy(ROOT / "examples" / "hill_climb.py", plugin)
    cli = Path(sys.executable).with_name("actionspace")
    cmd = [str(cli), "run", "gym", "--env", "examples/point_mass.py:PointMass", "--plugin",
           str(plugin), "--methods", "ars_v1t,hill_climb", "--budget", "3000", "--seeds", "2",
           "--set", "ars_v1t.perturbation=0.5", "--set", "ars_v1t.step_size=0.05",
           "--set", "run.eval_every=1000", "--executor", "processes", "--workers", "2",
           "--out", str(tmp_path / "cli")]
    subprocess.run(cmd, check=True, cwd=ROOT, env=_env(), timeout=300, capture_output=True)
    key = ["method", "seed", "samples"]
    a, b = (pd.read_csv(tmp_path / d / "curves.csv").sort_values(key).reset_index(drop=True)
            for d in ("api", "cli"))
    assert set(a.method) == {"ars_v1t", "hill_climb"}
    pd.testing.assert_frame_equal(a[key + ["value"]], b[key + ["value"]])
    recs = [json.loads(p.read_text()) for p in (tmp_path / "cli" / "runs").rglob("*.json")]
    codes = {r["method"]: r["config"].get("method_code") for r in recs}
    assert codes["ars_v1t"] is None and len(codes["hill_climb"]) == 12
    assert all(len(r["config"]["env_code"]) == 12 for r in recs)  # the point mass's file
    plugin.write_text(plugin.read_text() + "\n# edited\n")
    err = subprocess.run(cmd, check=True, cwd=ROOT, env=_env(), timeout=300,
                         capture_output=True, text=True).stderr
    assert err.count("ars_v1t seed") == err.count("already finished") == 2
    assert "hill_climb seed 0: finished" in err
    assert len(list((tmp_path / "cli" / "runs").rglob("*.json"))) == 6
    bad = subprocess.run([str(cli), "run", "gym", "--env", "examples/point_mass.py:PointMass",
                          "--methods", "hill_climb", "--out", str(tmp_path / "x")],
                         cwd=ROOT, env=_env(), timeout=300, capture_output=True, text=True)
    assert bad.returncode == 2 and "--plugin" in bad.stderr


def test_register_refuses_what_it_cannot_run():
    import pytest

    from actionspace.config import ConfigError
    from actionspace.estimators.parameter import ARSParams
    from actionspace.methods import METHODS, Build, Method, method_code, register

    def build(hp, protocol, policy):
        return None

    ok = Method("my_search", "parameter", "my_search", "a test method",
                episodic=Build(ARSParams, build, compiled=False))
    for bad, what in [(Method("ars_v1t", "parameter", "ars", "", episodic=ok.episodic),
                       "already registered"),
                      (Method("My-Search", "parameter", "x", "", episodic=ok.episodic),
                       "lower-case"),
                      (Method("my_search", "telepathy", "x", "", episodic=ok.episodic),
                       "allowed: full, action, replay, parameter"),
                      (Method("my_search", "parameter", "x", ""), "bandit and / or"),
                      (Method("my_search", "parameter", "x", "", episodic=Build(dict, build)),
                       "is a dataclass")]:
        with pytest.raises(ConfigError, match=what):
            register(bad)
    assert method_code("ars_v1t") == {}
    try:
        assert register(ok) is ok and METHODS["my_search"] is ok
        assert register(ok) is ok  # the same file's method again: replaced
        assert len(method_code("my_search")["method_code"]) == 12  # this test file's digest
    finally:
        METHODS.pop("my_search", None)


def test_a_plugin_that_does_not_import_is_a_one_line_error(tmp_path):
    import pytest

    from actionspace.config import ConfigError
    from actionspace.plugins import PLUGINS, load_plugin

    bad = tmp_path / "mine.py"
    bad.write_text("import os\n\nx = undefined_name\n")
    with pytest.raises(ConfigError, match=r"NameError: .*undefined_name.* \(mine.py, line 3\)"):
        load_plugin(str(bad))
    bad.write_text("def f(:\n")
    with pytest.raises(ConfigError, match=r"SyntaxError: invalid syntax \(mine.py, line 1\)$"):
        load_plugin(str(bad))
    with pytest.raises(ConfigError, match="no file"):
        load_plugin(str(tmp_path / "none.py"))
    assert str(bad) not in PLUGINS


PLAIN_SGD = '''
from dataclasses import dataclass

import optax

from actionspace.estimators import SGD
from actionspace.methods import Build, Method, register


@dataclass(frozen=True)
class PlainSGDParams:  # no validate, no traced: both optional
    lr: float = 0.01
    batch_size: int = 32
    momentum: float = 0.0


register(Method("plain_sgd", "full", "plain_sgd", "SGD without momentum",
                bandit=Build(PlainSGDParams, lambda problem, hp, protocol:
                             (SGD(hp), optax.sgd(hp.lr)))))
'''


def test_a_bandit_method_of_your_own_runs_and_tunes(tmp_path):
    """A bandit plugin method without ``validate`` or ``traced``: `tune linreg` grids it
    (one compiled program per point) and `run linreg` runs it."""
    plugin = tmp_path / "plain_sgd.py"
    plugin.write_text(PLAIN_SGD)
    (tmp_path / "grid.toml").write_text("[plain_sgd]\nlr = [0.001, 0.01]\n")
    cli = Path(sys.executable).with_name("actionspace")
    subprocess.run([str(cli), "tune", "linreg", "--dim", "6", "--methods", "plain_sgd",
                    "--grid", str(tmp_path / "grid.toml"), "--plugin", str(plugin),
                    "--threshold", "2000", "--executor", "inline", "--out",
                    str(tmp_path / "tune"), "--quiet"],
                   check=True, cwd=ROOT, env=_env(), timeout=300, capture_output=True)
    t = pd.read_csv(tmp_path / "tune" / "tuning.csv")
    assert sorted(t.lr) == [0.001, 0.01] and t.score.notna().all()
    subprocess.run([str(cli), "run", "linreg", "--dim", "6", "--seeds", "2", "--budget",
                    "2000", "--grid-points", "4", "--methods", "plain_sgd", "--plugin",
                    str(plugin), "--out", str(tmp_path / "run"), "--quiet"],
                   check=True, cwd=ROOT, env=_env(), timeout=300, capture_output=True)
    c = pd.read_csv(tmp_path / "run" / "curves.csv")
    assert set(c.method) == {"plain_sgd"} and c.value.notna().all()


def test_a_bandit_problem_of_your_own_is_one_file(tmp_path, capsys):
    """examples/iris_bandit.py: a Problem subclass in one file runs with every method of
    its information levels from the CLI (``run FILE.py:Class``) and the API (the same
    numbers), is tuned by ``tune FILE.py:Class`` (the default grid), and the tuned preset
    runs; editing the file reruns its runs (its digest is in their config)."""
    import shutil
    import tomllib

    import actionspace
    from actionspace.cli import main

    problem = tmp_path / "iris_bandit.py"
    shutil.copy(ROOT / "examples" / "iris_bandit.py", problem)
    target = f"{problem}:Iris"
    small = ["--seeds", "2", "--budget", "3000", "--grid-points", "4", "--quiet"]
    assert main(["run", target, *small, "--out", str(tmp_path / "cli")]) == 0
    assert "final values at the budget" in capsys.readouterr().out
    cli = pd.read_csv(tmp_path / "cli" / "curves.csv")
    assert set(cli.method) == {"sgd", "reinforce", "ars_v2t"}
    assert set(cli.experiment) == {"iris"} and cli.value.between(0, 1).all()
    assert (tmp_path / "cli" / "iris.png").exists()
    api = actionspace.run(target, seeds=2, budget=3000, grid_points=4, out=tmp_path / "api")
    key = ["method", "seed", "samples"]
    pd.testing.assert_series_equal(cli.sort_values(key).value.reset_index(drop=True),
                                   api.sort_values(key).value.reset_index(drop=True))
    assert main(["tune", target, "--methods", "reinforce", "--grid", "default",
                 "--threshold", "2000", "--tuning-seeds", "2", "--executor", "inline",
                 "--out", str(tmp_path / "tune"), "--quiet"]) == 0
    t = pd.read_csv(tmp_path / "tune" / "tuning.csv")
    assert sorted(t[t.in_grid].lr) == [0.003, 0.009, 0.03, 0.09, 0.3]  # x 0.1 ... 10 of 0.03
    chosen = t[t.chosen].iloc[0]
    preset = tmp_path / "tune" / "tuned.toml"
    assert tomllib.loads(preset.read_text())["methods"]["reinforce"]["lr"] == chosen.lr
    assert main(["run", target, "--methods", "reinforce", "--preset", str(preset), *small,
                 "--out", str(tmp_path / "tuned")]) == 0
    rec = next((tmp_path / "tuned" / "runs").rglob("*.json")).read_text()
    assert f'"lr": {chosen.lr}' in rec and '"problem_code"' in rec
    capsys.readouterr()
    problem.write_text(problem.read_text() + "\n# edited\n")
    assert main(["run", target, "--methods", "sgd", *small[:-1], "--out",
                 str(tmp_path / "cli")]) == 0
    assert "already finished" not in capsys.readouterr().err  # the file changed: rerun
