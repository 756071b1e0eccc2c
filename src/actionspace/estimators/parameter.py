"""Parameter-space estimators: the learner sees only the return of what it proposes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from .. import rng
from ..config import ConfigError, _positive
from .base import host_jit


def _validate_search(m: str, hp) -> None:
    """alpha, N, b, nu of a random search (ARS, ExAct): positive, and b <= N."""
    _positive(f"{m}.step_size", hp.step_size)
    _positive(f"{m}.num_directions", hp.num_directions, integer=True)
    _positive(f"{m}.num_top_directions", hp.num_top_directions, integer=True)
    _positive(f"{m}.perturbation", hp.perturbation)
    if hp.num_top_directions > hp.num_directions:
        raise ConfigError(f"{m}.num_top_directions", hp.num_top_directions,
                          f"must be <= {m}.num_directions ({hp.num_directions})")


@dataclass(frozen=True)
class ARSParams:
    """Augmented random search (Mania et al.; PROTOCOL 0.5): alpha, N, b, nu."""

    step_size: float = 0.03
    num_directions: int = 10
    num_top_directions: int = 10
    perturbation: float = 0.02
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("step_size", "perturbation", "num_top_directions")

    def validate(self, m: str) -> None:
        _validate_search(m, self)
        if not m.endswith("t") and self.num_top_directions != self.num_directions:
            raise ConfigError(f"{m}.num_top_directions", self.num_top_directions,
                              f"{m} uses every direction: must equal num_directions "
                              f"({self.num_directions}); use {m}t for top-b selection")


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
    params: jax.Array  # theta: a flat parameter vector (a bandit) or the gain K (episodic)
    filter: Any  # RunningStat of the policy inputs (V2), or None (V1)
    t: jax.Array  # updates done (the authors' MNIST code keys its dropout quirk off it)


class BanditPolicy(NamedTuple):
    """How a bandit problem's parameter vector acts when ARS scores it: the problem's
    ``param_policy`` (linear regression: its prediction; MNIST: a label drawn from its
    softmax) on the input standardised by the filter snapshot, leaving the problem's
    ``obs_skip`` leading inputs (a bias) alone.  Scored one vector on one context."""

    problem: Any

    def filter_dim(self, params) -> int:
        return self.problem.obs_dim - self.problem.obs_skip

    def filter_inputs(self, x):
        return x[..., self.problem.obs_skip:]

    def bind(self, pstate, t):
        """(the policy the oracle scores, the snapshot it passes along: none here)."""
        s = self.problem.obs_skip

        def act(theta, x, key):
            if pstate is not None:
                mean, std = pstate
                x = jnp.concatenate([x[..., :s], (x[..., s:] - mean) / std], axis=-1)
            return self.problem.param_policy(theta, x, key, t)

        return act, None


class ARS:
    """Augmented random search V1 / V1-t / V2 / V2-t (Mania et al. Alg. 2; PROTOCOL 0.5,
    2.7, 5A.3), on any problem whose oracle scores proposed parameters: a bandit's
    parameter vector (one fresh context per direction, shared by its +/- pair) or an
    episodic problem's gain K (one rollout each).

    Two-point: theta +/- nu delta_k, k = 1..N (2N returns); one-point (A's one-direction
    variant, episodic only): theta + nu delta_k against one return of theta (N + 1).
    Keep the b directions with the largest max(r+, r-) (ties: lower index first, or a
    fresh random order, Q6); sigma_R = std of the 2b kept returns (1 if 0).  Step
    (Mania et al., Alg. 2 line 7):
        theta <- theta + alpha / (b sigma_R) sum_top (r+_k - r-_k) delta_k.
    V2 standardises the policy input with a running filter: this update's rollouts use
    the snapshot taken before it, and the inputs they saw are pushed afterwards, once
    each (Q19).  ``policy`` says how a parameter vector acts (:class:`BanditPolicy`,
    or the episodic ``PerRowPolicy``); the estimator takes its own step (``own_step``).
    """

    level = "parameter"
    own_step = True  # update() applies the step: the runner adds no optimizer

    def __init__(self, hp: ARSParams, policy, top: bool, one_point: bool = False,
                 use_filter: bool = False, ties: str = "index"):
        self.hp, self.policy, self.top, self.one_point = hp, policy, top, one_point
        self.use_filter, self.ties = use_filter, ties
        self.test_batch = hp.num_directions  # the code's test batch (Q9)

    def samples_per_update(self, H):
        """Steps one update takes when every episode runs all H steps."""
        N = self.hp.num_directions
        return (N * H + H) if self.one_point else 2 * N * H

    def init(self, params) -> ARSState:
        f = RunningStat.create((self.policy.filter_dim(params),), params.dtype) \
            if self.use_filter else None
        return ARSState(params, f, jnp.zeros((), jnp.int32))

    def gain(self, state):
        return state.params

    def obs_norm(self, state):
        """The filter the current policy applies: (mean, std) or None."""
        return None if state.filter is None else (state.filter.mean, state.filter.std())

    pstate = obs_norm

    @host_jit
    def propose(self, theta, key_alg):
        """The N directions delta_k and the parameters to score: theta +/- nu delta_k
        (two-point: the + rows, then the - rows) or theta and theta + nu delta_k."""
        hp = self.hp
        deltas = rng.normal(key_alg, (hp.num_directions,) + theta.shape, theta.dtype)
        if self.one_point:
            cands = jnp.concatenate([theta[None], theta + hp.perturbation * deltas])
        else:
            signed = jnp.stack([deltas, -deltas])  # (2, N, ...): + rows, then - rows
            cands = (theta + hp.perturbation * signed).reshape((-1,) + theta.shape)
        return deltas, cands

    def ascent(self, returns, deltas, key_ties=None):
        """sum_top (r+_k - r-_k) delta_k / (b sigma_R) (PROTOCOL 0.5)."""
        N = self.hp.num_directions
        r_plus, r_minus = (returns[1:], returns[0]) if self.one_point else \
            (returns[:N], returns[N:])
        return top_b_step(r_plus, r_minus, deltas, self.hp.num_top_directions, self.top,
                          key_ties, one_point=self.one_point)

    @host_jit
    def step(self, theta, returns, deltas, key_ties):
        # eq:parameter_space_rl, two-point with ARS's top-b and sigma_R (Mania et al.
        # Alg. 2 line 7): theta + alpha / (b sigma_R) sum_top (r+ - r-) delta
        return theta + self.hp.step_size * self.ascent(returns, deltas, key_ties)

    @host_jit
    def push(self, filt, x, mask):
        x = self.policy.filter_inputs(x)
        return filt.push(x) if mask is None else filt.push_masked(x, mask)

    def host_update(self, state: ARSState, oracle, k_alg, k_env, e: int, H):
        """:meth:`update` ``e`` of a run stepped on the host (``host.py``), with the keys
        fold_in(k_alg, e) and fold_in(k_env, e): the keys, the proposal and the episodes'
        seeds in one compiled call, the step and the update count in another.  The same
        operations as :meth:`update` (the same numbers), a third of the dispatches: at
        short horizons those cost more than the environment steps."""
        n = self.samples_per_update(1)  # episodes
        ask = self._host_fn("ask", lambda params, ka, ke, i: self.propose(
            params, jax.random.fold_in(ka, i)) + (oracle.seed_fn(jax.random.fold_in(
                ke, i), n),), oracle.seed_fn)
        deltas, cands, seeds = ask(state.params, k_alg, k_env, e)
        act, ps = self.policy.bind(self.pstate(state), state.t)
        fb = oracle.returns_seeded(act, cands, ps, seeds, H, visited=self.use_filter)
        filt = self.push(state.filter, *fb.visited) if self.use_filter else None
        tell = self._host_fn("tell", lambda params, returns, d, t: (
            self.step(params, returns, d, None), t + 1))
        params, t = tell(state.params, fb.returns, deltas, state.t)
        return ARSState(params, filt, t), fb.samples

    def _host_fn(self, name: str, fn, *tag):
        """``fn`` compiled, once per estimator, tag and random generator."""
        key = f"_host_{name}_{rng.current()}_{'_'.join(map(str, map(id, tag)))}"
        f = self.__dict__.get(key)
        if f is None:
            f = self.__dict__[key] = jax.jit(fn)
        return f

    def update(self, state: ARSState, oracle, key_alg, key_env, H, key_ties=None):
        """One update from fresh returns: (state, samples as the oracle counted them).
        ``key_ties`` orders the ties at random (``ties = "random"``)."""
        deltas, cands = self.propose(state.params, key_alg)
        act, ps = self.policy.bind(self.pstate(state), state.t)
        fb = oracle.returns(act, cands, ps, key_env, H, visited=self.use_filter)
        filt = self.push(state.filter, *fb.visited) if self.use_filter else None
        k = key_ties if self.ties == "random" else None
        return ARSState(self.step(state.params, fb.returns, deltas, k), filt, state.t + 1), \
            fb.samples
