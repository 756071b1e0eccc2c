"""Your own task in JAX: an episodic problem whose every update runs compiled.

A noisy, stable 2-D linear system x' = A x + (a, 0) + xi, pushed by one action, with
reward -(x'x + 0.1 a^2) per step, for ``horizon`` steps.  It is one class: the sizes,
``make_instance`` (its parameters, once per seed), ``reset``, ``noise`` (the step's
randomness, a pure function of (key, t): replays with the same key meet the same noise)
and ``step``.  actionspace's oracles roll it out inside compiled updates.

    python examples/jax_drift.py
    actionspace run gym --env examples/jax_drift.py:Drift --methods ars_v1t,reinforce,exact

Both write ``summary.csv``, ``curves.csv``, the run files and ``gym.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp

from actionspace.problems.episodic import Episodic


class Drift(Episodic):
    obs_dim, action_dim, horizon = 2, 1, 10

    def make_instance(self, key):
        return jnp.asarray([[0.9, 0.1], [0.0, 0.9]])  # A (the same for every seed)

    def reset(self, inst, key, n):
        return jax.random.normal(key, (n, 2))

    def noise(self, inst, key, t, n):
        return 0.01 * jax.random.normal(jax.random.fold_in(key, t), (n, 2))

    def step(self, inst, x, a, xi):
        push = jnp.concatenate([a, jnp.zeros_like(a)], axis=-1)
        return x @ inst.T + push + xi, -(jnp.sum(x * x, -1) + 0.1 * jnp.sum(a * a, -1))


def main(argv=None) -> int:
    from actionspace.experiments.gym import gym_config, run_gym

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/jax-drift")
    ap.add_argument("--budget", type=int, default=20_000)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = gym_config(f"{Path(__file__).resolve()}:Drift", methods=["ars_v1t", "reinforce",
                                                                  "exact"],
                     seeds=args.seeds, budget=args.budget, sets=["run.eval_every=1000"])
    summary = run_gym(cfg, args.out, log=print)
    print(summary[["method", "seed", "status", "final", "samples_used"]].to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
