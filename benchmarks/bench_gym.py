"""The gymnasium path: environment steps per second against a plain gymnasium loop.

``ours``: ARS V1-t (N = 20 directions, 40 episodes per update) and REINFORCE (10
trajectories) updates through ``problems/gym.GymOracle``: the estimator's terms are
compiled JAX functions; the policy, once per step for the whole batch, is ARS's NumPy
twin of its per-row map and REINFORCE's compiled JAX call.
Sync: ours steps an ``EnvList`` (what ``run gym`` uses: the environments one after
another in this process, without gymnasium's vector bookkeeping); async: gymnasium's
``AsyncVectorEnv`` (spawn).  ``reference``: gymnasium's vector environment
(``SyncVectorEnv`` / ``AsyncVectorEnv``) stepped by a plain loop with a NumPy linear
policy (a_i = W_i x_i), the same number of episodes and steps, and no learning.  Same
process, same environment instances, alternated and best of three, so the ratio is the
cost of our oracle's bookkeeping and its JAX calls per step.

    python benchmarks/bench_gym.py --out benchmarks/gym_latest.csv [--quick]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import actionspace.envs  # noqa: F401  (registers actionspace/LQR-v0)
from actionspace.envs.lqr import LQREnv
from actionspace.envs.make import EnvFactory
from actionspace.estimators.episodic import LQRReinforceParams
from actionspace.estimators.parameter import ARSParams
from actionspace.methods import build_episodic
from actionspace.problems.gym import EnvList, GymOracle
from actionspace.problems.protocols import EpisodicProtocol

COLUMNS = ["benchmark", "env", "method", "setting", "samples_per_s",
           "reference_samples_per_s", "ratio"]


def _factory(env: str, kwargs: dict) -> EnvFactory:
    if env == "actionspace/LQR-v0":  # workers rebuild the system from arrays, no JAX
        kwargs = {**kwargs, "system": LQREnv(**kwargs).system_arrays()}
    return EnvFactory(env, kwargs)


def ours(env: str, kwargs: dict, method: str, H: int, updates: int, vector: str) -> float:
    factory = _factory(env, kwargs)
    probe = factory()
    d, m = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    hp = ARSParams(num_directions=20, num_top_directions=10) if method == "ars_v1t" \
        else LQRReinforceParams(trajectories=10)
    est = build_episodic(method, hp, EpisodicProtocol(), compiled=False)
    n = 40 if method == "ars_v1t" else 10

    def make_vec(k):
        if vector == "async":
            return gym.vector.AsyncVectorEnv([factory] * k, context="spawn")
        return EnvList([factory] * k)  # what `run gym` steps with in sync mode

    orc = GymOracle(make_vec, n, d, m, env)
    st = est.init(jnp.zeros((m, d)))
    st, _ = est.update(st, orc, jax.random.key(0), jax.random.key(1), H)  # compile
    steps, t0 = 0, time.perf_counter()
    for e in range(updates):
        st, k = est.update(st, orc, jax.random.key(e), jax.random.key(100 + e), H)
        steps += k
    rate = steps / (time.perf_counter() - t0)
    orc.close()
    return rate


def reference(env: str, kwargs: dict, n: int, H: int, updates: int, vector: str) -> float:
    factory = _factory(env, kwargs)
    vec = gym.vector.AsyncVectorEnv([factory] * n, context="spawn") if vector == "async" \
        else gym.vector.SyncVectorEnv([factory] * n)
    d, m = vec.single_observation_space.shape[0], vec.single_action_space.shape[0]
    rng = np.random.default_rng(0)
    W = 0.01 * rng.standard_normal((n, m, d))
    steps, t0 = 0, time.perf_counter()
    for e in range(updates):
        obs, _ = vec.reset(seed=[e * n + i for i in range(n)])
        alive = np.ones(n, bool)
        for _ in range(H):
            a = np.einsum("nmd,nd->nm", W, obs).astype(vec.single_action_space.dtype)
            obs, r, term, trunc, _ = vec.step(a)
            steps += int(alive.sum())
            alive &= ~(term | trunc)
            if not alive.any():
                break
    rate = steps / (time.perf_counter() - t0)
    vec.close()
    return rate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/gym_latest.csv")
    ap.add_argument("--quick", action="store_true", help="sync rows only")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many (sync rows)")
    args = ap.parse_args(argv)
    envs = [("actionspace/LQR-v0", {"dim": 100, "horizon": 40}, 40),
            ("Pendulum-v1", {}, 200)]
    rows = []
    for env, kwargs, H in envs:
        for vector in (("sync",) if args.quick else ("sync", "async")):
            for method in ("ars_v1t", "reinforce"):
                n = 40 if method == "ars_v1t" else 10
                updates = 3 if args.quick or vector == "async" else 10
                # alternated, best of `repeat`: this machine's speed drifts by up to 2x
                repeat = 1 if vector == "async" else args.repeat
                sps = ref = 0.0
                for _ in range(repeat):
                    sps = max(sps, ours(env, kwargs, method, H, updates, vector))
                    ref = max(ref, reference(env, kwargs, n, H, updates, vector))
                setting = f"H = {H}, {n} episodes per update, {vector}"
                rows.append({"benchmark": "steps", "env": env, "method": method,
                             "setting": setting, "samples_per_s": sps,
                             "reference_samples_per_s": ref, "ratio": sps / ref})
                print(f"{env} {method} {setting}: {sps:,.0f} steps/s, plain loop "
                      f"{ref:,.0f}, ratio {sps / ref:.2f}", flush=True)
    df = pd.DataFrame(rows, columns=COLUMNS)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
