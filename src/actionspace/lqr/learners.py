"""Learners for the LQG task: one update = fresh rollouts + one step on the policy K.

Every learner has ``init(sys) -> state``, ``gain(state) -> K`` (the stationary policy
whose exact cost is tested), ``update(state, sys, key_alg, key_env, H) -> (state,
samples)`` and ``samples_per_update(H)``.  ``samples`` is counted by the rollouts that
produced it (one sample = one environment step, PROTOCOL 0.1); a test checks it equals
``samples_per_update``, which the loop uses for its budget check before updating.
``key_alg`` drives the learner's own randomness (directions, action noise) and
``key_env`` the environment's (start states, process noise): separate streams (Q27).
``H`` may be traced, so one compiled loop serves every horizon.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from .. import rng
from ..config import ARSParams, ConfigError, ExActParams, LQRReinforceParams
from ..estimators.parameter import top_b_step
from .system import (
    LQRSystem,
    initial_states,
    process_noise,
    rollout_returns,
    stage_cost,
    transition,
)


class _GainSearch:
    """A learner whose state is the gain K itself, starting at the system's K0."""

    def init(self, sys: LQRSystem):
        return sys.K0

    def gain(self, state):
        return state


class ARS(_GainSearch):
    """ARS V1 / V1-t on the gain K, no state filter (PROTOCOL 5A.3).

    Two-point: K +/- nu delta_k, k = 1..N, each scored by one stochastic rollout
    (2NH samples); one-point (A's one-direction variant, PROTOCOL 0.5): K + nu delta_k and
    one rollout of K itself (NH + H).  Step (Mania et al., Alg. 2 line 7):
        K <- K + alpha / (b sigma_R) sum_top (r+_k - r-_k) delta_k.
    """

    def __init__(self, hp: ARSParams, top: bool, one_point: bool):
        self.hp, self.top, self.one_point = hp, top, one_point

    def samples_per_update(self, H):
        N = self.hp.num_directions
        return (N * H + H) if self.one_point else 2 * N * H

    def update(self, K, sys: LQRSystem, key_alg, key_env, H):
        hp = self.hp
        deltas = rng.normal(key_alg, (hp.num_directions,) + K.shape, K.dtype)
        if self.one_point:
            gains = jnp.concatenate([K[None], K + hp.perturbation * deltas])
        else:
            gains = jnp.concatenate([K + hp.perturbation * deltas, K - hp.perturbation * deltas])
        ret = rollout_returns(sys, gains, key_env, H)
        n = gains.shape[0]
        if self.one_point:
            r_plus, r_minus = ret[1:], ret[0]
        else:
            r_plus, r_minus = ret[:hp.num_directions], ret[hp.num_directions:]
        step = top_b_step(r_plus, r_minus, deltas, hp.num_top_directions, self.top,
                          one_point=self.one_point)
        return K + hp.step_size * step, n * H


class ReinforceState(NamedTuple):
    K: jax.Array
    log_std: jax.Array
    opt_state: Any


class Reinforce:
    """Gaussian REINFORCE: a ~ N(K x, exp(log_std)^2), Adam ascent on (K, log_std)
    (PROTOCOL 5A.2; Williams 1992).  A batch is ``trajectories`` rollouts of H steps.

    With eps_t = (a_t - K x_t) / s_t the scores are eps x' / s (for K) and eps^2 - 1
    (for log_std; the code drops the -1, Q21).  The estimate is
        g = sum_{n,t} (G_{n,t} - b_t) score_{n,t} / (n H   or   n),
    G_{n,t} = the trajectory's whole return (code) or its reward to go, b_t = 0 (code) or
    the batch mean of G_{., t}; divided by all steps (code) or by trajectories.  All
    terms are accumulated while rolling out: no trajectory is stored.
    """

    def __init__(self, hp: LQRReinforceParams, protocol):
        self.hp, self.p = hp, protocol
        self.opt = optax.adam(hp.lr, b1=0.9, b2=0.999, eps=1e-8)  # PROTOCOL 0.4

    def init(self, sys: LQRSystem):
        K = sys.K0
        log_std = jnp.full((K.shape[0],), self.hp.init_log_std, K.dtype)
        return ReinforceState(K, log_std, self.opt.init((K, log_std)))

    def gain(self, state):
        return state.K

    def samples_per_update(self, H):
        return self.hp.trajectories * H

    def gradient(self, state: ReinforceState, sys: LQRSystem, key_alg, key_env, H):
        """The ascent estimate (g_K, g_log_std) from one fresh batch, and its samples."""
        n, p = self.hp.trajectories, self.p
        K, log_std = state.K, state.log_std
        std = jnp.exp(log_std)
        k_x1, k_xi = jax.random.split(key_env)
        x = initial_states(sys, k_x1, n)
        minus_one = 1.0 if p.reinforce_score == "exact" else 0.0
        to_go, base = p.reinforce_return == "to_go", p.reinforce_baseline == "batch_mean"
        m, d = K.shape
        z = jnp.zeros

        def body(t, c):
            x, G, C, sK, ss, cK, cs = c
            eps = rng.normal(jax.random.fold_in(key_alg, t), (n, m), x.dtype)
            a = x @ K.T + std * eps
            r = -stage_cost(sys, x, a)
            score_K = (eps / std)[:, :, None] * x[:, None, :]  # (n, m, d)
            score_s = eps**2 - minus_one  # (n, m)
            sK, ss = sK + score_K, ss + score_s
            if to_go:  # G_{n,t} = G_n - C_{n,t}, C = reward before t; centred if baseline
                Cc = C - jnp.mean(C) if base else C
                cK = cK + Cc[:, None, None] * score_K
                cs = cs + Cc[:, None] * score_s
            x = transition(sys, x, a, process_noise(sys, k_xi, t, n))
            return x, G + r, C + r, sK, ss, cK, cs

        init = (x, z((n,)), z((n,)), z((n, m, d)), z((n, m)), z((n, m, d)), z((n, m)))
        _, G, _, sK, ss, cK, cs = lax.fori_loop(0, H, body, init)
        w = G - jnp.mean(G) if base else G
        gK = jnp.einsum("n,nmd->md", w, sK) - (jnp.sum(cK, 0) if to_go else 0.0)
        gs = jnp.einsum("n,nm->m", w, ss) - (jnp.sum(cs, 0) if to_go else 0.0)
        denom = n * H if p.reinforce_average == "steps" else n
        return gK / denom, gs / denom, n * H

    def update(self, state: ReinforceState, sys: LQRSystem, key_alg, key_env, H):
        gK, gs, samples = self.gradient(state, sys, key_alg, key_env, H)
        params = (state.K, state.log_std)
        # Adam minimises: negate the ascent direction (PROTOCOL 5A.2)
        upd, opt_state = self.opt.update((-gK, -gs), state.opt_state, params)
        K, log_std = optax.apply_updates(params, upd)
        return ReinforceState(K, log_std, opt_state), samples


class ExAct(_GainSearch):
    """ExAct: exploration in action space for RL (appendix eq. action_space_rl).

    Roll out K once (states x_t, actions a_t, return r_0); perturb the whole action
    sequence by nu delta_k, delta_k in R^(H m) Gaussian, k = 1..N, and replay it:
    open loop (a_t + nu delta_kt, the paper) or closed loop (K y_t + nu delta_kt on the
    replayed states y, whose derivative in nu is exactly the policy gradient); from the
    base rollout's start state, with its process noise (common) or fresh noise.
    The action-space estimate g_a = sum_top (r+ - r-) delta_k / (b sigma_R) is chained
    through the policy Jacobian at the visited states (the paper's X u_H):
        K <- K + alpha sum_t g_a,t x_t'.
    Two-point: 2NH + H samples; one-point (r+ - r_0): NH + H.
    """

    def __init__(self, hp: ExActParams, protocol, one_point: bool):
        self.hp, self.one_point = hp, one_point
        self.closed = protocol.exact_replay == "closed_loop"
        self.common = protocol.exact_noise == "common"

    def samples_per_update(self, H):
        N = self.hp.num_directions
        return (N * H + H) if self.one_point else 2 * N * H + H

    def update(self, K, sys: LQRSystem, key_alg, key_env, H):
        hp = self.hp
        N, nu = hp.num_directions, hp.perturbation
        signs = jnp.ones((N,), K.dtype) if self.one_point else jnp.concatenate(
            [jnp.ones((N,), K.dtype), -jnp.ones((N,), K.dtype)])
        nrep = signs.shape[0]
        m, d = K.shape
        k_x1, k_xi, k_rep = jax.random.split(key_env, 3)
        x = initial_states(sys, k_x1, 1)  # (1, d)
        y = jnp.broadcast_to(x, (nrep, d))  # the replays start where the base started

        def body(t, c):
            x, y, r0, rr, Z = c
            delta = rng.normal(jax.random.fold_in(key_alg, t), (N, m), K.dtype)
            a = x @ K.T  # (1, m)
            dlt = jnp.concatenate([delta, delta])[:nrep] * signs[:, None]  # (nrep, m)
            a_rep = (y @ K.T if self.closed else a) + nu * dlt
            r0 = r0 - stage_cost(sys, x, a)[0]
            rr = rr - stage_cost(sys, y, a_rep)
            Z = Z + delta[:, :, None] * x[0][None, None, :]  # sum_t delta_kt x_t'
            xi = process_noise(sys, k_xi, t, 1)
            xi_rep = xi if self.common else process_noise(sys, k_rep, t, nrep)
            return transition(sys, x, a, xi), transition(sys, y, a_rep, xi_rep), r0, rr, Z

        init = (x, y, jnp.zeros((), K.dtype), jnp.zeros((nrep,), K.dtype),
                jnp.zeros((N, m, d), K.dtype))
        _, _, r0, rr, Z = lax.fori_loop(0, H, body, init)
        r_plus, r_minus = (rr, r0) if self.one_point else (rr[:N], rr[N:])
        step = top_b_step(r_plus, r_minus, Z, hp.num_top_directions, True,
                          one_point=self.one_point)
        return K + hp.step_size * step, (nrep + 1) * H


# name -> (hyperparameter class, preset table, builder, summary)
LQR_METHODS: dict[str, tuple[type, str, Any, str]] = {
    "ars_v1": (ARSParams, "ars", lambda hp, p: ARS(hp, top=False, one_point=False),
               "ARS V1 on the gain: all N directions, two-point, no filter"),
    "ars_v1t": (ARSParams, "ars", lambda hp, p: ARS(hp, top=True, one_point=False),
                "ARS V1-t on the gain: top-b directions, two-point (the paper's)"),
    "ars_v1t_onepoint": (ARSParams, "ars", lambda hp, p: ARS(hp, top=True, one_point=True),
                         "ARS V1-t, one-point: K + nu delta against one rollout of K"),
    "reinforce": (LQRReinforceParams, "reinforce", lambda hp, p: Reinforce(hp, p),
                  "Gaussian REINFORCE with Adam (the paper's)"),
    "exact": (ExActParams, "exact", lambda hp, p: ExAct(hp, p, one_point=False),
              "ExAct: action-sequence search chained through the visited states, two-point"),
    "exact_onepoint": (ExActParams, "exact", lambda hp, p: ExAct(hp, p, one_point=True),
                       "ExAct, one-point: a + nu delta against the base rollout"),
}


def build_learner(name: str, hp, protocol):
    if name not in LQR_METHODS:
        raise ConfigError("methods", name, "unknown LQR method; allowed: "
                          + ", ".join(LQR_METHODS))
    return LQR_METHODS[name][2](hp, protocol)
