"""Problems: what is learned, the oracles that serve samples, and the test metric."""

from .base import ActionOracle, FullOracle, ParameterOracle, Problem
from .linreg import LinReg

__all__ = ["ActionOracle", "FullOracle", "LinReg", "ParameterOracle", "Problem"]
