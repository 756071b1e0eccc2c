"""The appendix's online-regression stream (PROTOCOL 3): the problem the regret
learners (``estimators/online.py``) play, one round at a time.

Loss l_t(w) = (w'x_t - y_t)^2 with ||w|| <= W, ||x|| = X, |y| <= Y.  The stream:
w* = (W / 2) v, v uniform on the unit sphere, drawn once per seed; x_t = X (a s_t v +
sqrt(1 - a^2) u_t), s_t = +-1, u_t uniform on the unit sphere orthogonal to v (a planted
direction: ||x_t|| = X and the signal does not fade with d); y_t = w*'x_t + eps_t with
eps_t uniform on [-sigma, sigma].  So |y| <= Y = W X / 2 + sigma exactly, and
C = W X + Y, L = (W X + Y) X (the theorems' constants).  Chunk c of the stream is a
pure function of (the seed's stream key, c): every learner and horizon sees the same
rounds.  The runner's "regret at horizons" rule (``train.regret_loop``) plays it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import rng


@dataclass(frozen=True)
class StreamParams:
    """The stream's bounds: ||w|| <= radius, ||x|| = feature_norm, noise U[-s, s]."""

    radius: float = 1.0  # W
    feature_norm: float = 1.0  # X
    noise: float = 0.1  # sigma
    planted: float = 0.5  # a^2: the share of ||x||^2 along w*'s direction

    @property
    def target_bound(self) -> float:  # Y
        return self.radius * self.feature_norm / 2 + self.noise

    @property
    def C(self) -> float:
        return self.radius * self.feature_norm + self.target_bound

    @property
    def L(self) -> float:
        return (self.radius * self.feature_norm + self.target_bound) * self.feature_norm

    def constants(self) -> dict[str, float]:
        return {"W": self.radius, "X": self.feature_norm, "Y": self.target_bound,
                "C": self.C, "L": self.L, "sigma": self.noise, "planted": self.planted}


def unit_sphere(key, shape, dtype=jnp.float64):
    """Uniform directions: normalised Gaussian rows (last axis)."""
    g = rng.normal(key, shape, dtype)
    return g / jnp.linalg.norm(g, axis=-1, keepdims=True)


class Stream(NamedTuple):
    w_star: jax.Array
    key: jax.Array  # chunk c of the stream is drawn from fold_in(key, c)


def make_stream(key, d: int, p: StreamParams) -> Stream:
    k_w, k_s = jax.random.split(key)
    return Stream(p.radius / 2 * unit_sphere(k_w, (d,)), k_s)


def stream_chunk(stream: Stream, p: StreamParams, c, size: int):
    """Rounds [c size, (c + 1) size) of the stream: (x (size, d), y (size,)).

    x = X (a s v + sqrt(1 - a^2) u): v = w*/||w*||, s = +-1, u uniform on the unit
    sphere of v's orthogonal complement, a^2 = ``planted``; so ||x|| = X exactly and the
    signal E[(w*'x)^2] = a^2 ||w*||^2 X^2 does not shrink with d (with isotropic x it
    would be ||w*||^2 X^2 / d, and w = 0 would be nearly optimal at large d)."""
    d = stream.w_star.shape[0]
    k = jax.random.fold_in(stream.key, c)
    ks, ku, ky = jax.random.split(k, 3)
    v = stream.w_star / jnp.linalg.norm(stream.w_star)
    g = rng.normal(ku, (size, d), jnp.float64)
    g = g - (g @ v)[:, None] * v
    u = g / jnp.linalg.norm(g, axis=-1, keepdims=True)
    s = jnp.where(jax.random.bernoulli(ks, shape=(size,)), 1.0, -1.0)
    a = math.sqrt(p.planted)
    x = p.feature_norm * (a * s[:, None] * v + math.sqrt(1 - p.planted) * u)
    eps = p.noise * (2 * jax.random.uniform(ky, (size,), jnp.float64) - 1)
    return x, x @ stream.w_star + eps
