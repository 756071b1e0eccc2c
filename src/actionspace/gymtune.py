"""The older spelling of ``actionspace tune gym`` (``actionspace.tune`` tunes every
experiment now): ``tune_gym``, and the follow-up's grids for an environment."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from .experiments.gym import GYM, gym_config
from .tune import tune_gym
from .tune.grids import expand, load_grid

__all__ = ["grid_points", "load_gym_grid", "tune_gym"]


def load_gym_grid(grid: str, env: str, methods: Sequence[str]) -> dict[str, dict[str, list]]:
    """method -> {field: values} from the follow-up's grids (``code``) or a TOML file."""
    cfg = gym_config(env, horizon=1, methods=list(methods), seeds=1) if grid != "default" \
        else None
    return load_grid(grid, GYM, methods, cfg, bases=None if cfg is None else cfg.methods)


def grid_points(method: str, base, fields: dict[str, list]) -> list[Any]:
    """The grid's points on top of ``base`` (b tied to N when only N is listed)."""
    return expand(method, base, fields)[0]
