"""The experiments by name, and what shared code needs to know about each.

Tuning, the protocol effects, the presets, the plots and the report ask these
properties instead of comparing experiment names; a new experiment is one row here
(plus its runner and preset).
"""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from ..plots import check_figure_options
from ..store import Store
from .bandit import figures as bandit_figures
from .base import Experiment
from .dims import DIMS_EXPERIMENT
from .gym import GYM, plot_gym
from .linreg import LINREG
from .lqr import LQR, plot_lqr
from .mnist import MNIST
from .norms import NORMS
from .own import problem_experiment
from .regret import REGRET

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in [
    LINREG, MNIST, LQR, GYM, REGRET, NORMS, DIMS_EXPERIMENT]}


def experiment(name: str) -> Experiment:
    """The experiment ``name``: one of the registry's, or a bandit problem of yours named
    "file.py:Class" / "module:Class"."""
    if name in EXPERIMENTS:
        return EXPERIMENTS[name]
    if isinstance(name, str) and ":" in name:
        return problem_experiment(name)
    raise ConfigError("experiment", name, "allowed: " + ", ".join(EXPERIMENTS)
                      + ", or a problem of yours as FILE.py:Class")


def figures(root: str | Path, xscale: str | None = None, yscale: str | None = None,
            out: str | Path | None = None) -> list[Path]:
    """Every figure of a results folder, drawn from its store by the experiments whose
    runs it holds (``actionspace plot``; ``out``: one file, or a stem for several, in the
    format its suffix names)."""
    check_figure_options(yscale, out)
    root = Path(root)
    df = Store(root).curves()
    if df.empty:
        return []
    stop = df["experiment"].map(lambda e: EXPERIMENTS[e].stop if e in EXPERIMENTS else "grid")
    kind = df["experiment"].map(lambda e: EXPERIMENTS[e].kind if e in EXPERIMENTS
                                else "bandit")
    written: list[Path] = []
    if (stop == "threshold").any():
        written += plot_lqr(root, out)
    if ((kind == "episodic") & (stop != "threshold")).any():
        written += [p for p in [plot_gym(root)] if p is not None]
    return written + bandit_figures(root, df[kind == "bandit"], xscale, yscale, out,
                                    styles=lambda e: EXPERIMENTS[e].figure_style
                                    if e in EXPERIMENTS else None)
