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

The learners' updates are ``estimators/online.py`` (the registry's ``online`` world), the
stream they play is ``problems/regret.py`` and the one pass over it for every learner and
horizon is the runner's third stop rule, ``train.regret_loop``.  What stays here is the
theory: each learner's schedule and bound for a horizon T, and the comparator, the best
fixed w in the ball on the realised stream, computed exactly from S = sum x x',
b = sum y x, c = sum y^2 (an eigendecomposition and a monotone secular equation).
"""

from __future__ import annotations

import numpy as np

from ..estimators.online import step as online_step
from ..methods import online_learners
from ..problems.regret import StreamParams

ONLINE_LEARNERS = online_learners()  # the registry's ``online`` world
LEARNERS = tuple(ONLINE_LEARNERS)
# the theorems' exponents: regret ~ T^a; regret at fixed T ~ d^b; rounds to reach an
# average regret eps ~ d^c (PROTOCOL 3: O(d^2 / eps^4) for BGD, O(1 / eps^4) for RSAS)
THEORY = {m: learner.exponents for m, learner in ONLINE_LEARNERS.items()}


def _learner(name: str):
    if name not in ONLINE_LEARNERS:
        raise ValueError(f"unknown learner {name!r}; allowed: {', '.join(LEARNERS)}")
    return ONLINE_LEARNERS[name]


def schedule(learner: str, p: StreamParams, d: int, T: int) -> tuple[float, float]:
    """(mu, delta) of the theorem for horizon T (OGD: mu_1 = W / (C X); delta 0)."""
    return _learner(learner).schedule(p, d, T)


def bound(learner: str, p: StreamParams, d: int, T: int) -> float:
    """The theorem's regret bound at T."""
    return _learner(learner).bound(p, d, T)


def step(learner: str, w, x, y, draw, t, mu, delta, radius: float):
    """One round of the learner named ``learner`` (``estimators/online.step``)."""
    return online_step(_learner(learner), w, x, y, draw, t, mu, delta, radius)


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
