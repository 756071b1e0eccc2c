"""Policy classes: every episodic estimator acts with a linear policy or an MLP (shapes,
counting, determinism, resume), ExAct's generic pull-back is today's linear update, a
saved MLP acts with NumPy alone, and bad policy names are refused before any work."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from actionspace.config import ConfigError
from actionspace.estimators.policies import (
    LinearPolicy,
    MLPPolicy,
    make_policy,
    vjp_at,
    vjp_rows,
)
from actionspace.experiments.gym import gym_config, run_gym
from actionspace.host import run_one
from actionspace.methods import build_episodic, methods_in
from actionspace.policy import evaluate_policy, load_policy
from actionspace.policyspec import parse_policies, parse_policy, policy_dim

ROOT = Path(__file__).resolve().parents[1]
POINT = f"{ROOT / 'examples' / 'point_mass.py'}:PointMass"
HOST = list(methods_in("episodic", compiled=False))
RUN = ["run.eval_every=60", "run.eval_episodes=2", "run.checkpoint_every=0"]


def _small(methods):
    """Two directions (ARS, ExAct) or trajectories (REINFORCE): one compiled program
    per method and policy, shapes kept tiny."""
    return RUN + [s for m in methods for s in (
        [f"{m}.trajectories=2"] if m == "reinforce" else
        [f"{m}.num_directions=2", f"{m}.num_top_directions=2"])]


def _cfg(policy, methods=HOST, budget=240, **kw):
    return gym_config(POINT, {"horizon": 6}, methods=methods, seeds=[3], budget=budget,
                      sets=_small(methods), policy=policy, **kw)


@pytest.fixture(scope="module")
def mlp_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("mlp")
    cfg = _cfg("mlp:4")
    summary = run_gym(cfg, out)
    return cfg, out, summary


def test_every_episodic_estimator_runs_an_mlp_counts_every_step_and_repeats(mlp_runs):
    cfg, out, summary = mlp_runs
    assert sorted(summary.method) == sorted(HOST) and set(summary.status) == {"finished"}
    d = policy_dim(parse_policy("mlp:4"), 2, 1, True)
    assert d == 4 * 2 + 4 + 1 * 4 + 1
    for rec in (json.loads(p.read_text()) for p in (out / "runs").rglob("*.json")):
        est = build_episodic(rec["method"], cfg.methods[rec["method"]], cfg.protocol,
                             compiled=False)
        # no episode of the point mass ends early at H = 6: whole updates, each counted
        assert rec["samples_used"] == rec["updates"] * est.samples_per_update(6)
        assert rec["policy_dim"] == d and len(rec["policy"]["params"]) == d
        assert rec["policy"]["spec"] == "mlp:4" and rec["config"]["policy"] == "mlp:4"
        assert rec["experiment_id"].endswith("-mlp4")
    # the same seed gives the same numbers (a fresh run of each, in this process)
    for m in ("ars_v2t", "reinforce", "exact_coord"):
        again = run_one(cfg, m, 3)
        first = json.loads(next((out / "runs").rglob(f"{m}/*.json")).read_text())
        assert again["values"] == first["values"] and again["policy"] == first["policy"]


def test_the_linear_policy_keeps_its_runs_and_an_mlp_is_a_run_of_its_own():
    lin, mlp = _cfg("linear", ["ars_v1t"]), _cfg("mlp:4", ["ars_v1t"])
    assert "policy" not in lin.method_config("ars_v1t")  # hash as before policies existed
    assert lin.experiment_id == "gym-" + lin.experiment_id[4:] and "mlp" not in \
        lin.experiment_id
    assert mlp.method_config("ars_v1t")["policy"] == "mlp:4"


def test_an_mlp_starts_as_the_zero_policy_with_fan_in_hidden_layers():
    pol = MLPPolicy((5, 3), 4, 2, True)
    theta = pol.init(jax.random.key(0))
    assert theta.shape == (pol.dim,) and pol.dim == 5 * 4 + 5 + 3 * 5 + 3 + 2 * 3 + 2
    arr = pol.arrays(theta)
    assert np.abs(arr["layer0_weight"]).max() <= 0.5 and arr["layer0_weight"].std() > 0
    assert np.abs(arr["layer1_weight"]).max() <= 1 / np.sqrt(5)
    assert not arr["layer2_weight"].any() and not arr["layer2_bias"].any()
    x = jax.random.normal(jax.random.key(1), (7, 4))
    np.testing.assert_array_equal(pol.apply(theta, x), np.zeros((7, 2)))
    # per-row parameters: row i acts with theta_i; NumPy's map is the JAX one
    thetas = theta + 0.1 * jax.random.normal(jax.random.key(2), (7, pol.dim))
    each = pol.apply_each(thetas, x)
    for i in range(7):
        np.testing.assert_allclose(each[i], pol.apply(thetas[i], x[i:i + 1])[0], rtol=1e-12)
    ps = (np.full(4, 0.5), np.full(4, 2.0))
    np.testing.assert_allclose(pol.numpy_each(np.asarray(thetas), np.asarray(x), ps),
                               pol.apply_each(thetas, x, ps), rtol=1e-12)


def test_the_generic_pull_back_is_the_linear_update_to_round_off():
    """vjp of a = K phi(x) in K is v phi(x)': ExAct's and REINFORCE's linear arithmetic."""
    pol = LinearPolicy(bias=True)
    K = jax.random.normal(jax.random.key(0), (2, 4))
    x = jax.random.normal(jax.random.key(1), (5, 3))
    V = jax.random.normal(jax.random.key(2), (5, 2))
    np.testing.assert_allclose(vjp_at(pol.apply, K, x[:1], V), pol.pullback_at(K, x[:1], V),
                               rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(vjp_rows(pol.apply, K, x, V), pol.score_rows(K, x, V),
                               rtol=1e-13, atol=1e-15)

    class Generic(LinearPolicy):  # the linear map, its products from jax.vjp
        def pullback_at(self, K, x, V):
            return vjp_at(self.apply, K, x, V)

        def score_rows(self, K, x, v):
            return vjp_rows(self.apply, K, x, v)

    cfg = _cfg("linear", ["exact", "reinforce"])
    for m in ("exact", "reinforce"):
        plain = run_one(cfg, m, 3)
        import actionspace.host as host

        orig = host.make_policy
        host.make_policy = lambda *a: Generic(bias=True)
        try:
            generic = run_one(cfg, m, 3)
        finally:
            host.make_policy = orig
        np.testing.assert_allclose(generic["policy"]["gain"], plain["policy"]["gain"],
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(generic["values"], plain["values"], rtol=1e-9)


def test_a_saved_mlp_acts_with_numpy_alone_as_it_trained(mlp_runs):
    cfg, out, _ = mlp_runs
    f = next((out / "policies").glob("ars_v2t-*.npz"))
    with np.load(f) as z:
        assert str(z["policy"]) == "mlp:4" and int(z["format"]) == 2
        assert z["final_layer0_weight"].shape == (4, 2) and z["final_layer1_bias"].shape == (1,)
    run = next((out / "runs").rglob("ars_v2t/*.json"))
    rec = json.loads(run.read_text())
    pol = load_policy(f)
    from actionspace.policy import policy_of_run

    x0 = np.array([0.1, 0.2])
    np.testing.assert_array_equal(policy_of_run(run)(x0), pol.act(x0))
    mlp = make_policy("mlp:4", 2, 1, True)
    x = np.array([0.4, -1.0])
    ps = tuple(np.asarray(v) for v in rec["policy"]["filter"])
    np.testing.assert_allclose(pol.act(x), mlp.numpy_each(
        np.asarray(rec["policy"]["params"])[None], x[None], ps)[0], rtol=1e-12)
    code = ("import sys, numpy as np\nfrom actionspace.policy import load_policy, "
            f"evaluate_policy\np = load_policy({str(f)!r})\n"
            "r = evaluate_policy(p, episodes=2, seed=1)\n"
            "assert 'jax' not in sys.modules, 'jax imported'\nprint(repr(r))")
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert eval(got.stdout) == evaluate_policy(pol, episodes=2, seed=1)


def test_a_policy_file_of_yours_trains_saves_and_evaluates(tmp_path):
    spec = f"{ROOT / 'examples' / 'squashed_policy.py'}:make"
    cfg = gym_config(POINT, {"horizon": 6}, methods=["ars_v1t", "exact"], seeds=[0],
                     budget=240, sets=_small(["ars_v1t", "exact"]), policy=spec)
    summary = run_gym(cfg, tmp_path)
    assert set(summary.status) == {"finished"}
    rec = json.loads(next((tmp_path / "runs").rglob("exact/*.json")).read_text())
    assert rec["policy_dim"] == 3 and "policy_code" in rec["config"]
    f = next((tmp_path / "policies").glob("exact-*.npz"))
    pol = load_policy(f)
    a = pol.act(np.array([0.5, 0.5]))
    w = np.asarray(rec["policy"]["params"])  # ravel_pytree order: b, then w
    np.testing.assert_allclose(a, 2.0 * np.tanh(w[1:] @ [0.5, 0.5] + w[0]), rtol=1e-12)
    assert len(evaluate_policy(pol, episodes=1)) == 1


def test_old_linear_policy_files_keep_loading(mlp_runs, tmp_path):
    cfg = _cfg("linear", ["ars_v1t"])
    run_gym(cfg, tmp_path)
    f = next((tmp_path / "policies").glob("*.npz"))
    with np.load(f) as z:
        arrays = {k: z[k] for k in z.files if k != "policy"}  # as written before policies
    np.savez(tmp_path / "old.npz", **arrays)
    old, new = load_policy(tmp_path / "old.npz"), load_policy(f)
    np.testing.assert_array_equal(old.gain, new.gain)
    assert old.act(np.ones(2)) == new.act(np.ones(2))


@pytest.mark.parametrize("bad, match", [
    ("mlp:0", "hidden widths"), ("mlp:-3", "hidden widths"), ("mlp:abc", "hidden widths"),
    ("mlp:", "hidden widths"), ("mlp", "hidden widths"), ("conv:3", "unknown policy class"),
    ("", "name a policy"), ("mlp:8,,8", "hidden widths"), ("own.py", "needs :NAME")])
def test_a_bad_policy_name_is_refused_with_its_value(bad, match):
    with pytest.raises(ConfigError, match=match) as err:
        parse_policy(bad)
    assert repr(bad) in str(err.value) and "\n" not in str(err.value)


def test_bad_policy_lists_files_and_sizes_are_refused_before_any_work(tmp_path):
    with pytest.raises(ConfigError, match="name each policy once"):
        parse_policies("linear,mlp:8,mlp:8")
    with pytest.raises(ConfigError, match="join an MLP's widths with x"):
        parse_policies("linear,mlp:8,8")
    with pytest.raises(ConfigError, match="'linear,,mlp:8': an empty item"):
        parse_policies("linear,,mlp:8")
    assert [s.text for s in parse_policies("linear,mlp:8,mlp:32x32")] == [
        "linear", "mlp:8", "mlp:32,32"]
    assert parse_policy("mlp:32x32").text == parse_policy("mlp:32,32").text == "mlp:32,32"
    (tmp_path / "none.py").write_text("x = 1\n")
    with pytest.raises(ConfigError, match="has no make"):
        _cfg(f"{tmp_path / 'none.py'}:make", ["ars_v1t"])
    (tmp_path / "wrong.py").write_text(
        "import jax.numpy as jnp\n"
        "def make():\n"
        "    return (lambda key, n, m: jnp.zeros(3)), (lambda p, x: p)\n")
    with pytest.raises(ConfigError, match=r"action of shape \(3,\).*actions have shape \(1,\)"):
        _cfg(f"{tmp_path / 'wrong.py'}:make", ["ars_v1t"])
    with pytest.raises(ConfigError, match="no file"):
        _cfg(f"{tmp_path / 'absent.py'}:make", ["ars_v1t"])
    with pytest.raises(ConfigError, match=r"policy = 'mlp:60000,60000'.*GiB"):
        _cfg("mlp:60000,60000", ["ars_v1t"])


def test_crossover_d_reads_where_action_space_pulls_ahead():
    import pandas as pd

    from actionspace.experiments.daxis import crossover_d, crossover_d_sentence

    rows = []
    for d, pol, p, a in ((3, "linear", 10.0, 5.0), (17, "mlp:4", 8.0, 8.5),
                         (337, "mlp:16,16", 2.0, 9.0)):
        for m, v in (("ars_v1t", p), ("exact", a)):
            rows.append({"method": m, "policy": pol, "d": d, "horizon": 5, "seeds": 3,
                         "mean": v, "ci_lo": v - 0.5, "ci_hi": v + 0.5})
    r, = crossover_d(pd.DataFrame(rows), 1)
    assert (r["d_star"], r["stays_ahead"], r["policy_at_d_star"], r["H_m"]) == (
        17, True, "mlp:4", 5)
    assert r["largest_d"] == 337 and r["apart_at_largest"] is True
    assert "d* = 17 (mlp:4; H m = 5, stays ahead)" in crossover_d_sentence(r)
    rows[3]["mean"] = 20.0  # ars ahead again at d = 337? no: exact at 337 is rows[5]
    rows[5]["mean"] = 1.0
    r, = crossover_d(pd.DataFrame(rows), 1)
    assert r["d_star"] == 17 and r["stays_ahead"] is False


def test_a_policy_sweep_writes_its_table_crossover_and_map(tmp_path):
    import pandas as pd

    from actionspace.cli import main

    out = tmp_path / "d"
    assert main(["run", "gym", "--env", POINT, "--env-kwargs", '{"horizon": 6}',
                 "--methods", "ars_v1t,exact", "--policies", "linear,mlp:4,mlp:3x3",
                 "--seeds", "2", "--budget", "240", *sum((["--set", s] for s in
                                                          _small(["ars_v1t", "exact"])), []),
                 "--out", str(out), "--quiet"]) == 0
    t = pd.read_csv(out / "policies.csv")
    assert sorted(set(t.policy)) == ["linear", "mlp:3,3", "mlp:4"]
    assert sorted(set(t.d)) == [3, 17, 3 * 2 + 3 + 9 + 3 + 3 + 1] and (t.seeds == 2).all()
    c = pd.read_csv(out / "crossover-d.csv")
    assert list(c.parameter_method) == ["ars_v1t"] and c.largest_d.iloc[0] == 25
    assert (out / "map.png").stat().st_size > 0
    # the same runs again: nothing reruns
    assert main(["run", "gym", "--env", POINT, "--env-kwargs", '{"horizon": 6}',
                 "--methods", "ars_v1t,exact", "--policies", "linear,mlp:4,mlp:3x3",
                 "--seeds", "2", "--budget", "240", *sum((["--set", s] for s in
                                                          _small(["ars_v1t", "exact"])), []),
                 "--out", str(out), "--quiet"]) == 0
    assert len(list((out / "runs").rglob("*.json"))) == 12


def test_compare_tunes_each_policy_and_maps_them(tmp_path):
    from actionspace.experiments.compare import compare_policies

    grid = tmp_path / "grid.toml"  # step sizes only: one compiled program a method
    grid.write_text("[ars_v1t]\nstep_size = [0.01, 0.1]\n[exact]\nstep_size = [0.01, 0.1]\n")
    table, cross, paths = compare_policies(
        POINT, tmp_path / "c", "linear,mlp:4", env_kwargs={"horizon": 6},
        methods=["ars_v1t", "exact"], seeds=2, tuning_seeds=1, budget=240, grid=str(grid),
        progress=False, sets=_small(["ars_v1t", "exact"]))
    assert sorted(set(table.policy)) == ["linear", "mlp:4"] and len(cross) == 1
    tuned = tmp_path / "c" / "mlp4" / "tune" / "tuned.toml"
    assert 'policy = "mlp:4"' in tuned.read_text()
    assert 'policy = "linear"' in (tmp_path / "c" / "linear" / "tune" / "tuned.toml").read_text()
    tmp_path = tmp_path / "c"
    md = (tmp_path / "policies.md").read_text()
    assert "[mlp:4](mlp4/verdict.md)" in md and "ars_v1t against exact" in md
    assert all(p.exists() for p in paths)
    with pytest.raises(ConfigError, match="--policies names the policies"):
        compare_policies(POINT, tmp_path, "linear", sets=["run.policy=mlp:4"])
    (tmp_path / "bad.py").write_text("def make():\n    return 3\n")
    with pytest.raises(ConfigError, match="make.. must return"):  # the second: no work
        compare_policies(POINT, tmp_path / "bad", f"linear,{tmp_path / 'bad.py'}:make",
                         env_kwargs={"horizon": 6}, methods=["ars_v1t"], budget=240)
    assert not (tmp_path / "bad").exists()


def test_tune_gym_tunes_each_policy_in_its_folder(tmp_path, capsys):
    import pandas as pd

    from actionspace.cli import main

    grid = tmp_path / "grid.toml"
    grid.write_text("[ars_v1t]\nstep_size = [0.01, 0.1]\n")
    (tmp_path / "bad.py").write_text("def make():\n    return 3\n")
    argv = ["tune", "gym", "--env", POINT, "--env-kwargs", '{"horizon": 6}', "--methods",
            "ars_v1t", "--horizons", "6", "--grid", str(grid), "--tuning-seeds", "1",
            "--threshold", "240", *sum((["--set", s] for s in _small(["ars_v1t"])), []),
            "--quiet", "--out"]
    bad = ["--policies", f"linear,{tmp_path / 'bad.py'}:make"]  # the second class: no work
    assert main(argv + [str(tmp_path / "bad"), *bad]) == 2
    assert "make() must return" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main(argv + [str(tmp_path / "t"), "--policies", "linear,mlp:4"]) == 0
    t = pd.read_csv(tmp_path / "t" / "tuning.csv")
    assert sorted(set(t.policy)) == ["linear", "mlp:4"] and len(t) == 4
    assert 'policy = "mlp:4"' in (tmp_path / "t" / "mlp4" / "tuned.toml").read_text()
    assert "mlp4/tuned.toml" in (tmp_path / "t" / "tuning.md").read_text()
    single = pd.read_csv(tmp_path / "t" / "mlp4" / "tuning.csv")
    pd.testing.assert_frame_equal(t[t.policy == "mlp:4"].drop(columns="policy")
                                  .reset_index(drop=True), single)


def test_an_mlp_runs_compiled_on_the_lqg_task(tmp_path):
    """The compiled backend (a JAX episodic problem): every update and evaluation of an
    MLP policy runs through the problem's JaxOracle; J* is the LQR environment's."""
    from actionspace.envs.lqr import LQREnv
    from actionspace.problems.lqg_task import LQGTask

    # J* with the process noise's cost, which sampled returns pay (as "corrected" counts it)
    assert LQGTask(dim=3, horizon=5).optimal_cost == pytest.approx(
        LQREnv(dim=3, horizon=5, protocol="corrected").optimal_cost, rel=0.2)
    assert LQGTask(dim=3, horizon=5).optimal_cost > LQREnv(dim=3, horizon=5).optimal_cost
    with pytest.raises(ConfigError, match="start = 'k0'"):
        LQGTask(dim=3, start="k0")
    methods = ["ars_v1t", "reinforce", "exact"]
    cfg = gym_config("actionspace.problems.lqg_task:LQGTask", {"dim": 3, "horizon": 5},
                     methods=methods, seeds=[0], budget=300, policy="mlp:4",
                     sets=_small(methods))
    summary = run_gym(cfg, tmp_path)
    assert set(summary.status) == {"finished"} and summary.final.notna().all()
    assert (summary.d == 3 * 4 + 4 + 4 + 1).all()
    for _, r in summary.iterrows():
        per = build_episodic(r.method, cfg.methods[r.method], cfg.protocol,
                             compiled=False).samples_per_update(5)
        assert r.samples_used % per == 0
