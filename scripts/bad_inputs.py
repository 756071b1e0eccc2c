"""Try the CLI as a careless user would: bad flags, bad values, bad presets, bad folders,
damaged stores.  Each case runs ``actionspace.cli.main`` in this process and is classed:

- ``clean``: exit 2 with one ``actionspace: error: ...`` line (or argparse's usage and
  error lines), nothing else on stderr;
- ``repaired``: a damaged store, named on stderr, set aside, and the command went on
  (exit 0); ``plot``, which only reads, names it and leaves it where it is;
- ``traceback``: an exception escaped, or the process died;
- ``silent``: exit 0 without a word, or still running after 60 s (started work, or
  hung), for input that should have been refused.

    python scripts/bad_inputs.py [--out bad_inputs.csv] [--group "run gym"]

It prints the table of counts per group and writes one row per case.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import shutil
import sys
import tempfile
import traceback
from pathlib import Path

LIN = ["run", "linreg", "--dim", "6", "--seeds", "1", "--budget", "2000", "--grid-points", "5",
       "--methods", "sgd", "--quiet"]
LQR = ["run", "lqr", "--horizons", "5", "--seeds", "1", "--methods", "ars_v1t", "--budget",
       "2000", "--quiet"]
GYM = ["run", "gym", "--env", "actionspace/LQR-v0", "--seeds", "1", "--methods", "ars_v1t",
       "--budget", "2000", "--quiet"]
SMALL_LQR = '{"dim": 3, "horizon": 4}'
ROOT = Path(__file__).resolve().parent.parent
PRESET = (ROOT / "src" / "actionspace" / "presets" / "linreg.toml").read_text()


def cases(tmp: Path):
    """(group, name, argv, setup, expect): setup(tmp) prepares files; expect is
    ``clean`` or ``repaired``."""
    out = str(tmp / "out")
    a_file = tmp / "a_file"
    a_file.write_text("x")

    def lin(*extra):
        return LIN + list(extra) + ["--out", out]

    c = []
    add = c.append
    # values of the run flags
    for flag, vals in {"--dim": ["0", "-1", "1.5", "abc", "1e7", "1000000"],
                       "--seeds": ["0", "-1", "abc", "1,1", "1,-5", "20000",
                                   "1,99999999999999999999", "1.5", ","],
                       "--budget": ["0", "-5", "1e30", "abc", "5", "1.5", "63"],
                       "--grid-points": ["0", "1", "abc", "-3"],
                       "--grid": ["foo", "LOG"], "--protocol": ["x", "Faithful"],
                       "--xscale": ["x"], "--yscale": ["x"],
                       "--methods": ["foo", "", "sgd,sgd", "sgd,,foo", ",", "SGD"],
                       "--executor": ["x", "thread"], "--workers": ["0", "-1", "abc"]}.items():
        for v in vals:
            add(("run linreg flags", f"{flag} {v}", lin(flag, v), None, "clean"))
    add(("run linreg flags", "--ray-address without ray", lin("--ray-address", "auto"), None,
         "clean"))
    for flag, v in [("--mnist-dir", "x"), ("--horizons", "10"), ("--action-dim", "2"),
                    ("--dims", "10"), ("--rounds", "1000,2000"), ("--target", "0.1"),
                    ("--fraction", "0.1")]:
        add(("run linreg flags", f"{flag} (not for linreg)", lin(flag, v), None, "clean"))
    # --set
    sets = ["nonsense", "sgd.lr", "=1", "sgd=1", "foo.lr=1", "reinforce.lr=0.1",
            "sgd.lrr=0.1", "sgd.lr=abc", "sgd.lr=true", "sgd.lr=-1", "sgd.lr=0", "sgd.lr=inf",
            "sgd.lr=nan", "sgd.lr=[1,2]", "sgd.batch_size=1.5", "sgd.batch_size=0",
            "sgd.batch_size=-64", "sgd.batch_size=abc", "sgd.batch_size=100000",
            "sgd.momentum=1", "sgd.momentum=-0.5", "protocol.loss=quarter",
            "protocol.test_set=all", "protocol.test_size=0", "protocol.test_size=1.5",
            "protocol.noise_std=-1", "protocol.instance_seed=1.5",
            "protocol.instance_seed=abc", "protocol.label_noise=none", "protocol.foo=1",
            "run.dtype=float16", "run.dtype=3", "run.rng=mt", "run.divergence_factor=0",
            "run.divergence_factor=-1", "run.divergence_factor=abc", "run.curve_horizon=10",
            "run.foo=1", "protocol.covariance_order=svd", "protocol.natural_step=adam"]
    for s in sets:
        add(("--set", s, lin("--set", s), None, "clean"))
    ars = LIN[:-3] + ["--methods", "ars_v2t,ars_v1", "--quiet", "--out", out]
    for s in ["ars_v2t.num_top_directions=20", "ars_v1.num_top_directions=5",
              "ars_v2t.num_directions=0", "ars_v2t.perturbation=0", "ars_v2t.step_size=-1",
              "ars_v2t.num_directions=2.5"]:
        add(("--set", s, ars + ["--set", s], None, "clean"))
    # presets
    kinds = {"missing": None, "folder": "DIR", "not_toml": "x = [", "binary": b"\xff\xfe\x00",
             "empty": "", "no_protocol": "[experiment]\nbudget = 10\n",
             "no_dims": '[protocol.faithful]\nloss = "half"\n',
             "typo_table": PRESET + "\n[d10.sdg]\nlr = 0.5\n",
             "typo_key": PRESET.replace("ridge = 1e-8", "rigde = 1e-8", 1),
             "typo_top": PRESET + "\n[experimnet]\nbudget = 5\n",
             "bad_value": PRESET.replace("lr = 0.1", 'lr = "fast"', 1),
             "bad_protocol": PRESET.replace("[protocol.faithful]", "[protocol.faithfull]"),
             "bad_protocol_value": PRESET.replace('loss = "half"', 'loss = "quarter"', 1),
             "table_is_value": PRESET + "\nfigure = 3\n",
             "bad_figure_key": PRESET.replace('xscale = "linear"', 'xscal = "linear"', 1),
             "override_unknown_d": PRESET + "\n[protocol_overrides.faithful.d77.sgd]\nlr = 1\n"}
    for kind, text in kinds.items():
        path = tmp / f"preset-{kind}.toml"

        def setup(_tmp, path=path, text=text):
            if text == "DIR":
                path.mkdir(exist_ok=True)
            elif isinstance(text, bytes):
                path.write_bytes(text)
            elif text is not None:
                path.write_text(text)

        add(("--preset", kind, LIN[:2] + ["--dim", "10"] + LIN[4:] + ["--preset", str(path),
                                                                        "--out", out],
             setup, "clean"))
    add(("--preset", "no such shipped", lin("--preset", "nosuch"), None, "clean"))
    # --out
    for name, target in [("a file", a_file), ("under a file", a_file / "sub"),
                         ("read-only", Path("/sys/actionspace-out")), ("in /proc",
                                                                       Path("/proc/x/y"))]:
        for cmd in (LIN, LQR, ["run", "regret", "--dims", "2", "--rounds", "1000,2000",
                               "--seeds", "1", "--quiet"],
                    ["tune", "linreg", "--dim", "6", "--tuning-seeds", "1", "--quiet"],
                    ["reproduce", "--quiet"]):
            add(("--out", f"{cmd[0]} {cmd[1]}: {name}", cmd + ["--out", str(target)], None,
                 "clean"))
    # mnist
    mn = ["run", "mnist", "--seeds", "1", "--budget", "1000", "--quiet", "--out", out]
    empty_dir = tmp / "empty"
    junk = tmp / "junk"

    def make_junk(_tmp):
        empty_dir.mkdir(exist_ok=True)
        junk.mkdir(exist_ok=True)
        for n in ("train-images-idx3-ubyte", "train-labels-idx1-ubyte",
                  "t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte"):
            (junk / n).write_bytes(b"garbage")

    for name, extra in [("--mnist-dir missing", ["--mnist-dir", str(tmp / "nope")]),
                        ("--mnist-dir empty", ["--mnist-dir", str(empty_dir)]),
                        ("--mnist-dir junk files", ["--mnist-dir", str(junk)]),
                        ("--mnist-dir a file", ["--mnist-dir", str(a_file)]),
                        ("--methods newton", ["--methods", "newton"]),
                        ("--methods natural_reinforce", ["--methods", "natural_reinforce"]),
                        ("--dim", ["--dim", "10"]), ("--budget 5", ["--budget", "5"]),
                        ("--set protocol.pixels=x", ["--set", "protocol.pixels=x"]),
                        ("--set protocol.ars_ties=x", ["--set", "protocol.ars_ties=x"]),
                        ("--set sgd.momentum=2", ["--set", "sgd.momentum=2"]),
                        ("--set protocol.test_draws=0", ["--set", "protocol.test_draws=0"]),
                        ("--seeds 100000", ["--seeds", "100000"])]:
        add(("run mnist", name, mn + extra, make_junk, "clean"))
    # lqr
    for name, extra in [("--horizons 0", ["--horizons", "0"]), ("--horizons abc",
                                                                  ["--horizons", "abc"]),
                        ("--horizons 10,10", ["--horizons", "10,10"]),
                        ("--horizons 1.5", ["--horizons", "1.5"]),
                        ("--action-dim 0", ["--action-dim", "0"]), ("--dim 0", ["--dim", "0"]),
                        ("--dim 1000000", ["--dim", "1000000"]),
                        ("--budget 10", ["--budget", "10"]), ("--budget 1e30",
                                                               ["--budget", "1e30"]),
                        ("--methods sgd", ["--methods", "sgd"]),
                        ("--seeds 1,1", ["--seeds", "1,1"]),
                        ("--seeds 52205065 (tuning seed)", []),
                        ("--set run.curve_horizon=abc", ["--set", "run.curve_horizon=abc"]),
                        ("--set run.curve_horizon=1.5", ["--set", "run.curve_horizon=1.5"]),
                        ("--set reinforce.init_log_std=true",
                         ["--methods", "reinforce", "--set", "reinforce.init_log_std=true"]),
                        ("--set protocol.threshold=0", ["--set", "protocol.threshold=0"]),
                        ("--set protocol.policy_cost=x", ["--set", "protocol.policy_cost=x"]),
                        ("--set run.dtype=float32", ["--set", "run.dtype=float32"]),
                        ("--grid log", ["--grid", "log"]), ("--xscale log", ["--xscale", "log"]),
                        ("--yscale log", ["--yscale", "log"]),
                        ("--mnist-dir x", ["--mnist-dir", "x"])]:
        argv = LQR + extra + ["--out", out]
        if "tuning seed" in name:
            argv = [a if a != "1" else "52205065,64019225" for a in argv]
            argv += ["--preset", str(tmp / "tuned-lqr.toml")]

            def setup(_tmp):
                import tomli_w

                from actionspace.config import load_preset

                p = load_preset("lqr")
                p["tuning"] = {"seeds": [52205065, 64019225]}
                (tmp / "tuned-lqr.toml").write_text(tomli_w.dumps(p))
            add(("run lqr", name, argv, setup, "clean"))
            continue
        add(("run lqr", name, argv, None, "clean"))
    # gym
    for name, extra in [("no --env", None), ("--env NoSuchEnv-v9", ["--env", "NoSuchEnv-v9"]),
                        ("--env CartPole-v1 (discrete actions)", ["--env", "CartPole-v1"]),
                        ("--env missing file", ["--env", "nofile.py:Env"]),
                        ("--env os.path:join (not an Env)", ["--env", "os.path:join"]),
                        ("--env-kwargs not JSON", ["--env-kwargs", "{bad"]),
                        ("--env-kwargs a list", ["--env-kwargs", "[1]"]),
                        ("--env-kwargs dim 0", ["--env-kwargs", '{"dim": 0}']),
                        ("--env-kwargs unknown key", ["--env-kwargs", '{"nonsense": 1}']),
                        ("--horizon 0", ["--horizon", "0"]),
                        ("--horizon abc", ["--horizon", "abc"]),
                        ("--num-envs 0", ["--num-envs", "0"]), ("--vector x", ["--vector", "x"]),
                        ("--methods sgd", ["--methods", "sgd"]),
                        ("--budget 10", ["--budget", "10"]),
                        ("--set run.bias=3", ["--set", "run.bias=3"]),
                        ("--set run.eval_every=0", ["--set", "run.eval_every=0"]),
                        ("--set run.nonsense=1", ["--set", "run.nonsense=1"]),
                        ("--set protocol.exact_replay=x", ["--set", "protocol.exact_replay=x"]),
                        ("--dim 5 (not for gym)", ["--dim", "5"]),
                        ("--horizons 0", ["--horizons", "0"]),
                        ("--horizons 5,5", ["--horizons", "5,5"]),
                        ("--horizons with --horizon", ["--horizons", "5", "--horizon", "3"]),
                        ("--set run.budget_per_step=0", ["--set", "run.budget_per_step=0"]),
                        ("--set run.checkpoint_every=-1",
                         ["--set", "run.checkpoint_every=-1"]),
                        ("--set run.checkpoint_every=x", ["--set", "run.checkpoint_every=x"]),
                        ("--env-kwargs action_bound -1",
                         ["--env-kwargs", '{"dim": 3, "horizon": 5, "action_bound": -1}'])]:
        if extra is None:
            argv = [a for a in GYM if a not in ("--env", "actionspace/LQR-v0")]
        else:
            own = "--env-kwargs" in extra or "--env" in extra  # the LQR env's kwargs else
            argv = GYM + ([] if own else ["--env-kwargs", SMALL_LQR]) + extra
        add(("run gym", name, argv + ["--out", out], None, "clean"))
    add(("run lqr", "--horizon 5 (gym only)", LQR + ["--horizon", "5", "--out", out], None,
         "clean"))
    # your own code: plugins and environment files that are missing or do not import
    broken, clash = tmp / "broken.py", tmp / "clash.py"

    def own_files(t):
        broken.write_text("import os\n\nx = undefined_name\n")
        clash.write_text("from actionspace.methods import METHODS, register\n"
                         "register(METHODS['ars_v1t'])\n")

    for name, extra in [("--plugin missing file", ["--plugin", str(tmp / "nope.py")]),
                        ("--plugin no such module", ["--plugin", "no_such_module_xyz"]),
                        ("--plugin raises on import", ["--plugin", str(broken)]),
                        ("--plugin syntax error", ["--plugin", str(a_file) + ".py"]),
                        ("--plugin re-registers ars_v1t", ["--plugin", str(clash)]),
                        ("--plugin empty", ["--plugin", ""]),
                        ("--env file raises on import", ["--env", f"{broken}:Env"]),
                        ("--methods own, no --plugin", ["--methods", "hill_climb"])]:
        def setup(t, extra=extra):
            own_files(t)
            (tmp / "a_file.py").write_text("def f(:\n")
        add(("run gym", name, GYM + ["--env-kwargs", SMALL_LQR] + extra + ["--out", out],
             setup, "clean"))
    # eval: saved policies
    bad_npz = tmp / "bad.npz"
    for name, argv in [("no policy in the folder", ["eval", str(tmp / "empty")]),
                       ("not a policy file", ["eval", str(bad_npz)]),
                       ("--episodes 0", ["eval", str(bad_npz), "--episodes", "0"]),
                       ("--which worst", ["eval", str(bad_npz), "--which", "worst"])]:
        add(("eval", name, argv, lambda t: bad_npz.write_bytes(b"not a zip"), "clean"))
    c += user_environment_cases(tmp, out)
    c += beyond_the_list_cases(tmp, out)
    c += policy_cases(tmp, out)
    # reproduce: the MNIST data and seeds
    for name, extra in [("--mnist-dir missing", ["--mnist-dir", str(tmp / "no-mnist")]),
                        ("--mnist-seeds 0", ["--mnist-seeds", "0"]),
                        ("--only nothing", ["--only", "nothing"]),
                        ("--only ,", ["--only", ","])]:
        add(("reproduce", name, ["reproduce", "--out", out] + extra, None, "clean"))
    # theory experiments
    th = [("regret", ["--rounds", "1000"]), ("regret", ["--rounds", "abc"]),
          ("regret", ["--rounds", "1500,3000"]), ("regret", ["--dims", "0"]),
          ("regret", ["--target", "-1"]), ("regret", ["--set", "sgd.lr=1"]),
          ("regret", ["--protocol", "faithful"]), ("regret", ["--executor", "processes"]),
          ("regret", ["--seeds", "20000"]), ("regret", ["--budget", "100"]),
          ("estimator-norms", ["--dims", "0"]), ("estimator-norms", ["--horizons", "abc"]),
          ("estimator-norms", ["--action-dim", "0"]), ("estimator-norms", ["--budget", "1"]),
          ("estimator-norms", ["--set", "a.b=1"]), ("linreg-dims", ["--fraction", "2"]),
          ("linreg-dims", ["--dims", "0"]), ("linreg-dims", ["--methods", "foo"]),
          ("linreg-dims", ["--set", "sgd.lr=1"]), ("linreg-dims", ["--budget", "0"])]
    for exp, extra in th:
        add(("run theory", f"{exp} {' '.join(extra)}", ["run", exp, "--quiet"] + extra
             + ["--out", out], None, "clean"))
    # tune
    for name, extra in [("--grid foo", ["--grid", "foo"]),
                        ("--grid missing.toml", ["--grid", str(tmp / "missing.toml")]),
                        ("--set gridded key", ["--set", "ars_v2t.step_size=0.1"]),
                        ("--tuning-seeds 5488,7151 (evaluation seeds)",
                         ["--tuning-seeds", "5488,7151"]),
                        ("--threshold 0", ["--threshold", "0"]),
                        ("--horizon for linreg", ["--horizon", "10"]),
                        ("--points-per-job 0", ["--points-per-job", "0"]),
                        ("--methods foo", ["--methods", "foo"]),
                        ("--protocol x", ["--protocol", "x"]),
                        ("--preset missing", ["--preset", str(tmp / "missing.toml")])]:
        add(("tune", name, ["tune", "linreg", "--dim", "6", "--quiet", "--out", out] + extra,
             None, "clean"))
    add(("tune", "mnist --dim", ["tune", "mnist", "--dim", "10", "--quiet", "--out", out],
         None, "clean"))
    tg = ["tune", "gym", "--env", "Pendulum-v1", "--horizons", "3", "--quiet", "--out", out]
    for name, argv in [("gym without --env", ["tune", "gym", "--quiet", "--out", out]),
                       ("gym --grid code (no grid for Pendulum)", tg),
                       ("gym --tuning-seeds 1,2 (evaluation seeds)",
                        tg + ["--tuning-seeds", "1,2"]),
                       ("gym --tuning-seeds 0", tg + ["--tuning-seeds", "0"]),
                       ("gym --horizons 0", tg[:5] + ["0", "--quiet", "--out", out]),
                       ("gym --dim", tg + ["--dim", "5"]),
                       ("gym --grid missing.toml", tg + ["--grid", str(tmp / "missing.toml")]),
                       ("gym --methods sgd", tg + ["--methods", "sgd"]),
                       ("gym --threshold 0", tg + ["--threshold", "0"]),
                       ("linreg --env", ["tune", "linreg", "--env", "Pendulum-v1", "--quiet",
                                         "--out", out])]:
        add(("tune", name, argv, None, "clean"))
    # plot, data, methods, reproduce
    for name, argv in [("plot: no folder", ["plot", str(tmp / "nope")]),
                       ("plot: a file", ["plot", str(a_file)]),
                       ("plot: --out .jpg", ["plot", str(tmp / "nope"), "--out", "x.jpg"]),
                       ("plot: --yscale x", ["plot", str(tmp), "--yscale", "x"]),
                       ("data: --check missing", ["data", "mnist", "--check",
                                                  str(tmp / "nope")]),
                       ("data: --check junk", ["data", "mnist", "--check", str(junk)]),
                       ("data: unknown data set", ["data", "cifar"]),
                       ("methods: --dim 0", ["methods", "--dim", "0"]),
                       ("methods: --dim abc", ["methods", "--dim", "abc"]),
                       ("reproduce: --executor x", ["reproduce", "--executor", "x"]),
                       ("reproduce: --workers 0", ["reproduce", "--workers", "0",
                                                   "--executor", "processes"]),
                       ("reproduce: --protocol x", ["reproduce", "--protocol", "x"]),
                       ("reproduce: --quick --paper", ["reproduce", "--quick", "--paper"]),
                       ("no command", []), ("unknown command", ["frobnicate"])]:
        add(("plot, data, methods, reproduce", name, argv, make_junk, "clean"))
    return c


DAMAGE = ["truncated", "garbage", "missing_key", "short_curve", "wrong_hash", "empty",
          "wrong_name", "not_an_object", "bad_status", "values_not_numbers", "nan_value",
          "inf_value", "other_metric"]
CHECKPOINT = ["garbage", "next_chunk_out_of_range", "wrong_shape", "missing_array", "empty"]


def user_environment_cases(tmp: Path, out: str) -> list:
    """``run gym``, ``tune gym`` and ``eval`` on an environment of the user's that breaks
    the episodic interface (tests/envs/faulty.py: every fault, met by the evaluation or
    by the training episodes, for a method of each information level), and the settings
    a user's task makes possible that cannot mean what they say."""
    sys.path.insert(0, str(ROOT / "tests" / "envs"))
    from faulty import FAULTS

    env = f"{ROOT / 'tests' / 'envs' / 'faulty.py'}:Faulty"
    c = []
    group = "your environment"
    for fault in FAULTS[1:]:
        for train_only in (False, True):
            for method in ("ars_v1t", "reinforce", "exact"):
                kw = json.dumps({"fault": fault, "train_only": train_only})
                argv = ["run", "gym", "--env", env, "--env-kwargs", kw, "--horizon", "20",
                        "--seeds", "1", "--methods", method, "--budget", "2000", "--quiet",
                        "--out", out]
                when = "training" if train_only else "evaluation"
                c.append((group, f"run gym: {fault} in {when} ({method})", argv, None, "clean"))
    for fault in FAULTS[1:]:  # the same faults met in a worker process, in an async
        kw = json.dumps({"fault": fault, "train_only": True})  # vector env, by ARS V2-t
        base = ["run", "gym", "--env", env, "--env-kwargs", kw, "--horizon", "20", "--seeds",
                "1", "--budget", "2000", "--quiet", "--out", out]
        c.append((group, f"run gym: {fault} (ars_v2t, its filter)",
                  base + ["--methods", "ars_v2t"], None, "clean"))
        c.append((group, f"run gym: {fault} (exact_coord)",
                  base + ["--methods", "exact_coord"], None, "clean"))
        c.append((group, f"run gym: {fault} (2 seeds, --executor processes)",
                  base[:8] + ["2"] + base[9:] + ["--methods", "ars_v1t", "--executor",
                                                 "processes", "--workers", "2"], None, "clean"))
    for method in ("exact", "exact_coord"):  # replays that meet other states
        c.append((group, f"run gym: an unseeded environment ({method})",
                  ["run", "gym", "--env", env, "--env-kwargs", '{"unseeded": true}', "--horizon",
                   "20", "--seeds", "1", "--methods", method, "--budget", "2000", "--quiet",
                   "--out", out], None, "clean"))
    grid = tmp / "one-point.toml"

    def one_point(t):
        grid.write_text("[ars_v1t]\nstep_size = [0.02]\n")

    for fault in FAULTS[1:]:
        kw = json.dumps({"fault": fault, "train_only": True})
        argv = ["tune", "gym", "--env", env, "--env-kwargs", kw, "--horizons", "20", "--grid",
                str(grid), "--tuning-seeds", "1", "--set", "run.budget_per_step=100",
                "--methods", "ars_v1t", "--quiet", "--out", out]
        c.append((group, f"tune gym: {fault}", argv, one_point, "clean"))
    # eval: a policy of the faulty env evaluated where the environment faults
    trained = tmp / "faulty-policy"

    def policy_with(kwargs):
        def setup(t):
            from actionspace.cli import main

            if not (trained / "policies").exists():
                with contextlib.redirect_stdout(io.StringIO()):
                    main(["run", "gym", "--env", env, "--horizon", "20", "--seeds", "1",
                          "--methods", "ars_v1t", "--budget", "2000", "--quiet", "--out",
                          str(trained)])
            import numpy as np

            (src,) = (trained / "policies").glob("*.npz")
            with np.load(src) as z:
                arrays = dict(z)
            arrays.update({k: np.str_(v) for k, v in kwargs.items()})
            np.savez(tmp / "edited.npz", **arrays)
        return setup

    for fault in FAULTS[1:]:
        kw = json.dumps({"fault": fault})
        c.append((group, f"eval: {fault}", ["eval", str(tmp / "edited.npz"), "--episodes", "2"],
                  policy_with({"env_kwargs": kw}), "clean"))
    c.append((group, "eval: env_id edited to Swimmer-v5",
              ["eval", str(tmp / "edited.npz")], policy_with({"env_id": "Swimmer-v5"}), "clean"))
    c.append((group, "eval --env of other sizes (MountainCarContinuous-v0)",
              ["eval", str(tmp / "edited.npz"), "--env", "MountainCarContinuous-v0"],
              policy_with({}), "clean"))
    c.append((group, "eval --env NoSuchEnv-v3", ["eval", str(tmp / "edited.npz"), "--env",
                                                 "NoSuchEnv-v3"], policy_with({}), "clean"))
    pend = ["run", "gym", "--env", "Pendulum-v1", "--seeds", "1", "--methods", "ars_v1t",
            "--quiet", "--out", out]
    for name, extra in [("--horizon past the TimeLimit (1000 on Pendulum)", ["--horizon", "1000"]),
                        ("--num-envs 100000", ["--num-envs", "100000"]),
                        ("--horizons 1e9 with the followup preset",
                         ["--preset", "followup", "--horizons", "1000000000"]),
                        ("episode arrays past memory",
                         ["--horizon", "10000000000", "--env-kwargs",
                          '{"max_episode_steps": 10000000000}', "--budget",
                          "1000000000000000"])]:
        c.append((group, f"run gym: {name}", pend + extra, None, "clean"))
    return c


def policy_cases(tmp: Path, out: str) -> list:
    """--policy and --policies on run gym, tune gym and compare: names that mean no
    policy class, a user's policy file that is missing, does not import or does not give
    an (init, apply) pair, and sizes past memory."""
    own = tmp / "own_policy.py"

    def files(t):
        own.write_text("import jax.numpy as jnp\n\n"
                       "def not_a_pair():\n    return 3\n\n"
                       "def raises():\n    raise RuntimeError('boom')\n\n"
                       "def wrong_shape():\n"
                       "    return (lambda key, o, a: jnp.zeros(2)), (lambda p, x: p)\n")

    names = [("mlp (no widths)", "mlp"), ("mlp: (empty widths)", "mlp:"),
             ("mlp:0", "mlp:0"), ("mlp:-3", "mlp:-3"), ("mlp:8, (trailing comma)", "mlp:8,"),
             ("mlp:abc", "mlp:abc"), ("mlp:1.5", "mlp:1.5"), ("Linear (case)", "Linear"),
             ("unknown class", "cnn:3"), ("empty", ""),
             ("mlp:100000,100000 (past the width cap)", "mlp:100000,100000"),
             ("mlp:65536,65536,65536 (memory)", "mlp:65536x65536x65536"),
             ("missing file", f"{tmp / 'nope.py'}:make"),
             ("file without :NAME", str(own)), ("no such NAME", f"{own}:nothing"),
             ("NAME not a pair", f"{own}:not_a_pair"), ("NAME raises", f"{own}:raises"),
             ("apply gives the wrong shape", f"{own}:wrong_shape")]
    gym = GYM + ["--env-kwargs", SMALL_LQR, "--out", out]
    c = [("policies", f"run gym --policy {name}", gym + ["--policy", v], files, "clean")
         for name, v in names]
    for name, v in [("linear,linear (twice)", "linear,linear"), ("empty item", "linear,,mlp:4"),
                    (",", ","), ("mlp:4,8 (widths need x in a list)", "mlp:4,mlp:4,8"),
                    ("unknown item", "linear,foo")]:
        c.append(("policies", f"run gym --policies {name}", gym + ["--policies", v], None,
                  "clean"))
    c.append(("policies", "run gym --policy with --policies",
              gym + ["--policy", "linear", "--policies", "linear,mlp:4"], None, "clean"))
    c.append(("policies", "run lqr --policy (gym only)",
              LQR + ["--policy", "mlp:4", "--out", out], None, "clean"))
    tune = ["tune", "gym", "--env", "actionspace/LQR-v0", "--env-kwargs", SMALL_LQR,
            "--horizons", "4", "--tuning-seeds", "1", "--methods", "ars_v1t", "--quiet",
            "--out", out]
    cmp = ["compare", "--env", "actionspace/LQR-v0", "--env-kwargs", SMALL_LQR, "--methods",
           "ars_v1t,reinforce", "--budget", "2000", "--seeds", "1", "--quiet", "--out", out]
    for name, v in [("mlp:0", "mlp:0"), ("missing file", f"{tmp / 'nope.py'}:make"),
                    ("NAME not a pair", f"{own}:not_a_pair")]:
        c.append(("policies", f"tune gym --policy {name}", tune + ["--policy", v], files,
                  "clean"))
        c.append(("policies", f"compare --policy {name}", cmp + ["--policy", v], files,
                  "clean"))
    c.append(("policies", "compare --policies linear,linear",
              cmp + ["--policies", "linear,linear"], None, "clean"))
    return c


def beyond_the_list_cases(tmp: Path, out: str) -> list:
    """Inputs of the paper's path that once ended in a traceback or were taken silently:
    preset values, --set values, paths, digits, memory, abbreviations, each through the
    commands they reach."""
    d0, seeds_p, grid_p = tmp / "d0.toml", tmp / "seeds-ten.toml", tmp / "grid-cubic.toml"

    def presets(t):
        d0.write_text(PRESET + "\n[d0.sgd]\nlr = 0.1\n")
        seeds_p.write_text(PRESET.replace("seeds = 10", 'seeds = "ten"', 1))
        grid_p.write_text(PRESET.replace('grid = "log"', 'grid = "cubic"', 1))

    c = []
    group = "beyond the list"
    lin, mn = LIN + ["--out", out], ["run", "mnist", "--seeds", "1", "--budget", "2000",
                                     "--methods", "sgd", "--quiet", "--out", out]
    tl = ["tune", "linreg", "--dim", "6", "--quiet", "--out", out]
    for cmd, base in (("run linreg", lin), ("run mnist", mn), ("run lqr", LQR + ["--out", out]),
                      ("tune linreg", tl), ("run gym", GYM + ["--out", out])):
        sec = "sgd" if "sgd" in base or cmd == "tune linreg" else "ars_v1t"
        for name, extra in [("--set given twice", ["--set", f"{sec}.lr=0.1", "--set",
                                                    f"{sec}.lr=0.2"]),
                            ("--set a 5,000-digit value", ["--set", f"{sec}.lr=" + "1" * 5000]),
                            ("--out ''", ["--out", ""]),
                            ("--out 300 characters", ["--out", str(tmp / ("o" * 300))])]:
            c.append((group, f"{cmd}: {name}", base + extra, None, "clean"))
    for name, extra in [("preset [d0.sgd]", ["--preset", str(d0)]),
                        ("preset seeds = 'ten'", ["--preset", str(seeds_p)]),
                        ("preset grid = 'cubic'", ["--preset", str(grid_p)]),
                        ("--set protocol.instance_seed=1e20",
                         ["--set", "protocol.instance_seed=99999999999999999999"]),
                        ("--set protocol.instance_seed=-1", ["--set", "protocol.instance_seed=-1"]),
                        ("--grid-points 100000000", ["--grid-points", "100000000"]),
                        ("--seeds in Arabic-Indic digits", ["--seeds", "\u0661"]),
                        ("--dim in fullwidth digits", ["--dim", "\uff16"])]:
        c.append((group, f"run linreg: {name}", lin + extra, presets, "clean"))
    for name, argv in [("run lqr --horizon 5 (no abbreviation of --horizons)",
                        LQR + ["--horizon", "5", "--out", out]),
                       ("run lqr --action-dim 100000 (memory)",
                        ["run", "lqr", "--dim", "5", "--action-dim", "100000", "--seeds", "1",
                         "--methods", "ars_v1t", "--quiet", "--out", out]),
                       ("estimator-norms --horizons 1e8 (memory)",
                        ["run", "estimator-norms", "--horizons", "100000000", "--dims", "5",
                         "--quiet", "--out", out]),
                       ("tune linreg --tuning-seeds 5488 (an evaluation seed)",
                        tl + ["--tuning-seeds", "5488"]),
                       ("tune linreg --tuning-seeds in Arabic-Indic digits",
                        tl + ["--tuning-seeds", "\u0661"]),
                       ("plot on an empty runs/", ["plot", str(tmp / "empty-store")])]:
        c.append((group, name, argv, _empty_store(tmp), "clean"))
    return c


def _empty_store(tmp: Path):
    def setup(t):
        (tmp / "empty-store" / "runs").mkdir(parents=True, exist_ok=True)
    return setup


def damage_run(path: Path, how: str) -> None:
    rec = json.loads(path.read_text())
    if how == "truncated":
        path.write_bytes(path.read_bytes()[:200])
        return
    if how == "garbage":
        path.write_bytes(b"\xff\xfe garbage" * 10)
        return
    if how == "empty":
        path.write_bytes(b"")
        return
    if how == "not_an_object":
        path.write_text("[1, 2, 3]")
        return
    if how == "missing_key":
        del rec["values"]
    elif how == "short_curve":
        rec["values"] = rec["values"][:2]
    elif how == "wrong_hash":
        rec["config"]["budget"] = 1
    elif how == "wrong_name":
        rec["seed"] += 1
    elif how == "bad_status":
        rec["status"] = "great"
    elif how == "values_not_numbers":
        rec["values"] = ["a"] * len(rec["values"])
    elif how in ("nan_value", "inf_value"):  # json.dumps writes NaN / Infinity
        rec["values"][1] = float("nan") if how == "nan_value" else float("inf")
    elif how == "other_metric":
        rec["metric"] = "accuracy"  # a linreg run records test_loss
    path.write_text(json.dumps(rec))


class Overtime(BaseException):
    """A case still running after ``LIMIT`` seconds: it was not refused."""


LIMIT = 60


def _overtime(signum, frame):
    raise Overtime


SUBPROCESS = False  # --subprocess: every case in a fresh process (survives a crash)


def run_case(argv, setup, tmp) -> tuple[int | str | None, str]:
    import signal
    import subprocess

    from actionspace.cli import main

    if setup is not None:
        setup(tmp)
    if SUBPROCESS:
        try:
            done = subprocess.run([sys.executable, "-m", "actionspace.cli", *argv],
                                  capture_output=True, text=True, timeout=LIMIT)
        except subprocess.TimeoutExpired:
            return "overtime", ""
        if done.returncode < 0 or done.returncode > 128:
            return "crash", done.stderr
        return done.returncode, done.stderr
    err = io.StringIO()
    code = None
    signal.signal(signal.SIGALRM, _overtime)
    signal.alarm(LIMIT)
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 2
        except Overtime:
            code = "overtime"
        except BaseException:
            traceback.print_exc(file=err)
        finally:
            signal.alarm(0)
    return code, err.getvalue()


def classify(code, err: str, expect: str) -> str:
    if code == "overtime":  # it started work (or hung) instead of refusing the input
        return "silent"
    if code == "crash":  # the process died (an abort in XLA, say)
        return "traceback"
    if "Traceback" in err:
        return "traceback"
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    if expect in ("repaired", "left"):  # set aside and recomputed, or (plot) named, left
        ok = code == 0 and any(("moved to" if expect == "repaired" else "left out") in ln
                               for ln in lines)
        return "repaired" if ok else ("silent" if code == 0 else "other")
    if code == 0:
        return "silent"
    one_line = len(lines) == 1 and lines[0].startswith("actionspace: error:")
    argparse_style = lines and lines[0].startswith("usage:") and re.match(
        r"actionspace( [\w.:/-]+)*: error: ", lines[-1])
    if code == 2 and (one_line or argparse_style):
        return "clean"
    return "other"


def damaged_store_cases(tmp: Path):
    """Each damage to a finished store, then ``run`` and ``plot`` on it."""
    from actionspace.experiments.bandit import run_config
    from actionspace.experiments.linreg import linreg_config

    ref = tmp / "ref"
    cfg = linreg_config(6, ["sgd"], 2, 2000, "faithful", grid_points=5)
    run_config(cfg, ref)
    rows = []
    for how in DAMAGE:
        for cmd in ("run", "plot"):
            d = tmp / f"dmg-{how}-{cmd}"
            shutil.copytree(ref, d)
            damaged = sorted((d / "runs").rglob("*.json"))[0]
            damage_run(damaged, how)
            argv = (LIN[:4] + ["--seeds", "2"] + LIN[6:] + ["--out", str(d)]) if cmd == "run" \
                else ["plot", str(d)]
            code, err = run_case(argv, None, tmp)
            # run sets the file aside and recomputes it; plot only reads: names it, leaves it
            outcome = classify(code, err, "repaired" if cmd == "run" else "left")
            if cmd == "plot" and not damaged.exists():
                outcome = "other"  # plot moved a file
            rows.append(("damaged run file", f"{how} ({cmd})", argv, outcome,
                         err.strip().splitlines()[-1:]))
    for how in CHECKPOINT:
        d = tmp / f"ckpt-{how}"
        cfg2 = linreg_config(6, ["sgd"], 2, 2000, "faithful", grid_points=30)

        def cut(method, n, budget):
            def on_chunk(done, total):
                if done == 1:
                    raise KeyboardInterrupt
            return on_chunk

        try:
            run_config(cfg2, d, progress=cut)
        except KeyboardInterrupt:
            pass
        (part,) = (d / "partial").glob("*.npz")
        import numpy as np

        if how == "garbage":
            part.write_bytes(b"PK\x03\x04 junk")
        elif how == "empty":
            part.write_bytes(b"")
        else:
            with np.load(part) as z:
                arrays = dict(z)
            if how == "next_chunk_out_of_range":
                arrays["next_chunk"] = np.int64(99)
            elif how == "wrong_shape":  # leaf0 is the checkpoint's identity, leaf1 an array
                arrays["leaf1"] = arrays["leaf1"][:1]
            else:
                del arrays["leaf1"]
            np.savez(part, **arrays)
        argv = (LIN[:4] + ["--seeds", "2"] + LIN[6:8] + ["--grid-points", "30", "--methods",
                                                          "sgd", "--quiet", "--out", str(d)])
        code, err = run_case(argv, None, tmp)
        rows.append(("damaged checkpoint", how, argv, classify(code, err, "repaired"),
                     err.strip().splitlines()[-1:]))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bad_inputs.csv")
    ap.add_argument("--subprocess", action="store_true",
                    help="run every case in a fresh process (slower; survives a crash)")
    ap.add_argument("--group", default=None, help="only the cases of this group (e.g. 'run gym')")
    args = ap.parse_args()
    global SUBPROCESS
    SUBPROCESS = args.subprocess
    os.environ.setdefault("ACTIONSPACE_NO_COMPILATION_CACHE", "")
    import pandas as pd

    tmp = Path(tempfile.mkdtemp(prefix="bad-inputs-"))
    rows = []
    for i, (group, name, argv, setup, expect) in enumerate(cases(tmp)):
        if args.group is not None and group != args.group:
            continue
        print(f"{i:4d} {group}: {name}", file=sys.stderr, flush=True)
        shutil.rmtree(tmp / "out", ignore_errors=True)
        code, err = run_case(argv, setup, tmp)
        rows.append((group, name, argv, classify(code, err, expect),
                     err.strip().splitlines()[-1:]))
    if args.group is None:
        rows += damaged_store_cases(tmp)
    df = pd.DataFrame(rows, columns=["group", "case", "argv", "outcome", "last_line"])
    df["argv"] = df["argv"].map(" ".join)
    df["last_line"] = df["last_line"].map(lambda x: x[0] if x else "")
    df.to_csv(args.out, index=False)
    table = df.pivot_table(index="group", columns="outcome", values="case", aggfunc="count",
                           fill_value=0, sort=False)
    table.loc["all"] = table.sum()
    table.insert(0, "tried", table.sum(axis=1))
    print(table.to_string())
    bad = df[~df.outcome.isin(["clean", "repaired"])]
    if len(bad):
        print("\nnot clean:")
        print(bad[["group", "case", "outcome", "last_line"]].to_string(index=False))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
