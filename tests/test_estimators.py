"""Each estimator has the expectation the paper says, on a fixed small problem."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actionspace.estimators import ARS, SGD, NaturalReinforce, Newton, Reinforce
from actionspace.estimators.action import NaturalReinforceParams, ReinforceParams
from actionspace.estimators.full import NewtonParams, SGDParams
from actionspace.estimators.linalg import solve_gram
from actionspace.estimators.parameter import ARSParams, BanditPolicy
from actionspace.problems.linreg import LinReg, LinRegProtocol

DRAWS = 4000


def true_gradient(problem, inst, w):
    """grad E[loss] = 2 s E[x x'] (w - w*) for the expected loss s (w'x - y)^2."""
    return jax.grad(lambda v: problem.expected_loss(inst, v))(w)


def mean_and_se(samples):
    samples = np.asarray(samples)
    return samples.mean(0), samples.std(0) / np.sqrt(len(samples))


def many(est, problem, inst, w, n=DRAWS):
    state = est.init(w)
    oracle = problem.oracle(est.level, inst)

    @jax.jit
    def one(k):
        return est.estimate(k, w, state, oracle)[0]

    keys = jax.random.split(jax.random.key(7), n)
    return np.asarray(jax.lax.map(one, keys, batch_size=500))


@pytest.fixture(scope="module")
def w0(problem, inst):
    return problem.init_params(jax.random.key(1), inst)


@pytest.mark.parametrize("score", ["exact", "code"])
def test_reinforce_is_unbiased_for_the_smoothed_loss_gradient(problem, inst, w0, score):
    # Gaussian smoothing of a quadratic adds a constant, so the smoothed gradient is the
    # expected-loss gradient; "code" drops 1/beta^2, scaling it by beta^2 (PROTOCOL 2.5)
    est = Reinforce(ReinforceParams(batch_size=64, exploration_std=0.5), score=score)
    g = many(est, problem, inst, w0)
    mean, se = mean_and_se(g)
    expect = np.asarray(true_gradient(problem, inst, w0)) * (0.25 if score == "code" else 1.0)
    assert np.all(np.abs(mean - expect) < 5 * se + 1e-9), (mean, expect, se)
    # and it is not trivially satisfied: the gradient is far from zero
    assert np.linalg.norm(expect) > 10 * np.linalg.norm(se)


def test_ars_two_point_difference_estimates_the_gradient(problem, inst, w0):
    # E[(r+ - r-) delta] = 2 nu grad E[r] for Gaussian delta (exact for a quadratic)
    nu = 0.05
    est = ARS(ARSParams(num_directions=8, num_top_directions=8, perturbation=nu),
              BanditPolicy(problem), top=False)
    oracle = problem.parameter_oracle(inst)
    state = est.init(w0)

    @jax.jit
    def one(k):
        k_dir, k_query = jax.random.split(k)
        d, cands = est.propose(w0, k_dir)
        act, ps = est.policy.bind(est.pstate(state), state.t)
        r = oracle.returns(act, cands, ps, k_query).returns
        return (r[:8] - r[8:]) @ d / d.shape[0] / (2 * nu)

    est_g = np.asarray(jax.lax.map(one, jax.random.split(jax.random.key(3), DRAWS),
                                   batch_size=500))
    mean, se = mean_and_se(est_g)
    expect = -np.asarray(true_gradient(problem, inst, w0))  # ascent on reward = -loss
    assert np.all(np.abs(mean - expect) < 5 * se + 1e-9)
    assert np.linalg.norm(expect) > 10 * np.linalg.norm(se)


def test_ars_combine_top_b_sigma_and_ties(problem):
    est = ARS(ARSParams(step_size=1.0, num_directions=4, num_top_directions=2, perturbation=1.0),
              BanditPolicy(problem), top=True)

    def combine(rp, rm, deltas, key=None):
        return est.ascent(jnp.concatenate([rp, rm]), deltas, key)
    rp = jnp.array([1.0, 5.0, 0.0, 5.0])
    rm = jnp.array([2.0, 0.0, 3.0, 4.0])
    deltas = jnp.eye(4)[:, :3] + 0.0
    # scores max(r+, r-) = [2, 5, 3, 5]: top-2 are 1 and 3 (tie broken by lower index)
    step = np.asarray(combine(rp, rm, deltas))
    sel_p, sel_m = np.array([5.0, 5.0]), np.array([0.0, 4.0])
    sigma = np.std(np.concatenate([sel_p, sel_m]))
    expect = ((5 - 0) * np.eye(4)[1, :3] + (5 - 4) * np.eye(4)[3, :3]) / (2 * sigma)
    np.testing.assert_allclose(step, expect)
    # all returns equal -> sigma_R = 1, step 0
    z = combine(jnp.ones(4), jnp.ones(4), deltas)
    np.testing.assert_allclose(np.asarray(z), 0.0)
    # random tie-breaking (Q6): the tied pair {1, 3} is always kept; among the tied
    # scores 3 = 3 = 3 of a second case either may be kept, and both are over many keys
    step_r = np.asarray(combine(rp, rm, deltas, jax.random.key(0)))
    np.testing.assert_allclose(step_r, expect)
    rp2, rm2 = jnp.array([9.0, 3.0, 0.0, 3.0]), jnp.array([0.0, 0.0, 3.0, 1.0])
    kept = {tuple(np.flatnonzero(np.asarray(combine(rp2, rm2, deltas, jax.random.key(k)))
                                 [:3] != 0)) for k in range(40)}
    assert len(kept) > 1  # not always the lowest index


def test_sgd_is_the_minibatch_gradient(problem, inst, w0):
    est = SGD(SGDParams(lr=0.1, batch_size=16))
    key = jax.random.key(5)
    g, _, n = est.estimate(key, w0, est.init(w0), problem.full_oracle(inst))
    x, y = problem.draw(inst, jax.random.key(5), 16)  # the oracle's own draw
    expect = 2 * problem.scale * x.T @ (x @ w0 - y) / 16
    np.testing.assert_allclose(np.asarray(g), np.asarray(expect), rtol=1e-10)
    assert n == 16


@pytest.mark.parametrize("batch", [4, 64])  # below and above d + 1 = 7
def test_newton_lands_on_the_least_squares_solution(inst, batch):
    problem = LinReg(6, LinRegProtocol(noise_std=0.0))
    est = Newton(NewtonParams(batch_size=batch, ridge=1e-12), problem.scale)
    w = problem.init_params(jax.random.key(2), inst)
    d, _, _ = est.estimate(jax.random.key(9), w, est.init(w), problem.full_oracle(inst))
    w_new = w - d
    x, y = problem.draw(inst, jax.random.key(9), batch)
    if batch >= problem.n_params:  # full rank: the unique minimiser, w*
        np.testing.assert_allclose(np.asarray(w_new), np.asarray(inst.w_star), atol=1e-8)
    else:  # rank deficient: interpolates the batch (the ridge-limit solution)
        np.testing.assert_allclose(np.asarray(x @ w_new), np.asarray(y), atol=1e-8)
        assert not np.allclose(np.asarray(w_new), np.asarray(inst.w_star), atol=1e-3)


@pytest.mark.parametrize("n", [5, 40])
def test_solve_gram_solves_the_regularised_system(n):
    x = jax.random.normal(jax.random.key(n), (n, 9), jnp.float64)
    c = jax.random.normal(jax.random.key(n + 1), (n,), jnp.float64)
    u = solve_gram(x, c, 0.3, 1e-3)
    lhs = (0.3 * x.T @ x + 1e-3 * jnp.eye(9)) @ u
    np.testing.assert_allclose(np.asarray(lhs), np.asarray(x.T @ c), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("fisher", ["code", "exact"])
def test_natural_reinforce_solves_fisher_system(problem, inst, w0, fisher):
    p = problem.protocol
    hp = NaturalReinforceParams(batch_size=32, exploration_std=0.5, damping=1e-3)
    nat = NaturalReinforce(hp, p.reinforce_score, p.reinforce_baseline, fisher=fisher,
                           step="sgd")
    rf = Reinforce(ReinforceParams(batch_size=32, exploration_std=0.5), p.reinforce_score,
                   p.reinforce_baseline)
    key = jax.random.key(11)
    u, _, _ = nat.estimate(key, w0, nat.init(w0), problem.action_oracle(inst))
    g, _, _ = rf.estimate(key, w0, rf.init(w0), problem.action_oracle(inst))
    x, _ = problem.draw(inst, jax.random.split(key)[0], 32)  # the contexts it saw
    scale = 1 / (32 * (0.25 if fisher == "exact" else 1.0))
    F = scale * x.T @ x + 1e-3 * jnp.eye(problem.n_params)
    np.testing.assert_allclose(np.asarray(F @ u), np.asarray(g), rtol=1e-7, atol=1e-10)


def test_natural_kl_step_normalises_by_gFg(problem, inst, w0):
    p = problem.protocol
    hp = NaturalReinforceParams(batch_size=32)
    nat = NaturalReinforce(hp, p.reinforce_score, p.reinforce_baseline, p.natural_fisher, "kl")
    nat_sgd = NaturalReinforce(hp, p.reinforce_score, p.reinforce_baseline, p.natural_fisher,
                               "sgd")
    rf = Reinforce(ReinforceParams(batch_size=32), p.reinforce_score, p.reinforce_baseline)
    key = jax.random.key(12)
    ukl = nat.estimate(key, w0, (), problem.action_oracle(inst))[0]
    u = nat_sgd.estimate(key, w0, (), problem.action_oracle(inst))[0]
    g = rf.estimate(key, w0, (), problem.action_oracle(inst))[0]
    np.testing.assert_allclose(np.asarray(ukl), np.asarray(u / jnp.sqrt(g @ u)), rtol=1e-10)
