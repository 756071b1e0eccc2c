"""The appendix's online learners on a bounded linear-regression stream, and their regret.

Setting (PROTOCOL 3): loss l_t(w) = (w'x_t - y_t)^2, ||w|| <= W, ||x|| <= X, |y| <= Y,
|w'x - y| <= C, Lipschitz constant L <= (W X + Y) X.  Three learners, each projected
onto the ball of radius W after every step, with the theorems' step sizes for a horizon
of T rounds:

* ``ogd`` (full information): w <- P(w - mu_t (w'x - y) x), mu_t = W / (C X sqrt(t));
  regret <= W C X sqrt(T).
* ``bgd`` (one-point bandit, Flaxman et al.): play w + delta u, u uniform on the unit
  sphere, see only l = ((w + delta u)'x - y)^2; w <- P(w - mu (d l / delta) u),
  mu = W delta / (d (C^2 + X^2) sqrt(T)), delta = T^(-1/4) sqrt(W d (C^2 + X^2) / (2L));
  regret <= sqrt(W d (C^2 + X^2) L) T^(3/4).
* ``rsas`` (random search in action space): play y_hat = w'x + delta e, e = +-1, see
  only l = (y_hat - y)^2; w <- P(w - mu (l e / delta) x), mu = W delta / ((C^2 + 1) X
  sqrt(T)), delta = T^(-1/4) sqrt(W (C^2 + 1) X / (2C)); regret <= sqrt(W (C^2 + 1) X C)
  T^(3/4), with no d.

The stream (``make_stream``, ``stream_chunk``): w* = (W / 2) v, v uniform on the unit
sphere, drawn once per seed; x_t = X (a s_t v + sqrt(1 - a^2) u_t), s_t = +-1, u_t
uniform on the unit sphere orthogonal to v (a planted direction: ||x_t|| = X and the
signal does not fade with d); y_t = w*'x_t + eps_t with eps_t uniform on
[-sigma, sigma].  So |y| <= Y = W X / 2 + sigma exactly, and
C = W X + Y, L = (W X + Y) X.  The comparator is the best fixed w in the ball on the
realised stream, computed exactly from S = sum x x', b = sum y x, c = sum y^2 (an
eigendecomposition and a monotone secular equation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import rng
from ..methods import online_learners

ONLINE_LEARNERS = online_learners()  # the registry's ``online`` world
LEARNERS = tuple(ONLINE_LEARNERS)
# the theorems' exponents: regret ~ T^a; regret at fixed T ~ d^b; rounds to reach an
# average regret eps ~ d^c (PROTOCOL 3: O(d^2 / eps^4) for BGD, O(1 / eps^4) for RSAS)
THEORY = {m: learner.exponents for m, learner in ONLINE_LEARNERS.items()}


def _learner(name: str):
    if name not in ONLINE_LEARNERS:
        raise ValueError(f"unknown learner {name!r}; allowed: {', '.join(LEARNERS)}")
    return ONLINE_LEARNERS[name]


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


def schedule(learner: str, p: StreamParams, d: int, T: int) -> tuple[float, float]:
    """(mu, delta) of the theorem for horizon T (OGD: mu_1 = W / (C X); delta 0)."""
    return _learner(learner).schedule(p, d, T)


def bound(learner: str, p: StreamParams, d: int, T: int) -> float:
    """The theorem's regret bound at T."""
    return _learner(learner).bound(p, d, T)


def project(w: jax.Array, radius: float) -> jax.Array:
    """Euclidean projection onto the ball of the given radius."""
    n = jnp.linalg.norm(w)
    return jnp.where(n > radius, w * (radius / jnp.maximum(n, 1e-300)), w)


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


def step(learner: str, w, x, y, draw, t, mu, delta, radius: float):
    """One round of one learner (``estimators/online.py``), projected onto the ball:
    (new w, loss of the played point, loss of the centre)."""
    w2, played, centre = _learner(learner).update(w, x, y, draw, t, mu, delta)
    return project(w2, radius), played, centre


def run_all(stream: Stream, key, pt: tuple, d: int, learners: tuple[str, ...],
            T_grid: tuple[int, ...], chunk: int):
    """One pass over the stream for every learner and every horizon T of ``T_grid``.

    Each (learner, T) run uses the theorem's schedule for its T and stops after T
    rounds; all runs see the same rounds (x_t, y_t) and share the learner's draws (u_t
    for BGD, e_t for RSAS): common random numbers.  The pass goes in phases between
    consecutive T of the grid, updating only the runs still playing, so the work is
    sum(T) rounds, not len(T_grid) * max(T).  Returns, per learner, the cumulative loss
    of the played points and of the centres over the first T rounds (shape
    (len(T_grid),)), and the stream's moments (S, b, c) at each T."""
    p = StreamParams(*pt)
    nT = len(T_grid)
    sched = {m: np.array([schedule(m, p, d, T) for T in T_grid]) for m in learners}
    vstep = jax.vmap(step, in_axes=(None, 0, None, None, None, None, 0, 0, None))

    def phase(j, ws, lp, lc, S, b, cc, c0, c1):
        """Rounds [c0 chunk, c1 chunk) for the runs j, j+1, ... (those with T > c0 chunk)."""
        def one_chunk(c, carry):
            ws, lp, lc, S, b, cc = carry
            x, y = stream_chunk(stream, p, c, chunk)
            ku, ke = jax.random.split(jax.random.fold_in(key, c))
            sphere = any(ONLINE_LEARNERS[m].draw == "sphere" for m in learners)
            U = unit_sphere(ku, (chunk, d)) if sphere else jnp.zeros((chunk, 1))
            E = jnp.where(jax.random.bernoulli(ke, shape=(chunk,)), 1.0, -1.0)

            def body(i, carry):
                ws, lp, lc = carry
                t = c * chunk + i
                out = ({}, {}, {})
                for m in learners:
                    draw = U[i] if ONLINE_LEARNERS[m].draw == "sphere" else E[i]
                    w2, played, centre = vstep(m, ws[m], x[i], y[i], draw, t,
                                               sched[m][j:, 0], sched[m][j:, 1], p.radius)
                    out[0][m], out[1][m], out[2][m] = w2, lp[m] + played, lc[m] + centre
                return out

            ws, lp, lc = lax.fori_loop(0, chunk, body, (ws, lp, lc))
            return ws, lp, lc, S + x.T @ x, b + x.T @ y, cc + y @ y

        return lax.fori_loop(c0, c1, one_chunk, (ws, lp, lc, S, b, cc))

    z = jnp.zeros
    ws = {m: z((nT, d)) for m in learners}
    lp_out = {m: [] for m in learners}
    lc_out = {m: [] for m in learners}
    lp = {m: z((nT,)) for m in learners}
    lc = {m: z((nT,)) for m in learners}
    S, b, cc = z((d, d)), z((d,)), z(())
    snaps = ([], [], [])
    start = 0
    for j, T in enumerate(T_grid):
        ws, lp, lc, S, b, cc = phase(j, ws, lp, lc, S, b, cc, start // chunk, T // chunk)
        for m in learners:  # run j has finished: keep its totals, drop it
            lp_out[m].append(lp[m][0])
            lc_out[m].append(lc[m][0])
            ws[m], lp[m], lc[m] = ws[m][1:], lp[m][1:], lc[m][1:]
        for k, v in enumerate((S, b, cc)):
            snaps[k].append(v)
        start = T
    stack = {m: jnp.stack(v) for m, v in lp_out.items()}, \
        {m: jnp.stack(v) for m, v in lc_out.items()}
    return stack[0], stack[1], tuple(jnp.stack(v) for v in snaps)


def best_in_ball(S, b, c, radius: float) -> tuple[float, np.ndarray]:
    """min over ||w|| <= radius of w'S w - 2 b'w + c, exactly (host, float64).

    With S = V diag(lam) V' and beta = V'b: if the minimum-norm unconstrained minimiser
    lies in the ball it is the answer; else w(l) = V diag(1 / (lam + l)) beta with the
    l > 0 solving ||w(l)|| = radius (monotone in l; bisection to machine precision)."""
    S, b = np.asarray(S, np.float64), np.asarray(b, np.float64)
    lam, V = np.linalg.eigh(0.5 * (S + S.T))
    lam = np.maximum(lam, 0.0)
    beta = V.T @ b
    tol = 1e-12 * max(lam.max(initial=0.0), 1.0)
    pos = lam > tol
    w_free = V[:, pos] @ (beta[pos] / lam[pos])
    # beta outside the range of S (possible only by round-off) cannot be exploited
    if np.linalg.norm(w_free) <= radius:
        w = w_free
    else:
        def norm(l):
            return np.sqrt(np.sum((beta / (lam + l)) ** 2))

        lo, hi = 0.0, max(np.linalg.norm(beta) / radius, 1e-300)
        while norm(hi) > radius:
            hi *= 2
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if norm(mid) > radius:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-15 * hi:
                break
        w = V @ (beta / (lam + hi))
    val = float(w @ S @ w - 2 * b @ w + float(c))
    return val, w
