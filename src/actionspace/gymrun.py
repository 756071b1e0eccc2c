"""The old spelling of ``actionspace.experiments.gym`` (``run gym``), kept for scripts
that import it: the same functions."""

from .experiments.gym import GymConfig, gym_config, gym_horizons, run_gym, run_gym_horizons
from .experiments.gym import summary_table as summary_table
from .experiments.horizons import crossover, horizon_table
from .host import run_one
from .policy import policy_of_run as load_policy

__all__ = ["GymConfig", "crossover", "gym_config", "gym_horizons", "horizon_table",
           "load_policy", "run_gym", "run_gym_horizons", "run_one", "summary_table"]
