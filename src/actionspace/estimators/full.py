"""Full-information estimators: the learner sees x and y (supervised learning)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..config import NewtonParams, SGDParams
from .base import Stateless
from .linalg import solve_gram


class SGD(Stateless):
    """Minibatch gradient of the mean loss: g = grad (1/n) sum_i loss(f(w, x_i), y_i).

    The model runs in training mode (dropout, if it has any, keyed off the update key).
    """

    level = "full"

    def __init__(self, hp: SGDParams):
        self.hp = hp

    def estimate(self, key, params, state, oracle):
        ex = oracle.examples(key, self.hp.batch_size)
        k_model = jax.random.fold_in(key, 1)

        def mean_loss(w):
            return jnp.mean(oracle.loss(oracle.train_apply(w, ex.x, k_model), ex.y))

        # sec:linreg-details, sec:mnist-details: g = grad of the minibatch's mean loss
        return jax.grad(mean_loss)(params), state, ex.samples


class Newton(Stateless):
    """Newton step on a minibatch of the (quadratic) loss (PROTOCOL 2.4, Q16).

    Direction (H + ridge I)^-1 g with H = 2 s X'X / n the batch Hessian of the mean loss
    s (w'x - y)^2 and g its gradient; with the optimizer's unit step this is the
    code's full step w <- w - M^-1 g.  Linear models only (the Hessian is exact).
    """

    level = "full"

    def __init__(self, hp: NewtonParams, loss_scale: float):
        self.hp = hp
        self.scale = loss_scale

    def estimate(self, key, params, state, oracle):
        ex = oracle.examples(key, self.hp.batch_size)
        n = ex.x.shape[0]
        a = 2.0 * self.scale / n
        resid = ex.x @ params - ex.y  # g = a X'resid,  H = a X'X
        # sec:linreg-details (Newton descent, batch 64): (H + ridge I)^-1 g
        direction = solve_gram(ex.x, a * resid, a, self.hp.ridge)
        return direction, state, ex.samples
