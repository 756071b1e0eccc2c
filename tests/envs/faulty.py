"""A small gymnasium environment that breaks the episodic interface on request, for the
tests of the faults' one-line errors (tests/test_faults.py) and scripts/bad_inputs.py.

``fault`` names what goes wrong at step ``at`` of an episode (or in reset); with
``train_only`` the first instance made (the runner's evaluation env) behaves, so the
fault is met by the oracle's training episodes.  ``unseeded``: the steps' noise ignores
the reset seed (fine for ARS and REINFORCE; ExAct's replays cannot meet the same
states)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

FAULTS = ("none", "step_raises", "step_old_api", "obs_shape", "obs_nan", "reward_inf",
          "reward_array", "reset_raises", "reset_old_api", "reset_obs_shape", "reset_nan")


class Faulty(gym.Env):
    made = 0  # instances made in this process

    def __init__(self, fault: str = "none", at: int = 5, train_only: bool = False,
                 unseeded: bool = False):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)
        self.index = Faulty.made
        Faulty.made += 1
        self.fault = "none" if train_only and self.index == 0 else fault
        self.at, self.t = at, 0
        self.unseeded = np.random.default_rng() if unseeded else None

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        x = self.np_random.normal(size=3)
        f = self.fault
        if f == "reset_raises":
            raise RuntimeError("the simulator did not start")
        if f == "reset_old_api":
            return x
        if f == "reset_obs_shape":
            return np.zeros(5), {}
        if f == "reset_nan":
            x[1] = np.nan
        return x, {}

    def step(self, action):
        self.t += 1
        noise = self.unseeded if self.unseeded is not None else self.np_random
        x = 0.9 * noise.normal(size=3) + 0.1 * float(np.asarray(action)[0])
        r = -float(np.sum(x ** 2))
        if self.t >= self.at:
            f = self.fault
            if f == "step_raises":
                raise ValueError("the simulator lost its state")
            if f == "step_old_api":
                return x, r, False, {}
            if f == "obs_shape":
                return np.zeros(4), r, False, False, {}
            if f == "obs_nan":
                x[0] = np.nan
            if f == "reward_inf":
                r = float("inf")
            if f == "reward_array":
                r = np.array([r, r])
        return x, r, False, self.t >= 20, {}
