"""Policy classes on the host: what an MLP costs per environment step, against a plain loop.

    python benchmarks/bench_policies.py [--env HalfCheetah-v5] [--policy mlp:64,64]
        [--out benchmarks/policies_latest.csv]

In one process, one after another (one core):

* ``plain loop``: one gymnasium env (``gym.make``), ``reset(seed)`` per episode, ``step``
  until H = 1000, acting with a NumPy policy of the same size as ours: the linear gain,
  or the MLP (tanh hidden layers, its arrays from ``MLPPolicy.arrays``).  What any
  client pays to step the environment and act.
* ``actionspace``: whole learning updates of ARS V1-t (N = 8 directions: 16 episodes an
  update, each with its own perturbed parameters) and REINFORCE (8 trajectories) at
  H = 1000 through ``problems/gym.GymOracle``, each policy class; the steps the updates
  counted over their wall time.

``step_us`` is microseconds per environment step; ``policy_us`` for the actionspace rows
is that minus the same method's linear row (what the policy class adds per step), and
``vs_plain`` is ``policy_us`` over the plain loop's step time with that policy (the aim
is under 0.3).  Best of ``--repeat``.  ARS draws its directions from keys once per
update (``ARS.propose``): the host holds 3N vectors of d then, never N x d per step.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from actionspace.envs.make import EnvFactory
from actionspace.estimators.episodic import LQRReinforceParams
from actionspace.estimators.parameter import ARSParams
from actionspace.estimators.policies import make_policy
from actionspace.methods import build_episodic
from actionspace.policyspec import mlp_forward
from actionspace.problems.gym import EnvList, GymOracle
from actionspace.problems.protocols import EpisodicProtocol

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_mujoco import update_rate  # noqa: E402

COLUMNS = ["env", "client", "policy", "d", "setting", "steps_per_s", "step_us", "policy_us",
           "vs_plain"]


def plain_loop(env_id: str, spec: str, H: int, episodes: int) -> float:
    env = gym.make(env_id)
    d, m = env.observation_space.shape[0], env.action_space.shape[0]
    pol = make_policy(spec, d, m, True)
    if spec == "linear":
        W = 0.01 * np.random.default_rng(0).standard_normal((m, d + 1))

        def act(x):
            return W[:, :d] @ x + W[:, d]
    else:
        theta = np.asarray(pol.init(jax.random.key(0))) + 0.01
        arrays = pol.arrays(theta)
        names = list(arrays)
        layers = [arrays[n] for n in names]

        def act(x):
            return mlp_forward(layers, names, x)
    steps, t0 = 0, time.perf_counter()
    for e in range(episodes):
        x, _ = env.reset(seed=e)
        for _ in range(H):
            x, r, term, trunc, _ = env.step(act(x))
            steps += 1
            if term or trunc:
                break
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def ours(env_id: str, method: str, spec: str, H: int, updates: int) -> float:
    factory = EnvFactory(env_id)
    probe = factory()
    d, m = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    pol = make_policy(spec, d, m, True)
    hp = ARSParams(step_size=0.02, num_directions=8, num_top_directions=4, perturbation=0.03) \
        if method.startswith("ars") else LQRReinforceParams(lr=0.001, trajectories=8)
    est = build_episodic(method, hp, EpisodicProtocol(), policy=pol, compiled=False)
    orc = GymOracle(lambda k: EnvList([factory] * k), est.samples_per_update(1), d, m, env_id)
    theta0 = jnp.zeros((m, d + 1)) if spec == "linear" else pol.init(jax.random.key(0))
    return update_rate(est, orc, est.init(theta0), H, updates)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="HalfCheetah-v5")
    ap.add_argument("--policy", default="mlp:64,64")
    ap.add_argument("--updates", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/policies_latest.csv")
    args = ap.parse_args(argv)
    env = args.env
    probe = gym.make(env)
    d, m = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    rows, plain = [], {}
    P = functools.partial
    for spec in ("linear", args.policy):
        dim = make_policy(spec, d, m, True)
        dim = m * (d + 1) if spec == "linear" else dim.dim
        cases = [("plain loop", "gymnasium step, NumPy policy, H = 1000",
                  P(plain_loop, env, spec, 1000, 8)),
                 ("actionspace", "ARS V1-t N = 8, H = 1000",
                  P(ours, env, "ars_v1t", spec, 1000, args.updates)),
                 ("actionspace", "REINFORCE 8 trajectories, H = 1000",
                  P(ours, env, "reinforce", spec, 1000, args.updates))]
        for client, setting, fn in cases:
            rate = max(fn() for _ in range(args.repeat))
            rows.append({"env": env, "client": client, "policy": spec, "d": dim,
                         "setting": setting, "steps_per_s": rate, "step_us": 1e6 / rate})
            if client == "plain loop":
                plain[spec] = 1e6 / rate
            print(f"{env:16s} {client:12s} {spec:10s} {setting:40s} {rate:10,.0f} steps/s",
                  flush=True)
    df = pd.DataFrame(rows)
    for i, r in df.iterrows():
        if r.client == "actionspace":
            lin = df[(df.client == "actionspace") & (df.setting == r.setting)
                     & (df.policy == "linear")].step_us.iloc[0]
            df.loc[i, "policy_us"] = r.step_us - lin
            df.loc[i, "vs_plain"] = (r.step_us - lin) / plain[r.policy]
    df = df.reindex(columns=COLUMNS)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    with pd.option_context("display.width", 160):
        print(df.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
