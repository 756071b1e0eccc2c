"""Gaussian random numbers from explicit JAX keys, fast on CPU.

Drawing samples is the bottleneck of every method here (a context at d = 100 needs
100 normals), and JAX's default threefry generator runs at about 27-29 ns per normal
on XLA:CPU.  ``philox`` (the default) is the Philox4x32-10 counter-based generator of
Salmon et al. (SC'11; the generator of cuRAND, numpy's ``Philox`` family and Random123),
written in jax.numpy and keyed by the JAX key's own bits: 1.8x faster at 1,000 normals
a call and 3.5x at 10,000 (``rng`` rows of ``make bench``), and like
threefry it is a pure function of (key, element index), so results do not depend on
vmap, batching or chunking.  ``threefry`` uses ``jax.random.normal`` itself.

Normals are sqrt(2) erfinv(t / 2^24) for t an odd integer in (-2^24, 2^24), i.e. the
inverse CDF at 24-bit uniforms: exact in float32, symmetric, tails cut at 5.5 sigma
(probability 4e-8).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

GENERATORS = ("philox", "threefry")
_current = ["philox"]

_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = np.uint32(0x9E3779B9), np.uint32(0xBB67AE85)
_UNROLL = 2  # Philox rounds per loop iteration (see philox4x32)


@contextlib.contextmanager
def use(generator: str):
    """Select the generator for everything traced inside the block."""
    if generator not in GENERATORS:
        raise ValueError(f"unknown generator {generator!r}; allowed: {', '.join(GENERATORS)}")
    old = _current[0]
    _current[0] = generator
    try:
        yield
    finally:
        _current[0] = old


def current() -> str:
    return _current[0]


def _philox_round(_, state):
    c0, c1, c2, c3, k0, k1 = state
    p0 = c0.astype(jnp.uint64) * _M0
    p1 = c2.astype(jnp.uint64) * _M1
    hi0, lo0 = (p0 >> 32).astype(jnp.uint32), p0.astype(jnp.uint32)
    hi1, lo1 = (p1 >> 32).astype(jnp.uint32), p1.astype(jnp.uint32)
    return hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0, k0 + _W0, k1 + _W1


def philox4x32(counter, key, rounds: int = 10):
    """Philox4x32-R on uint32 arrays: ``counter`` is 4 words, ``key`` 2 words.

    The rounds are a ``fori_loop`` of two rounds per iteration: the same integers as ten
    rounds in a row.  A loop keeps the XLA compile per call site small (every draw in a
    compiled update is one; all ten unrolled compiled about 2x longer, BENCHMARKS.md);
    one round per iteration drew 1.4-1.8x fewer normals per second
    (``benchmarks/bench_linreg.py --rng-only``)."""
    c0, c1, c2, c3 = (jnp.asarray(c, jnp.uint32) for c in counter)
    shape = jnp.broadcast_shapes(*(c.shape for c in (c0, c1, c2, c3)))
    c0, c1, c2, c3 = (jnp.broadcast_to(c, shape) for c in (c0, c1, c2, c3))
    k0, k1 = (jnp.asarray(k, jnp.uint32) for k in key)
    c0, c1, c2, c3, _, _ = lax.fori_loop(0, rounds, _philox_round, (c0, c1, c2, c3, k0, k1),
                                         unroll=_UNROLL)
    return c0, c1, c2, c3


def bits(key: jax.Array, n: int) -> jax.Array:
    """n uint32 words of the Philox stream of ``key``."""
    kd = jax.random.key_data(key).reshape(-1).astype(jnp.uint32)
    m = -(-n // 4)
    ctr = lax.iota(jnp.uint32, m)
    zero = jnp.zeros_like(ctr)
    words = philox4x32((ctr, zero, zero, zero), (kd[0], kd[1]))
    return jnp.concatenate(words)[:n]


def normal(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
    """Standard normals of ``shape`` (computed in float32, returned as ``dtype``)."""
    shape = tuple(shape)
    if _current[0] == "threefry":
        return jax.random.normal(key, shape, jnp.float32).astype(dtype)
    n = int(np.prod(shape)) if shape else 1
    b = bits(key, n)
    t = ((b >> 8).astype(jnp.int32) * 2 + 1 - (1 << 24)).astype(jnp.float32)
    z = np.float32(np.sqrt(2.0)) * lax.erf_inv(t * np.float32(2.0**-24))
    return z.reshape(shape).astype(dtype)
