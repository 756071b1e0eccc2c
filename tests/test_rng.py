"""The Philox4x32-10 generator: known-answer vectors, distribution, vmap invariance."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actionspace import rng


def words(*xs):
    return tuple(jnp.asarray(np.uint32(x)) for x in xs)


# Random123's known-answer tests for philox4x32-10 (counter, key) -> output
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("ctr,key,expect", KAT)
def test_philox_known_answers(ctr, key, expect):
    out = rng.philox4x32(words(*ctr), words(*key))
    assert tuple(int(v) for v in out) == expect


@pytest.mark.parametrize("unroll", [1, 3, 10])
def test_philox_rounds_per_iteration_do_not_change_the_words(monkeypatch, unroll):
    # the default runs two rounds per loop iteration; any grouping gives the same words
    ctr, key, expect = KAT[2]
    monkeypatch.setattr(rng, "_UNROLL", unroll)
    out = jax.jit(rng.philox4x32)(words(*ctr), words(*key))
    assert tuple(int(v) for v in out) == expect


def test_normals_are_standard_normal():
    z = np.asarray(rng.normal(jax.random.key(5), (1_000_000,)), dtype=np.float64)
    se = 1 / np.sqrt(len(z))
    assert abs(z.mean()) < 5 * se
    assert abs(z.var() - 1) < 5 * np.sqrt(2) * se
    assert abs(np.mean(z**3)) < 5 * np.sqrt(15) * se
    assert abs(np.mean(z**4) - 3) < 5 * np.sqrt(96) * se
    # tail mass beyond 2.5 sigma, against the normal CDF
    from math import erf, sqrt

    p = 1 - erf(2.5 / sqrt(2))
    assert abs(np.mean(np.abs(z) > 2.5) - p) < 5 * np.sqrt(p * (1 - p) / len(z))
    # neighbouring elements are uncorrelated
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 5 * se


def test_keys_give_independent_streams_and_vmap_invariance():
    keys = jax.random.split(jax.random.key(0), 4)
    batched = jax.vmap(lambda k: rng.normal(k, (3, 5)))(keys)
    single = jnp.stack([rng.normal(k, (3, 5)) for k in keys])
    np.testing.assert_array_equal(np.asarray(batched), np.asarray(single))
    assert not np.allclose(np.asarray(batched[0]), np.asarray(batched[1]))


def test_threefry_option_and_unknown_generator():
    with rng.use("threefry"):
        a = rng.normal(jax.random.key(1), (4,))
    expect = jax.random.normal(jax.random.key(1), (4,), jnp.float32)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(expect))
    assert rng.current() == "philox"
    with pytest.raises(ValueError, match="allowed: philox, threefry"):
        with rng.use("mt19937"):
            pass
