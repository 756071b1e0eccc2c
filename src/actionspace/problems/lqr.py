"""The finite-horizon LQG problem of the paper's figure and its exact costs (PROTOCOL 5A).

x_{t+1} = A x_t + B a_t + xi_t,  xi_t ~ N(0, noise_var I),  x_1 ~ N(m0, S0),
cost c(x, a) = x'Qx + a'Ra summed over t = 1..H.  Nothing here is estimated by rollouts:
``optimal_costs`` is the backward Riccati recursion and ``policy_cost`` propagates the
mean and covariance of the states under a stationary linear policy a = K x.

``policy_cost`` works in the eigenbasis of the symmetric A = U diag(s) U', where
A + BK = diag(s) + b k' is diagonal plus rank m: one step costs O(d^2 m), not O(d^3),
so the 5% test before every update is cheaper than one rollout batch.

:data:`LQR` is the system as an episodic problem (``problems.episodic``): the
rollout oracles and every episodic estimator see it only through ``reset``, ``noise``
and ``step``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .. import rng
from .episodic import Episodic


class LQRSystem(NamedTuple):
    A: jax.Array  # (d, d), symmetric
    B: jax.Array  # (d, m)
    Q: jax.Array  # (d, d)
    R: jax.Array  # (m, m)
    noise_std: jax.Array  # scalar: xi_t = noise_std * N(0, I)
    m0: jax.Array  # (d,) mean of x_1
    s0_std: jax.Array  # scalar: S0 = s0_std^2 I
    K0: jax.Array  # (m, d) initial policy
    # the eigenbasis of A (for policy_cost): A = U diag(s) U'
    U: jax.Array
    s: jax.Array
    B_e: jax.Array  # U' B
    Q_e: jax.Array  # U' Q U
    m0_e: jax.Array  # U' m0

    @property
    def dim(self) -> int:
        return self.A.shape[-1]

    @property
    def action_dim(self) -> int:
        return self.B.shape[-1]


def make_system(key: jax.Array, dim: int, action_dim: int, protocol) -> LQRSystem:
    """The authors' random system (PROTOCOL 5A.1) from one key.

    T ~ N(0, 1)^(d x d); s, U = the eigenvalues (descending) and eigenvectors of T'T;
    s <- a_norm s / ||s||, then the smaller half (indices >= d // 2) times a_low_factor;
    A = U diag(s) U'.  B = ones, Q = I, R = control_cost I, K0 = initial_gain * ones,
    x_1 ~ N(1/sqrt(d), I/d).  The code sorts by numpy's ``eig`` order, which is
    "about descending"; we sort exactly (the half that is shrunk is the smaller one).
    """
    d, m = dim, action_dim
    f = jnp.float64
    T = jax.random.normal(key, (d, d), f)
    evals, U = jnp.linalg.eigh(T.T @ T)
    evals, U = evals[::-1], U[:, ::-1]
    s = protocol.a_norm * evals / jnp.linalg.norm(evals)
    s = s.at[d // 2:].multiply(protocol.a_low_factor)
    A = (U * s) @ U.T
    A = 0.5 * (A + A.T)
    B = jnp.ones((d, m), f)
    Q = jnp.eye(d, dtype=f)
    R = protocol.control_cost * jnp.eye(m, dtype=f)
    m0 = jnp.ones((d,), f) / jnp.sqrt(d)
    return LQRSystem(
        A=A, B=B, Q=Q, R=R, noise_std=jnp.sqrt(jnp.asarray(protocol.noise_var, f)), m0=m0,
        s0_std=jnp.asarray(1.0 / jnp.sqrt(d), f),
        K0=jnp.full((m, d), protocol.initial_gain, f),
        U=U, s=s, B_e=U.T @ B, Q_e=U.T @ Q @ U, m0_e=U.T @ m0)


def optimal_costs(sys: LQRSystem, h_max: int, noise: bool) -> jax.Array:
    """J*(H) for H = 1..h_max: the optimal non-stationary policy's expected cost.

    Backward Riccati from P_0 = 0 (PROTOCOL 5A.4):
        P_k = A'P A + Q - A'P B (B'P B + R)^-1 B'P A,
        J*(H) = m0'P_H m0 + tr(S0 P_H) [+ sum_{k=1}^{H-1} tr(W P_k) with noise, Q23].
    """
    A, B, Q, R = sys.A, sys.B, sys.Q, sys.R
    var0 = sys.s0_std**2
    w = sys.noise_std**2 if noise else jnp.zeros_like(sys.noise_std)

    def step(carry, _):
        P, acc = carry
        PA = P @ A
        PB = P @ B
        gain = jnp.linalg.solve(B.T @ PB + R, PB.T @ A)  # (m, d)
        P = A.T @ PA + Q - (A.T @ PB) @ gain
        P = 0.5 * (P + P.T)
        J = sys.m0 @ P @ sys.m0 + var0 * jnp.trace(P) + acc
        return (P, acc + w * jnp.trace(P)), J

    P0 = jnp.zeros_like(A)
    _, Js = lax.scan(step, (P0, jnp.zeros((), A.dtype)), None, length=h_max)
    return Js


def policy_cost(sys: LQRSystem, K: jax.Array, horizon, cross_terms: bool,
                noise: bool) -> jax.Array:
    """J(K): the expected H-step cost of the stationary policy a = K x (PROTOCOL 5A.5).

    Mean and covariance: m_{t+1} = (A + BK) m_t and
        S_{t+1} = A S A' + BK S K'B'                     (the code: cross terms missing)
        S_{t+1} = (A + BK) S (A + BK)' [+ W]             (exact; W with noise),
    cost_t = m'Qm + tr(S Q) + (Km)'R(Km) + tr(K S K' R).  ``horizon`` may be traced.
    In U's basis A = diag(s): D S D, D S k b' and b k'S k b' are all O(d^2 m).
    """
    s, b, Qe, R = sys.s, sys.B_e, sys.Q_e, sys.R
    k = K @ sys.U  # (m, d): the gain in the eigenbasis
    d = s.shape[0]
    S0 = sys.s0_std**2 * jnp.eye(d, dtype=s.dtype)
    w = sys.noise_std**2

    def body(_, carry):
        mu, S, J = carry
        kmu = k @ mu  # (m,)
        P = S @ k.T  # (d, m)
        kSk = k @ P  # (m, m)
        J = J + mu @ (Qe @ mu) + jnp.sum(S * Qe) + kmu @ (R @ kmu) + jnp.sum(kSk * R)
        mu = s * mu + b @ kmu
        S_next = s[:, None] * S * s[None, :] + b @ kSk @ b.T
        if cross_terms:
            DPb = (s[:, None] * P) @ b.T
            S_next = S_next + DPb + DPb.T
        if noise:
            S_next = S_next + w * jnp.eye(d, dtype=s.dtype)
        return mu, S_next, J

    _, _, J = lax.fori_loop(0, horizon, body, (sys.m0_e, S0, jnp.zeros((), s.dtype)))
    return J


# J(K) compiled once per (shapes, formula); the horizon is traced
policy_cost_jit = jax.jit(policy_cost, static_argnums=(3, 4))


def spectral_radius(M: jax.Array) -> jax.Array:
    return jnp.max(jnp.abs(jnp.linalg.eigvals(M)))


# ---------------------------------------------------------------------------------------
# Rollouts: n trajectories at once; ``horizon`` may be traced (one compile for every H).


def initial_states(sys: LQRSystem, key: jax.Array, n: int) -> jax.Array:
    """x_1 ~ N(m0, s0_std^2 I), one row per trajectory."""
    return sys.m0 + sys.s0_std * rng.normal(key, (n, sys.dim), sys.A.dtype)


def process_noise(sys: LQRSystem, key: jax.Array, t, n: int) -> jax.Array:
    """xi_t for step t of n trajectories: a pure function of (key, t)."""
    return sys.noise_std * rng.normal(jax.random.fold_in(key, t), (n, sys.dim), sys.A.dtype)


def transition(sys: LQRSystem, x: jax.Array, a: jax.Array, xi: jax.Array) -> jax.Array:
    """x_{t+1} = A x_t + B a_t + xi_t for rows x (n, d), a (n, m)."""
    return x @ sys.A.T + a @ sys.B.T + xi


def stage_cost(sys: LQRSystem, x: jax.Array, a: jax.Array) -> jax.Array:
    """c(x, a) = x'Qx + a'Ra for each row."""
    return jnp.sum((x @ sys.Q) * x, axis=-1) + jnp.sum((a @ sys.R) * a, axis=-1)


def system_from_arrays(arrays: dict) -> LQRSystem:
    """The system of plain arrays (A, B, Q, R, K0, m0, noise_std, s0_std), with A's
    eigenbasis recomputed (A is symmetric)."""
    f = jnp.float64
    A, B, Q = (jnp.asarray(arrays[k], f) for k in ("A", "B", "Q"))
    m0 = jnp.asarray(arrays["m0"], f)
    s, U = jnp.linalg.eigh(A)
    s, U = s[::-1], U[:, ::-1]
    return LQRSystem(A=A, B=B, Q=Q, R=jnp.asarray(arrays["R"], f),
                     noise_std=jnp.asarray(arrays["noise_std"], f), m0=m0,
                     s0_std=jnp.asarray(arrays["s0_std"], f), K0=jnp.asarray(arrays["K0"], f),
                     U=U, s=s, B_e=U.T @ B, Q_e=U.T @ Q @ U, m0_e=U.T @ m0)


class LQRProblem(Episodic):
    """LQG as an episodic problem; its instance is an :class:`LQRSystem`.  The policy
    input is the state itself, and reward = -cost.  Its evaluation is the exact expected
    cost J(K) of a stationary gain (:func:`policy_cost`, with the protocol's covariance
    recursion and process-noise term), which the samples-to-threshold runner compares
    with J* (``train.threshold_loop``)."""

    name = "lqr"

    def __init__(self, policy_cost: str = "exact", cost_noise: str = "included"):
        self.cross = policy_cost == "exact"  # Q23: the covariance recursion's cross terms
        self.noise_in_cost = cost_noise == "included"  # J(K) and J* count the process noise

    @classmethod
    def of(cls, protocol) -> LQRProblem:
        """The problem as an LQR protocol evaluates it."""
        return cls(protocol.policy_cost, protocol.cost_noise)

    def exact_cost(self, sys: LQRSystem, K, horizon):
        """J(K) over ``horizon`` steps, exactly (no samples)."""
        return policy_cost(sys, K, horizon, self.cross, self.noise_in_cost)

    def optimal_costs(self, sys: LQRSystem, h_max: int):
        """J* for H = 1 .. h_max (the Riccati recursion), the target J(K) is held to."""
        return optimal_costs(sys, h_max, self.noise_in_cost)

    def reset(self, sys: LQRSystem, key, n: int):
        return initial_states(sys, key, n)

    def noise(self, sys: LQRSystem, key, t, n: int):
        return process_noise(sys, key, t, n)

    def step(self, sys: LQRSystem, x, a, xi):
        return transition(sys, x, a, xi), -stage_cost(sys, x, a)

    def initial_gain(self, sys: LQRSystem):
        return sys.K0


LQR = LQRProblem()
