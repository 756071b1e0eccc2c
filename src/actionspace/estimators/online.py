"""The appendix's online learners (PROTOCOL 3), one per information level: one round's
update each, with its theorem's step sizes and regret bound.

Loss l_t(w) = (w'x_t - y_t)^2 on a bounded stream (||w|| <= W, ||x|| <= X, |w'x - y| <=
C, Lipschitz constant L); ``p`` is the stream's bounds (``problems.regret.StreamParams``).
``update(w, x, y, draw, t, mu, delta) -> (w before projection, loss of the played point,
loss of the centre)``; ``draw`` is the round's randomness of the learner's kind (a unit
vector, a sign, or nothing); ``t`` counts rounds from 0.  :func:`step` is one round
with the projection onto the ball.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class OnlineLearner(NamedTuple):
    name: str
    level: str  # the information it sees: "full", "parameter" or "action"
    draw: str  # its randomness per round: "none", "sphere" (u in R^d) or "sign" (e = +-1)
    update: Callable
    schedule: Callable  # (p, d, T) -> (mu, delta) for horizon T
    bound: Callable  # (p, d, T) -> the theorem's regret bound at T
    exponents: dict  # regret ~ T^a, regret at fixed T ~ d^b, rounds to eps ~ d^c


def _ogd(w, x, y, draw, t, mu, delta):
    # alg:Linear_ogd: w - mu_t (w'x - y) x, mu_t = mu / sqrt(t) (regret eq:ogd)
    r = w @ x - y
    return w - mu / jnp.sqrt(t + 1.0) * r * x, r**2, r**2


def _bgd(w, x, y, draw, t, mu, delta):
    # alg:random_search (Flaxman et al.): play w + delta u; w - mu (d l / delta) u
    # (regret eq:random_para)
    r = w @ x - y
    played = (r + delta * (draw @ x)) ** 2
    return w - mu * (w.shape[-1] * played / delta) * draw, played, r**2


def _rsas(w, x, y, draw, t, mu, delta):
    # alg:random_search_action: play w'x + delta e; w - mu (l e / delta) x
    # (regret eq:random_action)
    r = w @ x - y
    played = (r + delta * draw) ** 2
    return w - mu * (played * draw / delta) * x, played, r**2


def _bgd_schedule(p, d, T):
    delta = T ** -0.25 * math.sqrt(p.radius * d * (p.C**2 + p.feature_norm**2) / (2 * p.L))
    return p.radius * delta / (d * (p.C**2 + p.feature_norm**2) * math.sqrt(T)), delta


def _rsas_schedule(p, d, T):
    delta = T ** -0.25 * math.sqrt(p.radius * (p.C**2 + 1) * p.feature_norm / (2 * p.C))
    return p.radius * delta / ((p.C**2 + 1) * p.feature_norm * math.sqrt(T)), delta


# registered in ``methods.METHODS`` (the ``online`` world)
ONLINE_LEARNERS: tuple[OnlineLearner, ...] = (
        # regret <= W C X sqrt(T); mu_1 = W / (C X), no exploration
        OnlineLearner("ogd", "full", "none", _ogd,
                      lambda p, d, T: (p.radius / (p.C * p.feature_norm), 0.0),
                      lambda p, d, T: p.radius * p.C * p.feature_norm * math.sqrt(T),
                      {"T": 0.5, "d": 0.0, "rounds": 0.0}),
        # regret <= sqrt(W d (C^2 + X^2) L) T^(3/4): O(d^2 / eps^4) rounds to eps
        OnlineLearner("bgd", "parameter", "sphere", _bgd, _bgd_schedule,
                      lambda p, d, T: math.sqrt(p.radius * d * (p.C**2 + p.feature_norm**2)
                                                * p.L) * T**0.75,
                      {"T": 0.75, "d": 0.5, "rounds": 2.0}),
        # regret <= sqrt(W (C^2 + 1) X C) T^(3/4), with no d: O(1 / eps^4) rounds
        OnlineLearner("rsas", "action", "sign", _rsas, _rsas_schedule,
                      lambda p, d, T: math.sqrt(p.radius * (p.C**2 + 1) * p.feature_norm
                                                * p.C) * T**0.75,
                      {"T": 0.75, "d": 0.0, "rounds": 0.0}),
)


def project(w: jax.Array, radius: float) -> jax.Array:
    """Euclidean projection onto the ball of the given radius."""
    n = jnp.linalg.norm(w)
    return jnp.where(n > radius, w * (radius / jnp.maximum(n, 1e-300)), w)


def step(learner: OnlineLearner, w, x, y, draw, t, mu, delta, radius: float):
    """One round of one learner, projected onto the ball of ``radius``: (new w, loss of
    the played point, loss of the centre)."""
    w2, played, centre = learner.update(w, x, y, draw, t, mu, delta)
    return project(w2, radius), played, centre
