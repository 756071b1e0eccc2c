"""Your own method: a (1+1) hill climber in parameter space, in this one file.

Each update proposes K' = K + nu delta (delta standard normal, one per update), scores K
and K' with one episode each from the parameter-level oracle (the one ARS sees: the
return of a proposed gain, nothing else), and keeps K' if its return is higher.  Two
episodes per update, counted by the oracle.  :func:`actionspace.methods.register` adds
it to the registry, so everything else (the runner, the store, the plots, ``--set``,
``tune``) treats it as one of the built-in methods.

Run it beside ARS on the point-mass example, from the repository root:

    python examples/hill_climb.py
    actionspace run gym --env examples/point_mass.py:PointMass --plugin examples/hill_climb.py \
        --methods ars_v1t,hill_climb --budget 30000 --seeds 3 \
        --set ars_v1t.perturbation=0.5 --set ars_v1t.step_size=0.05

Both write ``summary.csv``, ``curves.csv``, the runs and ``gym.png`` into their output
folder.  Nothing under ``src/`` is touched.  Editing this file changes the digest its
runs carry (``method_code`` in their config), so they are made again.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp

from actionspace.config import ConfigError
from actionspace.estimators.episodic import PerRowPolicy
from actionspace.methods import Build, Method, register


@dataclass(frozen=True)
class HillClimbParams:
    perturbation: float = 0.3  # nu: the proposal's scale

    def validate(self, m: str) -> None:
        if not (isinstance(self.perturbation, float | int) and self.perturbation > 0):
            raise ConfigError(f"{m}.perturbation", self.perturbation, "must be > 0")


class HillClimb:
    """The estimator: ``init`` / ``gain`` / ``samples_per_update`` / ``update``."""

    level = "parameter"  # the oracle it may call: returns of proposed gains
    own_step = True  # it moves K itself: no optimizer

    def __init__(self, hp: HillClimbParams, policy):
        self.hp, self.rows = hp, PerRowPolicy(policy)  # how a gain acts on a state

    def samples_per_update(self, H):
        return 2 * H  # two episodes of H steps (fewer where an episode ends early)

    def init(self, K0):
        return K0

    def gain(self, K):
        return K

    def update(self, K, oracle, key_alg, key_env, H):
        proposal = K + self.hp.perturbation * jax.random.normal(key_alg, K.shape, K.dtype)
        fb = oracle.returns(self.rows, jnp.stack([K, proposal]), None, key_env, H)
        better = fb.returns[1] > fb.returns[0]
        return jnp.where(better, proposal, K), fb.samples


register(Method(
    "hill_climb", "parameter", "hill_climb",
    "(1+1) hill climber: keep K + nu delta if its episode beats K's (examples/hill_climb.py)",
    episodic=Build(HillClimbParams, lambda hp, protocol, policy: HillClimb(hp, policy),
                   compiled=False)))


def main(argv=None) -> int:
    from actionspace.experiments.gym import gym_config, run_gym

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/hill-climb")
    ap.add_argument("--budget", type=int, default=30_000)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    env = f"{Path(__file__).resolve().parent / 'point_mass.py'}:PointMass"
    cfg = gym_config(env, methods=["ars_v1t", "hill_climb"], seeds=args.seeds,
                     budget=args.budget, sets=["run.eval_every=1000",
                                               "ars_v1t.perturbation=0.5",
                                               "ars_v1t.step_size=0.05"])
    summary = run_gym(cfg, args.out, log=print)
    print(summary[["method", "seed", "status", "final", "samples_used"]].to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
