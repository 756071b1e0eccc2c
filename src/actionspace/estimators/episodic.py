"""Episodic estimators on any policy class: ARS, REINFORCE and ExAct.

Each sees only the oracle of its information level (``problems/episodic.py``) and
runs unchanged on a JAX problem (the LQR system, inside the compiled loop) and on a
gymnasium environment (``problems/gym.py``, host side).  Every estimator has

* ``init(K0) -> state``, ``gain(state) -> K`` (the policy whose cost or return is
  evaluated),
* ``update(state, oracle, key_alg, key_env, H) -> (state, samples)``: one update from
  fresh rollouts, ``samples`` as counted by the oracle,
* ``samples_per_update(H)``: what that count is for episodes that run all H steps (the
  budget check before an update; a test checks it against the oracle's count).

``key_alg`` drives the learner's randomness (directions, action noise), ``key_env`` the
environment's (start states, process noise): separate streams (Q27).  The policy is
a policy class of ``estimators/policies.py``, its parameters written K below: the linear
a = K phi(x) (phi(x) = x for LQR; for a gymnasium environment optionally the running ARS
filter (x - mean) / std and a constant 1, a bias), or a flat vector theta of an MLP or a
class of yours, a = mu_theta(x).  Where the linear update reads eps phi(x)', any other
class reads J(x)' eps, J = d mu_theta(x) / d theta, its vector-Jacobian product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax

from .. import rng
from ..config import ConfigError, _positive
from .base import host_jit
from .parameter import _validate_search, top_b_step
from .policies import STATE_POLICY, LinearPolicy, PerRowPolicy  # noqa: F401  (their home before)


@dataclass(frozen=True)
class LQRReinforceParams:
    """REINFORCE for LQG: a ~ N(K x, exp(log_std)^2), Adam on (K, log_std) (PROTOCOL 5A.2)."""

    lr: float = 0.005
    trajectories: int = 10
    init_log_std: float = 0.0  # the paper: "set alpha = 0", i.e. initial std 1 (Q22)
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "init_log_std")

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.trajectories", self.trajectories, integer=True)
        if not isinstance(self.init_log_std, (int, float)) or not math.isfinite(
                self.init_log_std):
            raise ConfigError(f"{m}.init_log_std", self.init_log_std, "must be a finite number")


@dataclass(frozen=True)
class ExActParams:
    """ExAct: random search over the action sequence (appendix eq. action_space_rl), with
    ARS's machinery (N Gaussian directions in R^(H m), top b, sigma_R) and step alpha."""

    step_size: float = 0.001
    num_directions: int = 20
    num_top_directions: int = 10
    perturbation: float = 0.02
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("step_size", "perturbation", "num_top_directions")

    def validate(self, m: str) -> None:
        _validate_search(m, self)


class ReinforceState(NamedTuple):
    K: jax.Array
    log_std: jax.Array
    opt_state: Any


class Reinforce:
    """Gaussian REINFORCE: a ~ N(K phi(x), exp(log_std)^2), Adam ascent on (K, log_std)
    (PROTOCOL 5A.2; Williams 1992).  A batch is ``trajectories`` rollouts of H steps.

    With eps_t = (a_t - K phi_t) / s the scores are eps phi' / s (for K; any other policy
    class mu_theta: J(x_t)' eps_t / s, through ``jax.vjp``) and eps^2 - 1
    (for log_std; the code drops the -1, Q21).  The estimate (paper eq. J(theta)) is
        g = sum_{n,t} (G_{n,t} - b_t) score_{n,t} / (steps   or   n),
    G_{n,t} = the trajectory's whole return (code) or its reward to go, b_t = 0 (code) or
    the batch mean of G_{., t}; divided by all steps taken (code) or by trajectories.
    The terms accumulate step by step (:meth:`observe`): no trajectory is stored.
    The variants are its own arguments: ``score`` "exact" / "code", ``returns``
    "total" / "to_go", ``baseline`` "none" / "batch_mean", ``average`` "trajectories" /
    "steps".
    """

    level = "action"

    def __init__(self, hp: LQRReinforceParams, policy: LinearPolicy = STATE_POLICY,
                 score: str = "exact", returns: str = "total", baseline: str = "none",
                 average: str = "trajectories"):
        self.hp, self.policy = hp, policy
        self.score, self.returns, self.baseline, self.average = score, returns, baseline, average
        self.opt = optax.adam(hp.lr, b1=0.9, b2=0.999, eps=1e-8)  # PROTOCOL 0.4

    def samples_per_update(self, H):
        return self.hp.trajectories * H

    def init(self, K0) -> ReinforceState:
        log_std = jnp.full((self.policy.action_dim(K0),), self.hp.init_log_std, K0.dtype)
        return ReinforceState(K0, log_std, self.opt.init((K0, log_std)))

    def gain(self, state):
        return state.K

    def draw(self, params, key_alg, t, n: int):
        """eps_t, the action noise of step t for the n trajectories."""
        K = params[0]
        return rng.normal(jax.random.fold_in(key_alg, t), (n, self.policy.action_dim(K)),
                          K.dtype)

    def act(self, params, x, eps):
        """a_t = K phi(x_t) + s eps_t."""
        K, std = params
        return self.policy.apply(K, x) + std * eps

    def observe(self, params, c, t, x, eps, r, alive):
        """One step's terms: returns so far G, scores sK, ss and (reward to go) their
        products with the reward before t.  ``alive`` (n,) masks ended episodes."""
        K, std = params
        G, C, sK, ss, cK, cs = c
        minus_one = 1.0 if self.score == "exact" else 0.0
        # the score of a ~ N(mu(K, x), s^2) in K: J' (a - mu) / s^2 = J' eps / s, J the
        # policy's Jacobian (linear: eps phi(x)' / s, (n, m, d))
        score_K = self.policy.score_rows(K, x, eps / std)
        score_s = eps**2 - minus_one  # (n, m)
        if alive is not None:
            live = alive.reshape(alive.shape + (1,) * (score_K.ndim - 1))
            r, score_K, score_s = r * alive, score_K * live, score_s * alive[:, None]
        sK, ss = sK + score_K, ss + score_s
        if self.returns == "to_go":  # G_{n,t} = G_n - C_{n,t}, centred if baseline
            Cc = C - jnp.mean(C) if self.baseline == "batch_mean" else C
            cK = cK + Cc.reshape(Cc.shape + (1,) * (score_K.ndim - 1)) * score_K
            cs = cs + Cc[:, None] * score_s
        return G + r, C + r, sK, ss, cK, cs

    def gradient(self, state: ReinforceState, oracle, key_alg, key_env, H):
        """The ascent estimate (g_K, g_log_std) from one fresh batch, and its samples."""
        n = self.hp.trajectories
        K, log_std = state.K, state.log_std
        m = self.policy.action_dim(K)
        z = jnp.zeros
        acc0 = (z((n,)), z((n,)), z((n,) + K.shape), z((n, m)), z((n,) + K.shape), z((n, m)))
        acc, samples = oracle.rollouts(self.draw, self.act, self.observe, acc0,
                                       (K, jnp.exp(log_std)), key_alg, key_env, n, H)
        gK, gs = self.batch_gradient(acc, samples)
        return gK, gs, samples

    @host_jit
    def batch_gradient(self, acc, samples):
        """(g_K, g_log_std) from the accumulated terms of one batch (eq. J(theta))."""
        # sec:LQR_details (REINFORCE, tab:hyperparam_LQG): sum_{n,t} (G - b) score / denom
        n = self.hp.trajectories
        G, _, sK, ss, cK, cs = acc
        to_go = self.returns == "to_go"
        w = G - jnp.mean(G) if self.baseline == "batch_mean" else G
        # the linear gain's sum as it always was; any other theta: the same sum over n
        gK = (jnp.einsum("n,nmd->md", w, sK) if sK.ndim == 3 else jnp.tensordot(w, sK, 1)) \
            - (jnp.sum(cK, 0) if to_go else 0.0)
        gs = jnp.einsum("n,nm->m", w, ss) - (jnp.sum(cs, 0) if to_go else 0.0)
        denom = samples if self.average == "steps" else n
        return gK / denom, gs / denom

    @host_jit
    def adam_step(self, state: ReinforceState, gK, gs) -> ReinforceState:
        params = (state.K, state.log_std)
        # Adam minimises: negate the ascent direction (PROTOCOL 5A.2)
        upd, opt_state = self.opt.update((-gK, -gs), state.opt_state, params)
        K, log_std = optax.apply_updates(params, upd)
        return ReinforceState(K, log_std, opt_state)

    def update(self, state: ReinforceState, oracle, key_alg, key_env, H):
        gK, gs, samples = self.gradient(state, oracle, key_alg, key_env, H)
        return self.adam_step(state, gK, gs), samples


class ExAct:
    """ExAct: exploration in action space for RL (appendix eq. action_space_rl).

    Roll out K once (states x_t, actions a_t, return r_0); perturb the whole action
    sequence by nu delta_k, delta_k in R^(H m) Gaussian, k = 1..N, and replay it from
    the base rollout's start: open loop (a_t + nu delta_kt, the paper) or closed loop
    (K phi(y_t) + nu delta_kt on the replayed states y, whose derivative in nu is
    exactly the policy gradient), with the base's process noise (common) or fresh.
    The action-space estimate g_a = sum_top (r+ - r-) delta_k / (b sigma_R) is chained
    through the policy Jacobian at the visited states (the paper's X u_H):
        K <- K + alpha sum_t g_a,t phi(x_t)'
    (eq. action_space_rl; any other policy class: theta <- theta + alpha sum_t J(x_t)'
    g_a,t, its vector-Jacobian product at each visited state).
    Two-point: 2NH + H samples; one-point (r+ - r_0): NH + H.  ``replay``:
    "closed_loop" / "open_loop"; ``noise``: "common" / "fresh".
    """

    level = "replay"
    zero_baseline = False  # ExActCoordinate's one-point variant against r- = 0

    def __init__(self, hp: ExActParams, one_point: bool, policy: LinearPolicy = STATE_POLICY,
                 replay: str = "closed_loop", noise: str = "common"):
        self.hp, self.one_point, self.policy = hp, one_point, policy
        self.closed = replay == "closed_loop"
        self.common = noise == "common"

    def samples_per_update(self, H):
        N = self.hp.num_directions
        return (N * H + H) if self.one_point else 2 * N * H + H

    def init(self, K0):
        return K0

    def gain(self, state):
        return state

    def draw(self, params, t):
        """The perturbations of step t, delta_kt, for the N directions."""
        K, key_alg = params
        return rng.normal(jax.random.fold_in(key_alg, t),
                          (self.hp.num_directions, self.policy.action_dim(K)), K.dtype)

    def base(self, params, x):
        return self.policy.apply(params[0], x)

    def perturb(self, params, delta, x, a, y):
        K = params[0]
        n = delta.shape[0]
        signs = jnp.ones((n,), K.dtype) if self.one_point else jnp.concatenate(
            [jnp.ones((n,), K.dtype), -jnp.ones((n,), K.dtype)])
        dlt = jnp.concatenate([delta, delta])[:signs.shape[0]] * signs[:, None]  # (nrep, m)
        # eq:open_loop: a + nu delta (open loop); closed loop: K phi(y) + nu delta
        return (self.policy.apply(K, y) if self.closed else a) + self.hp.perturbation * dlt

    def observe(self, params, Z, delta, x):
        # sum_t J(x_t)' delta_t, the chain rule of eq. action_space_rl (linear: delta_t
        # phi(x_t)'; any other policy: its vector-Jacobian product at x_t)
        return Z + self.policy.pullback_at(params[0], x, delta)

    def update(self, K, oracle, key_alg, key_env, H):
        return self._step(K, oracle, (K, key_alg), key_env, H, self.common)

    def _step(self, K, oracle, params, key_env, H, common: bool):
        hp = self.hp
        N = hp.num_directions
        nrep = N if self.one_point else 2 * N
        Z0 = jnp.zeros((N,) + K.shape, K.dtype)
        fb = oracle.replays(self.base, self.draw, self.perturb, self.observe, Z0, params,
                            nrep, key_env, H, common)
        return self.combine(K, fb.rr, fb.r0, fb.acc), fb.samples

    @host_jit
    def combine(self, K, rr, r0, acc):
        """K + alpha sum_top (r+ - r-) sum_t delta_t phi(x_t)' / (b sigma_R) (the
        action-space step chained through the policy: eq. action_space_rl)."""
        N = self.hp.num_directions
        if self.zero_baseline:  # r- = 0: ranked by max(r+, 0), sigma_R over {r+, 0}
            r_plus, r_minus, one = rr, jnp.zeros_like(rr), False
        else:
            r_plus, r_minus = (rr, r0) if self.one_point else (rr[:N], rr[N:])
            one = self.one_point
        # eq:action_space_rl: grad_K = X grad_a J, with ARS's top-b and sigma_R on grad_a
        step = top_b_step(r_plus, r_minus, acc, self.hp.num_top_directions, True,
                          one_point=one)
        return K + self.hp.step_size * step


class ExActCoordinate(ExAct):
    """ExAct perturbing one time step (the authors' follow-up on MuJoCo, "coordinate"):
    direction k perturbs only the action at a step t_k drawn uniformly from 0..H-1, by
    +/- nu delta_k (delta_k in R^m Gaussian), and the policy acts on the replayed states
    before and after it (closed loop).  The chain rule then needs only the state at t_k:
        K <- K + alpha / (b sigma_R) sum_top (r+_k - r-_k) delta_k phi(x_t_k)'.
    The replays start from the base rollout's seed, so up to t_k they retrace it, and
    phi(x_t_k) is the base's.  Samples as ExAct: 2NH + H (one-point NH + H).

    ``zero_baseline`` (one-point only): r-_k = 0 in place of the base's return, ranked
    by max(r+, 0) with sigma_R the std of the 2b values {r+_k, 0}: the one-point
    estimate of the follow-up's MuJoCo worker, which runs no base rollout (its count
    is NH; here the base still runs, for phi(x_t_k), and is counted: NH + H).
    """

    def __init__(self, hp: ExActParams, one_point: bool, policy: LinearPolicy = STATE_POLICY,
                 zero_baseline: bool = False):
        super().__init__(hp, one_point, policy, replay="closed_loop")
        # the follow-up's replays act with the policy after t_k, with common noise
        if zero_baseline and not one_point:
            raise ValueError("zero_baseline is a one-point variant")
        self.zero_baseline = zero_baseline

    def draw(self, params, t):
        """delta_k at t = t_k, zero at every other step."""
        K, key_alg, H = params
        N = self.hp.num_directions
        k_t, k_d = jax.random.split(key_alg)
        t_k = jax.random.randint(k_t, (N,), 0, H)
        delta = rng.normal(k_d, (N, self.policy.action_dim(K)), K.dtype)
        return jnp.where((t_k == t)[:, None], delta, jnp.zeros_like(delta))

    def update(self, K, oracle, key_alg, key_env, H):
        return self._step(K, oracle, (K, key_alg, H), key_env, H, True)
