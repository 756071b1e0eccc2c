"""Problems: what is learned, the oracles that serve samples, and the test metric.

``actionspace.problems.Problem`` and the oracles load on first use, so that
``problems.protocols`` (the LQG environment's protocol) imports without JAX.
"""

import importlib as _importlib

_WHERE = {"ActionOracle": "base", "FullOracle": "base", "ParameterOracle": "base",
          "Problem": "base", "LinReg": "linreg"}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(_importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
