"""actionspace: when does exploring in action space beat exploring in parameter space?

Reproductions of "Exploration in Action Space" (Vemula, Sun, Bagnell) and the tools to
run the same comparison on your own problems, budgets and seeds.
"""

import jax as _jax

# The paper's linear algebra (Newton, natural REINFORCE, exact expected losses) needs
# float64; problems choose their own dtype on top of it.
_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .api import linreg_config, mnist_config, run, run_config  # noqa: E402
from .config import ConfigError  # noqa: E402
from .methods import METHODS  # noqa: E402

__all__ = ["METHODS", "ConfigError", "linreg_config", "mnist_config", "run", "run_config",
           "__version__"]

# the subpackages load on first use, so ``actionspace.tune.tune(...)``,
# ``actionspace.report.reproduce(...)`` and ``actionspace.lqr.lqr_config(...)`` work after a
# plain ``import actionspace`` without importing everything up front
_SUBMODULES = ("api", "claims", "cli", "config", "data", "effects", "envs", "estimators",
               "lqr", "methods", "plots", "problems", "report", "rng", "stats", "store",
               "sweep", "theory", "train", "tune")


def __getattr__(name: str):
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
