"""actionspace: when does exploring in action space beat exploring in parameter space?

Reproductions of "Exploration in Action Space" (Vemula, Sun, Bagnell) and the tools to
run the same comparison on your own problems, budgets and seeds.

Importing the package does not import JAX: ``actionspace.envs`` (the gymnasium
environments) loads without it, so the worker processes of a vector environment stay
light.  Everything else loads on first use.
"""

import os as _os
import sys as _sys

# The paper's linear algebra (Newton, natural REINFORCE, exact expected losses) needs
# float64; problems choose their own dtype on top of it.  JAX reads JAX_ENABLE_X64 when
# it is imported; if it already is, its config is set directly.
if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"

__all__ = ["METHODS", "ConfigError", "compare", "linreg_config", "load_policy", "mnist_config",
           "run", "run_config", "__version__"]

_ATTRS = {"linreg_config": "api", "mnist_config": "api", "run": "api", "run_config": "api",
          "ConfigError": "config", "METHODS": "methods", "load_policy": "policy",
          "compare": "experiments.compare"}

# the subpackages load on first use, so ``actionspace.tune.tune(...)``,
# ``actionspace.report.reproduce(...)`` and ``actionspace.lqr.lqr_config(...)`` work after a
# plain ``import actionspace`` without importing everything up front
_SUBMODULES = ("api", "claims", "cli", "config", "data", "effects", "envs", "estimators",
               "experiments", "gymrun", "lqr", "methods", "pipeline", "plots", "policy",
               "problems", "report", "rng", "settings", "stats", "store", "sweep", "theory",
               "train", "tune")


def __getattr__(name: str):
    import importlib

    if name in _ATTRS:
        return getattr(importlib.import_module(f"{__name__}.{_ATTRS[name]}"), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
