"""LQR/LQG: exact costs against brute force and Monte Carlo, the learners' estimates
against autodiff, sample counting, the sweep, the CLI and the gymnasium environment."""

import dataclasses
import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from actionspace import rng
from actionspace.cli import main
from actionspace.config import LQR_SEEDS, LQR_TUNING_SEEDS, ConfigError, lqr_seeds
from actionspace.estimators.episodic import (
    ExAct,
    ExActCoordinate,
    ExActParams,
    LinearPolicy,
    LQRReinforceParams,
    PerRowPolicy,
    Reinforce,
)
from actionspace.estimators.parameter import ARS, ARSParams
from actionspace.experiments.lqr import LQR_METHODS
from actionspace.lqr import aggregate, lqr_config, run_lqr
from actionspace.methods import build_episodic as build_learner
from actionspace.problems.episodic import Episodic
from actionspace.problems.lqr import (
    LQR,
    initial_states,
    make_system,
    optimal_costs,
    policy_cost,
    process_noise,
    stage_cost,
    transition,
)
from actionspace.problems.protocols import LQRProtocol

D, M = 5, 2


def rollout_returns(sys, gains, key, H):
    """The parameter-level oracle's returns of the linear policies ``gains``."""
    return LQR.oracle(sys).returns(LinearPolicy().apply_each, gains, None, key, H).returns


def _update(learner):
    return jax.jit(lambda st, sys, ka, ke, H: learner.update(st, LQR.oracle(sys), ka, ke, H))
SMALL = dict(horizons=[3, 6], dim=D, seeds=2, budget=3000)


@pytest.fixture(scope="module")
def system():
    # a less contractive A than the paper's, so costs and gradients are not trivial
    proto = LQRProtocol(a_norm=1.2, a_low_factor=0.5, control_cost=0.1, noise_var=0.01)
    return make_system(jax.random.key(3), D, M, proto)


def _dense_cost(sys, K, H, cross, noise):
    """J(K) by the plain O(d^3) recursion of PROTOCOL 5A.5 (numpy)."""
    A, B, Q, R = (np.asarray(v) for v in (sys.A, sys.B, sys.Q, sys.R))
    K = np.asarray(K)
    mu, S = np.asarray(sys.m0), float(sys.s0_std) ** 2 * np.eye(A.shape[0])
    J = 0.0
    for _ in range(H):
        J += mu @ Q @ mu + np.trace(S @ Q) + (K @ mu) @ R @ (K @ mu) + np.trace(K @ S @ K.T @ R)
        Mx = A + B @ K
        S = Mx @ S @ Mx.T if cross else A @ S @ A.T + B @ K @ S @ K.T @ B.T
        if noise:
            S = S + float(sys.noise_std) ** 2 * np.eye(A.shape[0])
        mu = Mx @ mu
    return J


@pytest.mark.parametrize("cross,noise", [(True, True), (True, False), (False, False)])
def test_fast_policy_cost_equals_the_dense_recursion(system, cross, noise):
    K = 0.3 * np.asarray(jax.random.normal(jax.random.key(1), (M, D)))
    for H in (1, 4, 9):
        fast = float(policy_cost(system, jnp.asarray(K), H, cross, noise))
        assert fast == pytest.approx(_dense_cost(system, K, H, cross, noise), rel=1e-10)


def test_riccati_equals_direct_minimisation_over_action_sequences(system):
    """Noise-free, fixed x_1: min over all open-loop action sequences = x_1' P_H x_1."""
    H = 6
    x1 = np.asarray(jax.random.normal(jax.random.key(5), (D,)))
    fixed = system._replace(m0=jnp.asarray(x1), s0_std=jnp.zeros(()))

    def J(a_flat):
        a = a_flat.reshape(H, M)
        x, tot = jnp.asarray(x1), 0.0
        for t in range(H):
            tot = tot + x @ fixed.Q @ x + a[t] @ fixed.R @ a[t]
            x = fixed.A @ x + fixed.B @ a[t]
        return tot

    z = jnp.zeros(H * M)
    g, Hs = jax.grad(J)(z), jax.hessian(J)(z)  # J is quadratic: one Newton step is exact
    best = float(J(-jnp.linalg.solve(Hs, g)))
    assert float(optimal_costs(fixed, H, noise=False)[-1]) == pytest.approx(best, rel=1e-10)
    # and it lower-bounds every stationary policy's cost
    for K in (np.zeros((M, D)), np.asarray(system.K0)):
        assert best <= _dense_cost(fixed, K, H, True, False) + 1e-12


def test_riccati_noise_term_matches_monte_carlo_of_the_optimal_policy(system):
    """J* with noise = the average cost of the time-varying Riccati policy (MC)."""
    A, B, Q, R = (np.asarray(v) for v in (system.A, system.B, system.Q, system.R))
    H, n = 5, 40_000
    Ps, gains = [np.zeros_like(A)], []
    for _ in range(H):
        P = Ps[-1]
        L = np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A)
        gains.append(L)
        Ps.append(A.T @ P @ A + Q - A.T @ P @ B @ L)
    r = np.random.default_rng(0)
    x = np.asarray(system.m0) + float(system.s0_std) * r.standard_normal((n, D))
    tot = np.zeros(n)
    for t in range(H):
        a = -x @ gains[H - 1 - t].T  # H - t steps to go
        tot += np.einsum("nd,de,ne->n", x, Q, x) + np.einsum("nm,mk,nk->n", a, R, a)
        x = x @ A.T + a @ B.T + float(system.noise_std) * r.standard_normal((n, D))
    exact = float(optimal_costs(system, H, noise=True)[-1])
    assert abs(tot.mean() - exact) < 4 * tot.std() / np.sqrt(n)
    assert exact > float(optimal_costs(system, H, noise=False)[-1])


def test_policy_cost_matches_monte_carlo_rollouts(system):
    K = 0.2 * jax.random.normal(jax.random.key(2), (M, D))
    H, n = 6, 40_000
    ret = np.asarray(rollout_returns(system, jnp.broadcast_to(K, (n, M, D)),
                                     jax.random.key(9), H))
    exact = float(policy_cost(system, K, H, True, True))
    assert abs(-ret.mean() - exact) < 4 * ret.std() / np.sqrt(n)
    code = float(policy_cost(system, K, H, False, False))  # the code's formula is not it
    assert abs(-ret.mean() - code) > 4 * ret.std() / np.sqrt(n)


def test_authors_system_recipe():
    proto = LQRProtocol()
    sys = make_system(jax.random.key(0), 100, 1, proto)
    s = np.sort(np.asarray(sys.s))[::-1]
    assert np.allclose(np.asarray(sys.A), np.asarray(sys.A).T)
    assert 0.15 < s[0] < 0.35 and np.all(s > 0)  # PROTOCOL 5A.1: lambda_max ~ 0.23-0.27
    rho = np.max(np.abs(np.linalg.eigvals(np.asarray(sys.A + sys.B @ sys.K0))))
    assert 1.0 < rho < 1.15  # K0 is unstable
    js = np.asarray(optimal_costs(sys, 40, noise=False))
    assert np.all((js > 1.9) & (js < 2.1))  # J* ~ 2.01 for every H (PROTOCOL 5A.4)


def test_seeds_are_the_authors_and_extend_disjointly():
    assert LQR_SEEDS[:3] == (77402712, 91297864, 71438017)
    more = lqr_seeds(14)
    assert more[:10] == LQR_SEEDS and len(set(more)) == 14
    assert not set(more) & set(LQR_TUNING_SEEDS)


@pytest.mark.parametrize("name", list(LQR_METHODS))
def test_every_sample_is_counted_by_the_rollouts(system, name):
    cls = LQR_METHODS[name].params_cls
    hp = cls(num_directions=4, num_top_directions=2) if cls is not LQRReinforceParams \
        else cls(trajectories=3)
    if name == "ars_v1":
        hp = dataclasses.replace(hp, num_top_directions=hp.num_directions)
    learner = build_learner(name, hp, LQRProtocol())
    state = learner.init(system.K0)
    for H in (2, 7):
        _, n = _update(learner)(state, system, jax.random.key(0), jax.random.key(1), H)
        assert int(n) == learner.samples_per_update(H)
    expected = {"ars_v1": 8 * 7, "ars_v1t": 8 * 7, "ars_v1t_onepoint": 4 * 7 + 7,
                "reinforce": 3 * 7, "exact": 8 * 7 + 7, "exact_onepoint": 4 * 7 + 7,
                "exact_coord": 8 * 7 + 7, "exact_coord_onepoint": 4 * 7 + 7,
                "exact_coord_zero": 4 * 7 + 7}
    assert learner.samples_per_update(7) == expected[name]


def _reinforce_batch(sys, K, log_std, key_alg, key_env, H, n):
    """Replay Reinforce.gradient's batch from the same keys, storing everything."""
    k_x1, k_xi = jax.random.split(key_env)
    x = initial_states(sys, k_x1, n)
    xs, eps_s, rs = [], [], []
    for t in range(H):
        eps = rng.normal(jax.random.fold_in(key_alg, t), (n, K.shape[0]), x.dtype)
        a = x @ K.T + jnp.exp(log_std) * eps
        xs.append(x), eps_s.append(eps), rs.append(-stage_cost(sys, x, a))
        x = transition(sys, x, a, process_noise(sys, k_xi, t, n))
    return jnp.stack(xs), jnp.stack(eps_s), jnp.stack(rs)  # (H, n, .)


@pytest.mark.parametrize("ret,base", [("total", "none"), ("to_go", "none"),
                                      ("total", "batch_mean"), ("to_go", "batch_mean")])
def test_reinforce_estimate_is_the_gradient_of_the_surrogate(system, ret, base):
    """g = grad of sum_{n,t} (G_nt - b_t) log pi(a_nt | x_nt) / n (autodiff on the stored
    batch); the code's score (Q21) differs only by sum (G - b) in the log-std part."""
    H, n = 4, 6
    learner = Reinforce(LQRReinforceParams(trajectories=n), returns=ret, baseline=base)
    state = learner.init(system.K0)
    K = 0.1 * jax.random.normal(jax.random.key(4), (M, D))
    state = state._replace(K=K, log_std=jnp.asarray([0.2, -0.3]))
    ka, ke = jax.random.key(11), jax.random.key(12)
    gK, gs, _ = learner.gradient(state, LQR.oracle(system), ka, ke, H)
    xs, eps, rs = _reinforce_batch(system, state.K, state.log_std, ka, ke, H, n)
    acts = jnp.einsum("tnd,md->tnm", xs, state.K) + jnp.exp(state.log_std) * eps
    G = jnp.cumsum(rs[::-1], 0)[::-1] if ret == "to_go" else jnp.broadcast_to(rs.sum(0), rs.shape)
    W = G - G.mean(axis=1, keepdims=True) if base == "batch_mean" else G

    def surrogate(K, ls):
        mu = jnp.einsum("tnd,md->tnm", xs, K)
        logp = -0.5 * ((acts - mu) / jnp.exp(ls)) ** 2 - ls
        return jnp.sum(W[..., None] * logp) / n

    aK, as_ = jax.grad(surrogate, argnums=(0, 1))(state.K, state.log_std)
    np.testing.assert_allclose(gK, aK, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(gs, as_, rtol=1e-9, atol=1e-9)
    code = Reinforce(LQRReinforceParams(trajectories=n), returns=ret, baseline=base,
                     score="code", average="steps")
    cK, cs, _ = code.gradient(state, LQR.oracle(system), ka, ke, H)
    np.testing.assert_allclose(cK * H, aK, rtol=1e-9, atol=1e-9)  # per step: /(nH)
    np.testing.assert_allclose(cs * H, as_ + W.sum() / n, rtol=1e-9, atol=1e-9)


def _cos(a, b):
    a, b = np.ravel(a), np.ravel(b)
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


@pytest.mark.parametrize("replay,coordinate", [("closed_loop", False), ("open_loop", False),
                                               ("closed_loop", True)])
def test_exact_step_points_along_its_target_gradient(system, replay, coordinate):
    """With common noise and b = N, ExAct's step -> the gradient of the return that its
    replay differentiates: closed loop = the true policy gradient dJ/dK; open loop = the
    paper's X grad_a J_open (the open-loop action gradient chained through the states).
    The one-step ("coordinate") variant replays closed loop: the true gradient."""
    H, N = 4, 3000
    hp = ExActParams(step_size=1.0, num_directions=N, num_top_directions=N, perturbation=1e-3)
    learner = ExActCoordinate(hp, one_point=False) if coordinate else \
        ExAct(hp, one_point=False, replay=replay, noise="common")
    K = 0.5 * jax.random.normal(jax.random.key(6), (M, D))  # strong feedback
    ka, ke = jax.random.key(21), jax.random.key(22)
    K1, _ = learner.update(K, LQR.oracle(system), ka, ke, H)
    step = np.asarray(K1 - K)
    k_x1, k_xi, _ = jax.random.split(ke, 3)
    x1 = initial_states(system, k_x1, 1)
    xis = [process_noise(system, k_xi, t, 1) for t in range(H)]

    def ret_closed(K):
        x, r = x1, 0.0
        for t in range(H):
            a = x @ K.T
            r = r - stage_cost(system, x, a)[0]
            x = transition(system, x, a, xis[t])
        return r

    def ret_open(acts):
        x, r = x1, 0.0
        for t in range(H):
            r = r - stage_cost(system, x, acts[t][None])[0]
            x = transition(system, x, acts[t][None], xis[t])
        return r

    g_true = np.asarray(jax.grad(ret_closed)(K))
    xs, acts, x = [], [], x1
    for t in range(H):
        xs.append(x[0]), acts.append((x @ K.T)[0])
        x = transition(system, x, x @ K.T, xis[t])
    ga = jax.grad(ret_open)(jnp.stack(acts))  # (H, M)
    g_open = np.asarray(jnp.einsum("tm,td->md", ga, jnp.stack(xs)))
    target, other = (g_true, g_open) if replay == "closed_loop" else (g_open, g_true)
    assert _cos(step, target) > 0.995
    assert _cos(step, other) < 0.95  # the two targets differ on this system


def test_exact_coord_zero_scores_each_replay_against_zero(system):
    """The follow-up's one-point ExAct: r- = 0, top b by max(r+, 0), sigma_R over {r+, 0}."""
    hp = ExActParams(step_size=1.0, num_directions=4, num_top_directions=2, perturbation=0.1)
    zero = ExActCoordinate(hp, one_point=True, zero_baseline=True)
    K, H = system.K0, 5
    ka, ke = jax.random.key(3), jax.random.key(4)
    K1, n = zero.update(K, LQR.oracle(system), ka, ke, H)
    fb = LQR.oracle(system).replays(zero.base, zero.draw, zero.perturb, zero.observe,
                                    jnp.zeros((4,) + K.shape), (K, ka, H), 4, ke, H, True)
    rr, acc = np.asarray(fb.rr), np.asarray(fb.acc)
    kept = np.argsort(-np.maximum(rr, 0.0), kind="stable")[:2]
    sigma = np.std(np.concatenate([rr[kept], np.zeros(2)]))
    expect = np.tensordot(rr[kept], acc[kept], 1) / (2 * sigma)
    np.testing.assert_allclose(np.asarray(K1 - K), expect, rtol=1e-10)
    assert int(n) == 4 * H + H  # the base rollout runs (for x_t) and is counted
    with pytest.raises(ValueError, match="one-point"):
        ExActCoordinate(hp, one_point=False, zero_baseline=True)


def test_ars_one_point_uses_the_unperturbed_return(system):
    """One-point ARS: r- is the rollout of K itself, ranked by r+ alone."""
    hp = ARSParams(step_size=1.0, num_directions=3, num_top_directions=3, perturbation=0.1)
    one = ARS(hp, PerRowPolicy(LinearPolicy()), top=True, one_point=True)
    K = system.K0
    st, n = one.update(one.init(K), LQR.oracle(system), jax.random.key(1), jax.random.key(2), 4)
    K1 = one.gain(st)
    deltas = rng.normal(jax.random.key(1), (3,) + K.shape, K.dtype)
    gains = jnp.concatenate([K[None], K + 0.1 * deltas])
    ret = rollout_returns(system, gains, jax.random.key(2), 4)
    diff = ret[1:] - ret[0]
    expect = jnp.tensordot(diff, deltas, 1) / (3 * jnp.std(ret[1:]))
    np.testing.assert_allclose(K1 - K, expect, rtol=1e-10)
    assert int(n) == 4 * 4


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("lqr")
    cfg = lqr_config(methods=list(LQR_METHODS), **SMALL)
    return cfg, out, run_lqr(cfg, out)


def test_sweep_outputs_and_statuses(sweep):
    cfg, out, summary = sweep
    assert len(summary) == len(LQR_METHODS) * 2 * 2  # methods x horizons x seeds
    assert set(summary.status) <= {"reached", "censored", "diverged"}
    ok = summary.status == "reached"
    assert ok.any()
    r = summary[ok]
    assert (r.samples_to_threshold == r.updates * r.samples_per_update).all()
    assert (r.final_gap.abs() < cfg.protocol.threshold).all()
    c = summary[~ok]
    assert c.samples_to_threshold.isna().all()
    assert (summary.samples_used <= cfg.budget).all()
    for f in ("summary.csv", "aggregate.csv", "systems.csv", "curves.csv", "runs.csv"):
        assert (out / f).exists()
    curves = pd.read_csv(out / "curves.csv")
    assert {"horizon", "optimal_cost", "samples", "value"} <= set(curves.columns)
    systems = pd.read_csv(out / "systems.csv")
    assert len(systems) == 2 * 2 and (systems.optimal_cost > 0).all()
    rec = json.loads(next((out / "runs").rglob("*.json")).read_text())
    assert rec["config"]["protocol"]["policy_cost"] == "code"  # faithful by default


def test_sweep_is_deterministic_and_skips_finished_runs(sweep, tmp_path):
    cfg, out, summary = sweep
    logs = []
    again = run_lqr(cfg, out, log=logs.append)
    assert sum("already finished" in m for m in logs) == len(LQR_METHODS) * 2
    pd.testing.assert_frame_equal(again, summary)
    sub = dataclasses.replace(cfg, methods={"reinforce": cfg.methods["reinforce"]})
    fresh = run_lqr(sub, tmp_path / "fresh")
    cols = ["horizon", "seed", "status", "samples_used", "final_cost"]
    pd.testing.assert_frame_equal(fresh[cols], summary[summary.method == "reinforce"][cols]
                                  .reset_index(drop=True))


def test_aggregate_counts_censored_runs_at_the_budget():
    rows = [("reached", 100), ("reached", 300), ("censored", None), ("diverged", None)]
    s = pd.DataFrame([{"protocol": "faithful", "method": "m", "horizon": 10, "seed": i,
                       "status": st, "samples_to_threshold": v, "budget": 1000}
                      for i, (st, v) in enumerate(rows)])
    a = aggregate(s).iloc[0]
    assert a.n_reached == 2 and a.n_censored == 1 and a.n_diverged == 1
    assert a["mean"] == pytest.approx((100 + 300 + 1000 + 1000) / 4)
    assert a.mean_is_lower_bound and np.isnan(a["median"])  # only half reached
    assert a.mean_reached == 200
    a2 = aggregate(s.iloc[:3]).iloc[0]
    assert a2["median"] == 300


def test_config_errors_name_the_setting():
    with pytest.raises(ConfigError, match="budget"):
        lqr_config(horizons=[10, 5000], dim=D, budget=1000)
    with pytest.raises(ConfigError, match="unknown method for lqr"):
        lqr_config(methods="sgd")
    with pytest.raises(ConfigError, match="protocol.reinforce_score"):
        lqr_config(sets=["protocol.reinforce_score=typo"])
    with pytest.raises(ConfigError, match="horizons"):
        lqr_config(horizons=[10, 10])
    with pytest.raises(ConfigError, match="num_top_directions"):
        lqr_config(sets=["exact.num_top_directions=50"])
    with pytest.raises(ConfigError, match="run.dtype"):
        lqr_config(sets=["run.dtype=float32"])


def test_cli_run_lqr(tmp_path, capsys):
    out = tmp_path / "o"
    args = ["run", "lqr", "--dim", str(D), "--horizons", "3,6", "--seeds", "2", "--budget",
            "3000", "--methods", "ars_v1t,reinforce", "--out", str(out), "--quiet"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "ars_v1t" in printed and "n_reached" in printed
    assert (out / "lqr.png").stat().st_size > 1000
    assert (out / "lqr-cost-H3.png").exists()
    assert main(["run", "lqr", "--grid", "log"]) == 2
    assert main(["run", "linreg", "--horizons", "3"]) == 2


def test_gymnasium_env_checks_and_steps_like_the_jax_system():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import actionspace.envs  # noqa: F401  (registers actionspace/LQR-v0)

    env = gym.make("actionspace/LQR-v0", dim=D, horizon=4, seed=LQR_SEEDS[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box spaces are the LQR's true spaces
        check_env(env.unwrapped)
    u = env.unwrapped
    cfg = lqr_config(horizons=[4], dim=D, seeds=[LQR_SEEDS[0]], methods="reinforce")
    out_sys = make_system(jax.random.fold_in(jax.random.key(LQR_SEEDS[0]), 0), D, 1,
                          cfg.protocol)
    np.testing.assert_allclose(u.A, np.asarray(out_sys.A))
    assert u.optimal_cost == pytest.approx(float(optimal_costs(out_sys, 4, False)[-1]))
    assert u.policy_cost(u.K0) == pytest.approx(float(policy_cost(out_sys, out_sys.K0, 4,
                                                                  False, False)))
    x, _ = env.reset(seed=0)
    for t in range(4):
        a = np.array([0.1 * t - 0.05])
        x2, r, term, trunc, info = env.step(a)
        xj = transition(out_sys, jnp.asarray(x)[None], jnp.asarray(a)[None],
                        jnp.asarray(info["noise"])[None])[0]
        np.testing.assert_allclose(x2, np.asarray(xj), rtol=1e-12, atol=1e-12)
        c = float(stage_cost(out_sys, jnp.asarray(x)[None], jnp.asarray(a)[None])[0])
        assert r == pytest.approx(-c, rel=1e-12)
        assert not term and trunc == (t == 3)
        x = x2
    with pytest.raises(RuntimeError):
        env.step(np.zeros(1))


class _Target(Episodic):
    """A one-step problem of one's own for the runner's threshold rule: x = 1, reward
    -((a - 2)^2 + 1), so J(K) = H ((K - 2)^2 + 1) exactly and J* = H."""

    def initial_gain(self, inst):
        return jnp.zeros((1, 1))

    def reset(self, inst, key, n):
        return jnp.ones((n, 1))

    def noise(self, inst, key, t, n):
        return jnp.zeros((n, 1))

    def step(self, inst, x, a, xi):
        return x, -(jnp.sum((a - 2.0) ** 2, -1) + 1.0)

    def exact_cost(self, inst, K, H):
        return H * (jnp.sum((K - 2.0) ** 2) + 1.0)


def test_the_threshold_rule_runs_any_problem_with_an_exact_cost():
    """train.threshold_loop is the LQG experiment's loop and knows nothing of LQG: on a
    problem of one's own it stops within the threshold, records J(K) before every update
    and counts the oracle's samples; a budget too small for it is censored."""
    from actionspace.train import Threshold, threshold_loop

    hp = ARSParams(step_size=0.2, num_directions=2, num_top_directions=2, perturbation=0.1)
    learner = build_learner("ars_v1t", hp, LQRProtocol())
    H, n = 3, 3
    kds = jnp.stack([jax.random.key_data(jax.random.key(s)) for s in range(n)])
    targets = jnp.full((n,), float(H))
    loop = threshold_loop(_Target(), Threshold(0.05, 200), learner)
    e, used, reached, bad, costs, gains = (np.asarray(v) for v in loop(
        jnp.zeros(n), targets, kds, H, 200 * 4 * H))
    assert reached.all() and not bad.any()
    assert (used == e * learner.samples_per_update(H)).all()
    for s in range(n):
        J = costs[s, :e[s] + 1]
        assert J[0] == pytest.approx(H * 5.0)  # (0 - 2)^2 + 1
        assert abs(J[-1] - H) / H < 0.05 and (np.abs(J[:-1] - H) / H >= 0.05).all()
        assert np.isnan(costs[s, e[s] + 1:]).all()
        assert J[-1] == pytest.approx(H * ((gains[s, 0, 0] - 2.0) ** 2 + 1.0))
    short = loop(jnp.zeros(n), targets, kds, H, 4 * H)  # one update's budget
    assert not np.asarray(short[2]).any() and (np.asarray(short[0]) == 1).all()
