"""actionspace: when does exploring in action space beat exploring in parameter space?

Reproductions of "Exploration in Action Space" (Vemula, Sun, Bagnell) and the tools to
run the same comparison on your own problems, budgets and seeds.
"""

import os as _os

# XLA:CPU runs each elementwise fusion on one core; exposing one host "device" per core
# lets a run of many seeds be sharded across the cores (train.shard_seeds).  This only
# takes effect if no JAX computation ran before this import; ACTIONSPACE_CPU_DEVICES=1
# (or your own --xla_force_host_platform_device_count) keeps JAX's default.
_flags = _os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    _n = _os.environ.get("ACTIONSPACE_CPU_DEVICES") or str(min(_os.cpu_count() or 1, 8))
    if _n != "1":
        _os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count={_n}".strip()

import jax as _jax  # noqa: E402

# The paper's linear algebra (Newton, natural REINFORCE, exact expected losses) needs
# float64; problems choose their own dtype on top of it.
_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .api import linreg_config, run, run_config  # noqa: E402
from .config import ConfigError  # noqa: E402
from .methods import METHODS  # noqa: E402

__all__ = ["METHODS", "ConfigError", "linreg_config", "run", "run_config", "__version__"]
