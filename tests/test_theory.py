"""The appendix's online learners: hand-computed steps, unbiasedness, projection, the
exact comparator, the one-pass runner against a plain loop, the exponent fits."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from actionspace.cli import main
from actionspace.estimators.online import project
from actionspace.problems.regret import StreamParams, make_stream, stream_chunk, unit_sphere
from actionspace.theory.fit import bootstrap_slope, first_crossing, slope
from actionspace.theory.online import LEARNERS, best_in_ball, schedule, step
from actionspace.train import regret_loop as run_all

P = StreamParams()


def test_ogd_bgd_rsas_steps_by_hand():
    w = np.array([0.3, -0.2, 0.1])
    x = np.array([0.6, 0.0, 0.8])
    y = 0.25
    r = w @ x - y  # -0.07
    mu, delta, t = 0.4, 0.5, 3
    w1, lp, lc = step("ogd", jnp.asarray(w), jnp.asarray(x), y, None, t, mu, 0.0, 1.0)
    np.testing.assert_allclose(w1, w - mu / np.sqrt(t + 1) * r * x)
    assert lp == lc == pytest.approx(r**2)
    u = np.array([0.0, 1.0, 0.0])
    w1, lp, lc = step("bgd", jnp.asarray(w), jnp.asarray(x), y, jnp.asarray(u), t, mu, delta,
                      1.0)
    played = ((w + delta * u) @ x - y) ** 2
    np.testing.assert_allclose(w1, w - mu * 3 * played / delta * u)
    assert lp == pytest.approx(played) and lc == pytest.approx(r**2)
    w1, lp, lc = step("rsas", jnp.asarray(w), jnp.asarray(x), y, -1.0, t, mu, delta, 1.0)
    played = (r - delta) ** 2
    np.testing.assert_allclose(w1, w - mu * played * (-1.0) / delta * x)
    assert lp == pytest.approx(played)
    # a step that leaves the ball is projected back onto it
    w1, _, _ = step("rsas", jnp.asarray(w), jnp.asarray(x), y, -1.0, t, 50.0, delta, 0.5)
    assert np.linalg.norm(w1) == pytest.approx(0.5)


def test_projection():
    inside = jnp.array([0.1, 0.2])
    np.testing.assert_array_equal(project(inside, 1.0), inside)
    out = project(jnp.array([3.0, 4.0]), 2.0)
    np.testing.assert_allclose(out, [1.2, 1.6])


def test_bandit_estimates_are_unbiased_for_the_smoothed_losses():
    """BGD: E[(d / delta) l(w + delta u) u] = grad E_ball l = 2 (w'x - y) x; RSAS:
    E_e[(l(w'x + delta e) e / delta) x] = 2 (w'x - y) x, exactly over e = +-1."""
    d, n = 4, 400_000
    w, x, y, delta = np.array([0.2, -0.1, 0.3, 0.0]), np.array([0.5, 0.5, -0.5, 0.5]), 0.1, 0.3
    truth = 2 * (w @ x - y) * x
    u = np.asarray(unit_sphere(jax.random.key(0), (n, d)))
    est = (d / delta) * (((w + delta * u) @ x - y) ** 2)[:, None] * u
    se = est.std(0) / np.sqrt(n)
    assert np.all(np.abs(est.mean(0) - truth) < 4 * se)
    r = w @ x - y
    pair = [((r + delta * e) ** 2 * e / delta) * x for e in (1.0, -1.0)]
    np.testing.assert_allclose(np.mean(pair, axis=0), truth, rtol=1e-12)


def _pgd(S, b, c, radius, iters=20000):
    lam = np.linalg.eigvalsh(S).max()
    w = np.zeros(len(b))
    for _ in range(iters):
        w = w - (2 * (S @ w) - 2 * b) / (2 * lam)
        n = np.linalg.norm(w)
        if n > radius:
            w *= radius / n
    return w @ S @ w - 2 * b @ w + c


@pytest.mark.parametrize("radius", [0.05, 10.0])  # constraint active / inactive
def test_comparator_equals_projected_gradient_descent(radius):
    r = np.random.default_rng(1)
    X = r.normal(size=(50, 3))
    y = X @ np.array([0.5, -1.0, 2.0]) + 0.1 * r.normal(size=50)
    S, b, c = X.T @ X, X.T @ y, y @ y
    val, w = best_in_ball(S, b, c, radius)
    assert np.linalg.norm(w) <= radius * (1 + 1e-9)
    assert val == pytest.approx(_pgd(S, b, c, radius), rel=1e-8, abs=1e-8)
    assert val == pytest.approx(np.sum((X @ w - y) ** 2), rel=1e-10)


def test_comparator_with_fewer_rounds_than_dimensions():
    r = np.random.default_rng(2)
    X = r.normal(size=(2, 5))
    y = np.array([1.0, -1.0])
    val, w = best_in_ball(X.T @ X, X.T @ y, y @ y, 100.0)
    assert val == pytest.approx(0.0, abs=1e-9)  # an exact fit inside a large ball


def test_one_pass_runner_equals_a_plain_loop_of_steps():
    d, grid, chunk = 3, (100, 200), 100
    pt = (P.radius, P.feature_norm, P.noise, P.planted)
    stream = make_stream(jax.random.key(4), d, P)
    key = jax.random.key(5)
    lp, lc, (S, b, c) = jax.jit(lambda s, k: run_all(s, k, pt, d, LEARNERS, grid, chunk))(
        stream, key)
    for m in LEARNERS:
        for k, T in enumerate(grid):
            mu, delta = schedule(m, P, d, T)
            w, tot_p, tot_c = jnp.zeros(d), 0.0, 0.0
            step_j = jax.jit(step, static_argnums=(0,))
            for ch in range(T // chunk):
                x, y = stream_chunk(stream, P, ch, chunk)
                ku, ke = jax.random.split(jax.random.fold_in(key, ch))
                U = unit_sphere(ku, (chunk, d))
                E = jnp.where(jax.random.bernoulli(ke, shape=(chunk,)), 1.0, -1.0)
                for i in range(chunk):
                    draw = U[i] if m == "bgd" else E[i]
                    w, a, bb = step_j(m, w, x[i], y[i], draw, ch * chunk + i, mu, delta,
                                      P.radius)
                    tot_p, tot_c = tot_p + a, tot_c + bb
            assert float(lp[m][k]) == pytest.approx(float(tot_p), rel=1e-10)
            assert float(lc[m][k]) == pytest.approx(float(tot_c), rel=1e-10)
    xs = [stream_chunk(stream, P, ch, chunk)[0] for ch in range(2)]
    np.testing.assert_allclose(S[0], xs[0].T @ xs[0], rtol=1e-10)
    np.testing.assert_allclose(S[1], xs[0].T @ xs[0] + xs[1].T @ xs[1], rtol=1e-10)


def test_stream_is_bounded_as_documented():
    stream = make_stream(jax.random.key(7), 20, P)
    x, y = stream_chunk(stream, P, 0, 1000)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), P.feature_norm, rtol=1e-12)
    assert np.all(np.abs(y) <= P.target_bound + 1e-12)
    assert np.linalg.norm(stream.w_star) == pytest.approx(P.radius / 2)
    v = stream.w_star / np.linalg.norm(stream.w_star)
    assert np.mean((np.asarray(x) @ np.asarray(v)) ** 2) == pytest.approx(P.planted, rel=1e-9)


def test_exponent_fit_recovers_a_known_slope():
    """The estimate is near the true 0.6 and the 95% interval covers it in about 95% of
    synthetic replicates (10 seeds with 5% multiplicative noise each)."""
    T = np.array([1e3, 1e4, 1e5, 1e6])
    covered = 0
    for rep in range(40):
        r = np.random.default_rng(rep)
        vals = 2.0 * T**0.6 * np.exp(0.05 * r.normal(size=(10, 4)))
        est, lo, hi = bootstrap_slope(T, vals, n_boot=300, seed=rep)
        assert abs(est - 0.6) < 0.03
        covered += lo < 0.6 < hi
    assert covered >= 32  # binomial(40, 0.95): P(< 32) < 1e-3
    assert slope([1, 10], [3, 30]) == pytest.approx(1.0)


def test_vectorised_bootstrap_equals_the_loop():
    """bootstrap_slope's one (n_boot, n) draw and closed-form slopes give the interval
    the resample-by-resample loop with np.polyfit gives, rows with a zero included."""
    T = np.array([1e3, 3e3, 1e4, 3e4])
    r = np.random.default_rng(3)
    vals = T**0.7 * np.exp(0.3 * r.normal(size=(4, 4)))
    vals[1:, 2] = 0.0  # a resample without row 0 has a zero mean there: the fallback path
    g = np.random.default_rng(7)
    loop = [slope(T, vals[g.integers(0, 4, 4)].mean(axis=0)) for _ in range(200)]
    loop = np.array(loop)[np.isfinite(loop)]
    est, lo, hi = bootstrap_slope(T, vals, n_boot=200, seed=7)
    assert est == pytest.approx(slope(T, vals.mean(axis=0)), rel=1e-12)
    assert (lo, hi) == pytest.approx(tuple(np.percentile(loop, [2.5, 97.5])), rel=1e-9)


def test_first_crossing():
    assert first_crossing([10, 100, 1000], [1.0, 0.1, 0.01], 0.1) == pytest.approx(100)
    assert first_crossing([10, 100], [1.0, 0.01], 0.1) == pytest.approx(10**1.5)
    assert np.isnan(first_crossing([10, 100], [1.0, 0.5], 0.1))


def test_cli_run_regret(tmp_path, capsys):
    out = tmp_path / "r"
    args = ["run", "regret", "--dims", "3,6", "--rounds", "1000,2000", "--seeds", "2",
            "--out", str(out), "--quiet"]
    assert main(args) == 0
    assert "verdict" in capsys.readouterr().out
    curves = pd.read_csv(out / "curves.csv")
    assert set(curves.metric) == {"regret", "regret_played"}
    assert set(curves.dim) == {3, 6} and set(curves.samples) == {1000, 2000}
    summary = pd.read_csv(out / "summary.csv")
    assert {"measured", "lo", "hi", "theory", "verdict"} <= set(summary.columns)
    for f in ("regret-vs-T.png", "regret-vs-d.png", "rounds-vs-d.png", "constants.json"):
        assert (out / f).exists()
    assert main(args) == 0  # finished dimensions are not recomputed
    assert main(["run", "regret", "--rounds", "1500,3000"]) == 2
    assert main(["run", "linreg", "--dims", "3"]) == 2


# --- estimator norms (appendix B) --------------------------------------------------------


def test_both_one_point_estimators_are_unbiased_at_w0():
    """At w = 0 J is quadratic in w and in the actions, so both sphere estimators are
    unbiased for the exact gradient: the bias is within the sampling error."""
    from actionspace.experiments.norms import cell

    for d, H in ((4, 6), (6, 3)):
        (pn, pb, pm), (an, ab, am), gn, J0, _ = jax.tree_util.tree_map(
            float, cell(jax.random.key(3), d, 1, 8, 4000, H, 1.0, 0.01))
        assert pb < 4 * np.sqrt(pm / 4000) and ab < 4 * np.sqrt(am / 4000)
        assert pn == pytest.approx(d * J0 / 0.01, rel=1e-3)  # ||u|| = 1: n_w J / delta
        assert gn > 0


def test_crossover_and_ratio_table():
    from actionspace.experiments.norms import crossover

    rows = []
    for d in (10, 100):
        for H in (5, 10, 50, 100, 500):
            for est, mse in (("parameter", d**2), ("action", H**2)):
                rows.append({"rho": 1.0, "dim": d, "horizon": H, "action_dim": 1, "seed": 0,
                             "estimator": est, "mse": float(mse)})
    out = crossover(pd.DataFrame(rows))
    per_d = out[out.dim != "all"].set_index("dim")
    assert per_d.loc[10, "crossover_horizon"] == pytest.approx(10, rel=1e-9)
    assert per_d.loc[100, "crossover_horizon"] == pytest.approx(100, rel=1e-9)
    assert out[out.dim == "all"].slope_log_Hstar_vs_log_d.iloc[0] == pytest.approx(1.0)


def test_cli_estimator_norms(tmp_path):
    out = tmp_path / "n"
    assert main(["run", "estimator-norms", "--dims", "4,8", "--horizons", "4,8", "--seeds",
                 "1", "--out", str(out), "--quiet"]) == 0
    norms = pd.read_csv(out / "norms.csv")
    assert set(norms.estimator) == {"parameter", "action"} and len(norms) == 2 * 2 * 2 * 2
    assert (out / "estimator-norms.png").exists() and (out / "summary.csv").exists()


# --- linreg-dims ---------------------------------------------------------------------------


def test_samples_to_fraction_and_the_slope_fit():
    from actionspace.experiments.dims import fit_dims, samples_to_fraction

    rows = []
    for d in (10, 100):
        for seed in range(4):
            for x, v in ((0, 10.0), (100, 5.0), (10 * d, 0.9), (1000 * d, 0.1)):
                rows.append({"method": "a", "dim": d, "seed": seed, "samples": x, "value": v,
                             "status": "finished"})
            for x, v in ((0, 10.0), (100, 8.0), (1000 * d, 2.0)):
                rows.append({"method": "b", "dim": d, "seed": seed, "samples": x, "value": v,
                             "status": "finished"})
    per = samples_to_fraction(pd.DataFrame(rows), 0.1)
    a = per[per.method == "a"]
    assert (a.status == "reached").all() and set(a.samples) == {100.0, 1000.0}
    assert (per[per.method == "b"].status == "censored").all()
    fit = fit_dims(per).set_index("method")
    assert fit.loc["a", "slope_vs_d"] == pytest.approx(1.0)
    assert np.isnan(fit.loc["b", "slope_vs_d"])
