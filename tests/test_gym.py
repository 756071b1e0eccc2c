"""The gymnasium path: the host oracles count every step, results do not depend on how
episodes are batched, ExAct's replays are checked, the LQR environment agrees with the
compiled system, the environments load without JAX and run in a spawned vector env."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from gymnasium import spaces

from actionspace.config import ConfigError
from actionspace.envs.lqr import LQREnv
from actionspace.estimators.episodic import ExActParams, LinearPolicy, LQRReinforceParams
from actionspace.estimators.parameter import ARSParams
from actionspace.experiments.gym import gym_config, run_gym
from actionspace.host import run_one
from actionspace.methods import build_episodic
from actionspace.policy import evaluate_policy
from actionspace.policy import load_policy as read_policy
from actionspace.policy import policy_of_run as load_policy
from actionspace.problems.gym import GymOracle, ReplayError
from actionspace.problems.lqr import LQR, policy_cost

ROOT = Path(__file__).resolve().parents[1]
D, H = 4, 6


class Falls(gym.Env):
    """A 1-D walker that falls (terminates) once |x| > 1: episodes of varying length."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)

    def __init__(self, noisy_reset: bool = False):
        self.noisy_reset = noisy_reset

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        # noisy_reset: a start that ignores the seed (breaks ExAct's replays)
        u = np.random.uniform(-0.5, 0.5) if self.noisy_reset else \
            self.np_random.uniform(-0.5, 0.5)
        self._x = np.array([u])
        return self._x.copy(), {}

    def step(self, a):
        self._x = self._x + 0.3 + float(np.asarray(a).ravel()[0])
        return self._x.copy(), 1.0, bool(abs(self._x[0]) > 1.0), False, {}


def _oracle(make, n, d=D, m=1, name="test-env"):
    return GymOracle(lambda k: gym.vector.SyncVectorEnv([make] * k), n, d, m, name)


@pytest.fixture(scope="module")
def lqr_env():
    return LQREnv(dim=D, horizon=H, seed=77402712)


METHODS = {"ars_v1t": ARSParams(num_directions=3, num_top_directions=2),
           "ars_v2t": ARSParams(num_directions=3, num_top_directions=2),
           "ars_v1t_onepoint": ARSParams(num_directions=3, num_top_directions=2),
           "reinforce": LQRReinforceParams(trajectories=3),
           "exact": ExActParams(num_directions=3, num_top_directions=2),
           "exact_onepoint": ExActParams(num_directions=3, num_top_directions=2),
           "exact_coord": ExActParams(num_directions=3, num_top_directions=2),
           "exact_coord_onepoint": ExActParams(num_directions=3, num_top_directions=2),
           "exact_coord_zero": ExActParams(num_directions=3, num_top_directions=2)}


@pytest.mark.parametrize("name", list(METHODS))
def test_gym_oracle_counts_every_step(lqr_env, name):
    """No episode of the LQR env ends early: the count is samples_per_update.  On an env
    whose episodes end, it is the steps actually taken, and never more."""
    from actionspace.problems.protocols import EpisodicProtocol

    arrs = lqr_env.system_arrays()
    orc = _oracle(lambda: LQREnv(dim=D, horizon=H, system=arrs), 7)
    est = build_episodic(name, METHODS[name], EpisodicProtocol(), compiled=False)
    st = est.init(jnp.asarray(lqr_env.K0))
    _, n = est.update(st, orc, jax.random.key(0), jax.random.key(1), H)
    assert n == est.samples_per_update(H)
    falls = _oracle(Falls, 7, d=1)
    est = build_episodic(name, METHODS[name], EpisodicProtocol(), compiled=False)
    _, n = est.update(est.init(jnp.zeros((1, 1))), falls, jax.random.key(0),
                      jax.random.key(1), 20)
    # K = 0: x_t = x_1 + 0.3 t ends at |x| > 1 within 2..5 steps, not 20
    assert 0 < n < est.samples_per_update(20) / 3


@pytest.mark.parametrize("width, shift", [(4, 0.0), (8, 0.0), (8, 0.25)])
@pytest.mark.parametrize("name", ["ars_v2t", "reinforce", "exact", "exact_coord"])
def test_the_env_list_steps_as_gymnasiums_sync_vector_env(name, width, shift):
    """EnvList (the sync path) gives the updates SyncVectorEnv gives, on episodes that
    end at different steps (it skips the members whose episode is over): in chunks
    (width 4: these methods but REINFORCE run 6 or 7 episodes an update) and in its own
    loop when one chunk holds them all (width 8), with a reward shift too."""
    from actionspace.problems.gym import EnvList

    outs = []
    for make_vec in (lambda k: gym.vector.SyncVectorEnv([Falls] * k),
                     lambda k: EnvList([Falls] * k)):
        est = build_episodic(name, METHODS[name], _protocol(), policy=LinearPolicy(bias=True),
                             compiled=False)
        orc = GymOracle(make_vec, width, 1, 1, "Falls", reward_shift=shift)
        st = est.init(jnp.full((1, 2), -0.2))
        for e in range(3):
            st, n = est.update(st, orc, jax.random.key(e), jax.random.key(10 + e), 20)
        outs.append(([np.asarray(x) for x in jax.tree_util.tree_leaves(st)], n))
    (a, n1), (b, n2) = outs
    assert n1 == n2 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_the_numpy_twin_of_the_per_row_policy_is_the_jax_map():
    from actionspace.estimators.episodic import PerRowPolicy

    r = np.random.default_rng(0)
    gains, x = r.normal(size=(5, 2, 4)), r.normal(size=(5, 3))
    ps = (r.normal(size=3), r.uniform(0.5, 2.0, size=3))
    f = PerRowPolicy(LinearPolicy(bias=True))
    np.testing.assert_allclose(f.numpy(gains, x, ps), np.asarray(f(gains, x, ps)),
                               rtol=1e-12)


def test_results_do_not_depend_on_num_envs(tmp_path):
    recs = []
    for n in (None, 2):
        cfg = gym_config("actionspace/LQR-v0", {"dim": D, "horizon": H}, methods=["reinforce"],
                         seeds=[3], budget=600, num_envs=n, sets=["run.bias=false"])
        recs.append(run_one(cfg, "reinforce", 3))
    assert recs[0]["values"] == recs[1]["values"]
    assert recs[0]["policy"] == recs[1]["policy"]


def test_exact_refuses_an_environment_whose_replays_differ():
    est = build_episodic("exact", METHODS["exact"], _protocol(), compiled=False)
    orc = _oracle(lambda: Falls(noisy_reset=True), 7, d=1, name="Falls-noisy")
    with pytest.raises(ReplayError, match="Falls-noisy"):
        est.update(est.init(jnp.zeros((1, 1))), orc, jax.random.key(0), jax.random.key(1), 5)
    ok = _oracle(Falls, 7, d=1)
    est.update(est.init(jnp.zeros((1, 1))), ok, jax.random.key(0), jax.random.key(1), 5)
    assert ok.check_steps > 0  # the one-time check ran, and it is not counted as samples


def _protocol():
    from actionspace.problems.protocols import EpisodicProtocol

    return EpisodicProtocol()


def test_lqr_env_exact_costs_and_steps_match_the_compiled_system(lqr_env):
    """Same J(K) and J* as the experiment's system; a step of the env is the JAX step."""
    from actionspace.config import KEY_INSTANCE, load_preset, replace_fields
    from actionspace.problems.lqr import make_system, optimal_costs
    from actionspace.problems.protocols import LQRProtocol

    p = replace_fields(LQRProtocol(), load_preset("lqr")["protocol"]["faithful"], "protocol")
    sys_ = make_system(jax.random.fold_in(jax.random.key(77402712), KEY_INSTANCE), D, 1, p)
    K = 0.1 * np.arange(D)[None, :]
    j = float(policy_cost(sys_, jnp.asarray(K), H, False, False))
    assert lqr_env.policy_cost(K) == pytest.approx(j, rel=1e-9)
    assert lqr_env.optimal_cost == pytest.approx(float(optimal_costs(sys_, H, False)[-1]),
                                                 rel=1e-9)
    x, _ = lqr_env.reset(seed=1)
    x1, r, _, _, info = lqr_env.step(np.array([0.3]))
    xj, rj = LQR.step(sys_, jnp.asarray(x)[None], jnp.asarray([[0.3]]),
                      jnp.asarray(info["noise"])[None])
    np.testing.assert_allclose(x1, np.asarray(xj)[0], rtol=1e-12, atol=1e-12)
    assert r == pytest.approx(float(rj[0]), rel=1e-12)


def test_run_gym_writes_runs_tables_figure_and_a_loadable_policy(tmp_path):
    cfg = gym_config(f"{ROOT / 'examples' / 'point_mass.py'}:PointMass", {"horizon": 10},
                     methods=["ars_v2t", "exact"], seeds=2, budget=900,
                     sets=["run.eval_every=300", "run.eval_episodes=2"])
    summary = run_gym(cfg, tmp_path)
    assert len(summary) == 4 and set(summary.status) == {"finished"}
    assert (summary.samples_used <= 900).all()
    for f in ("summary.csv", "curves.csv", "runs.csv", "gym.png"):
        assert (tmp_path / f).exists()
    run = next((tmp_path / "runs").rglob("ars_v2t/*.json"))
    rec = json.loads(run.read_text())
    assert rec["policy"]["filter"] is not None and rec["metric"] == "return"
    act = load_policy(run)
    assert np.shape(act(np.zeros(2))) == (1,)
    logs = []
    run_gym(cfg, tmp_path, log=logs.append)  # a rerun skips what is finished
    assert sum("already finished" in m for m in logs) == 4
    # every run keeps its final and best policy in an .npz that NumPy alone reads
    import actionspace

    files = sorted((tmp_path / "policies").glob("*.npz"))
    assert len(files) == 4
    f = next(p for p in files if p.name.startswith(f"ars_v2t-H{cfg.horizon}-seed") and
             p.name.endswith(f"{rec['config_hash']}.npz") and f"seed{rec['seed']}-" in p.name)
    with np.load(f, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["final_gain"], np.asarray(rec["policy"]["gain"]))
        np.testing.assert_array_equal(z["final_obs_mean"], rec["policy"]["filter"][0])
        assert str(z["env_id"]).endswith("point_mass.py:PointMass") and int(z["horizon"]) == 10
        vals = [v for v in rec["values"] if v is not None]
        assert float(z["best_value"]) == max(vals)
        assert int(z["best_samples"]) == rec["samples"][rec["values"].index(max(vals))]
    final, best = actionspace.load_policy(f), actionspace.load_policy(f, "best")
    x = np.array([0.3, -0.2])
    np.testing.assert_array_equal(final.act(x), act(x))
    np.testing.assert_array_equal(best.gain, np.asarray(rec["best_policy"]["gain"]))
    with pytest.raises(ConfigError, match="which = 'worst'"):
        actionspace.load_policy(f, "worst")
    from actionspace.cli import main

    assert main(["eval", str(tmp_path), "--video", str(tmp_path / "v.mp4")]) == 2
    assert main(["eval", str(tmp_path / "nothing")]) == 2
    assert main(["eval", str(f), "--episodes", "0"]) == 2
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="is not a policy file"):
        actionspace.load_policy(tmp_path / "bad.npz")


def test_gym_config_refuses_bad_input():
    with pytest.raises(ConfigError, match="env"):
        gym_config("NoSuchEnv-v9")
    with pytest.raises(ConfigError, match="Box"):
        gym_config("CartPole-v1")  # discrete actions: no linear Gaussian policy
    with pytest.raises(ConfigError, match="methods"):
        gym_config("actionspace/LQR-v0", {"dim": 3}, methods=["sgd"])
    with pytest.raises(ConfigError, match="env-kwargs"):
        gym_config("actionspace/LQR-v0", "{not json")
    with pytest.raises(ConfigError, match="run.bias"):
        gym_config("actionspace/LQR-v0", {"dim": 3}, sets=["run.bias=3"])


def test_envs_import_without_jax_and_run_in_a_spawned_vector_env():
    code = ("import sys, actionspace.envs, gymnasium as gym\n"
            "assert 'jax' not in sys.modules, 'actionspace.envs imported JAX'\n"
            "v = gym.make_vec('actionspace.envs:actionspace/LQR-v0', num_envs=2, "
            "vectorization_mode='async', vector_kwargs={'context': 'spawn'}, dim=3, "
            "horizon=2, system=dict(A=[[0.5,0,0],[0,0.5,0],[0,0,0.5]], B=[[1],[1],[1]], "
            "Q=[[1,0,0],[0,1,0],[0,0,1]], R=[[0.01]], K0=[[0.01,0.01,0.01]], "
            "m0=[0.5,0.5,0.5], noise_std=0.1, s0_std=0.5))\n"
            "x, _ = v.reset(seed=[1, 1])\n"
            "assert (x[0] == x[1]).all()\n"
            "x, r, term, trunc, _ = v.step([[0.0], [0.0]])\n"
            "assert x.shape == (2, 3) and 'jax' not in sys.modules\n"
            "v.close()\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_linear_policy_features():
    pol = LinearPolicy(bias=True)
    K = jnp.asarray([[1.0, 2.0, 3.0]])
    x = jnp.asarray([[1.0, 1.0], [0.0, 2.0]])
    np.testing.assert_allclose(pol.apply(K, x), [[6.0], [7.0]])
    np.testing.assert_allclose(pol.apply(K, x, (jnp.ones(2), 2 * jnp.ones(2))), [[3.0], [3.5]])


def test_gym_runs_in_a_process_pool_give_the_same_numbers(tmp_path):
    cfg = gym_config(f"{ROOT / 'examples' / 'point_mass.py'}:PointMass", {"horizon": 8},
                     methods=["ars_v1t", "reinforce"], seeds=1, budget=700,
                     sets=["run.eval_every=350", "run.eval_episodes=1"])
    a = run_gym(cfg, tmp_path / "inline")
    b = run_gym(cfg, tmp_path / "pool", executor="processes", workers=2)
    pd.testing.assert_frame_equal(a.drop(columns="wall_s"), b.drop(columns="wall_s"))


def test_a_jax_episodic_problem_runs_compiled_through_the_same_runner(tmp_path):
    spec = f"{ROOT / 'examples' / 'jax_drift.py'}:Drift"
    cfg = gym_config(spec, methods=["ars_v1t", "reinforce", "exact_coord"], seeds=1,
                     budget=2000, sets=["run.eval_every=500", "run.eval_episodes=4"])
    summary = run_gym(cfg, tmp_path)
    assert set(summary.status) == {"finished"} and summary.final.notna().all()
    for _, r in summary.iterrows():  # no episode ends early: whole updates only
        per = build_episodic(r.method, cfg.methods[r.method], cfg.protocol,
                             compiled=False).samples_per_update(10)
        assert r.samples_used % per == 0 and 2000 - per < r.samples_used <= 2000
    with pytest.raises(ConfigError, match="visited states"):
        gym_config(spec, methods=["ars_v2t"])
    # its saved policies evaluate (on the run's own instance, one episode at a time on the
    # host, as gymnasium's reset / step), and name their horizon in the file name
    files = sorted((tmp_path / "policies").glob("*.npz"))
    assert [f.name.split("-seed")[0] for f in files] == [
        "ars_v1t-H10", "exact_coord-H10", "reinforce-H10"]
    for f in files:
        r = evaluate_policy(read_policy(f), episodes=2, seed=5)
        assert len(r) == 2 and np.isfinite(r).all()
        assert r == evaluate_policy(read_policy(f), episodes=2, seed=5)  # a pure function
    # a policy is checked against the environment before it acts
    with pytest.raises(ConfigError, match=r"gain of shape \(1, 3\).*Pendulum-v1 has "
                                          r"observations of shape \(3,\)"):
        evaluate_policy(read_policy(files[0]), episodes=1, env_id="Pendulum-v1")
    with np.load(files[0]) as z:
        arrays = dict(z)
    arrays["env_id"] = np.str_("Swimmer-v5")  # edited by hand
    np.savez(tmp_path / "edited.npz", **arrays)
    with pytest.raises(ConfigError, match="names env_id 'Swimmer-v5' but its run trained"):
        read_policy(tmp_path / "edited.npz")


def test_lqr_env_action_bound_clips_and_opens_it_to_sb3():
    """``action_bound``: a bounded box, actions clipped before they act and are costed,
    no exact-cost stop rule; SB3's checker refuses the unbounded default and passes the
    bounded env (skipped without SB3: the `bench` extra installs it)."""
    from actionspace.host import _exact_cost

    free = LQREnv(dim=3, horizon=5, seed=1)
    arrays = free.system_arrays()
    env = LQREnv(dim=3, horizon=5, system=arrays, action_bound=0.5)
    assert env.action_space.high.tolist() == [0.5] and np.isinf(free.action_space.high).all()
    for e in (free, env):
        e.reset(seed=3)
    _, r_free, *_ = free.step(np.array([0.5]))
    _, r_clip, *_ = env.step(np.array([7.0]))  # clipped to 0.5: the same step and cost
    assert r_free == r_clip
    cfg = gym_config("actionspace.envs:actionspace/LQR-v0",
                     {"dim": 3, "horizon": 5, "action_bound": 0.5}, methods=["ars_v1t"],
                     seeds=1, budget=500, sets=["run.bias=false"])
    assert _exact_cost(env, cfg) is None and _exact_cost(free, cfg) is not None
    for bad in (0, -1.0, float("inf"), "1", True):
        with pytest.raises(ConfigError, match="action_bound"):
            LQREnv(dim=3, horizon=5, system=arrays, action_bound=bad)
    env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    import warnings

    with warnings.catch_warnings():  # SB3's advice (float32, a [-1, 1] box) is not an error
        warnings.simplefilter("ignore")
        with pytest.raises(AssertionError, match="finite lower and upper bound"):
            env_checker.check_env(free, warn=True)
        env_checker.check_env(env, warn=True)
        sb3_contrib = pytest.importorskip("sb3_contrib")
        sb3_contrib.ARS("LinearPolicy", env, n_delta=2, seed=0).learn(100)


def test_a_missing_mujoco_names_the_extra(monkeypatch):
    from actionspace.envs import make as gymrun

    def missing(self):
        raise gym.error.DependencyNotInstalled('MuJoCo is not installed, run `pip install '
                                               '"gymnasium[mujoco]"`')

    monkeypatch.setattr(gymrun.EnvFactory, "__call__", missing)
    with pytest.raises(ConfigError, match=r"actionspace\[mujoco\]"):
        gymrun.make_env("Hopper-v5")


def test_mujoco_inverted_pendulum_runs_with_ars_and_exact(tmp_path):
    """A MuJoCo v5 task end to end (skipped without the `mujoco` extra): ARS, and ExAct
    whose replays MuJoCo's seeded resets reproduce; the policies evaluate."""
    pytest.importorskip("mujoco", reason="the `mujoco` extra is not installed")
    from actionspace.policy import evaluate_policy
    from actionspace.policy import load_policy as load

    cfg = gym_config("InvertedPendulum-v5", None, horizon=20,
                     methods=["ars_v1t", "exact", "exact_coord"], seeds=1, budget=1500,
                     sets=["run.eval_every=1000", "run.eval_episodes=2"])
    summary = run_gym(cfg, tmp_path)
    assert set(summary.status) == {"finished"} and summary.final.notna().all()
    for f in sorted((tmp_path / "policies").glob("*.npz")):
        pol = load(f, "best")
        assert pol.env_id == "InvertedPendulum-v5" and pol.horizon == 20
        returns = evaluate_policy(pol, episodes=2, seed=0)
        assert len(returns) == 2 and all(0 < r <= 20 for r in returns)


def test_a_horizon_sweep_writes_the_table_the_crossover_and_the_figure(tmp_path):
    from actionspace.cli import main
    from actionspace.experiments.horizons import crossover, crossover_sentence

    env = f"{ROOT / 'examples' / 'point_mass.py'}:PointMass"
    assert main(["run", "gym", "--env", env, "--horizons", "2,5", "--methods",
                 "ars_v1t,exact", "--seeds", "2", "--set", "run.budget_per_step=60",
                 "--set", "run.eval_episodes=3", "--out", str(tmp_path), "--quiet"]) == 0
    t = pd.read_csv(tmp_path / "horizons.csv")
    assert set(zip(t.method, t.horizon)) == {(m, h) for m in ("ars_v1t", "exact")
                                             for h in (2, 5)}
    assert (t.seeds == 2).all() and (t.ci_lo <= t["mean"]).all() and (t["mean"] <= t.ci_hi).all()
    s = pd.read_csv(tmp_path / "summary.csv")
    assert set(s.groupby("horizon").samples_used.max() <= s.groupby("horizon").horizon.first()
               * 60) == {True}
    c = pd.read_csv(tmp_path / "crossover.csv")
    assert list(c.parameter_method) == ["ars_v1t"] and list(c.action_method) == ["exact"]
    assert int(c.d.iloc[0]) == 3  # (2 inputs + bias) x 1 action
    assert (tmp_path / "horizons.png").stat().st_size > 1000
    assert len(list((tmp_path / "policies").glob("*.npz"))) == 8
    # the rule itself: the first H where the parameter-space mean is above
    table = pd.DataFrame({"method": ["ars_v1t"] * 3 + ["exact"] * 3,
                          "horizon": [1, 5, 15] * 2, "mean": [1, 3, 9, 2, 2, 10]})
    (r,) = crossover(table, 8, 2)
    assert (r["H_star"], r["stays_ahead"], r["H_star_m"], r["d"]) == (5, False, 10, 16)
    assert (r["last_H"], r["apart_at_last"]) == (15, None)  # no intervals in this table
    table["ci_lo"], table["ci_hi"] = table["mean"] - 0.4, table["mean"] + 0.4
    assert crossover(table, 8, 2)[0]["apart_at_last"] is True  # 9 +- 0.4 vs 10 +- 0.4
    table["seeds"] = 1  # one seed a side: its "interval" is a point, no claim is made
    (r,) = crossover(table, 8, 2)
    assert r["apart_at_last"] is None and "one seed: no interval" in crossover_sentence(r)
    table["seeds"] = 2
    assert crossover(table, 8, 2)[0]["apart_at_last"] is True
    assert main(["run", "gym", "--env", env, "--horizons", "2,2"]) == 2
    assert main(["run", "gym", "--env", env, "--horizons", "2", "--horizon", "3"]) == 2


def test_a_horizon_sweep_is_one_pool_longest_runs_first_same_numbers(tmp_path):
    """All horizons' runs go to one sweep: the longest H starts first (so the pool's
    last jobs are short ones), and a pool of 2 workers gives the inline numbers."""
    from actionspace.experiments.gym import run_gym_horizons

    env = f"{ROOT / 'examples' / 'point_mass.py'}:PointMass"
    cfgs = [gym_config(env, horizon=h, methods=["ars_v1t", "exact"], seeds=2,
                       sets=["run.budget_per_step=60", "run.eval_episodes=2"]) for h in (2, 5)]
    logs = []
    a, _ = run_gym_horizons(cfgs, tmp_path / "inline", log=logs.append)
    runs = [m for m in logs if ": finished," in m]
    assert len(runs) == 8 and all(m.startswith("H = 5 ") for m in runs[:4]), runs
    b, _ = run_gym_horizons(cfgs, tmp_path / "pool", executor="processes", workers=2)
    pd.testing.assert_frame_equal(a, b)
    logs.clear()
    run_gym_horizons(cfgs, tmp_path / "inline", log=logs.append)  # a rerun runs nothing
    assert sum("already finished, skipped" in m for m in logs) == 8


def test_target_return_stops_a_run_and_counts_its_episodes():
    """run.target_return: "reached" at the first evaluation whose mean return is at least
    the target (with the training episodes up to it), "censored" at the budget."""
    base = ["run.bias=false", "run.eval_every=40", "run.eval_episodes=2",
            "ars_v1t.num_directions=2", "ars_v1t.num_top_directions=2"]
    low = gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0], budget=200,
                     sets=base + ["run.target_return=-1e9"])
    r = run_one(low, "ars_v1t", 0)
    assert (r["status"], r["samples_to_threshold"], r["episodes_to_threshold"]) == \
        ("reached", 0, 0)
    high = gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0], budget=200,
                      sets=base + ["run.target_return=1e9"])
    r = run_one(high, "ars_v1t", 0)
    assert r["status"] == "censored" and r["episodes_to_threshold"] is None
    assert r["episodes"] == r["updates"] * 4 and r["samples_used"] == r["episodes"] * 5
    every2 = gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0], budget=200,
                        sets=base + ["run.target_return=1e9", "run.eval_updates=2"])
    assert run_one(every2, "ars_v1t", 0)["samples"] == [0, 40, 80, 120, 160, 200]
    for bad in ("nan", "inf", "x"):
        with pytest.raises(ConfigError, match="run.target_return"):
            gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0], budget=200,
                       sets=[f"run.target_return={bad}"])


def test_the_budget_rules_stop_before_passing_the_budget_or_once_it_is_used():
    """run.budget_rule: "worst_case" never passes the budget; "used" stops once the steps
    used reach it (the last update passes it by less than one update)."""
    base = ["run.bias=false", "run.eval_every=40", "run.eval_episodes=2",
            "ars_v1t.num_directions=2", "ars_v1t.num_top_directions=2"]  # 20 steps an update
    used = {}
    for rule in ("worst_case", "used"):
        cfg = gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0],
                         budget=210, sets=base + [f"run.budget_rule={rule}"])
        used[rule] = run_one(cfg, "ars_v1t", 0)["samples_used"]
    assert used == {"worst_case": 200, "used": 220}
    with pytest.raises(ConfigError, match="run.budget_rule.*allowed: worst_case, used"):
        gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"], seeds=[0], budget=200,
                   sets=["run.budget_rule=fits"])


def test_reward_shift_is_taken_from_every_training_step():
    thetas = jnp.zeros((3, 1, 1))
    orc0 = _oracle(Falls, 3, d=1)
    orc1 = GymOracle(lambda k: gym.vector.SyncVectorEnv([Falls] * k), 3, 1, 1, "Falls",
                     reward_shift=0.25)
    from actionspace.estimators.episodic import PerRowPolicy

    f = PerRowPolicy(LinearPolicy())
    a = orc0.returns(f, thetas, None, jax.random.key(0), 20)
    b = orc1.returns(f, thetas, None, jax.random.key(0), 20)
    steps = np.asarray(a.returns)  # Falls pays 1 per step: the return is the length
    assert a.samples == b.samples == int(steps.sum())
    np.testing.assert_allclose(np.asarray(b.returns), steps * 0.75)


class Costly(gym.Env):
    """Reward a - a^2 whatever the state: a gain that grows makes the return explode."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(1), {}

    def step(self, a):
        a = float(np.asarray(a).ravel()[0])
        return np.ones(1), a - a * a, False, False, {}


def test_an_exploding_return_is_recorded_as_diverged(tmp_path):
    """A return far below the initial policy's (R0 - explode max(1, |R0|)) is diverged:
    the run stops, the value is not recorded as a number, and a stored run judged
    before the rule is judged by it in the summary."""
    from actionspace.stoprules import exploded

    assert exploded(-1001.0, 0.0, 1000.0) and not exploded(-999.0, 0.0, 1000.0)
    assert exploded(-30.0, -10.0, 1.0) and not exploded(-19.0, -10.0, 1.0)
    env = "tests.test_gym:Costly"
    sets = ["run.bias=false", "run.eval_every=10", "run.eval_episodes=1",
            "ars_v1t.num_directions=1", "ars_v1t.num_top_directions=1",
            "ars_v1t.step_size=50", "ars_v1t.perturbation=1"]
    cfg = gym_config(env, horizon=5, methods=["ars_v1t"], seeds=[0], budget=400,
                     sets=sets + ["run.explode=10"])
    r = run_one(cfg, "ars_v1t", 0)
    assert r["status"] == "diverged" and r["values"][-1] is None
    assert r["diverged_value"] < -10 * 1.0 and r["values"][0] == 0.0
    calm = run_one(gym_config(env, horizon=5, methods=["ars_v1t"], seeds=[0], budget=400,
                              sets=sets + ["run.explode=1e12"]), "ars_v1t", 0)
    assert calm["status"] == "finished" and calm["diverged_value"] is None
    with pytest.raises(ConfigError, match="run.explode"):
        gym_config(env, horizon=5, methods=["ars_v1t"], seeds=[0], budget=400,
                   sets=["run.explode=0"])


@pytest.mark.parametrize("method", ["ars_v2t", "reinforce", "exact"])
@pytest.mark.parametrize("policy", ["linear", "mlp:4"])
def test_an_interrupted_run_continues_from_its_checkpoint_to_the_same_numbers(
        tmp_path, monkeypatch, method, policy):
    """Ctrl-C in the middle of a run leaves a checkpoint (estimator state, curve, best
    policy, counters); the rerun continues from it to the uninterrupted run's record,
    for a linear policy and an MLP."""
    import actionspace.host as gymrun

    cfg = gym_config(f"{ROOT / 'examples' / 'point_mass.py'}:PointMass", {"horizon": 6},
                     methods=[method], seeds=[4], budget=1200, policy=policy,
                     sets=["run.eval_every=100", "run.eval_episodes=2",
                           "run.checkpoint_every=0"])
    clean = run_one(cfg, method, 4, store_root=tmp_path)  # checkpoint_every = 0: none
    assert not (tmp_path / "partial").exists()
    cfg = dataclasses.replace(cfg, checkpoint_every=1e-9)  # one after every update
    update, half = gymrun.HostRun.update, clean["updates"] // 2
    assert half >= 2

    def stop_halfway(run, e):
        if e == half:
            raise KeyboardInterrupt
        return update(run, e)

    monkeypatch.setattr(gymrun.HostRun, "update", stop_halfway)
    with pytest.raises(KeyboardInterrupt):
        run_one(cfg, method, 4, store_root=tmp_path)
    assert len(list((tmp_path / "partial").glob("*.npz"))) == 1
    monkeypatch.setattr(gymrun.HostRun, "update", update)
    resumed = run_one(cfg, method, 4, store_root=tmp_path)
    assert resumed["resumes"] == 1 and clean["resumes"] == 0
    for k in set(clean) - {"wall_s", "resumes"}:
        assert resumed[k] == clean[k], k


def test_run_gym_drops_the_checkpoint_it_wrote_and_sets_aside_a_damaged_one(tmp_path,
                                                                          capsys):
    from actionspace.host import checkpoint_id

    cfg = gym_config(f"{ROOT / 'examples' / 'point_mass.py'}:PointMass", {"horizon": 6},
                     methods=["ars_v1t"], seeds=[2], budget=300,
                     sets=["run.eval_every=100", "run.eval_episodes=2",
                           "run.checkpoint_every=1e-9"])
    part = tmp_path / "partial" / f"{checkpoint_id(cfg, 'ars_v1t', 2)}.npz"
    part.parent.mkdir()
    part.write_bytes(b"not a checkpoint")
    run_gym(cfg, tmp_path)
    assert "damaged checkpoint" in capsys.readouterr().err
    assert not part.exists() and (tmp_path / "damaged").exists()
    assert list((tmp_path / "runs").rglob("*.json"))
    with pytest.raises(ConfigError, match="run.checkpoint_every"):
        gym_config("Pendulum-v1", horizon=5, methods=["ars_v1t"],
                   sets=["run.checkpoint_every=-1"])


def test_the_known_mujoco_deprecation_is_dropped_and_other_warnings_pass(capsys):
    mujoco = pytest.importorskip("mujoco")
    from actionspace.envs.make import KNOWN_MUJOCO_WARNINGS, quiet_mujoco_deprecations

    quiet_mujoco_deprecations("InvertedPendulum-v5")
    quiet_mujoco_deprecations("Swimmer-v5")  # once per process: not wrapped twice
    handler = mujoco.get_mju_user_warning()
    handler(KNOWN_MUJOCO_WARNINGS[0] + " and will be removed")
    handler("something else went wrong")
    assert capsys.readouterr().err == "WARNING: something else went wrong\n"


def test_linear_regression_is_an_h1_episodic_problem_for_the_one_runner(tmp_path):
    """The linear-regression bandit seen as an episodic problem with H = 1: its reward
    is the bandit's, and ARS, REINFORCE and ExAct (random search in action space at
    H = 1) run on it through run gym's compiled path, one sample per context."""
    from actionspace.problems.linreg import LinRegEpisodic

    prob = LinRegEpisodic(dim=5)
    inst = prob.make_instance(jax.random.key(3))
    np.testing.assert_array_equal(inst.w_star, prob.bandit.make_instance(jax.random.key(3)).w_star)
    x = prob.reset(inst, jax.random.key(1), 4)
    xi = prob.noise(inst, jax.random.key(2), 0, 4)
    a = jnp.arange(4.0)[:, None]
    _, r = prob.step(inst, x, a, xi)
    y = jnp.concatenate([jnp.ones((4, 1)), x], axis=1) @ inst.w_star + xi
    np.testing.assert_allclose(r, prob.bandit.reward(a[:, 0], y), rtol=1e-12)
    spec = "actionspace.problems.linreg:LinRegEpisodic"
    cfg = gym_config(spec, {"dim": 5}, methods=["ars_v1t", "reinforce", "exact"], seeds=1,
                     budget=4000, sets=["run.eval_every=1000", "run.eval_episodes=50",
                                        "exact.num_directions=4", "exact.num_top_directions=4"])
    assert cfg.horizon == 1
    summary = run_gym(cfg, tmp_path).set_index("method")
    assert set(summary.status) == {"finished"}
    rec = json.loads(next((tmp_path / "runs").rglob("exact/*.json")).read_text())
    assert rec["samples_per_update"] == 2 * 4 + 1  # the base context and 2N replays of it
    first = {m: json.loads(next((tmp_path / "runs").rglob(f"{m}/*.json")).read_text())
             ["values"][0] for m in ("reinforce", "exact")}
    assert summary.loc["reinforce", "final"] > first["reinforce"]
    assert summary.loc["exact", "final"] > first["exact"]
    with pytest.raises(ConfigError, match="dim"):
        gym_config(spec, {"dim": 0})


def test_eval_filter_rollout_evaluates_with_the_filter_the_last_update_rolled_out_with(
        tmp_path, monkeypatch):
    """run.eval_filter: the same training either way; "rollout" evaluates (and saves) the
    policy with the filter snapshot the last update's rollouts applied (Mania et al.'s
    evaluation), "updated" with that update's states pushed; a "rollout" run interrupted
    halfway continues from its checkpoint to the same numbers."""
    import actionspace.host as gymrun
    from actionspace.host import HostRun, episode_returns

    env = f"{ROOT / 'examples' / 'point_mass.py'}:PointMass"
    sets = ["run.eval_every=100", "run.eval_episodes=2", "run.checkpoint_every=0"]
    cfgs = {f: gym_config(env, {"horizon": 6}, methods=["ars_v2t", "reinforce"], seeds=[4],
                          budget=1200, sets=sets + [f"run.eval_filter={f}"])
            for f in ("updated", "rollout")}
    update, seen = HostRun.update, []

    def spy(run, e):  # the filter each update's rollouts apply, then the one it leaves
        seen.append(run._pstate(run.state))
        out = update(run, e)
        seen.append(run.est.pstate(out[0]))
        return out

    monkeypatch.setattr(HostRun, "update", spy)
    rec = {f: run_one(cfg, "ars_v2t", 4) for f, cfg in cfgs.items()}
    monkeypatch.setattr(HostRun, "update", update)
    a, b = rec["updated"], rec["rollout"]
    n = a["updates"]
    assert n >= 4 and len(seen) == 4 * n
    for k in ("samples", "samples_used", "updates", "episodes"):
        assert a[k] == b[k], k
    assert a["policy"]["gain"] == b["policy"]["gain"]  # the same training
    assert a["values"][0] == b["values"][0] and a["values"] != b["values"]
    np.testing.assert_array_equal(b["policy"]["filter"], np.asarray(seen[-2]))
    np.testing.assert_array_equal(a["policy"]["filter"], np.asarray(seen[-1]))
    run = HostRun(cfgs["rollout"], "ars_v2t", 4)
    K = np.asarray(b["policy"]["gain"])
    got = np.mean(episode_returns(run.env, K, tuple(np.asarray(seen[-2])), run.policy,
                                  run.eval_seeds, 6, env))
    assert b["values"][-1] == pytest.approx(got, rel=1e-12)
    run.close()
    # only the filtered method's run id changes
    ca, cb = cfgs["updated"], cfgs["rollout"]
    assert ca.method_config("reinforce") == cb.method_config("reinforce")
    assert cb.method_config("ars_v2t") == {**ca.method_config("ars_v2t"),
                                           "eval_filter": "rollout"}
    # interrupted halfway, resumed from the checkpoint: the same record
    cfg = dataclasses.replace(cfgs["rollout"], checkpoint_every=1e-9)

    def stop_halfway(run, e):
        if e == n // 2:
            raise KeyboardInterrupt
        return update(run, e)

    monkeypatch.setattr(gymrun.HostRun, "update", stop_halfway)
    with pytest.raises(KeyboardInterrupt):
        run_one(cfg, "ars_v2t", 4, store_root=tmp_path)
    monkeypatch.setattr(gymrun.HostRun, "update", update)
    resumed = run_one(cfg, "ars_v2t", 4, store_root=tmp_path)
    assert resumed["resumes"] == 1
    for k in set(b) - {"wall_s", "resumes"}:
        assert resumed[k] == b[k], k
    with pytest.raises(ConfigError, match="run.eval_filter.*allowed: updated, rollout"):
        gym_config(env, {"horizon": 6}, methods=["ars_v2t"], seeds=[4], budget=1200,
                   sets=["run.eval_filter=lagged"])
    with pytest.raises(ConfigError, match="run.eval_filter.*observation filter"):
        gym_config(env, {"horizon": 6}, methods=["reinforce"], seeds=[4], budget=1200,
                   sets=["run.eval_filter=rollout"])
