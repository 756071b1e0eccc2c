"""What the pipeline, the presets, the tuner and the report ask of an experiment."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import ConfigError


@dataclass(frozen=True)
class Experiment:
    name: str
    kind: str  # "bandit" (problems/base.py) or "episodic" (problems/episodic.py)
    # "grid": the metric on a grid of sample counts up to the budget; "threshold": the
    # samples until the policy is within a threshold of the optimum J* (a budget censors)
    stop: str
    metric: str  # what a run records: "loss", "accuracy", "cost" or "return"
    higher_is_better: bool
    per_dim_presets: bool  # preset tables per input dimension ([d100.sgd])
    headline: tuple[str, str] | None  # (parameter-space, action-space) methods compared
    tuning_seeds: int | None  # default count of tuning seeds (None: not tunable)
    # "module:Class" of a bandit experiment's Problem: it builds itself from a RunConfig
    # (``from_config``) and says its run id, its parameter count and its memory needs
    problem: str | None = None
    # preset tables per horizon ([horizons.H.METHOD], which ``tune gym`` writes)
    per_horizon_presets: bool = False
    # the keys a run preset's [experiment] table may hold
    preset_keys: frozenset[str] = frozenset()

    def problem_class(self):
        """The experiment's Problem class (imported now: JAX comes with it)."""
        import importlib

        if self.problem is None:
            raise ConfigError("experiment", self.name, "has no bandit problem class")
        module, _, cls = self.problem.partition(":")
        return getattr(importlib.import_module(module), cls)
