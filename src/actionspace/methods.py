"""Method registry: name -> estimator + optax optimizer + hyperparameter class.

To add a method: write an estimator (``estimators/``), then register a
:class:`MethodSpec` here with a ``build(problem, hp, protocol)`` that returns the
estimator and its optax optimizer.  Its defaults go in the presets.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import optax

from .config import (
    ARSParams,
    ConfigError,
    NaturalReinforceParams,
    NewtonParams,
    ReinforceParams,
    SGDParams,
)
from .estimators import ARS, SGD, CategoricalReinforce, NaturalReinforce, Newton, Reinforce


@dataclass(frozen=True)
class MethodSpec:
    name: str
    level: str  # the oracle it gets: "full", "action" or "parameter"
    params_cls: type
    preset_key: str  # the preset table its hyperparameters come from
    build: Callable[[Any, Any, Any], tuple[Any, optax.GradientTransformation]]
    summary: str


def _sgd(problem, hp: SGDParams, protocol):
    # heavy ball v <- momentum v + g, theta <- theta - lr v (PyTorch's SGD, PROTOCOL 1.3)
    return SGD(hp), optax.sgd(hp.lr, momentum=hp.momentum or None)


def _newton(problem, hp: NewtonParams, protocol):
    return Newton(hp, protocol.loss_scale), optax.sgd(1.0)  # full step (PROTOCOL 2.4)


def _reinforce(problem, hp: ReinforceParams, protocol):
    adam = optax.adam(hp.lr, b1=0.9, b2=0.999, eps=1e-8)  # PROTOCOL 0.4
    if problem.discrete_actions:
        return CategoricalReinforce(hp, protocol.reinforce_baseline), adam
    return Reinforce(hp, protocol), adam


def _natural(problem, hp: NaturalReinforceParams, protocol):
    if protocol.natural_step == "kl":
        # eta_t = sqrt(kappa_t), kappa_t = lr / sqrt(t), t = 1, 2, ... (PROTOCOL 2.6)
        def rate(count):
            return jnp.sqrt(hp.lr / jnp.sqrt(count + 1.0))
    else:
        def rate(count):  # the paper's text: an O(1/sqrt(T)) learning rate
            return hp.lr / jnp.sqrt(count + 1.0)
    return NaturalReinforce(hp, protocol), optax.sgd(rate)


def _ars(use_filter: bool, top: bool):
    def build(problem, hp: ARSParams, protocol):
        est = ARS(hp, problem, use_filter=use_filter, top=top,
                  ties=getattr(protocol, "ars_ties", "index"))
        return est, optax.sgd(hp.step_size)

    return build


METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in [
        MethodSpec("sgd", "full", SGDParams, "sgd", _sgd,
                   "supervised minibatch SGD on the mean loss"),
        MethodSpec("newton", "full", NewtonParams, "newton", _newton,
                   "supervised Newton steps on a minibatch (ridge-regularised)"),
        MethodSpec("reinforce", "action", ReinforceParams, "reinforce", _reinforce,
                   "REINFORCE in action space (Gaussian or softmax policy), Adam"),
        MethodSpec("natural_reinforce", "action", NaturalReinforceParams, "natural_reinforce",
                   _natural, "natural REINFORCE (Fisher solve, decaying step)"),
        MethodSpec("ars_v1", "parameter", ARSParams, "ars", _ars(False, False),
                   "ARS V1: all directions, reward-std scaling, no filter"),
        MethodSpec("ars_v1t", "parameter", ARSParams, "ars", _ars(False, True),
                   "ARS V1-t: top-b directions, no filter"),
        MethodSpec("ars_v2", "parameter", ARSParams, "ars", _ars(True, False),
                   "ARS V2: all directions, running input filter"),
        MethodSpec("ars_v2t", "parameter", ARSParams, "ars", _ars(True, True),
                   "ARS V2-t: top-b directions, running input filter"),
    ]
}


def get_method(name: str) -> MethodSpec:
    if name not in METHODS:
        raise ConfigError("method", name, "unknown method; allowed: " + ", ".join(METHODS))
    return METHODS[name]
