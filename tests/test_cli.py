"""End to end through the CLI: outputs, skipping finished work, resume, validation."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from actionspace.cli import main
from actionspace.experiments.bandit import run_config
from actionspace.experiments.linreg import linreg_config
from actionspace.store import Store

SMALL = ["run", "linreg", "--dim", "6", "--seeds", "2", "--budget", "3000", "--grid-points",
         "10", "--methods", "sgd,reinforce,ars_v2t", "--quiet"]


def test_run_writes_every_output_and_a_second_run_does_no_work(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(SMALL + ["--out", str(out)]) == 0
    curves = pd.read_csv(out / "curves.csv")
    for col in ["experiment", "protocol", "method", "seed", "samples", "metric", "value", "dim"]:
        assert col in curves.columns
    assert set(curves.method) == {"sgd", "reinforce", "ars_v2t"}
    assert curves.groupby(["method", "seed"]).size().eq(11).all()  # 0 + 10 grid points
    assert (out / "linreg-d6.png").stat().st_size > 1000
    runs = sorted((out / "runs").rglob("*.json"))
    assert len(runs) == 6
    rec = json.loads(runs[0].read_text())
    assert rec["config"]["hyperparameters"] and rec["status"] == "finished"
    mtimes = {p: p.stat().st_mtime_ns for p in runs}
    # second invocation: nothing is recomputed
    assert main(SMALL[:-1] + ["--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count("already finished, skipped") == 3
    assert {p: p.stat().st_mtime_ns for p in runs} == mtimes


def test_a_run_is_reused_only_by_the_code_that_made_it(tmp_path, capsys, monkeypatch):
    """The run id hashes the package's code fingerprint: other code reruns every run, and
    the old files stay beside the new ones, told apart by their config's ``code``."""
    from actionspace import config, settings

    small = SMALL[:10] + ["--methods", "sgd", "--out", str(tmp_path / "o")]
    assert main(small) == 0
    first = {p.name for p in (tmp_path / "o" / "runs").rglob("*.json")}
    code = json.loads(next((tmp_path / "o" / "runs").rglob("*.json")).read_text())["config"]
    assert code["code"] == config.code_fingerprint() and len(code["code"]) == 12
    monkeypatch.setattr(settings, "code_fingerprint", lambda: "0123456789ab")
    capsys.readouterr()
    assert main(small) == 0
    assert "already finished" not in capsys.readouterr().err
    runs = list((tmp_path / "o" / "runs").rglob("*.json"))
    assert len(runs) == 2 * len(first)
    assert {json.loads(p.read_text())["config"]["code"] for p in runs} == \
        {code["code"], "0123456789ab"}


def test_interrupted_run_resumes_exactly(tmp_path):
    cfg = linreg_config(6, ["ars_v2t"], [21, 22], 6000, "faithful", grid_points=40)
    ref = run_config(cfg, tmp_path / "ref")

    calls = []

    def interrupting(method, n, budget):
        def on_chunk(done, total):
            calls.append(done)
            if done == 2:
                raise KeyboardInterrupt
        return on_chunk

    with pytest.raises(KeyboardInterrupt):
        run_config(cfg, tmp_path / "cut", progress=interrupting)
    assert list((tmp_path / "cut" / "partial").glob("*.npz")), "no checkpoint was left"
    assert not Store(tmp_path / "cut").read_runs()
    resumed = run_config(cfg, tmp_path / "cut")
    assert not list((tmp_path / "cut" / "partial").glob("*.npz"))
    key = ["method", "seed", "samples"]
    a = ref.sort_values(key)["value"].to_numpy()
    b = resumed.sort_values(key)["value"].to_numpy()
    np.testing.assert_array_equal(a, b)


def test_divergence_is_recorded_not_plotted(tmp_path):
    cfg = linreg_config(6, ["sgd"], 2, 2000, "faithful", ["sgd.lr=50"], grid_points=10)
    df = run_config(cfg, tmp_path)
    runs = Store(tmp_path).read_runs()
    assert all(r["status"] == "diverged" and r["diverged_at"] > 0 for r in runs)
    assert df["value"].isna().any()
    first_nan = df[df["value"].isna()]["samples_used"].min()
    assert first_nan == min(r["diverged_at"] for r in runs)


BAD = [
    (["--methods", "sgd,foo"], "methods = 'foo': unknown method"),
    (["--set", "ars_v2t.stepsize=0.1", "--methods", "ars_v2t"], "ars_v2t.stepsize"),
    (["--set", "ars_v2t.num_top_directions=20", "--methods", "ars_v2t"],
     "must be <= ars_v2t.num_directions (10)"),
    (["--budget", "0"], "budget = 0: must be a positive integer"),
    (["--budget", "-5"], "budget = -5"),
    (["--set", "sgd.lr=-1", "--methods", "sgd"], "sgd.lr = -1.0: must be a positive"),
    (["--set", "ars_v2t.step_size=0", "--methods", "ars_v2t"], "ars_v2t.step_size = 0.0"),
    (["--set", "protocol.loss=quarter"], "protocol.loss = 'quarter': allowed: half, full"),
    (["--set", "reinforce.lr=0.1", "--methods", "sgd"], "not in --methods"),
    (["--set", "nonsense"], "expected SECTION.KEY=VALUE"),
    (["--set", "ars_v1.num_top_directions=5", "--methods", "ars_v1"], "use ars_v1t"),
    (["--dim", "0"], "dim = 0"),
]


@pytest.mark.parametrize("extra,message", BAD)
def test_bad_input_names_setting_value_and_allowed(tmp_path, capsys, extra, message):
    dim = [] if "--dim" in extra else ["--dim", "6"]
    args = ["run", "linreg", "--out", str(tmp_path / "x"), "--quiet"] + dim + extra
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()  # rejected before any work started


def test_cli_help_and_argparse_errors_exit_2(capsys):
    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    for word in ["linreg", "mnist", "lqr", "gym", "regret", "estimator-norms", "linreg-dims"]:
        assert word in out
    # each experiment lists its own flags, and only those
    assert main(["run", "linreg", "--help"]) == 0
    out = capsys.readouterr().out
    for word in ["--dim", "--methods", "--seeds", "--budget", "--protocol", "--set", "--out"]:
        assert word in out
    assert "--env" not in out and "--mnist-dir" not in out
    assert main(["run", "lqr", "--help"]) == 0
    lqr = capsys.readouterr().out
    assert "--horizons" in lqr and "--grid-points" not in lqr
    # --seeds says which seeds each experiment uses: the paper's for the bandits, 0, 1, 2
    # ... for a gymnasium environment
    assert "5488" in " ".join(out.split())
    assert main(["run", "gym", "--help"]) == 0
    gym = " ".join(capsys.readouterr().out.split())
    assert "seeds 0, 1, 2" in gym and "5488" not in gym
    # the installed command: argparse's refusal is exit status 2
    exe = [sys.executable, "-m", "actionspace.cli"]
    bad = subprocess.run(exe + ["run", "linreg", "--protocol", "nope"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "invalid choice: 'nope'" in bad.stderr


def test_plot_command(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "not an output directory" in capsys.readouterr().err


def test_float32_runs(tmp_path):
    cfg = linreg_config(6, ["newton", "ars_v2t"], 1, 20000, "corrected", ["run.dtype=float32"],
                        grid_points=5)
    df = run_config(cfg, tmp_path)
    assert df["value"].notna().all()
    first = df.sort_values("samples").groupby("method")["value"].first()
    last = df.sort_values("samples").groupby("method")["value"].last()
    assert (last < first).all()


def test_ars_without_top_b_uses_every_direction():
    cfg = linreg_config(10, ["ars_v1", "ars_v2t"], 1, 1000, "faithful",
                        ["ars_v1.num_directions=20", "ars_v2t.num_top_directions=5"])
    assert cfg.methods["ars_v1"].num_top_directions == 20
    assert cfg.methods["ars_v2t"].num_top_directions == 5


def test_methods_lists_levels_and_presets(capsys):
    assert main(["methods", "--dim", "1000", "--protocol", "corrected"]) == 0
    out = capsys.readouterr().out
    table = out.split("\n\n")[0].splitlines()[1:]  # the registry's table, before the legend
    rows = {line.split()[0]: line.split(None, 2)[1:] for line in table}
    # one registry: each method once, with its level and every world it runs in
    assert rows["ars_v2t"][0] == "parameter" and rows["ars_v2t"][1].startswith(
        "linreg, mnist, gym ")
    assert rows["ars_v1t"][1].startswith("linreg, mnist, lqr, gym ")
    assert rows["exact_coord"][0] == "replay" and rows["exact_coord"][1].startswith("lqr, gym ")
    assert rows["natural_reinforce"][1].startswith("linreg ")  # MNIST refuses it
    assert rows["bgd"][1].startswith("regret ") and rows["ogd"][0] == "full"
    assert [line.split()[0] for line in table].count("reinforce") == 1
    assert "sgd                 lr=0.01, batch_size=64" in out  # Q17 under corrected
    assert "num_directions=200" in out


def test_a_jax_platform_this_machine_lacks_is_one_line(tmp_path):
    """JAX_PLATFORMS naming a platform that is not here: one line, exit 2 (importing the
    CLI starts no JAX backend, so the check comes before any work)."""
    import os

    env = {**os.environ, "JAX_PLATFORMS": "gpu"}
    done = subprocess.run([sys.executable, "-m", "actionspace.cli", "run", "linreg", "--dim",
                           "6", "--seeds", "1", "--quiet", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith("actionspace: error: JAX_PLATFORMS = 'gpu'")
