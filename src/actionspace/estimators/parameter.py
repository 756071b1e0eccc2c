"""Parameter-space estimators: the learner sees only the return of what it proposes."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import rng
from ..config import ARSParams


def top_b_step(r_plus, r_minus, directions, b: int, top: bool = True, key=None,
               one_point: bool = False):
    """ARS's ascent step (Mania et al., Alg. 2 line 7; PROTOCOL 0.5):
        sum_{k in top b} (r+_k - r-_k) directions_k / (b sigma_R),
    top b by max(r+, r-), sigma_R = std of the 2b kept returns (1 if 0).

    ``one_point`` (A's one-direction variant): ``r_minus`` is the unperturbed return r_0,
    the top b are ranked by r+ alone and sigma_R is the std of the kept r+.  With a
    ``key``, ties in the ranking are broken in a random order, else lower index first.
    """
    if top and not isinstance(b, int):
        return _top_b_masked(r_plus, r_minus, directions, b, key, one_point)
    if top:
        score = r_plus if one_point else jnp.maximum(r_plus, r_minus)
        if key is None:
            idx = jnp.argsort(-score, stable=True)[:b]
        else:
            perm = jax.random.permutation(key, score.shape[0])
            idx = perm[jnp.argsort(-score[perm], stable=True)][:b]
        r_plus, directions = r_plus[idx], directions[idx]
        r_minus = r_minus if jnp.ndim(r_minus) == 0 else r_minus[idx]
    r_minus = jnp.broadcast_to(r_minus, r_plus.shape)
    sigma = jnp.std(r_plus) if one_point else jnp.std(jnp.stack([r_plus, r_minus]))
    sigma = jnp.where(sigma == 0, 1.0, sigma)
    return jnp.tensordot(r_plus - r_minus, directions, axes=1) / (b * sigma)


def _top_b_masked(r_plus, r_minus, directions, b, key, one_point):
    """:func:`top_b_step` for a traced ``b`` (a tuning grid's b values share one
    program): the same ranking and ties, the top b kept by a mask, not a slice."""
    n = r_plus.shape[0]
    score = r_plus if one_point else jnp.maximum(r_plus, r_minus)
    if key is None:
        order = jnp.argsort(-score, stable=True)
    else:
        perm = jax.random.permutation(key, n)
        order = perm[jnp.argsort(-score[perm], stable=True)]
    rank = jnp.zeros(n, jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    keep = (rank < b).astype(r_plus.dtype)
    r_minus = jnp.broadcast_to(r_minus, r_plus.shape)
    bf = jnp.asarray(b, r_plus.dtype)
    if one_point:
        mean = jnp.sum(keep * r_plus) / bf
        var = jnp.sum(keep * (r_plus - mean) ** 2) / bf
    else:
        mean = jnp.sum(keep * (r_plus + r_minus)) / (2 * bf)
        var = jnp.sum(keep * ((r_plus - mean) ** 2 + (r_minus - mean) ** 2)) / (2 * bf)
    sigma = jnp.sqrt(var)
    sigma = jnp.where(sigma == 0, 1.0, sigma)
    return jnp.tensordot(keep * (r_plus - r_minus), directions, axes=1) / (bf * sigma)


class RunningStat(NamedTuple):
    """Per-coordinate running mean/variance (the authors' Welford filter, PROTOCOL 0.5).

    With no data the mean is 0; while n <= 1 the std is 1; afterwards var = S/(n-1)
    and coordinates of zero variance get variance 1.
    """

    n: jax.Array
    mean: jax.Array
    m2: jax.Array

    @staticmethod
    def create(shape, dtype) -> RunningStat:
        return RunningStat(jnp.zeros((), dtype), jnp.zeros(shape, dtype), jnp.zeros(shape, dtype))

    def push(self, batch: jax.Array) -> RunningStat:
        """Push the rows of ``batch``: equal to pushing them one at a time (Chan et al.)."""
        nb = jnp.asarray(batch.shape[0], self.n.dtype)
        mean_b = jnp.mean(batch, axis=0)
        m2_b = jnp.sum((batch - mean_b) ** 2, axis=0)
        n = self.n + nb
        delta = mean_b - self.mean
        mean = self.mean + delta * nb / n
        m2 = self.m2 + m2_b + delta**2 * self.n * nb / n
        return RunningStat(n, mean, m2)

    def push_masked(self, batch: jax.Array, mask: jax.Array) -> RunningStat:
        """Push the rows of ``batch`` where ``mask`` is 1 (the states an episode visited
        before it ended): the same as :meth:`push` of those rows."""
        w = mask.astype(batch.dtype)[:, None]
        nb = jnp.sum(mask).astype(self.n.dtype)
        mean_b = jnp.sum(w * batch, axis=0) / jnp.maximum(nb, 1)
        m2_b = jnp.sum(w * (batch - mean_b) ** 2, axis=0)
        n = self.n + nb
        delta = mean_b - self.mean
        mean = self.mean + delta * nb / jnp.maximum(n, 1)
        m2 = self.m2 + m2_b + delta**2 * self.n * nb / jnp.maximum(n, 1)
        return RunningStat(n, mean, m2)

    def std(self) -> jax.Array:
        var = self.m2 / jnp.maximum(self.n - 1, 1)
        var = jnp.where(var == 0, 1.0, var)
        return jnp.where(self.n > 1, jnp.sqrt(var), jnp.ones_like(var))


class ARSState(NamedTuple):
    filter: RunningStat
    t: jax.Array  # updates done (the authors' MNIST code keys its dropout quirk off it)


class ARS:
    """Augmented random search V1 / V1-t / V2 / V2-t (Mania et al.; PROTOCOL 0.5, 2.7).

    Per update: N Gaussian directions delta_k; theta +/- nu delta_k each scored on one
    fresh context (2N samples); keep the b directions with the largest
    max(r+, r-) (ties: lower index first, or in a fresh random order, Q6); sigma_R =
    std of the 2b kept
    returns (1 if 0).  Ascent step (Mania et al., Alg. 2 line 7):
        theta <- theta + alpha / (b sigma_R) * sum_top (r+_k - r-_k) delta_k.
    The estimator returns the negated sum so optax.sgd(alpha) applies it.

    V2 variants standardise the policy input with a running filter: the snapshot taken
    before the update normalises this update's contexts, which are pushed afterwards,
    once each (Q19).  The problem's ``obs_skip`` leading inputs (a bias) are not
    normalised.  A perturbed parameter vector acts through ``problem.param_policy``
    (linear regression: its prediction; MNIST: a label sampled from its softmax).
    """

    level = "parameter"

    def __init__(self, hp: ARSParams, problem, use_filter: bool, top: bool,
                 ties: str = "index"):
        self.hp, self.policy = hp, problem.param_policy
        self.obs_dim, self.skip = problem.obs_dim, problem.obs_skip
        self.use_filter, self.top, self.ties = use_filter, top, ties
        self.dtype = problem.dtype
        self.test_batch = hp.num_directions

    def init(self, params):
        return ARSState(RunningStat.create((self.obs_dim - self.skip,), self.dtype),
                        jnp.zeros((), jnp.int32))

    def obs_norm(self, state):
        if not self.use_filter:
            return None
        return state.filter.mean, state.filter.std()

    def normalise(self, x, mean, std):
        s = self.skip
        return jnp.concatenate([x[..., :s], (x[..., s:] - mean) / std], axis=-1)

    def probe(self, key, params, state, oracle):
        """Score theta +/- nu delta_k, one fresh context per direction: (r+, r-, deltas, fb)."""
        hp = self.hp
        k_dir, k_query = jax.random.split(key)
        deltas = rng.normal(k_dir, (hp.num_directions,) + params.shape, params.dtype)
        mean, std = state.filter.mean, state.filter.std()  # the snapshot

        def policy(theta, x, key_):
            if self.use_filter:
                x = self.normalise(x, mean, std)
            return self.policy(theta, x, key_, state.t)

        pairs = params + hp.perturbation * jnp.stack([deltas, -deltas], axis=1)  # (N, 2, P)
        fb = oracle.query(k_query, pairs, policy)
        return fb.reward[:, 0], fb.reward[:, 1], deltas, fb

    def combine(self, r_plus, r_minus, deltas, key=None):
        """The ascent step sum_top (r+ - r-) delta / (b sigma_R) of PROTOCOL 0.5.

        With a ``key``, ties in the top-b score are broken in a random order."""
        return top_b_step(r_plus, r_minus, deltas, self.hp.num_top_directions, self.top, key)

    def estimate(self, key, params, state, oracle):
        r_plus, r_minus, deltas, fb = self.probe(key, params, state, oracle)
        new_filter = state.filter.push(fb.obs[:, self.skip:]) if self.use_filter else state.filter
        k_ties = jax.random.fold_in(key, 7) if self.ties == "random" else None
        step = self.combine(r_plus, r_minus, deltas, k_ties)
        return -step, ARSState(new_filter, state.t + 1), fb.samples
