"""Method registry: name -> estimator + hyperparameter class, for both kinds of problem.

Bandit problems (linear regression, MNIST; ``problems/base.py``): to add a method,
write an estimator (``estimators/``), then register a :class:`MethodSpec` in
:data:`METHODS` with a ``build(problem, hp, protocol)`` that returns the estimator and
its optax optimizer.

Episodic problems (LQR, any gymnasium environment; ``problems/episodic.py``): register
an :class:`EpisodicSpec` in :data:`EPISODIC_METHODS` whose ``build(hp, protocol,
policy)`` returns an estimator of ``estimators/episodic.py``'s shape.  Its defaults go
in the presets (the LQR preset's ``[methods.*]`` tables).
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
    ExActParams,
    LQRReinforceParams,
    NaturalReinforceParams,
    NewtonParams,
    ReinforceParams,
    SGDParams,
)
from .estimators import ARS, SGD, CategoricalReinforce, NaturalReinforce, Newton, Reinforce
from .estimators.parameter import BanditPolicy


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
    return Reinforce(hp, protocol.reinforce_score, protocol.reinforce_baseline), adam


def _natural(problem, hp: NaturalReinforceParams, protocol):
    if protocol.natural_step == "kl":
        # eta_t = sqrt(kappa_t), kappa_t = lr / sqrt(t), t = 1, 2, ... (PROTOCOL 2.6)
        def rate(count):
            return jnp.sqrt(hp.lr / jnp.sqrt(count + 1.0))
    else:
        def rate(count):  # the paper's text: an O(1/sqrt(T)) learning rate
            return hp.lr / jnp.sqrt(count + 1.0)
    return NaturalReinforce(hp, protocol.reinforce_score, protocol.reinforce_baseline,
                            protocol.natural_fisher, protocol.natural_step), optax.sgd(rate)


def _ars(use_filter: bool, top: bool):
    def build(problem, hp: ARSParams, protocol):
        est = ARS(hp, BanditPolicy(problem), top=top, use_filter=use_filter,
                  ties=getattr(protocol, "ars_ties", "index"))
        return est, None  # ARS takes its own step (estimators/parameter.py)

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


@dataclass(frozen=True)
class EpisodicSpec:
    name: str
    params_cls: type
    preset_key: str  # the preset table its hyperparameters come from
    build: Callable[[Any, Any, Any], Any]  # (hp, protocol, LinearPolicy) -> estimator
    summary: str
    compiled: bool = True  # runs in the compiled LQR loop (False: needs visited states)

    @property
    def level(self) -> str:
        """Where it explores: "parameter" (ARS perturbs the gain) or "action"."""
        return "parameter" if self.preset_key == "ars" else "action"


def _ep_ars(top: bool, one_point: bool, use_filter: bool = False):
    def build(hp, protocol, policy):
        from .estimators.episodic import PerRowPolicy

        return ARS(hp, PerRowPolicy(policy), top=top, one_point=one_point,
                   use_filter=use_filter)

    return build


def _ep_reinforce(hp, protocol, policy):
    from .estimators.episodic import Reinforce as EpisodicReinforce

    return EpisodicReinforce(hp, policy, protocol.reinforce_score, protocol.reinforce_return,
                             protocol.reinforce_baseline, protocol.reinforce_average)


def _ep_exact(one_point: bool, coordinate: bool = False, zero_baseline: bool = False):
    def build(hp, protocol, policy):
        from .estimators.episodic import ExAct, ExActCoordinate

        if coordinate:
            return ExActCoordinate(hp, one_point, policy, zero_baseline)
        return ExAct(hp, one_point, policy, protocol.exact_replay, protocol.exact_noise)

    return build


EPISODIC_METHODS: dict[str, EpisodicSpec] = {
    m.name: m
    for m in [
        EpisodicSpec("ars_v1", ARSParams, "ars", _ep_ars(False, False),
                     "ARS V1 on the gain: all N directions, two-point, no filter"),
        EpisodicSpec("ars_v1t", ARSParams, "ars", _ep_ars(True, False),
                     "ARS V1-t on the gain: top-b directions, two-point (the paper's)"),
        EpisodicSpec("ars_v1t_onepoint", ARSParams, "ars", _ep_ars(True, True),
                     "ARS V1-t, one-point: K + nu delta against one rollout of K"),
        EpisodicSpec("ars_v2", ARSParams, "ars", _ep_ars(False, False, True),
                     "ARS V2: all directions, running state filter (gymnasium only)",
                     compiled=False),
        EpisodicSpec("ars_v2t", ARSParams, "ars", _ep_ars(True, False, True),
                     "ARS V2-t: top-b directions, running state filter (gymnasium only)",
                     compiled=False),
        EpisodicSpec("reinforce", LQRReinforceParams, "reinforce", _ep_reinforce,
                     "Gaussian REINFORCE with Adam (the paper's)"),
        EpisodicSpec("exact", ExActParams, "exact", _ep_exact(False),
                     "ExAct: action-sequence search chained through the visited states, "
                     "two-point"),
        EpisodicSpec("exact_onepoint", ExActParams, "exact", _ep_exact(True),
                     "ExAct, one-point: a + nu delta against the base rollout"),
        EpisodicSpec("exact_coord", ExActParams, "exact", _ep_exact(False, True),
                     "ExAct perturbing one random time step, closed loop (the follow-up's "
                     "MuJoCo variant), two-point"),
        EpisodicSpec("exact_coord_onepoint", ExActParams, "exact", _ep_exact(True, True),
                     "the one-step ExAct, one-point: r+ against the base rollout's return "
                     "(NH + H samples an update)"),
        EpisodicSpec("exact_coord_zero", ExActParams, "exact", _ep_exact(True, True, True),
                     "the one-step ExAct, one-point against 0: r+ delta phi' / sigma_R over "
                     "{r+, 0}, no baseline (the follow-up's MuJoCo worker's estimate)"),
    ]
}


def build_episodic(name: str, hp, protocol, policy=None, compiled: bool = True):
    """The episodic estimator ``name`` (``compiled``: for the compiled LQR loop)."""
    from .estimators.episodic import LinearPolicy

    allowed = [m for m, s in EPISODIC_METHODS.items() if s.compiled or not compiled]
    if name not in allowed:
        raise ConfigError("methods", name, "unknown method here; allowed: " + ", ".join(allowed))
    return EPISODIC_METHODS[name].build(hp, protocol, policy or LinearPolicy())


def resolve_episodic(preset: str, experiment: str, protocol_cls: type, protocol: str,
                     methods, registry: dict, sets, run_keys: tuple[str, ...]):
    """An episodic experiment's preset, methods and protocol, with ``--set`` overrides.

    ``methods``: a list or comma string (None: the preset's [experiment] methods);
    each method's hyperparameters are its preset table ([methods.ars] for every ARS
    variant), then a table of its own name (a tuned preset), then ``--set``.
    Returns (the preset, hyperparameters by method, protocol, the ``run.*`` overrides)."""
    import dataclasses

    from .config import load_run_preset, parse_sets, replace_fields, require_protocol

    if protocol not in ("faithful", "corrected"):
        raise ConfigError("protocol", protocol, "allowed: faithful, corrected")
    p = load_run_preset(preset, experiment, protocol_cls)
    proto = replace_fields(protocol_cls(), require_protocol(p, protocol, preset), "protocol")

    if methods is None:
        methods = list(p.get("experiment", {}).get("methods", ["ars_v1t", "reinforce", "exact"]))
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    if not methods:
        raise ConfigError("methods", "", "name at least one method; allowed: "
                          + ", ".join(registry))
    if len(set(methods)) != len(methods):
        raise ConfigError("methods", ",".join(methods), "each method at most once")
    hps: dict[str, Any] = {}
    for m in methods:
        if m not in registry:
            raise ConfigError("methods", m, f"unknown method for {experiment}; allowed: "
                              + ", ".join(registry))
        spec = registry[m]
        values = dict(p.get("methods", {}).get(spec.preset_key, {}))
        values.update(p.get("methods", {}).get(m, {}) if m != spec.preset_key else {})
        hps[m] = replace_fields(spec.params_cls(), values, m)
    run: dict[str, Any] = {}
    for section, key, value in parse_sets(list(sets)):
        if section == "protocol":
            proto = replace_fields(proto, {key: value}, "protocol")
        elif section in hps:
            hps[section] = replace_fields(hps[section], {key: value}, section)
        elif section == "run":
            if key not in run_keys:
                raise ConfigError(f"--set run.{key}", value,
                                  "allowed: " + ", ".join(sorted(run_keys)))
            run[key] = value
        else:
            raise ConfigError(f"--set {section}.{key}", value,
                              "unknown section; allowed: protocol, run, " + ", ".join(methods))
    for m, hp in hps.items():  # ARS V1 and V2 use every direction
        if m in ("ars_v1", "ars_v2"):
            hps[m] = dataclasses.replace(hp, num_top_directions=hp.num_directions)
    return p, hps, proto, run
