"""Your own task: an environment written here, compared across ARS, REINFORCE and ExAct.

A point mass on a line is pushed back to the origin: the state is (position,
velocity), the action a force, the reward -(position^2 + 0.01 force^2) per step.  An
episode ends when the mass leaves [-5, 5] (terminated) or after ``horizon`` steps
(truncated).  All of its randomness (the start and a small force noise) comes from
``self.np_random``, so ``reset(seed=s)`` fixes the whole episode: ExAct's replays need
that, and actionspace checks it.

Run it through the API (this file) or the command line, from the repository root:

    python examples/point_mass.py
    actionspace run gym --env examples/point_mass.py:PointMass --budget 30000 --seeds 3 \
        --set ars_v1t.perturbation=0.5 --set ars_v1t.step_size=0.05 --set exact.step_size=0.01

Both write ``summary.csv``, ``curves.csv``, one JSON file per run (with the trained
policy) and ``gym.png`` into their output folder.  Nothing under ``src/`` is touched.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointMass(gym.Env):
    def __init__(self, horizon: int = 50, dt: float = 0.1, noise: float = 0.01):
        self.horizon, self.dt, self.noise = horizon, dt, noise
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
        self._x = np.zeros(2)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._x = np.array([self.np_random.uniform(-2.0, 2.0), 0.0])
        self._t = 0
        return self._x.copy(), {}

    def step(self, action):
        force = float(np.asarray(action).reshape(-1)[0])
        pos, vel = self._x
        reward = -(pos**2 + 0.01 * force**2)
        vel = vel + self.dt * (force + self.noise * self.np_random.standard_normal())
        pos = pos + self.dt * vel
        self._x = np.array([pos, vel])
        self._t += 1
        terminated = abs(pos) > 5.0
        truncated = self._t >= self.horizon
        return self._x.copy(), reward, terminated, truncated, {}


def main(argv=None) -> int:
    from actionspace.experiments.gym import gym_config, run_gym

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/point-mass")
    ap.add_argument("--budget", type=int, default=30_000)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = gym_config(f"{Path(__file__).resolve()}:PointMass",
                     methods=["ars_v1t", "reinforce", "exact"], seeds=args.seeds,
                     budget=args.budget, sets=["run.eval_every=1000",
                                               # nu large against the start states' spread
                                               "ars_v1t.perturbation=0.5",
                                               "ars_v1t.step_size=0.05",
                                               "exact.step_size=0.01"])
    summary = run_gym(cfg, args.out, log=print)
    print(summary[["method", "seed", "status", "final", "samples_used"]].to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
