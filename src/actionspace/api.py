"""The Python API: build a validated config from the presets, run it, return the table.

    >>> import actionspace
    >>> df = actionspace.run("linreg", dim=10, methods=["sgd", "ars_v2t"], seeds=2,
    ...                      budget=20_000, out="results/demo")      # doctest: +SKIP

Data flows one way: preset -> validated config -> runs (vmapped over seeds) -> store.
Each experiment says what it takes (``experiments/``: its ``api``); a bandit problem of
yours is named as ``"file.py:Class"``.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import pandas as pd

from .config import ConfigError
from .experiments import experiment as experiment_spec
from .experiments.bandit import run_config
from .experiments.linreg import linreg_config
from .experiments.mnist import mnist_config

__all__ = ["linreg_config", "mnist_config", "run", "run_config"]


def run(experiment: str = "linreg", *, out: str | Path = "results/run", dim: int | None = None,
        methods: Sequence[str] | str | None = None, seeds: int | Sequence[int] = 10,
        budget: int | None = None, protocol: str = "faithful", sets: Sequence[str] = (),
        grid: str | None = None, grid_points: int | None = None,
        mnist_dir: str | Path | None = None, horizons: Sequence[int] | str | None = None,
        progress: Callable | None = None, log: Callable | None = None,
        executor: str = "inline", workers: int | None = None,
        ray_address: str | None = None, preset: str | None = None) -> pd.DataFrame:
    """Run an experiment and return its tidy curves table (also written to ``out``).

    ``experiment``: linreg, mnist, lqr, or a bandit problem of yours ("file.py:Class").
    ``lqr`` returns its summary table instead: one row per (method, horizon, seed) with
    the samples to the threshold and the run's status.  ``dim``: linreg's input dimension
    or LQG's state dimension (default 100), a problem of yours its size (default 1).
    A gymnasium environment runs through ``actionspace.experiments.gym`` (``gym_config``,
    ``run_gym``).
    """
    out, methods, seeds, dim, budget, grid_points = _plain_arguments(
        out, methods, seeds, dim, budget, grid_points)
    spec = experiment_spec(experiment)
    if spec.api is None:
        raise ConfigError("experiment", experiment, "has no run() form here; see its module "
                          f"in actionspace.experiments (`actionspace run {experiment}`)")
    return spec.api(out=out, dim=dim, methods=methods, seeds=seeds, budget=budget,
                    protocol=protocol, sets=sets, grid=grid, grid_points=grid_points,
                    mnist_dir=mnist_dir, horizons=horizons, progress=progress, log=log,
                    executor=executor, workers=workers, ray_address=ray_address,
                    preset=preset)


def _count(name: str, v):
    """An integer setting as Python's int (a NumPy integer is one), None kept; anything
    else is left for the config to refuse, but a float or a string is refused here."""
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    raise ConfigError(name, v, "must be an integer")


def _plain_arguments(out, methods, seeds, dim, budget, grid_points):
    """The API's arguments in the types the configs take: a path for ``out``, a list of
    names for ``methods`` (any iterable), an int or a list of ints for ``seeds``."""
    if not isinstance(out, str | os.PathLike) or not str(out).strip():
        raise ConfigError("out", out, "a folder: a non-empty str or Path")
    if methods is not None and not isinstance(methods, str):
        try:
            methods = list(methods)
        except TypeError:
            raise ConfigError("methods", methods, "a comma string or a list of method "
                                                  "names") from None
        if not all(isinstance(m, str) for m in methods):
            raise ConfigError("methods", methods, "method names are strings")
    if isinstance(seeds, numbers.Integral) or seeds is None:
        seeds = _count("seeds", seeds)
    elif isinstance(seeds, str | bytes) or not hasattr(seeds, "__iter__"):
        raise ConfigError("seeds", seeds, "a count of seeds (an integer) or a list of seeds")
    else:
        seeds = [_count("seeds", s) for s in seeds]
    return (out, methods, seeds, _count("dim", dim), _count("budget", budget),
            _count("grid_points", grid_points))
