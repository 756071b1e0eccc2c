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


def test_jax_example_main(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("jax_drift_example",
                                                  ROOT / "examples" / "jax_drift.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--budget", "1000", "--seeds", "1", "--out", str(tmp_path)]) == 0
    s = pd.read_csv(tmp_path / "summary.csv")
    assert set(s.method) == {"ars_v1t", "reinforce", "exact"} and s.final.notna().all()
