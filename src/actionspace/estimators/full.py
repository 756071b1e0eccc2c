"""Full-information estimators: the learner sees x and y (supervised learning)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from ..config import ConfigError, _nonnegative, _positive
from .base import Stateless
from .linalg import solve_gram


@dataclass(frozen=True)
class SGDParams:
    """Supervised minibatch SGD on the mean loss (paper section III-B)."""

    lr: float = 0.1
    batch_size: int = 64
    momentum: float = 0.0  # heavy ball v <- momentum v + g (PyTorch's SGD; MNIST uses 0.5)
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr",)

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _nonnegative(f"{m}.momentum", self.momentum)
        if self.momentum >= 1:
            raise ConfigError(f"{m}.momentum", self.momentum, "must be in [0, 1)")


@dataclass(frozen=True)
class NewtonParams:
    """Newton's method on a minibatch: w -= (H + ridge I)^-1 g, full step (PROTOCOL 2.4)."""

    batch_size: int = 64
    ridge: float = 1e-8
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("ridge",)

    def validate(self, m: str) -> None:
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _positive(f"{m}.ridge", self.ridge)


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
