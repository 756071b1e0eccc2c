"""actionspace: when does exploring in action space beat exploring in parameter space?

Reproductions of "Exploration in Action Space" (Vemula, Sun, Bagnell) and the tools to
run the same comparison on your own problems, budgets and seeds.
"""

import jax as _jax

# The paper's linear algebra (Newton, natural REINFORCE, exact expected losses) needs
# float64; problems choose their own dtype on top of it.
_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .api import linreg_config, run, run_config  # noqa: E402
from .config import ConfigError  # noqa: E402
from .methods import METHODS  # noqa: E402

__all__ = ["METHODS", "ConfigError", "linreg_config", "run", "run_config", "__version__"]
