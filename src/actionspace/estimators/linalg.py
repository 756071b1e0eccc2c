"""Small linear-algebra helpers shared by the second-order estimators."""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve


def solve_gram(x, coef, scale: float, ridge: float):
    """u solving (scale * X'X + ridge I) u = X' coef, exactly, in the cheaper basis.

    When the batch is smaller than the dimension the push-through identity
    (s X'X + r I)^-1 X' = X' (s X X' + r I)^-1 gives the same u from an n x n solve,
    which is also far better conditioned (the d x d Gram matrix is rank deficient).
    """
    n, p = x.shape
    if n < p:
        gram = scale * (x @ x.T) + ridge * jnp.eye(n, dtype=x.dtype)
        return x.T @ cho_solve(cho_factor(gram), coef)
    gram = scale * (x.T @ x) + ridge * jnp.eye(p, dtype=x.dtype)
    return cho_solve(cho_factor(gram), x.T @ coef)
