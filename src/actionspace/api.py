"""The Python API: build a validated config from the presets, run it, return the table.

    >>> import actionspace
    >>> df = actionspace.run("linreg", dim=10, methods=["sgd", "ars_v2t"], seeds=2,
    ...                      budget=20_000, out="results/demo")      # doctest: +SKIP

Data flows one way: preset -> validated config -> runs (vmapped over seeds) -> store.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import pandas as pd

from .config import (
    ConfigError,
)
from .experiments import EXPERIMENTS
from .experiments.bandit import linreg_config, mnist_config, run_config


def run(experiment: str = "linreg", *, out: str | Path = "results/run", dim: int = 100,
        methods: Sequence[str] | str | None = None, seeds: int | Sequence[int] = 10,
        budget: int | None = None, protocol: str = "faithful", sets: Sequence[str] = (),
        grid: str | None = None, grid_points: int | None = None,
        mnist_dir: str | Path | None = None, horizons: Sequence[int] | str | None = None,
        progress: Callable | None = None, log: Callable | None = None,
        executor: str = "inline", workers: int | None = None,
        ray_address: str | None = None, preset: str | None = None) -> pd.DataFrame:
    """Run an experiment and return its tidy curves table (also written to ``out``).

    ``lqr`` returns its summary table instead: one row per (method, horizon, seed) with
    the samples to the threshold and the run's status; ``dim`` is the state dimension.
    """
    if experiment not in _RUNS:
        raise ConfigError("experiment", experiment, "allowed: " + ", ".join(_RUNS))
    ex = dict(executor=executor, workers=workers, ray_address=ray_address)
    if EXPERIMENTS[experiment].stop == "threshold":
        cfg = _RUNS[experiment](horizons, dim, None, methods, seeds, budget, protocol, sets,
                                preset=preset or experiment)
        from .lqr import run_lqr

        return run_lqr(cfg, out, log=log, **ex)
    cfg = _RUNS[experiment](dim=dim, methods=methods, seeds=seeds, budget=budget,
                            protocol=protocol, sets=sets, grid=grid, grid_points=grid_points,
                            mnist_dir=mnist_dir, preset=preset or experiment)
    return run_config(cfg, out, progress=progress, log=log, **ex)


def _lqr_config(*args, **kw):
    from .lqr import lqr_config

    return lqr_config(*args, **kw)


# the config builder of each experiment `run` takes (gym runs through experiments.gym.run_gym)
_RUNS = {
    "linreg": lambda dim, mnist_dir, **kw: linreg_config(dim, **kw),
    "mnist": lambda dim, **kw: mnist_config(**kw),
    "lqr": _lqr_config,
}
