"""The old spelling of ``actionspace.experiments.gym`` (``run gym``), kept for scripts
that import it: the same functions."""

from .experiments.gym import (  # noqa: F401
    GymConfig,
    crossover,
    gym_config,
    gym_horizons,
    horizon_table,
    load_policy,
    run_gym,
    run_gym_horizons,
    run_one,
    summary_table,
)
