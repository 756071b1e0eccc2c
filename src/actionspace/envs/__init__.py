"""Gymnasium environments: ``import actionspace.envs`` registers them.

    >>> import gymnasium as gym, actionspace.envs                     # doctest: +SKIP
    >>> env = gym.make("actionspace/LQR-v0", horizon=40, seed=77402712)  # doctest: +SKIP

(or ``gym.make("actionspace.envs:actionspace/LQR-v0", ...)`` without the import).
"""

import gymnasium as _gym

from .lqr import LQREnv

if "actionspace/LQR-v0" not in _gym.registry:
    _gym.register(id="actionspace/LQR-v0", entry_point="actionspace.envs.lqr:LQREnv")

__all__ = ["LQREnv"]
