"""Experiment ``mnist``: MNIST as a one-step bandit (paper section III-C, PROTOCOL 1), on
the built-in 5,000-image subset or the full IDX files.

    actionspace run mnist --seeds 3 --budget 200000
    actionspace run mnist --mnist-dir ~/data/mnist
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..config import evaluation_seeds, replace_fields, require_protocol, tuning_seeds_paper
from ..data import load
from ..problems.mnist import MNIST as MNISTProblem
from ..problems.mnist import MNISTProtocol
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

PROBLEM = "actionspace.problems.mnist:MNIST"

expect_metrics(MNISTProblem.name, MNISTProblem.metric)  # what its run files must say


def mnist_config(methods: Sequence[str] | None = None, seeds: int | Sequence[int] = 10,
                 budget: int | None = None, protocol: str | None = None,
                 sets: Sequence[str] | Sequence[tuple[str, str, Any]] = (),
                 grid: str | None = None, grid_points: int | None = None,
                 preset: str = "mnist", xscale: str | None = None,
                 mnist_dir: str | Path | None = None) -> RunConfig:
    """Resolve the MNIST preset into a validated RunConfig.

    ``mnist_dir`` None uses the built-in 5,000-image subset; else the IDX files there
    (checked now, before any work starts); ``protocol`` None: ``settings.run_protocol``.
    """
    protocol = run_protocol(protocol, preset)
    _check_protocol(protocol)
    p = load_run_preset(preset, MNIST, MNISTProtocol)
    fig = p.get("figure", {})
    methods = _method_list(methods, fig.get("methods", ["sgd", "reinforce", "ars_v2t"]),
                           MNISTProblem.unsupported, "mnist")
    proto = replace_fields(MNISTProtocol(), require_protocol(p, protocol, preset), "protocol")
    overrides = p.get("protocol_overrides", {}).get(protocol, {})
    data = load(mnist_dir)
    return _resolve("mnist", 784, p["methods"], overrides, fig, p.get("experiment", {}), proto,
                    methods, seeds, budget, protocol, sets, grid, grid_points, xscale,
                    extra={"mnist_dir": None if mnist_dir is None else str(mnist_dir)},
                    data=data.source, default_dtype="float32", tuning=p.get("tuning"),
                    problem=PROBLEM)


def _flags(p) -> None:
    p.add_argument("--mnist-dir", default=None, metavar="DIR",
                   help="read the four official IDX files (gzipped or not) from DIR or "
                        "DIR/MNIST/raw; default: the built-in 5,000-image subset")
    bandit_flags(p, "results/mnist")


def _command(args) -> int:
    cfg = mnist_config(args.methods, 10 if args.seeds is None else args.seeds, args.budget,
                       args.protocol, args.sets, args.grid, args.grid_points,
                       xscale=args.xscale, mnist_dir=args.mnist_dir,
                       preset=args.preset or "mnist")
    return run_bandit_command(args, cfg, args.out or "results/mnist", style=_style)


def _api(out, methods=None, seeds=10, budget=None, protocol="faithful", sets=(), grid=None,
         grid_points=None, preset=None, mnist_dir=None, progress=None, log=None,
         executor="inline", workers=None, ray_address=None, **_):
    cfg = mnist_config(methods, seeds, budget, protocol, sets, grid, grid_points,
                       preset=preset or "mnist", mnist_dir=mnist_dir)
    return run_config(cfg, out, progress=progress, log=log, executor=executor,
                      workers=workers, ray_address=ray_address)


def _tune_configs(methods=None, seeds=3, threshold=None, protocol="faithful", sets=(),
                  preset=None, **_):
    return [mnist_config(methods or ["ars_v2t"], seeds, threshold or TUNING_BUDGET, protocol,
                         sets, preset=preset or "mnist")]


def _style(dim: int, protocol: str, n_seeds: int) -> dict:
    return {"name": "mnist", "xscale": "linear", "ylim": (0.0, 1.0),
            "title": f"MNIST contextual bandit ({protocol}, {n_seeds} seeds)"}


MNIST = Experiment(
    "mnist", "bandit", "grid", "accuracy", True, False, ("ars_v2t", "reinforce"), 3, PROBLEM,
    preset_keys=GRID_KEYS, flags=_flags, command=_command, figure_style=_style,
    tune_flags=lambda p: None, api=_api, seed_pool=evaluation_seeds,
    tuning_pool=tuning_seeds_paper, tune_configs=_tune_configs,
    summary="MNIST as a one-step bandit with LeNet (the paper's Fig. 3)")
