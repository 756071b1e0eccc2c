"""Trust at the edges: damaged stores are set aside and recomputed, bad presets, outputs,
budgets, sizes and ``--set`` values are refused in one line before any work, downloads
must be the official files, and written files honour the umask."""

import gzip
import json
import os
import stat
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actionspace import api
from actionspace.cli import main
from actionspace.config import ConfigError, coerce, parse_value
from actionspace.data import IDX_FILES, write_idx
from actionspace.experiments import bandit
from actionspace.store import Store, atomic_write_text

RUN = ["run", "linreg", "--dim", "6", "--seeds", "2", "--budget", "3000", "--grid-points",
       "10", "--methods", "sgd,ars_v2t", "--quiet"]


def _values(out: Path) -> np.ndarray:
    df = pd.read_csv(out / "curves.csv").sort_values(["method", "seed", "samples"])
    return df["value"].to_numpy()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One finished store: its curves are what every repaired store must give again."""
    out = tmp_path_factory.mktemp("ref") / "o"
    assert main(RUN + ["--out", str(out)]) == 0
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    return lines[0]


# ---------------------------------------------------------------------------------------
# 1. damaged run files and checkpoints


def _damage(path: Path, how: str) -> None:
    if how == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    elif how == "garbage":
        path.write_bytes(b"\xff\xfe\x00garbage" * 10)
    elif how == "missing_key":
        rec = json.loads(path.read_text())
        del rec["values"]
        path.write_text(json.dumps(rec))
    elif how == "short_curve":
        rec = json.loads(path.read_text())
        rec["values"] = rec["values"][:5]
        path.write_text(json.dumps(rec))
    elif how == "wrong_hash":
        rec = json.loads(path.read_text())
        rec["config"]["budget"] = 1
        path.write_text(json.dumps(rec))
    elif how == "empty":
        path.write_bytes(b"")
    elif how in ("nan_value", "other_metric"):  # a value no run writes, another's metric
        rec = json.loads(path.read_text())
        if how == "nan_value":
            rec["values"][2] = float("nan")
        else:
            rec["metric"] = "accuracy"
        path.write_text(json.dumps(rec))


@pytest.mark.parametrize("how", ["truncated", "garbage", "missing_key", "short_curve",
                                 "wrong_hash", "empty", "nan_value", "other_metric"])
def test_damaged_run_file_is_set_aside_and_recomputed(reference, tmp_path, capsys, how):
    out = _copy(reference, tmp_path / "o")
    victim = sorted((out / "runs").rglob("*.json"))[1]
    rel = victim.relative_to(out)
    _damage(victim, how)
    # plot only reads the store: it names the file, goes on without it and moves nothing
    assert main(["plot", str(out)]) == 0
    err = capsys.readouterr().err
    assert str(victim) in err and "left out" in err and "Traceback" not in err
    assert victim.exists() and not (out / "damaged").exists()
    # run sets it aside and recomputes exactly that run (alone: the same numbers to
    # round-off)
    assert main(RUN + ["--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert str(victim) in err and "moved to" in err and "Traceback" not in err
    assert (out / "damaged" / rel).exists() and victim.exists()
    np.testing.assert_allclose(_values(out), _values(reference), rtol=1e-6)  # round-off


def test_has_run_counts_only_valid_files(reference, tmp_path):
    out = _copy(reference, tmp_path / "o")
    store = Store(out)
    runs = store.read_runs()
    assert len(runs) == 4
    r = runs[0]
    key = (r["experiment_id"], r["protocol"], r["method"], r["seed"], r["config_hash"])
    assert store.has_run(*key)
    path = store.run_path(*key)
    rec = json.loads(path.read_text())
    rec["seed"] = rec["seed"] + 1  # a valid record filed under the wrong name
    path.write_text(json.dumps(rec))
    assert not store.has_run(*key)
    assert len(store.read_runs()) == 3


def _interrupted(out: Path, cfg=None) -> Path:
    """A store with a checkpoint after 1 of its chunks: of ``cfg``'s run, by default
    ars_v2t's."""
    cfg = cfg or api.linreg_config(6, ["ars_v2t"], 2, 3000, "faithful", grid_points=30)

    def cut(method, n, budget):
        def on_chunk(done, total):
            if done == 1:
                raise KeyboardInterrupt
        return on_chunk

    with pytest.raises(KeyboardInterrupt):
        api.run_config(cfg, out, progress=cut)
    (part,) = (out / "partial").glob("*.npz")
    return part


@pytest.mark.parametrize("how", ["garbage", "next_chunk_out_of_range", "wrong_shape"])
def test_damaged_checkpoint_is_set_aside_and_recomputed(tmp_path, capsys, how):
    cfg = api.linreg_config(6, ["ars_v2t"], 2, 3000, "faithful", grid_points=30)
    ref = api.run_config(cfg, tmp_path / "ref").sort_values(["seed", "samples"])
    out = tmp_path / "cut"
    part = _interrupted(out)
    if how == "garbage":
        part.write_bytes(b"PK\x03\x04 not a zip")
    else:
        with np.load(part) as z:
            arrays = dict(z)
        if how == "next_chunk_out_of_range":
            arrays["next_chunk"] = np.int64(8)  # the run has 4 chunks
        else:
            arrays["leaf1"] = arrays["leaf1"][:, :3]  # leaf0 is the checkpoint's identity
        np.savez(part, **arrays)
    capsys.readouterr()
    df = api.run_config(cfg, out).sort_values(["seed", "samples"])
    err = capsys.readouterr().err
    assert "checkpoint" in err and "moved to" in err
    assert list((out / "damaged").rglob("*.npz"))
    np.testing.assert_array_equal(df["value"].to_numpy(), ref["value"].to_numpy())
    assert all(len(r["values"]) == 31 for r in Store(out).read_runs())
    assert not (out / "partial").exists()  # no empty partial/ left behind


# ---------------------------------------------------------------------------------------
# 2. presets


LINREG_PRESET = (Path(api.__file__).parent / "presets" / "linreg.toml").read_text()


def _preset(tmp_path: Path, kind: str) -> str:
    p = tmp_path / f"{kind}.toml"
    if kind == "missing":
        return str(p)
    if kind == "folder":
        p.mkdir()
    elif kind == "not_toml":
        p.write_text("x = [")
    elif kind == "binary":
        p.write_bytes(b"\xff\xfe\x00\x01")
    elif kind == "empty":
        p.write_text("")
    elif kind == "no_protocol":
        p.write_text("[experiment]\nbudget = 1000\n[d10.sgd]\nlr = 0.1\n")
    elif kind == "no_dims":
        p.write_text('[protocol.faithful]\nloss = "half"\n')
    elif kind == "typo_table":
        p.write_text(LINREG_PRESET + "\n[d10.sdg]\nlr = 0.5\n")
    elif kind == "typo_key":
        p.write_text(LINREG_PRESET.replace("ridge = 1e-8", "rigde = 1e-8", 1))
    elif kind == "typo_top":
        p.write_text(LINREG_PRESET + "\n[experimnet]\nbudget = 5\n")
    elif kind == "bad_value":
        p.write_text(LINREG_PRESET.replace("lr = 0.1", 'lr = "fast"', 1))
    elif kind == "no_such_protocol":
        p.write_text(LINREG_PRESET.replace("[protocol.faithful]", "[protocol.faithfull]"))
    return str(p)


PRESETS = {"missing": "no such file", "folder": "is a folder", "not_toml": "not valid TOML",
           "binary": "not a text file", "empty": "no [protocol.faithful]",
           "no_protocol": "no [protocol.faithful]", "no_dims": "no [dN.METHOD] tables",
           "typo_table": "[d10.sdg]", "typo_key": "rigde", "typo_top": "[experimnet]",
           "bad_value": "must be a number", "no_such_protocol": "unknown protocol"}


@pytest.mark.parametrize("kind", sorted(PRESETS))
def test_bad_preset_is_one_line(tmp_path, capsys, kind):
    out = tmp_path / "out"
    args = ["run", "linreg", "--dim", "10", "--seeds", "1", "--budget", "1000", "--quiet",
            "--preset", _preset(tmp_path, kind), "--out", str(out)]
    assert main(args) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("actionspace: error:") and PRESETS[kind] in line, line
    assert not out.exists()


def test_shipped_presets_and_tuned_ones_validate():
    from actionspace.lqr import lqr_config

    api.linreg_config(10, seeds=1)
    api.mnist_config(seeds=1)
    lqr_config(seeds=1)


# ---------------------------------------------------------------------------------------
# 3. --out checked before any work


def _no_work(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("work started before --out was checked")

    monkeypatch.setattr(bandit, "per_update", refuse)
    monkeypatch.setattr(bandit, "run_method", refuse)
    monkeypatch.setattr(bandit, "Runner", refuse)


def _read_only_dir() -> Path | None:
    for d in (Path("/sys/kernel"), Path("/sys")):
        try:
            fd, p = tempfile.mkstemp(dir=d)
        except OSError:
            return d
        os.close(fd)
        os.unlink(p)
    return None


@pytest.mark.parametrize("kind", ["file", "under_file", "read_only"])
@pytest.mark.parametrize("executor", ["inline", "processes"])
def test_bad_out_refused_before_any_work(tmp_path, capsys, monkeypatch, kind, executor):
    _no_work(monkeypatch)
    f = tmp_path / "a_file"
    f.write_text("keep me")
    if kind == "file":
        out, word = f, "is a file, not a folder"
    elif kind == "under_file":
        out, word = f / "sub", "is a file: the folder cannot be made"
    else:
        ro = _read_only_dir()
        if ro is None:
            pytest.skip("no read-only folder on this machine")
        out, word = ro / "actionspace-out", "cannot write there"
    args = RUN + ["--out", str(out), "--executor", executor]
    assert main(args) == 2
    line = _one_line(capsys.readouterr().err)
    assert word in line and str(out) in line
    assert f.read_text() == "keep me"


def test_bad_out_refused_by_every_command(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    for args in (["run", "lqr", "--horizons", "10", "--seeds", "1", "--methods", "ars_v1t"],
                 ["run", "regret", "--dims", "2", "--rounds", "1000,2000", "--seeds", "1"],
                 ["tune", "linreg", "--dim", "6", "--tuning-seeds", "1"],
                 ["reproduce"]):
        assert main(args + ["--quiet", "--out", str(f)]) == 2, args
        assert "is a file, not a folder" in _one_line(capsys.readouterr().err)


# ---------------------------------------------------------------------------------------
# 4. runs that would make no update; 5. sizes


@pytest.mark.parametrize("extra,word", [
    (["--budget", "5"], "budget = 5: sgd draws 64 samples per update"),
    (["--set", "sgd.batch_size=100000"], "sgd draws 100000 samples per update"),
    (["--seeds", "20000"], "at most 9997 evaluation seeds"),
    (["--seeds", "1,99999999999999999999"], "0 .. 2^63 - 1"),
    (["--budget", "1e30"], "at most 1e+15 samples"),
    (["--dim", "1000000"], "GiB of memory even for one seed"),
    (["--dim", "3000", "--seeds", "2000"], "2000 seeds need about"),
])
def test_no_work_and_sizes_refused_before_work(tmp_path, capsys, monkeypatch, extra, word):
    out = tmp_path / "o"
    args = ["run", "linreg", "--dim", "6", "--seeds", "2", "--budget", "3000", "--methods",
            "sgd", "--quiet", "--out", str(out)]
    assert main(args + extra) == 2
    assert word in _one_line(capsys.readouterr().err)
    assert not (out / "runs").exists()


def test_lqr_sizes_refused(tmp_path, capsys):
    assert main(["run", "lqr", "--dim", "1000000", "--seeds", "1", "--quiet", "--out",
                 str(tmp_path)]) == 2
    assert "GiB of memory" in _one_line(capsys.readouterr().err)


# ---------------------------------------------------------------------------------------
# 6. typed --set


@pytest.mark.parametrize("exp,setting,word", [
    ("lqr", "run.curve_horizon=abc", "run.curve_horizon = 'abc': must be an integer"),
    ("lqr", "run.curve_horizon=1.5", "run.curve_horizon = 1.5: must be an integer"),
    ("lqr", "reinforce.init_log_std=true", "reinforce.init_log_std = True: must be a number"),
    ("lqr", "run.divergence_factor=big", "must be a number or none"),
    ("linreg", "sgd.lr=abc", "sgd.lr = 'abc': must be a number"),
    ("linreg", "sgd.batch_size=1.5", "sgd.batch_size = 1.5: must be an integer"),
    ("linreg", "sgd.lr=true", "must be a number"),
    ("linreg", "run.dtype=3", "run.dtype = 3: must be a string"),
    ("linreg", "protocol.instance_seed=1.5", "must be an integer or none"),
])
def test_set_values_are_typed(tmp_path, capsys, exp, setting, word):
    args = ["run", exp, "--seeds", "1", "--quiet", "--out", str(tmp_path / "o"),
            "--set", setting]
    args += ["--dim", "6", "--methods", "sgd"] if exp == "linreg" else \
        ["--horizons", "10", "--methods", "reinforce"]
    assert main(args) == 2
    assert word in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_coerce_converts_only_what_is_exact():
    assert coerce("x", "float", 1) == 1.0 and isinstance(coerce("x", "float", 1), float)
    assert coerce("x", "int", 1e5) == 100000 and isinstance(coerce("x", "int", 1e5), int)
    assert coerce("x", "int | None", None) is None
    assert coerce("x", "str", "a") == "a"
    # --set protocol.reinforce_baseline=none: the text none reads as None, a str field's
    # choice named "none" gets it back
    assert coerce("x", "str", parse_value("none")) == "none"
    for ftype, value in [("int", 1.5), ("int", True), ("float", "1"), ("str", 1),
                         ("float", None), ("int", float("inf"))]:
        with pytest.raises(ConfigError):
            coerce("x", ftype, value)


# ---------------------------------------------------------------------------------------
# 7. tune refuses --set on a key its grid searches


def test_tune_refuses_set_on_a_gridded_key(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tune", "linreg", "--dim", "10", "--set", "ars_v2t.step_size=0.1",
                 "--quiet", "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "ars_v2t.step_size" in line and "searched by this grid" in line
    assert not out.exists()


# ---------------------------------------------------------------------------------------
# 8. a download must be the official files


def test_short_download_is_refused_and_nothing_kept(tmp_path, capsys):
    mirror = tmp_path / "mirror"
    mirror.mkdir()
    rng = np.random.default_rng(0)
    for name, (_, ndim, _, _, _) in IDX_FILES.items():
        shape = (100, 28, 28) if ndim == 3 else (100,)
        write_idx(mirror / f"{name}.gz", rng.integers(0, 255, shape, dtype=np.uint8))
    dest = tmp_path / "mnist"
    assert main(["data", "mnist", "--download", str(dest), "--url",
                 mirror.resolve().as_uri()]) == 2
    err = capsys.readouterr().err
    assert "not the official" in err.strip().splitlines()[-1]
    assert not any(p.name.endswith(".gz") for p in dest.iterdir())  # nothing kept
    # a file already there that is not official is not "present and valid"
    for name in IDX_FILES:
        (dest / f"{name}.gz").write_bytes((mirror / f"{name}.gz").read_bytes())
    assert main(["data", "mnist", "--download", str(dest), "--url",
                 mirror.resolve().as_uri()]) == 2
    assert "present and valid" not in capsys.readouterr().err
    assert gzip.open(dest / "train-labels-idx1-ubyte.gz").read()  # the user's file is left


# ---------------------------------------------------------------------------------------
# 9. written files honour the umask


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_atomic_writes_honour_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        path = tmp_path / "sub" / "f.csv"
        atomic_write_text(path, "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_store_files_are_not_private(reference):
    mask = os.umask(0)
    os.umask(mask)
    files = [reference / "curves.csv", reference / "runs.csv",
             *sorted((reference / "runs").rglob("*.json"))]
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask, f


# ---------------------------------------------------------------------------------------
# 11. two processes on one --out compute each run once


def test_two_processes_on_one_out_compute_each_run_once(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "o"
    args = [sys.executable, "-m", "actionspace.cli"] + RUN[:-1] + ["--out", str(out)]
    procs = [subprocess.Popen(args, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    done = sum(e.count(": done in") for e in errs)
    assert done == 2, errs  # sgd and ars_v2t, each computed by one of the two
    assert len(Store(out).read_runs()) == 4


def test_a_held_lock_makes_the_second_caller_skip_what_the_first_finished(reference,
                                                                           tmp_path):
    store = Store(tmp_path)
    fd = store.lock("x", wait=False)
    assert fd is not None and store.lock("x", wait=False) is None
    os.close(fd)
    fd = store.lock("x", wait=False)
    assert fd is not None
    os.close(fd)


# ---------------------------------------------------------------------------------------
# 15. sweeps: the settings that vary are columns, lines are labelled by them


def test_a_sweep_has_its_varying_settings_as_columns_and_labels(tmp_path):
    from actionspace.plots import _what_differs

    out = tmp_path / "sw"
    for a in ("0.02", "0.05"):
        assert main(["run", "linreg", "--dim", "6", "--seeds", "2", "--budget", "2000",
                     "--grid-points", "5", "--methods", "sgd,ars_v2t", "--set",
                     f"ars_v2t.step_size={a}", "--quiet", "--out", str(out)]) == 0
    curves = pd.read_csv(out / "curves.csv")
    runs = pd.read_csv(out / "runs.csv")
    for table in (curves, runs):
        assert "config_hash" in table.columns and "config" not in table.columns
        ars = table[table.method == "ars_v2t"]
        assert sorted(ars["hp.step_size"].unique()) == [0.02, 0.05]
        assert table.loc[table.method == "sgd", "hp.step_size"].isna().all()
    assert [c for c in curves.columns if c.startswith("hp.")] == ["hp.step_size"]
    ars = curves[curves.method == "ars_v2t"]
    labels = {_what_differs(ars, g, ["hp.step_size"]) for _, g in ars.groupby("config_hash")}
    assert labels == {" (step_size=0.02)", " (step_size=0.05)"}
    sgd = curves[curves.method == "sgd"]
    assert _what_differs(sgd, sgd, ["hp.step_size"]) == ""


# ---------------------------------------------------------------------------------------
# 16. figures: y scale, formats, survivors of a mixed divergence, LQR's x axis


def test_plot_formats_and_yscale(reference, tmp_path, capsys):
    for suffix in (".png", ".pdf", ".svg"):
        target = tmp_path / f"fig{suffix}"
        assert main(["plot", str(reference), "--out", str(target), "--yscale", "linear"]) == 0
        assert target.stat().st_size > 1000
    head = (tmp_path / "fig.pdf").read_bytes()[:5]
    assert head == b"%PDF-" and b"<svg" in (tmp_path / "fig.svg").read_bytes()[:400]
    capsys.readouterr()
    assert main(["plot", str(reference), "--out", str(tmp_path / "fig.jpg")]) == 2
    assert "a figure file ending in .png, .pdf, .svg" in _one_line(capsys.readouterr().err)


def test_survivors_of_a_mixed_divergence_are_drawn():
    from actionspace.plots import survivor_stats

    vals = np.array([[4.0, 3.0, 2.0, 1.0],
                     [4.0, np.nan, np.nan, np.nan],
                     [6.0, 5.0, 4.0, 3.0]])
    st = survivor_stats(vals)
    np.testing.assert_array_equal(st["n"], [3, 2, 2, 2])
    np.testing.assert_allclose(st["mean"], [14 / 3, 4.0, 3.0, 2.0])
    assert np.isfinite(st["lo"]).all() and (st["lo"] <= st["mean"]).all()


def test_mixed_divergence_figure_and_log_y(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from actionspace import plots

    rows = []
    for seed, curve in [(1, [5.0, 2.0, 1.0, 0.5]), (2, [5.0, np.nan, np.nan, np.nan])]:
        for s, v in zip([0, 10, 20, 30], curve):
            rows.append({"method": "sgd", "config_hash": "h", "seed": seed, "samples": s,
                         "value": v, "metric": "test_loss"})
    df = pd.DataFrame(rows)
    seen = {}
    real = plt.Figure.savefig

    def keep(fig, *a, **k):
        ax = fig.axes[0]
        seen["yscale"] = ax.get_yscale()
        seen["labels"] = [t.get_text() for t in ax.get_legend().get_texts()]
        seen["lines"] = [ln.get_ydata() for ln in ax.get_lines()]
        return real(fig, *a, **k)

    plt.Figure.savefig = keep
    try:
        plots.plot_curves(df, tmp_path / "f.png", xscale="linear")
    finally:
        plt.Figure.savefig = real
    assert seen["yscale"] == "log"
    assert seen["labels"] == ["SGD (1 of 2 diverged; dashed: mean of the rest)"]
    survivors = [y for y in seen["lines"] if np.isfinite(np.asarray(y, float)).sum() >= 3]
    assert survivors, "the surviving seed's curve is drawn past the divergence"


def test_lqr_cost_axis_starts_at_zero(tmp_path):
    from actionspace.plots import plot_lqr_costs

    rows = [{"method": "ars_v1t", "seed": 1, "samples": s, "value": 3.0 - s / 100,
             "optimal_cost": 2.0} for s in (0, 40, 80)]
    seen = {}
    import matplotlib.pyplot as plt

    real = plt.Figure.savefig

    def keep(fig, *a, **k):
        seen["xlim"] = fig.axes[0].get_xlim()
        return real(fig, *a, **k)

    plt.Figure.savefig = keep
    try:
        plot_lqr_costs(pd.DataFrame(rows), tmp_path / "c.png")
    finally:
        plt.Figure.savefig = real
    assert seen["xlim"][0] == 0


# ---------------------------------------------------------------------------------------
# 18. smaller: help text, final numbers, LQR's samples_used per row, no empty partial/


def test_help_shows_only_real_defaults(capsys):
    from actionspace.cli import build_parser
    from actionspace.experiments import EXPERIMENTS

    cmds = [[c] for c in ("run", "tune", "plot", "reproduce", "methods")]
    cmds += [["run", e] for e in EXPERIMENTS] + [["tune", e] for e in ("linreg", "lqr", "gym")]
    for cmd in cmds:
        with pytest.raises(SystemExit):
            build_parser().parse_args(cmd + ["--help"])
        text = capsys.readouterr().out
        assert "default: None" not in text, cmd
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "regret", "--help"])
    assert "(default 0.06)" in " ".join(capsys.readouterr().out.split())


def test_run_prints_final_values(reference, tmp_path, capsys):
    out = _copy(reference, tmp_path / "o")
    assert main(RUN + ["--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "final values at the budget" in text and "ars_v2t" in text and "mean test_loss" in text


def test_lqr_curves_have_samples_used_per_row(tmp_path):
    assert main(["run", "lqr", "--horizons", "10", "--seeds", "1", "--methods", "ars_v1t",
                 "--budget", "2000", "--quiet", "--out", str(tmp_path)]) == 0
    c = pd.read_csv(tmp_path / "curves.csv")
    assert (c["samples_used"] == c["samples"]).all() and c["samples_used"].nunique() > 1


def test_flags_an_experiment_does_not_read_are_refused_not_ignored(tmp_path, capsys):
    # found by scripts/bad_inputs.py: both used to start a run with the flag ignored
    assert main(["run", "mnist", "--dim", "10", "--seeds", "1", "--budget", "1000",
                 "--quiet", "--out", str(tmp_path / "m")]) == 2
    assert "unrecognized arguments: --dim 10" in capsys.readouterr().err  # argparse's usage
    assert not (tmp_path / "m").exists()
    assert main(["run", "linreg-dims", "--budget", "0", "--dims", "6", "--seeds", "1",
                 "--quiet", "--out", str(tmp_path / "d")]) == 2
    assert "budget = 0" in _one_line(capsys.readouterr().err)


def test_pool_workers_end_when_their_driver_is_killed():
    import signal
    import subprocess
    import sys
    import time

    code = ("from actionspace.sweep import Job, execute\n"
            "execute([Job('a', 'time:sleep', 120)], lambda j, r: None, 'processes', "
            "workers=1, progress=False)\n")
    driver = subprocess.Popen([sys.executable, "-c", code])
    children_file = Path(f"/proc/{driver.pid}/task/{driver.pid}/children")
    if not children_file.exists():
        driver.kill()
        pytest.skip("no /proc children list on this machine")
    children: list[int] = []
    deadline = time.time() + 60
    while time.time() < deadline:
        children = [int(c) for c in children_file.read_text().split()]
        workers = [c for c in children
                   if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
        if workers:
            break
        time.sleep(0.5)
    assert workers, "no pool worker started"
    time.sleep(3)  # the worker is inside its 120 s job
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    deadline = time.time() + 20
    while time.time() < deadline and any(Path(f"/proc/{w}").exists() and b"spawn_main" in
                                         Path(f"/proc/{w}/cmdline").read_bytes()
                                         for w in workers):
        time.sleep(0.5)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and b"spawn_main" in Path(f"/proc/{w}/cmdline").read_bytes()]
    for w in alive:
        os.kill(w, signal.SIGKILL)
    assert not alive, "pool workers outlived their killed driver"


def test_a_checkpoint_is_bound_to_its_runs_not_its_file_name(tmp_path, capsys):
    """A checkpoint carries the run keys it belongs to (config hash included): one copied
    over another run's checkpoint name is set aside, and the run computes from its start
    (the same numbers as an uninterrupted run), not from the other run's state."""
    out = tmp_path / "cut"
    part = _interrupted(out)  # ars_v2t after 1 chunk, step size 0.02 (its preset)
    other = api.linreg_config(6, ["ars_v2t"], 2, 3000, "faithful", grid_points=30,
                              sets=["ars_v2t.step_size=0.05"])
    ref = api.run_config(other, tmp_path / "ref").sort_values(["seed", "samples"])
    other_out = tmp_path / "other"
    other_out.mkdir()
    # the other config's checkpoint name, holding the first config's state
    cut2 = tmp_path / "cut2"
    name = _interrupted(cut2, other).name
    (other_out / "partial").mkdir()
    (other_out / "partial" / name).write_bytes(part.read_bytes())
    capsys.readouterr()
    df = api.run_config(other, other_out).sort_values(["seed", "samples"])
    err = capsys.readouterr().err
    assert "belongs to another job" in err and "moved to" in err
    np.testing.assert_array_equal(df["value"].to_numpy(), ref["value"].to_numpy())


def test_plot_of_a_folder_without_finished_runs_is_an_error(tmp_path, capsys):
    (tmp_path / "runs").mkdir()
    assert main(["plot", str(tmp_path)]) == 2
    assert "holds no finished run to plot" in capsys.readouterr().err


def test_inputs_once_a_traceback_or_taken_silently_are_refused_in_one_line(tmp_path, capsys):
    preset = (Path(api.__file__).parent / "presets" / "linreg.toml").read_text()
    files = {"d0.toml": preset + "\n[d0.sgd]\nlr = 0.1\n",
             "seeds.toml": preset.replace("seeds = 10", 'seeds = "ten"', 1),
             "grid.toml": preset.replace('grid = "log"', 'grid = "cubic"', 1)}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    lin = ["run", "linreg", "--dim", "6", "--seeds", "1", "--budget", "2000", "--grid-points",
           "5", "--methods", "sgd", "--quiet"]
    out = ["--out", str(tmp_path / "o")]
    cases = [
        (lin + out + ["--preset", str(tmp_path / "d0.toml")], "needs N >= 1"),
        (lin + out + ["--preset", str(tmp_path / "seeds.toml")], "seeds must be a count"),
        (lin + out + ["--preset", str(tmp_path / "grid.toml")], "grid must be log or linear"),
        (lin + out + ["--set", "sgd.lr=" + "1" * 5000], "not a value this can read"),
        (lin + out + ["--set", "protocol.instance_seed=99999999999999999999"], "int64 key"),
        (lin + out + ["--set", "protocol.instance_seed=-1"], "int64 key"),
        (lin + out + ["--set", "sgd.lr=0.1", "--set", "sgd.lr=0.2"], "given twice"),
        (lin + ["--out", str(tmp_path / ("o" * 300))], "File name too long"),
        (lin + ["--out", ""], "an empty path"),
        (lin[:9] + ["100000000"] + lin[10:] + out, "at most 2000 (the budget"),
        (["run", "linreg", "--dim", "6", "--seeds", "\u0661", "--quiet"] + out, "ASCII digits"),
        (["run", "lqr", "--horizon", "5", "--quiet"] + out, "unrecognized arguments"),
        (["run", "lqr", "--dim", "5", "--action-dim", "100000", "--seeds", "1", "--methods",
          "ars_v1t", "--quiet"] + out, "GiB of memory"),
        (["run", "estimator-norms", "--horizons", "100000000", "--dims", "5", "--quiet"] + out,
         "GiB of memory")]
    for argv, says in cases:
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and says in err[-1] and "Traceback" not in "".join(err), (argv, err)
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").rglob("*.json"))
    # the Python API takes what Python users pass, and refuses the rest in one line
    for bad, says in ((dict(seeds=1.5), "a count of seeds"), (dict(out=None), "a folder")):
        with pytest.raises(ConfigError, match=says):
            api.run("linreg", **{**dict(dim=6, seeds=1, budget=2000, methods=["sgd"],
                                        out=tmp_path / "a"), **bad})
    df = api.run("linreg", dim=np.int64(6), seeds=1, budget=2000, grid_points=5,
                 methods=(m for m in ["sgd"]), out=tmp_path / "a")
    assert set(df.method) == {"sgd"}
    # a folder's tables hold every finished run in it; a command that asked for fewer says so
    said = []
    api.run("linreg", dim=6, seeds=[7151], budget=2000, grid_points=5, methods=["sgd"],
            out=tmp_path / "a", log=said.append)
    assert any("also hold 1 run(s) of this folder this command did not ask for" in s
               for s in said)
