"""Experiment ``linreg``: linear regression as a contextual bandit (paper section III-B,
PROTOCOL 2), at any input dimension d.

    actionspace run linreg --dim 100                  the paper's d = 100 figure
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..cliargs import integer
from ..config import (
    ConfigError,
    evaluation_seeds,
    load_preset,
    replace_fields,
    require_protocol,
    tuning_seeds_paper,
)
from ..problems.linreg import LinReg, LinRegProtocol
from ..settings import load_run_preset, run_protocol
from ..store import expect_metrics
from .bandit import (
    GRID_KEYS,
    TUNING_BUDGET,
    RunConfig,
    _check_protocol,
    _method_list,
    _resolve,
    bandit_flags,
    run_bandit_command,
    run_config,
)
from .base import Experiment

PROBLEM = "actionspace.problems.linreg:LinReg"

expect_metrics(LinReg.name, LinReg.metric)  # what its run files must say


def _default_xscale(dim: int) -> str:
    fig = load_preset("linreg").get("figure", {}).get(f"d{dim}", {})
    return fig.get("xscale", "log")


def _nearest_preset_dim(preset: dict, dim: int) -> int:
    dims = sorted(int(k[1:]) for k in preset if k.startswith("d") and k[1:].isdigit())
    return min(dims, key=lambda d: abs(math.log(d) - math.log(dim)))


def linreg_config(dim: int, methods: Sequence[str] | None = None, seeds: int | Sequence[int] = 10,
                  budget: int | None = None, protocol: str | None = None,
                  sets: Sequence[str] | Sequence[tuple[str, str, Any]] = (),
                  grid: str | None = None, grid_points: int | None = None,
                  preset: str = "linreg", xscale: str | None = None) -> RunConfig:
    """Resolve the linear-regression preset for ``dim`` into a validated RunConfig
    (``protocol`` None: ``settings.run_protocol``)."""
    protocol = run_protocol(protocol, preset)
    if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
        raise ConfigError("dim", dim, "must be a positive integer")
    _check_protocol(protocol)
    p = load_run_preset(preset, LINREG, LinRegProtocol)
    pdim = _nearest_preset_dim(p, dim)
    fig = p.get("figure", {}).get(f"d{pdim}", {})
    methods = _method_list(methods, fig.get("methods", ["sgd", "reinforce", "ars_v2t"]))
    proto = replace_fields(LinRegProtocol(), require_protocol(p, protocol, preset), "protocol")
    overrides = p.get("protocol_overrides", {}).get(protocol, {}).get(f"d{pdim}", {})
    return _resolve("linreg", dim, p[f"d{pdim}"], overrides, fig, p.get("experiment", {}), proto,
                    methods, seeds, budget, protocol, sets, grid, grid_points, xscale,
                    extra={"preset_dim": pdim}, tuning=p.get("tuning"), problem=PROBLEM)


def _flags(p) -> None:
    p.add_argument("--dim", type=integer, default=None,
                   help="input dimension d (default 100; presets exist for 10, 100, 1000, other "
                        "d use the nearest)")
    bandit_flags(p, "results/linreg-dD")


def _command(args) -> int:
    dim = 100 if args.dim is None else args.dim
    cfg = linreg_config(dim, args.methods, 10 if args.seeds is None else args.seeds, args.budget,
                        args.protocol, args.sets, args.grid, args.grid_points,
                        xscale=args.xscale, preset=args.preset or "linreg")
    pre = [] if cfg.extra.get("preset_dim") == cfg.dim else [
        f"no preset for d = {cfg.dim}: using the hyperparameters of d = "
        f"{cfg.extra['preset_dim']}"]
    return run_bandit_command(args, cfg, args.out or f"results/linreg-d{dim}", pre, _style)


def _tune_flags(p) -> None:
    p.add_argument("--dim", type=integer, default=None, help="input dimension (default 100)")


def _api(out, dim=None, methods=None, seeds=10, budget=None, protocol="faithful", sets=(),
         grid=None, grid_points=None, preset=None, progress=None, log=None, executor="inline",
         workers=None, ray_address=None, **_):
    cfg = linreg_config(100 if dim is None else dim, methods, seeds, budget, protocol, sets,
                        grid, grid_points,
                        preset=preset or "linreg")
    return run_config(cfg, out, progress=progress, log=log, executor=executor,
                      workers=workers, ray_address=ray_address)


def _tune_configs(methods=None, seeds=3, threshold=None, protocol="faithful", sets=(),
                  preset=None, dim=None, **_):
    return [linreg_config(100 if dim is None else dim, methods or ["ars_v2t"], seeds,
                          threshold or TUNING_BUDGET, protocol, sets,
                          preset=preset or "linreg")]


def _style(dim: int, protocol: str, n_seeds: int) -> dict:
    return {"name": f"linreg-d{dim}", "xscale": _default_xscale(dim),
            "title": f"linear regression, d = {dim} ({protocol}, {n_seeds} seeds)"}


LINREG = Experiment(
    "linreg", "bandit", "grid", "loss", False, True, ("ars_v2t", "reinforce"), 3, PROBLEM,
    preset_keys=GRID_KEYS, flags=_flags, command=_command, figure_style=_style,
    tune_flags=_tune_flags, api=_api, seed_pool=evaluation_seeds,
    tuning_pool=tuning_seeds_paper, tune_configs=_tune_configs,
    summary="linear regression as a contextual bandit at dimension d (the paper's Fig. 2)")
