"""The experiments by name, and what shared code needs to know about each.

Tuning, the protocol effects, the presets, the plots and the report ask these
properties instead of comparing experiment names; a new experiment is one row here
(plus its runner and preset).
"""

from __future__ import annotations

from ..config import ConfigError
from .bandit import LINREG, MNIST
from .base import Experiment
from .gym import GYM
from .lqr import LQR

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in [LINREG, MNIST, LQR, GYM]}


def experiment(name: str) -> Experiment:
    if name not in EXPERIMENTS:
        raise ConfigError("experiment", name, "allowed: " + ", ".join(EXPERIMENTS))
    return EXPERIMENTS[name]
