"""The method registry: every method once, with the worlds it runs in.

A :class:`Method` names the oracle it sees (its information level), the preset table
of its hyperparameters, and one :class:`Build` per world:

* ``bandit`` (linear regression, MNIST; ``problems/base.py``): ``build(problem, hp,
  protocol)`` returns the estimator and its optax optimizer (None for an estimator that
  takes its own step, ARS);
* ``episodic`` (LQR's compiled loop and any gymnasium environment;
  ``problems/episodic.py``): ``build(hp, protocol, policy)`` returns an estimator of
  ``estimators/episodic.py``'s shape (``compiled=False``: gymnasium only);
* ``online`` (the appendix's regret stream): an ``OnlineLearner``.

To add a method: write its estimator (``estimators/``), add one :class:`Method` to
:data:`METHODS`, and its defaults to the presets' ``[methods.PRESET_KEY]`` tables.  A
method of your own, outside the package, is one file that calls :func:`register`
(``examples/hill_climb.py``; on the command line ``--plugin FILE.py``).
:func:`get_method` / :func:`methods_in` give one world's view of the registry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import optax

from . import rng
from .config import ConfigError, parse_sets, replace_fields
from .estimators import ARS, SGD, CategoricalReinforce, NaturalReinforce, Newton, Reinforce
from .estimators.action import NaturalReinforceParams, ReinforceParams
from .estimators.episodic import (
    ExAct,
    ExActCoordinate,
    ExActParams,
    LQRReinforceParams,
)
from .estimators.episodic import Reinforce as EpisodicReinforce
from .estimators.full import NewtonParams, SGDParams
from .estimators.online import ONLINE_LEARNERS, OnlineLearner
from .estimators.parameter import ARSParams, BanditPolicy
from .estimators.policies import LinearPolicy, PerRowPolicy
from .plugins import source_digest
from .problems.mnist import MNIST


@dataclass(frozen=True)
class Build:
    """How a method is made in one world: its hyperparameter class and its builder."""

    params_cls: type
    build: Callable
    compiled: bool = True  # episodic: runs in the compiled LQR loop (False: gymnasium only)


@dataclass(frozen=True)
class Method:
    """One method, once: the oracle it sees, and how it is built in each world it runs in.

    Worlds: ``bandit`` (linear regression, MNIST: ``build(problem, hp, protocol) ->
    (estimator, optax optimizer or None)``), ``episodic`` (LQR's compiled loop and any
    gymnasium environment: ``build(hp, protocol, policy) -> estimator``) and ``online``
    (the appendix's regret stream: an :class:`~actionspace.estimators.online.OnlineLearner`).
    """

    name: str
    level: str  # the oracle it gets: "full", "action", "replay" or "parameter"
    preset_key: str  # the preset table its hyperparameters come from
    summary: str
    bandit: Build | None = None
    episodic: Build | None = None
    online: OnlineLearner | None = None

    @property
    def space(self) -> str:
        """Where it explores: "parameter", "action", or "none" (full information)."""
        return space_of(self.level)

    @property
    def worlds(self) -> tuple[str, ...]:
        return tuple(w for w in WORLDS if getattr(self, w) is not None)

    def runs_on(self) -> str:
        """Where it runs, in words (``actionspace methods``)."""

        where = []
        if self.bandit:
            where.append("linreg" if self.name in MNIST.unsupported else "linreg, mnist")
        if self.episodic:
            where.append("lqr, gym" if self.episodic.compiled else "gym")
        if self.online:
            where.append("regret")
        return ", ".join(where)


@dataclass(frozen=True)
class MethodSpec:
    """A method as one world builds it (:func:`get_method`, :func:`methods_in`)."""

    name: str
    level: str
    preset_key: str
    params_cls: type
    build: Callable
    summary: str
    compiled: bool = True


def space_of(level: str) -> str:
    """Where a method of this oracle level explores: a parameter-level method in
    parameter space, an action- or replay-level one in action space, a full-information
    one nowhere ("none")."""
    return {"full": "none", "parameter": "parameter"}.get(level, "action")


WORLDS = ("bandit", "episodic", "online")


# what a bandit method reads of a protocol, where the problem's protocol does not say (a
# problem of yours): the paper's text, the mathematically exact forms
BANDIT_DEFAULTS = {"loss_scale": 1.0, "reinforce_score": "exact", "reinforce_baseline": "none",
                   "natural_fisher": "exact", "natural_step": "sgd", "ars_ties": "index"}


def _read(protocol, field: str):
    return getattr(protocol, field, BANDIT_DEFAULTS[field])


def _sgd(problem, hp: SGDParams, protocol):
    # heavy ball v <- momentum v + g, theta <- theta - lr v (PyTorch's SGD, PROTOCOL 1.3)
    return SGD(hp), optax.sgd(hp.lr, momentum=hp.momentum or None)


def _newton(problem, hp: NewtonParams, protocol):
    return Newton(hp, _read(protocol, "loss_scale")), optax.sgd(1.0)  # full step (PROTOCOL 2.4)


def _reinforce(problem, hp: ReinforceParams, protocol):
    adam = optax.adam(hp.lr, b1=0.9, b2=0.999, eps=1e-8)  # PROTOCOL 0.4
    if problem.discrete_actions:
        return CategoricalReinforce(hp, _read(protocol, "reinforce_baseline")), adam
    return Reinforce(hp, _read(protocol, "reinforce_score"),
                     _read(protocol, "reinforce_baseline")), adam


def _natural(problem, hp: NaturalReinforceParams, protocol):
    step = _read(protocol, "natural_step")
    if step == "kl":
        # eta_t = sqrt(kappa_t), kappa_t = lr / sqrt(t), t = 1, 2, ... (PROTOCOL 2.6)
        def rate(count):
            return jnp.sqrt(hp.lr / jnp.sqrt(count + 1.0))
    else:
        def rate(count):  # the paper's text: an O(1/sqrt(T)) learning rate
            return hp.lr / jnp.sqrt(count + 1.0)
    return NaturalReinforce(hp, _read(protocol, "reinforce_score"),
                            _read(protocol, "reinforce_baseline"),
                            _read(protocol, "natural_fisher"), step), optax.sgd(rate)


def _ars(use_filter: bool, top: bool):
    def build(problem, hp: ARSParams, protocol):
        est = ARS(hp, BanditPolicy(problem), top=top, use_filter=use_filter,
                  ties=_read(protocol, "ars_ties"))
        return est, None  # ARS takes its own step (estimators/parameter.py)

    return build


def _ep_ars(top: bool, one_point: bool, use_filter: bool = False):
    def build(hp, protocol, policy):

        return ARS(hp, PerRowPolicy(policy), top=top, one_point=one_point,
                   use_filter=use_filter)

    return build


def _ep_reinforce(hp, protocol, policy):

    return EpisodicReinforce(hp, policy, protocol.reinforce_score, protocol.reinforce_return,
                             protocol.reinforce_baseline, protocol.reinforce_average)


def _ep_exact(one_point: bool, coordinate: bool = False, zero_baseline: bool = False):
    def build(hp, protocol, policy):

        if coordinate:
            return ExActCoordinate(hp, one_point, policy, zero_baseline)
        return ExAct(hp, one_point, policy, protocol.exact_replay, protocol.exact_noise)

    return build


def _ars_method(name: str, summary: str, top: bool, use_filter: bool) -> Method:
    # bandit: every ARS variant; episodic: the filter needs visited states (gymnasium)
    return Method(name, "parameter", "ars", summary,
                  bandit=Build(ARSParams, _ars(use_filter, top)),
                  episodic=Build(ARSParams, _ep_ars(top, False, use_filter),
                                 compiled=not use_filter))


def _exact_method(name: str, summary: str, *variant) -> Method:
    return Method(name, "replay", "exact", summary, episodic=Build(ExActParams,
                                                                   _ep_exact(*variant)))


_ONLINE = {learner.name: learner for learner in ONLINE_LEARNERS}

# the one registry: every method once, with each world it runs in
METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method("sgd", "full", "sgd", "supervised minibatch SGD on the mean loss",
               bandit=Build(SGDParams, _sgd)),
        Method("newton", "full", "newton",
               "supervised Newton steps on a minibatch (ridge-regularised)",
               bandit=Build(NewtonParams, _newton)),
        Method("ogd", "full", "ogd", "online gradient descent, the theorem's step sizes",
               online=_ONLINE["ogd"]),
        Method("reinforce", "action", "reinforce",
               "REINFORCE in action space with Adam: a Gaussian (fixed std) or softmax "
               "policy on a bandit, a Gaussian with a learned std on an episodic task",
               bandit=Build(ReinforceParams, _reinforce),
               episodic=Build(LQRReinforceParams, _ep_reinforce)),
        Method("natural_reinforce", "action", "natural_reinforce",
               "natural REINFORCE (Fisher solve, decaying step)",
               bandit=Build(NaturalReinforceParams, _natural)),
        Method("rsas", "action", "rsas",
               "random search in action space: play w'x + delta e, e = +-1, one loss",
               online=_ONLINE["rsas"]),
        _exact_method("exact", "ExAct: action-sequence search chained through the visited "
                      "states, two-point", False),
        _exact_method("exact_onepoint", "ExAct, one-point: a + nu delta against the base "
                      "rollout", True),
        _exact_method("exact_coord", "ExAct perturbing one random time step, closed loop "
                      "(the follow-up's MuJoCo variant), two-point", False, True),
        _exact_method("exact_coord_onepoint", "the one-step ExAct, one-point: r+ against the "
                      "base rollout's return (NH + H samples an update)", True, True),
        _exact_method("exact_coord_zero", "the one-step ExAct, one-point against 0: r+ delta "
                      "phi' / sigma_R over {r+, 0}, no baseline (the follow-up's MuJoCo "
                      "worker's estimate)", True, True, True),
        _ars_method("ars_v1", "ARS V1: all directions, reward-std scaling, no filter",
                    False, False),
        _ars_method("ars_v1t", "ARS V1-t: top-b directions, no filter (the paper's on LQR)",
                    True, False),
        Method("ars_v1t_onepoint", "parameter", "ars",
               "ARS V1-t, one-point: K + nu delta against one rollout of K",
               episodic=Build(ARSParams, _ep_ars(True, True))),
        _ars_method("ars_v2", "ARS V2: all directions, running input / state filter",
                    False, True),
        _ars_method("ars_v2t", "ARS V2-t: top-b directions, running input / state filter",
                    True, True),
        Method("bgd", "parameter", "bgd",
               "one-point bandit gradient descent (Flaxman et al.): play w + delta u",
               online=_ONLINE["bgd"]),
    ]
}


BUILTIN = frozenset(METHODS)  # the methods that ship with actionspace
LEVELS = ("full", "action", "replay", "parameter")


def _builder_file(m: Method) -> str | None:
    import inspect

    for b in (m.bandit, m.episodic):
        if b is not None:
            try:
                return inspect.getsourcefile(b.build)
            except TypeError:
                return None
    return None


def register(method: Method) -> Method:
    """Add a method of your own to :data:`METHODS`: the API, the CLI (with ``--plugin
    FILE.py``), tuning, the store and the plots then treat it as a built-in one.

    It needs a new name (lower-case letters, digits, ``_``), an oracle ``level`` (full,
    action, replay or parameter) and a ``bandit`` and / or ``episodic``
    :class:`Build`; its hyperparameters come from a preset table named by
    ``preset_key`` where the preset has one, else from its dataclass's defaults, then
    ``--set NAME.KEY=VALUE``; a ``validate(name)`` method on the dataclass, if it has
    one, checks them before any work.  Registering the same file's method again (a
    module imported twice) replaces it; any other clash is a ConfigError."""
    import re

    if not isinstance(method, Method):
        raise TypeError(f"register takes a Method, not {type(method).__name__}")
    name = method.name
    if not isinstance(name, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", name):
        raise ConfigError("method", name, "a name of lower-case letters, digits and _, "
                                          "starting with a letter")
    if method.level not in LEVELS:
        raise ConfigError(f"{name}.level", method.level, "allowed: " + ", ".join(LEVELS))
    if method.online is not None or (method.bandit is None and method.episodic is None):
        raise ConfigError(name, "online" if method.online else "no world",
                          "give it a bandit and / or an episodic Build (the regret stream "
                          "takes built-in learners only)")
    for world in ("bandit", "episodic"):
        b = getattr(method, world)
        if b is not None and not (isinstance(b, Build) and callable(b.build)
                                  and dataclasses.is_dataclass(b.params_cls)):
            raise ConfigError(f"{name}.{world}", b, "a Build(params_cls, build) whose "
                              "params_cls is a dataclass (its fields: the hyperparameters)")
    old = METHODS.get(name)
    if old is not None and (name in BUILTIN or _builder_file(old) != _builder_file(method)):
        raise ConfigError("method", name, "already registered; choose another name")
    METHODS[name] = method
    return method


def method_code(name: str) -> dict[str, str]:
    """``{"method_code": DIGEST}`` for a method of yours (the SHA-256 of the file that
    defines its builder, :func:`~actionspace.plugins.source_digest`), so that editing
    that file reruns its runs; ``{}`` for a built-in one."""

    m = METHODS.get(name)
    if m is None or name in BUILTIN:
        return {}
    digests = sorted({d for b in (m.bandit, m.episodic) if b is not None
                      for d in [source_digest(b.build)] if d is not None})
    return {"method_code": ",".join(digests)} if digests else {}


_OWN_HINT = " (a method of your own: load its file with --plugin FILE.py)"


def _spec(m: Method, world: str) -> MethodSpec:
    b = getattr(m, world)
    return MethodSpec(m.name, m.level, m.preset_key, b.params_cls, b.build, m.summary,
                      b.compiled)


def methods_in(world: str, compiled: bool = False) -> dict[str, MethodSpec]:
    """The methods of one world, as it builds them (``compiled``: only those the compiled
    LQR loop runs)."""
    if world not in ("bandit", "episodic"):
        raise ValueError(f"world = {world!r}: 'bandit' or 'episodic'")
    return {n: _spec(m, world) for n, m in METHODS.items()
            if getattr(m, world) is not None and (getattr(m, world).compiled or not compiled)}


def online_learners() -> dict[str, OnlineLearner]:
    """The regret stream's learners, by name, in the order of ``estimators/online.py``
    (the order of the regret tables' rows)."""
    return {learner.name: METHODS[learner.name].online for learner in ONLINE_LEARNERS}


def get_method(name: str, world: str = "bandit") -> MethodSpec:
    """The method ``name`` as ``world`` builds it; a clear error if it does not run there."""
    specs = methods_in(world)
    if name not in specs:
        what = (f"runs on {METHODS[name].runs_on()} only" if name in METHODS
                else "unknown method")
        raise ConfigError("methods", name, f"{what}; allowed: " + ", ".join(specs)
                          + ("" if name in METHODS else _OWN_HINT))
    return specs[name]


_BUILT: dict = {}  # (name, hp, protocol, policy, generator) -> the estimator built


def build_episodic(name: str, hp, protocol, policy=None, compiled: bool = True):
    """The episodic estimator ``name`` (``compiled``: for the compiled LQR loop).

    An estimator holds only its configuration, so equal arguments return the one built
    first: its compiled host-side functions (``host_jit``, the gymnasium oracle's) then
    serve every run of that configuration in this process, instead of being compiled
    again for each seed.  Traced hyperparameters (a tuning grid inside a compiled loop)
    build a fresh one."""

    allowed = methods_in("episodic", compiled)
    if name not in allowed:
        raise ConfigError("methods", name, "unknown method here; allowed: " + ", ".join(allowed))
    policy = policy or LinearPolicy()
    key = (name, hp, protocol, policy, rng.current())
    try:
        hash(key)
    except TypeError:  # traced hyperparameter values
        return allowed[name].build(hp, protocol, policy)
    if key not in _BUILT:
        _BUILT[key] = allowed[name].build(hp, protocol, policy)
    return _BUILT[key]


def resolve_settings(methods, registry: dict, tables: dict, proto, sets,
                     run_keys, overrides: dict | None = None):
    """Every experiment's one path from preset tables and ``--set`` to settings.

    Each method's hyperparameters: its preset table (``tables[preset_key]``, e.g.
    [methods.ars] for every ARS variant, then ``overrides[preset_key]``), then a table of
    its own name (a tuned preset's), then ``--set METHOD.KEY=VALUE``; ``--set
    protocol.KEY`` changes the protocol and ``--set run.KEY`` (KEY in ``run_keys``) is
    returned for the experiment's own fields.  ARS V1 and V2 use every direction: their
    b follows N unless ``--set`` names it (then their validation says why it may not).
    ``sets``: ``SECTION.KEY=VALUE`` strings or parsed (section, key, value) triples.
    Returns (hyperparameters by method, protocol, the ``run.*`` values)."""

    overrides = overrides or {}
    hps: dict[str, Any] = {}
    for m in methods:
        spec = registry[m]
        values = dict(tables.get(spec.preset_key, {}))
        values.update(overrides.get(spec.preset_key, {}))
        if m != spec.preset_key:  # a method's own table (e.g. tuned.toml's) comes last
            values.update(tables.get(m, {}))
            values.update(overrides.get(m, {}))
        hps[m] = replace_fields(spec.params_cls(), values, m)
    parsed = [s for s in sets if isinstance(s, tuple)]
    parsed += parse_sets([s for s in sets if not isinstance(s, tuple)])
    run: dict[str, Any] = {}
    for section, key, value in parsed:
        if section == "protocol":
            proto = replace_fields(proto, {key: value}, "protocol")
        elif section in hps:
            hps[section] = replace_fields(hps[section], {key: value}, section)
        elif section == "run":
            if key not in run_keys:
                raise ConfigError(f"--set run.{key}", value,
                                  "allowed: " + ", ".join(sorted(run_keys)))
            run[key] = value
        elif section in registry:
            raise ConfigError(f"--set {section}.{key}", value,
                              f"method {section} is not in --methods ({', '.join(methods)})")
        else:
            raise ConfigError(f"--set {section}.{key}", value,
                              "unknown section; allowed: protocol, run, " + ", ".join(methods))
    explicit = {(section, key) for section, key, _ in parsed}
    for m, hp in hps.items():
        if m in ("ars_v1", "ars_v2") and (m, "num_top_directions") not in explicit:
            hps[m] = dataclasses.replace(hp, num_top_directions=hp.num_directions)
    return hps, proto, run
