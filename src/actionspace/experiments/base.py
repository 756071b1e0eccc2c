"""What the pipeline, the presets, the tuner, the report and the command line ask of an
experiment: one :class:`Experiment` per experiment, defined in its own module and
collected by the registry (``experiments/__init__.py``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Experiment:
    name: str
    kind: str  # "bandit" (problems/base.py), "episodic" (problems/episodic.py) or "theory"
    # "grid": the metric on a grid of sample counts up to the budget; "threshold": the
    # samples until the policy is within a threshold of the optimum J* (a budget censors);
    # "regret": regret at horizons; "cells": one estimate per (d, H) cell
    stop: str
    metric: str  # what a run records: "loss", "accuracy", "cost", "return", "regret", ...
    higher_is_better: bool
    per_dim_presets: bool  # preset tables per input dimension ([d100.sgd])
    headline: tuple[str, str] | None  # (parameter-space, action-space) methods compared
    tuning_seeds: int | None  # default count of tuning seeds (None: not tunable)
    # a bandit experiment's Problem: "module:Class" (or "file.py:Class"); it builds itself
    # from a RunConfig (``from_config``) and says its run id, its parameter count and its
    # memory needs
    problem: str | None = None
    # preset tables per horizon ([horizons.H.METHOD], which ``tune`` writes for gym)
    per_horizon_presets: bool = False
    # the keys a run preset's [experiment] table may hold
    preset_keys: frozenset[str] = frozenset()
    # the command line: ``summary`` is its line in ``actionspace run --help``;
    # ``flags(parser)`` declares its ``run`` flags and ``command(args) -> exit status``
    # runs it; ``tune_flags`` / ``tune_command`` the same for ``actionspace tune``
    summary: str = ""
    flags: Callable[[Any], None] | None = None
    command: Callable[[Any], int] | None = None
    tune_flags: Callable[[Any], None] | None = None
    tune_command: Callable[[Any], int] | None = None
    # the Python API: ``api(out=..., **settings) -> table`` (``actionspace.run``); it
    # takes the settings it knows (dim, methods, seeds, budget, protocol, sets, ...)
    api: Callable[..., Any] | None = None
    # seeds: ``seed_pool(n)`` the first n evaluation seeds (what a count of --seeds means),
    # ``tuning_pool(n)`` the first n tuning seeds (never among the evaluation seeds, Q30)
    seed_pool: Callable[[int], tuple] | None = None
    tuning_pool: Callable[[int], tuple] | None = None
    # tuning: ``tune_configs(**settings) -> [config, ...]``, one validated config per point
    # of the plan's axis (a horizon), on the given tuning seeds and per-run budget
    # (``threshold``); ``grid_tables(source, cfg) -> (tables, where)`` the shipped grids
    # (``presets/grids.toml``) for this experiment; ``tuning_compares_preset``: the
    # preset's own setting (the paper's) is scored beside the grid
    tune_configs: Callable[..., list] | None = None
    grid_tables: Callable[[str, Any], tuple] | None = None
    tuning_compares_preset: bool = True
    # it runs under the two protocols (faithful, corrected): ``--protocol`` is one of its
    # flags (a problem of yours has a "default" protocol only)
    protocols: bool = True
    # a bandit's figure of one (dimension, protocol): style(dim, protocol, n_seeds) ->
    # {"name", "title", "xscale", optional "ylim"} (None: the generic one)
    figure_style: Callable[[int, str, int], dict] | None = None
