"""The linear-regression problem of PROTOCOL 2.1-2.2 and the ARS running filter."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actionspace.estimators import RunningStat
from actionspace.problems.linreg import LinReg, LinRegProtocol, covariance


@pytest.mark.parametrize("order", ["eig", "sorted"])
def test_covariance_doubles_the_top_half_and_halves_the_rest(order):
    d = 8
    key = jax.random.key(4)
    c = covariance(key, d, order)
    g = np.asarray(jax.random.normal(key, (d + 1, d + 1), dtype=jnp.float64))
    s0 = np.sort(np.linalg.eigvalsh(g.T @ g))[::-1]
    s = np.sort(np.linalg.eigvalsh(c))[::-1]
    if order == "sorted":
        expect = np.sort(np.concatenate([2 * s0[: d // 2], s0[d // 2:] / 2]))[::-1]
        np.testing.assert_allclose(s, expect, rtol=1e-9)
    np.testing.assert_allclose(np.sum(np.log(s)), np.sum(np.log(s0)) + (d // 2 - (d + 1 - d // 2))
                               * np.log(2), rtol=1e-9)


def test_contexts_have_the_bias_and_the_block_covariance(problem, inst):
    x, y = problem.draw(inst, jax.random.key(0), 200_000)
    x = np.asarray(x)
    assert np.all(x[:, 0] == 1.0)
    cov = np.cov(x[:, 1:].T)
    target = np.asarray(inst.chol @ inst.chol.T)
    assert np.max(np.abs(cov - target)) < 0.02 * np.max(np.abs(target)) + 1e-3
    resid = np.asarray(y) - x @ np.asarray(inst.w_star)
    assert abs(resid.std() - problem.protocol.noise_std) < 1e-4


def test_label_noise_per_batch_is_one_scalar(inst):
    p = LinReg(6, LinRegProtocol(label_noise="per_batch", noise_std=0.1))
    x, y = p.draw(inst, jax.random.key(1), 50)
    resid = np.asarray(y - x @ inst.w_star)
    assert np.ptp(resid) < 1e-9 and abs(resid[0]) > 0


@pytest.mark.parametrize("loss", ["half", "full"])
def test_expected_loss_matches_monte_carlo(inst, loss):
    p = LinReg(6, LinRegProtocol(loss=loss))
    w = p.init_params(jax.random.key(3), inst)
    exact = float(p.expected_loss(inst, w))
    x, y = p.draw(inst, jax.random.key(2), 400_000)
    mc = np.asarray(p.loss(x @ w, y))
    assert abs(mc.mean() - exact) < 5 * mc.std() / np.sqrt(len(mc))


def test_test_sets(inst):
    w = jnp.asarray(inst.w_star) + 0.1
    exp_p = LinReg(6, LinRegProtocol(test_set="expected"))
    held = LinReg(6, LinRegProtocol(test_set="heldout", test_size=20_000))
    batch = LinReg(6, LinRegProtocol(test_set="train_batch"))
    e = float(exp_p.evaluate(inst, jax.random.key(0), w, None, 64))
    h1 = float(held.evaluate(inst, jax.random.key(0), w, None, 64))
    h2 = float(held.evaluate(inst, jax.random.key(99), w, None, 64))
    b1 = float(batch.evaluate(inst, jax.random.key(0), w, None, 10))
    b2 = float(batch.evaluate(inst, jax.random.key(1), w, None, 10))
    assert h1 == h2  # a fixed held-out set: the key is ignored
    assert abs(h1 - e) < 0.05 * e
    assert b1 != b2  # a fresh test batch each evaluation (Q9)


def test_effective_weights_fold_the_filter(problem, inst):
    theta = jax.random.normal(jax.random.key(0), (7,), jnp.float64)
    mean = jnp.arange(6.0)
    std = jnp.arange(1.0, 7.0)
    x, _ = problem.draw(inst, jax.random.key(1), 5)
    xn = jnp.concatenate([x[:, :1], (x[:, 1:] - mean) / std], axis=1)
    w = problem.effective_weights(theta, (mean, std))
    np.testing.assert_allclose(np.asarray(x @ w), np.asarray(xn @ theta), rtol=1e-10)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.integers(1, 6), min_size=1, max_size=5), st.integers(0, 1000))
def test_running_stat_batches_equal_one_at_a_time(sizes, seed):
    rng = np.random.default_rng(seed)
    rows = [rng.normal(size=(k, 3)) * 3 + 1 for k in sizes]
    batched = RunningStat.create((3,), jnp.float64)
    single = RunningStat.create((3,), jnp.float64)
    for r in rows:
        batched = batched.push(jnp.asarray(r))
        for row in r:
            single = single.push(jnp.asarray(row[None]))
    allr = np.concatenate(rows)
    np.testing.assert_allclose(np.asarray(batched.mean), allr.mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(single.mean), allr.mean(0), rtol=1e-9, atol=1e-12)
    if len(allr) > 1:
        np.testing.assert_allclose(np.asarray(batched.std()), allr.std(0, ddof=1), rtol=1e-9)


def test_running_stat_conventions():
    s = RunningStat.create((2,), jnp.float64)
    np.testing.assert_array_equal(np.asarray(s.mean), 0.0)
    np.testing.assert_array_equal(np.asarray(s.std()), 1.0)
    s = s.push(jnp.array([[3.0, 4.0]]))
    np.testing.assert_array_equal(np.asarray(s.mean), [3.0, 4.0])  # first sample
    np.testing.assert_array_equal(np.asarray(s.std()), 1.0)  # n <= 1
    s = s.push(jnp.array([[5.0, 4.0]]))
    np.testing.assert_allclose(np.asarray(s.std()), [np.sqrt(2.0), 1.0])  # zero var -> 1


def test_instance_seed_fixes_the_problem_across_seeds():
    from actionspace.experiments.bandit import _instance_key
    from actionspace.experiments.linreg import linreg_config

    cfg = linreg_config(6, ["sgd"], 2, 1000, "corrected", ["protocol.instance_seed=5"])
    assert jnp.all(jax.random.key_data(_instance_key(cfg, 1)) ==
                   jax.random.key_data(_instance_key(cfg, 2)))
    cfg2 = dataclasses.replace(cfg, protocol=dataclasses.replace(cfg.protocol, instance_seed=None))
    assert not jnp.all(jax.random.key_data(_instance_key(cfg2, 1)) ==
                       jax.random.key_data(_instance_key(cfg2, 2)))
