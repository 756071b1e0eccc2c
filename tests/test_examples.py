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


def _env():
    return {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".cache" / "jax")}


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
    cli = Path(sys.executable).with_name("actionspace")
    subprocess.run([str(cli), "run", "gym", "--env", "examples/point_mass.py:PointMass",
                    "--methods", "ars_v1t,reinforce,exact", "--budget", "5000", "--seeds", "1",
                    "--set", "run.eval_every=500", "--out", str(tmp_path), "--quiet"],
                   check=True, cwd=ROOT, env=_env(), timeout=300, capture_output=True)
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
