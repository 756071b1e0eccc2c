"""Action-space estimators: the learner sees x and the reward of its own action.

They use the policy's Jacobian d mu / d theta (here through ``jax.vjp`` of the model),
which is exactly the structure parameter-space search ignores.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from .. import rng
from ..config import _nonnegative, _positive
from .base import Stateless
from .linalg import solve_gram


@dataclass(frozen=True)
class ReinforceParams:
    """Gaussian REINFORCE with Adam (paper Table III, PROTOCOL 2.5)."""

    lr: float = 0.03
    batch_size: int = 512
    exploration_std: float = 0.5
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "exploration_std")

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _positive(f"{m}.exploration_std", self.exploration_std)


@dataclass(frozen=True)
class NaturalReinforceParams(ReinforceParams):
    """Natural REINFORCE: Fisher solve and a decaying step (paper Table IV, PROTOCOL 2.6)."""

    lr: float = 2.0
    damping: float = 1e-3
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "exploration_std", "damping")

    def validate(self, m: str) -> None:
        super().validate(m)
        _nonnegative(f"{m}.damping", self.damping)


def gaussian_policy_gradient(key, params, oracle, batch: int, beta: float, exact_score: bool,
                             baseline: str):
    """Monte-Carlo REINFORCE gradient (descent direction of -E[r]) and its feedback.

    a_i ~ N(mu_i, beta^2) with mu_i = f(theta, x_i); paper eq. J(w):
    grad E[r] = E[r (a - mu)/beta^2 d mu/d theta]  ("code" drops the 1/beta^2, Q14).
    """

    def act(k, x):
        mu = oracle.apply(params, x)
        return mu + beta * rng.normal(k, mu.shape, mu.dtype), mu

    fb = oracle.query(key, batch, act)
    r = fb.reward
    if baseline == "batch_mean":
        r = r - jnp.mean(r)
    coef = (fb.action - fb.aux) / (beta**2 if exact_score else 1.0)
    # sec:linreg-details, J(w): g = -(1/N) sum_i r_i (a_i - mu_i) / beta^2 d mu_i / d theta
    weights = -(r * coef) / batch  # g = J' weights, J = d mu / d theta
    _, vjp = jax.vjp(lambda p: oracle.apply(p, fb.x), params)
    (g,) = vjp(weights)
    return g, weights, fb


class Reinforce(Stateless):
    """Gaussian REINFORCE (PROTOCOL 2.5); pair it with Adam.  ``score``: "exact" (the
    1/beta^2 of the score) or "code" (without it, Q14); ``baseline``: "none" or
    "batch_mean"."""

    level = "action"

    def __init__(self, hp: ReinforceParams, score: str = "exact", baseline: str = "none"):
        self.hp, self.score, self.baseline = hp, score, baseline

    def estimate(self, key, params, state, oracle):
        g, _, fb = gaussian_policy_gradient(
            key, params, oracle, self.hp.batch_size, self.hp.exploration_std,
            self.score == "exact", self.baseline)
        return g, state, fb.samples


class CategoricalReinforce(Stateless):
    """REINFORCE with a softmax policy over discrete actions (PROTOCOL 1.4).

    a_i ~ Categorical(softmax f(theta, x_i)) in training mode; the direction is the
    gradient of (1/B) sum_i -r_i log pi(a_i | x_i) (paper eq. J(theta), ascent on
    (1/N) sum r log P).  One forward pass: the vjp of the log-probabilities is taken
    while acting, so the sampled actions and the gradient see the same dropout mask.
    """

    level = "action"

    def __init__(self, hp: ReinforceParams, baseline: str):
        self.hp, self.baseline = hp, baseline

    def estimate(self, key, params, state, oracle):
        def act(k, x):
            k_model, k_act = jax.random.split(k)
            logp, vjp = jax.vjp(lambda p: jax.nn.log_softmax(oracle.train_apply(p, x, k_model)),
                                params)
            return jax.random.categorical(k_act, logp, axis=-1), (logp, vjp)

        fb = oracle.query(key, self.hp.batch_size, act)
        logp, vjp = fb.aux
        r = fb.reward
        if self.baseline == "batch_mean":
            r = r - jnp.mean(r)
        # sec:mnist-details: descent on -(1/N) sum_i r_i log pi(a_i | x_i)
        onehot = jax.nn.one_hot(fb.action, logp.shape[-1], dtype=logp.dtype)
        (g,) = vjp(onehot * (-r / self.hp.batch_size)[:, None])
        return g, state, fb.samples


class NaturalReinforce(Stateless):
    """Natural REINFORCE: u = F^-1 g with the Gaussian policy's Fisher (PROTOCOL 2.6, Q15).

    F = X'X/(n beta^2) + damping I ("exact"; "code" drops 1/beta^2), i.e. whitening of
    the input features.  ``step="kl"`` (code) returns u / sqrt(g'u), so the
    optimizer's rate sqrt(lr/sqrt(t)) gives the code's step sqrt(kappa_t/(g'u)) u
    with kappa_t = lr/sqrt(t); ``"sgd"`` (paper's text) returns u for the rate lr/sqrt(t).
    ``score`` and ``baseline`` as :class:`Reinforce`; ``fisher``: "exact" or "code".
    """

    level = "action"

    def __init__(self, hp: NaturalReinforceParams, score: str = "exact",
                 baseline: str = "none", fisher: str = "exact", step: str = "kl"):
        self.hp, self.score, self.baseline = hp, score, baseline
        self.fisher, self.step = fisher, step

    def estimate(self, key, params, state, oracle):
        hp, beta = self.hp, self.hp.exploration_std
        g, weights, fb = gaussian_policy_gradient(
            key, params, oracle, hp.batch_size, beta, self.score == "exact", self.baseline)
        n = fb.x.shape[0]
        fisher_scale = 1.0 / (n * (beta**2 if self.fisher == "exact" else 1.0))
        # sec:linreg-details (natural REINFORCE): F u = g with g = X' weights (linear
        # model: the Jacobian is X), solved exactly
        u = solve_gram(fb.x, weights, fisher_scale, hp.damping)
        if self.step == "kl":
            u = u / jnp.sqrt(g @ u)
        return u, state, fb.samples
