"""MuJoCo v5 through the gym path: environment steps per second, against the physics.

    python benchmarks/bench_mujoco.py [--envs Swimmer-v5,HalfCheetah-v5] [--sb3]
        [--out benchmarks/mujoco_latest.csv]

Per environment, in one process, one after another (one core each):

* ``physics``: the raw limit. The environment's own ``MjModel`` / ``MjData`` stepped by
  ``mujoco.mj_step(model, data, nstep=frame_skip)`` (one environment step) with a
  linear feedback computed in NumPy, no gymnasium; and ``mujoco.rollout`` of an
  open-loop control sequence (what an open-loop replay is), frame skip included.
* ``plain loop``: one gymnasium env (``gym.make``), ``reset(seed)`` per episode, a NumPy
  linear policy, ``step`` until H: what any client pays for gymnasium itself.
* ``ours``: learning updates through ``problems/gym.GymOracle`` (``EnvList``, sync):
  ARS V1-t with N = 1 (the follow-up's and Mania et al.'s Swimmer setting) at H = 1000
  and H = 1, ExAct's coordinate variant at H = 15; the steps the updates counted; and
  ``run gym``'s whole loop (``host.run_one``) at H = 1, its steps over its wall time.
* ``--sb3``: sb3-contrib's ARS (LinearPolicy, n_delta = 1) learning at H = 1000.

Every rate is environment steps per second; ``vs_physics`` is the physics row over
this row (the target is within 2x).  Best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

COLUMNS = ["env", "client", "setting", "steps_per_s", "vs_physics"]


def physics(env_id: str, steps: int) -> float:
    import mujoco

    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    model, data, skip = u.model, u.data, u.frame_skip
    W = 0.01 * np.random.default_rng(0).standard_normal((model.nu, model.nq + model.nv))
    t0 = time.perf_counter()
    for _ in range(steps):
        data.ctrl[:] = W @ np.concatenate([data.qpos, data.qvel])
        mujoco.mj_step(model, data, nstep=skip)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def physics_rollout(env_id: str, steps: int) -> float:
    import mujoco
    from mujoco import rollout

    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    model, data, skip = u.model, u.data, u.frame_skip
    state = np.zeros(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ctrl = 0.1 * np.random.default_rng(0).standard_normal((1, steps * skip, model.nu))
    rollout.rollout(model, data, state, ctrl[:, :10])  # warm
    t0 = time.perf_counter()
    rollout.rollout(model, data, state, ctrl)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def plain_loop(env_id: str, H: int, episodes: int) -> float:
    env = gym.make(env_id)
    d, m = env.observation_space.shape[0], env.action_space.shape[0]
    W = 0.01 * np.random.default_rng(0).standard_normal((m, d))
    steps, t0 = 0, time.perf_counter()
    for e in range(episodes):
        x, _ = env.reset(seed=e)
        for _ in range(H):
            x, r, term, trunc, _ = env.step(W @ x)
            steps += 1
            if term or trunc:
                break
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def ours(env_id: str, method: str, H: int, updates: int) -> float:
    from actionspace.envs.make import EnvFactory
    from actionspace.estimators.episodic import ExActParams, LinearPolicy
    from actionspace.estimators.parameter import ARSParams
    from actionspace.methods import build_episodic
    from actionspace.problems.gym import EnvList, GymOracle
    from actionspace.problems.protocols import EpisodicProtocol

    factory = EnvFactory(env_id)
    probe = factory()
    d, m = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    hp = ARSParams(step_size=0.02, num_directions=1, num_top_directions=1, perturbation=0.01) \
        if method.startswith("ars") else ExActParams(step_size=0.02, num_directions=1,
                                                    num_top_directions=1, perturbation=0.01)
    est = build_episodic(method, hp, EpisodicProtocol(), policy=LinearPolicy(bias=False),
                         compiled=False)
    orc = GymOracle(lambda k: EnvList([factory] * k), est.samples_per_update(1), d, m, env_id)
    return update_rate(est, orc, est.init(jnp.zeros((m, d))), H, updates)


def update_rate(est, orc, st, H: int, updates: int) -> float:
    """Environment steps per second of ``updates`` learning updates of ``est`` from state
    ``st`` through the oracle ``orc`` (closed afterwards), the first (compiling) one
    excluded.  Each update's keys as a run makes them (host.HostRun.update): inside the
    estimator's own compiled calls where it has a host form of its update (ARS), else one
    compiled call (host._update_keys); an op-by-op jax.random.key per update costs more
    than a MuJoCo episode at H = 1."""
    from actionspace.host import _update_keys

    k_alg, k_env = jax.random.key(0), jax.random.key(1)
    fast = getattr(est, "host_update", None)

    def update(st, e):
        if fast is not None:
            return fast(st, orc, k_alg, k_env, e, H)
        return est.update(st, orc, *_update_keys(k_alg, k_env, e), H)

    st, _ = update(st, updates)  # compile, check
    steps, t0 = 0, time.perf_counter()
    for e in range(updates):
        st, k = update(st, e)
        steps += k
    rate = steps / (time.perf_counter() - t0)
    orc.close()
    return rate


def whole_run(env_id: str, H: int, budget: int) -> float:
    """``run gym``'s own loop (``host.run_one``): ARS V1-t N = b = 1 at H, evaluated only
    at the start and the end, its learning steps over its wall time."""
    from actionspace.experiments.gym import gym_config
    from actionspace.host import run_one

    cfg = gym_config(env_id, horizon=H, methods=["ars_v1t"], seeds=[0], budget=budget,
                     sets=["ars_v1t.num_directions=1", "ars_v1t.num_top_directions=1",
                           f"run.eval_every={budget}", "run.eval_episodes=1",
                           "run.checkpoint_every=0"])
    run_one(cfg, "ars_v1t", 0)  # compile
    t0 = time.perf_counter()
    rec = run_one(cfg, "ars_v1t", 0)
    return rec["samples_used"] / (time.perf_counter() - t0)


def sb3(env_id: str, steps: int) -> float:
    from sb3_contrib import ARS

    model = ARS("LinearPolicy", gym.make(env_id), n_delta=1, n_top=1, learning_rate=0.02,
                delta_std=0.01, zero_policy=True, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=2000)  # warm
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def scaling(env_id: str, seeds: int, executor: str) -> tuple[float, float]:
    """``run_gym`` of ARS V1-t (N = 1, H = 15, 1.5e5 steps) over ``seeds`` seeds with
    ``executor``: (wall seconds, learning steps per second over all seeds)."""
    import tempfile

    from actionspace.experiments.gym import gym_config, run_gym

    cfg = gym_config(env_id, horizon=15, methods=["ars_v1t"], seeds=seeds, budget=150_000,
                     preset="followup")
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        df = run_gym(cfg, out, executor=executor, workers=None if executor == "inline" else 2)
        wall = time.perf_counter() - t0
    return wall, float(df["samples_used"].sum()) / wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="Swimmer-v5,HalfCheetah-v5")
    ap.add_argument("--sb3", action="store_true", help="sb3-contrib's ARS too (bench extra)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--scaling", type=int, default=0, metavar="SEEDS",
                    help="also run_gym over SEEDS seeds, inline / processes / ray (2 workers)")
    ap.add_argument("--out", default="benchmarks/mujoco_latest.csv")
    args = ap.parse_args(argv)
    rows = []
    for env in args.envs.split(","):
        P = functools.partial
        cases = [("physics", "mj_step x frame_skip, NumPy feedback", P(physics, env, 20000)),
                 ("physics", "mujoco.rollout, open loop", P(physics_rollout, env, 20000)),
                 ("plain loop", "gymnasium step, H = 1000", P(plain_loop, env, 1000, 10)),
                 ("plain loop", "gymnasium step, H = 1", P(plain_loop, env, 1, 5000)),
                 ("actionspace", "ARS V1-t N = 1, H = 1000", P(ours, env, "ars_v1t", 1000, 5)),
                 ("actionspace", "ARS V1-t N = 1, H = 1", P(ours, env, "ars_v1t", 1, 3000)),
                 ("actionspace", "run gym's loop, ARS V1-t N = 1, H = 1",
                  P(whole_run, env, 1, 6000)),
                 ("actionspace", "ExAct coordinate N = 1, H = 15",
                  P(ours, env, "exact_coord", 15, 300))]
        if args.sb3:
            cases.append(("sb3-contrib", "ARS LinearPolicy n_delta = 1, H = 1000",
                          P(sb3, env, 10000)))
        limit = None
        for client, setting, fn in cases:
            rate = max(fn() for _ in range(args.repeat))
            if limit is None:
                limit = rate  # the mj_step row
            rows.append({"env": env, "client": client, "setting": setting,
                         "steps_per_s": rate, "vs_physics": limit / rate})
            print(f"{env} {client} ({setting}): {rate:,.0f} steps/s, physics / this "
                  f"{limit / rate:.2f}", flush=True)
        for executor in (("inline", "processes", "ray") if args.scaling else ()):
            wall, rate = scaling(env, args.scaling, executor)
            rows.append({"env": env, "client": "actionspace",
                         "setting": f"run_gym ARS V1-t H = 15, {args.scaling} seeds, "
                                    f"--executor {executor}: {wall:.1f} s",
                         "steps_per_s": rate, "vs_physics": limit / rate})
            print(f"{env} run_gym {args.scaling} seeds {executor}: {wall:.1f} s, "
                  f"{rate:,.0f} steps/s", flush=True)
    df = pd.DataFrame(rows, columns=COLUMNS)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
