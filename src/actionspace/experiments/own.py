"""A bandit problem of yours, in one file: ``actionspace run FILE.py:Class`` and ``actionspace
tune FILE.py:Class`` run a ``problems.Problem`` subclass like ``linreg``, with every
method of its information levels (``examples/iris_bandit.py``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..cliargs import integer
from ..config import ConfigError, evaluation_seeds, replace_fields, tuning_seeds_paper
from ..plugins import load_object
from ..problems.base import Problem
from ..settings import load_run_preset
from .bandit import (
    GRID_KEYS,
    TUNING_BUDGET,
    RunConfig,
    _method_list,
    _resolve,
    bandit_flags,
    run_bandit_command,
    run_config,
)
from .base import Experiment


@dataclass(frozen=True)
class NoProtocol:
    """The protocol of a problem that has none (a problem of yours without
    ``protocol_cls``): no quirks; the methods read the paper's text's choices
    (``methods.BANDIT_DEFAULTS``)."""

    def validate(self) -> None:
        pass


def problem_of(target: str) -> type:
    """The ``problems.Problem`` subclass ``target`` names ("module:Class" or
    "file.py:Class"), or a one-line error."""
    cls = load_object(target, "problem")
    name = target.rpartition(":")[2]
    if not (isinstance(cls, type) and issubclass(cls, Problem)):
        raise ConfigError("problem", target, f"{name} is not a bandit problem (a subclass of "
                          "actionspace.problems.Problem); an environment runs with `run gym "
                          "--env`")
    return cls


def default_methods(cls: type) -> list[str]:
    """What a bandit problem of yours runs by default: one method of each information
    level, as the paper's figures do (SGD, REINFORCE, ARS V2-t), less its unsupported."""
    return [m for m in ("sgd", "reinforce", "ars_v2t") if m not in cls.unsupported]


def bandit_config(target: str, methods: Sequence[str] | str | None = None,
                  seeds: int | Sequence[int] = 10, budget: int | None = None,
                  sets: Sequence = (), grid: str | None = None, grid_points: int | None = None,
                  preset: str | None = None, xscale: str | None = None,
                  dim: int | None = None) -> RunConfig:
    """A validated RunConfig for a bandit problem of yours (``target``: "file.py:Class"):
    each method's hyperparameters from its dataclass's defaults, a ``preset`` file's
    ``[methods.METHOD]`` tables, then ``--set``; its protocol is the class's
    ``protocol_cls()`` (or none), under the name "default"."""
    cls = problem_of(target)
    proto_cls = getattr(cls, "protocol_cls", None) or NoProtocol
    spec = problem_experiment(target)
    p = {"methods": {}, "experiment": {}, "figure": {}}
    if preset is not None:
        p = load_run_preset(preset, spec, proto_cls, protocols=False)
    proto = replace_fields(proto_cls(), p.get("protocol", {}).get("default", {}), "protocol")
    methods = _method_list(methods, p.get("experiment", {}).get("methods",
                                                                default_methods(cls)),
                           cls.unsupported, cls.name)
    return _resolve(cls.name, dim or 1, p.get("methods", {}), {}, p.get("figure", {}),
                    p.get("experiment", {}), proto, methods, seeds, budget, "default", sets,
                    grid, grid_points, xscale, extra={}, problem=target,
                    tuning=p.get("tuning"))


def problem_experiment(target: str) -> Experiment:
    """The experiment of a bandit problem of yours: ``actionspace run FILE.py:Class`` and
    ``actionspace tune FILE.py:Class`` run it like ``linreg``."""
    cls = problem_of(target)

    def flags(p) -> None:
        p.add_argument("--dim", type=integer, default=None,
                       help="the problem's size, if it takes one (cfg.dim; default 1)")
        bandit_flags(p, f"results/{cls.name}", protocol=False)

    def command(args) -> int:
        cfg = bandit_config(target, args.methods, 10 if args.seeds is None else args.seeds,
                            args.budget, args.sets, args.grid, args.grid_points, args.preset,
                            args.xscale, args.dim)
        return run_bandit_command(args, cfg, args.out or f"results/{cls.name}")

    def api(out, methods=None, seeds=10, budget=None, sets=(), grid=None, grid_points=None,
            preset=None, dim=None, progress=None, log=None, executor="inline", workers=None,
            ray_address=None, **_):
        cfg = bandit_config(target, methods, seeds, budget, sets, grid, grid_points, preset,
                            dim=dim)
        return run_config(cfg, out, progress=progress, log=log, executor=executor,
                          workers=workers, ray_address=ray_address)

    def tune_configs(methods=None, seeds=3, threshold=None, sets=(), preset=None, dim=None,
                     **_):
        return [bandit_config(target, methods or default_methods(cls)[-1:], seeds,
                              threshold or TUNING_BUDGET, sets, preset=preset, dim=dim)]

    return Experiment(target, "bandit", "grid", cls.metric, cls.higher_is_better, False,
                      ("ars_v2t", "reinforce"), 3, target, preset_keys=GRID_KEYS | {"methods"},
                      flags=flags, command=command, tune_flags=_problem_tune_flags, api=api,
                      seed_pool=evaluation_seeds, tuning_pool=tuning_seeds_paper,
                      tune_configs=tune_configs, protocols=False,
                      summary=f"{cls.__name__}: a bandit problem of yours")


def _problem_tune_flags(p) -> None:
    p.add_argument("--dim", type=integer, default=None,
                   help="the problem's size, if it takes one (cfg.dim; default 1)")
