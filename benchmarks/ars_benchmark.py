"""Mania et al.'s ARS benchmark on gymnasium's MuJoCo v5 tasks: training episodes until
an evaluation's mean return reaches the paper's threshold, ours beside sb3-contrib's.

    python benchmarks/ars_benchmark.py --envs Swimmer-v5 --seeds 3 [--sb3] [--others]
        [--out benchmarks/ars_benchmark.csv]

For each environment: ARS with Mania et al.'s tuned settings (``SETTINGS``: their
Table 9 values, which RL Zoo also uses for sb3-contrib), horizon 1000, a zero linear
policy without a bias, evaluated every ``--eval-iters`` iterations (10 in their code)
on ``--eval-episodes`` episodes; a run stops when that mean reaches the threshold
("reached"; the training episodes up to that evaluation are its count) or at
``--max-episodes`` ("censored": the count is a lower bound).

* ours: ``actionspace`` (``experiments.gym.run_one`` with ``run.target_return``), one process.
  ``--sigma sb3`` runs ours with sb3-contrib's arithmetic instead: sb3-contrib divides by
  the unbiased std of the 2b kept returns (``torch.std``, ddof 1) where Mania et al.'s
  code (and ours) takes ``np.std`` (ddof 0), so at the same alpha its step is
  sqrt((2b - 1) / 2b) as long (1 / sqrt 2 at b = 1); ``--sigma sb3`` scales alpha by that
  factor, which is sb3-contrib's update exactly (up to its 1e-6 guard).
  ``--eval-filter rollout`` runs V2-t's evaluations as Mania et al.'s code does, with the
  filter snapshot the iteration's rollouts used (``run.eval_filter``), not the filter
  with the iteration's states pushed (ours by default).
* ``--sb3``: sb3-contrib's ``ARS`` with its ``LinearPolicy`` on the same environment,
  the same settings (``alive_bonus_offset`` = -shift, ``VecNormalize`` observations for
  V2), the same evaluation schedule (a callback after every iteration), one process.
  Needs the ``bench`` extra.
* ``--others``: REINFORCE and ExAct (``exact_coord``, the follow-up's MuJoCo variant) on
  the same budget (the ARS runs' largest episode count), untuned: the gym preset's
  settings.  At H = 1000, H m is far above the d parameters, so the paper predicts
  parameter space wins; the row says by how much (final return, reached or not).

Mania et al.'s counts (Table 1: mean episodes over 3 seeds, on the v1 environments,
MuJoCo 1.31) are printed beside ours; v5 differs from v1 (its contact model, its reset
noise), so they are a reference point, not a target.  Wall times are this machine's.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import pandas as pd

# Mania et al. 2018 (Table 9 hyperparameters; Table 1 thresholds and mean episodes of
# ARS V1-t on Swimmer, V2-t on the others; PROTOCOL 5C.2)
SETTINGS = {
    "Swimmer-v5": {"method": "ars_v1t", "threshold": 325.0, "N": 1, "b": 1,
                   "step": 0.02, "nu": 0.01, "shift": 0.0, "published": 100},
    "HalfCheetah-v5": {"method": "ars_v2t", "threshold": 3430.0, "N": 32, "b": 4,
                       "step": 0.02, "nu": 0.03, "shift": 0.0, "published": 1707},
    "Hopper-v5": {"method": "ars_v2t", "threshold": 3120.0, "N": 8, "b": 4,
                  "step": 0.01, "nu": 0.025, "shift": 1.0, "published": 1973},
}
H = 1000
COLUMNS = ["env", "client", "method", "seed", "status", "episodes", "final_return",
           "steps", "wall_s", "threshold", "published_episodes"]


def _alpha(s: dict, sigma: str) -> float:
    """alpha for Mania et al.'s sigma_R (``mania``) or sb3-contrib's (``sb3``)."""
    return s["step"] * (math.sqrt((2 * s["b"] - 1) / (2 * s["b"])) if sigma == "sb3" else 1.0)


def _sets(s: dict, method: str, args) -> list[str]:
    ars = method.startswith("ars")
    sets = ["run.bias=false", f"run.eval_episodes={args.eval_episodes}"]
    if ars:
        sets += [f"run.target_return={s['threshold']}",
                 f"run.eval_updates={args.eval_iters}",
                 f"{method}.step_size={_alpha(s, args.sigma)}",
                 f"{method}.num_directions={s['N']}",
                 f"{method}.num_top_directions={s['b']}", f"{method}.perturbation={s['nu']}"]
    else:
        sets += [f"run.target_return={s['threshold']}", f"run.eval_every={args.eval_every}"]
    if s["shift"]:
        sets.append(f"run.reward_shift={s['shift']}")
    if method == "ars_v2t" and args.eval_filter != "updated":
        sets.append(f"run.eval_filter={args.eval_filter}")
    return sets


def _client(method: str, args) -> str:
    """Our client's name in the rows: with the non-default ARS arithmetic it ran with."""
    if not method.startswith("ars"):
        return "actionspace"
    notes = (["sb3's sigma_R"] if args.sigma == "sb3" else []) + (
        [f"{args.eval_filter} filter"] if method == "ars_v2t" and args.eval_filter !=
        "updated" else [])
    return "actionspace" + (f" ({', '.join(notes)})" if notes else "")


def ours(env: str, method: str, seed: int, budget_steps: int, args) -> dict:
    from actionspace.experiments.gym import gym_config
    from actionspace.host import run_one

    s = SETTINGS[env]
    cfg = gym_config(env, horizon=H, methods=[method], seeds=[seed], budget=budget_steps,
                     sets=_sets(s, method, args))
    t0 = time.perf_counter()
    r = run_one(cfg, method, seed)
    vals = [v for v in r["values"] if v is not None]
    return {"env": env, "client": _client(method, args), "method": method, "seed": seed,
            "status": r["status"],
            "episodes": r["episodes_to_threshold"] if r["status"] == "reached"
            else r["episodes"], "final_return": vals[-1] if vals else math.nan,
            "steps": r["samples_used"], "wall_s": time.perf_counter() - t0}


def sb3(env: str, seed: int, args) -> dict:
    import gymnasium as gym
    from sb3_contrib import ARS
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    s = SETTINGS[env]
    v2 = s["method"] == "ars_v2t"

    def make():
        return gym.make(env, max_episode_steps=H)

    train = DummyVecEnv([make])
    test = DummyVecEnv([make])
    if v2:
        train = VecNormalize(train, norm_obs=True, norm_reward=False)
        test = VecNormalize(test, norm_obs=True, norm_reward=False, training=False)
    test.seed(10_000 + seed)

    class Reached(Exception):
        pass

    class Every(BaseCallback):
        def __init__(self):
            super().__init__()
            self.iters, self.last = 0, math.nan

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.iters += 1
            if self.iters % args.eval_iters:
                return
            if v2:
                test.obs_rms = train.obs_rms.copy()
            self.last, _ = evaluate_policy(self.model, test, n_eval_episodes=args.eval_episodes,
                                           deterministic=True, warn=False)
            if self.last >= s["threshold"]:
                raise Reached

    model = ARS("LinearPolicy", train, n_delta=s["N"], n_top=s["b"],
                learning_rate=s["step"], delta_std=s["nu"], zero_policy=True,
                alive_bonus_offset=-s["shift"], seed=seed, verbose=0, device="cpu")
    cb = Every()
    status = "censored"
    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=args.max_episodes * H, callback=cb)
    except Reached:
        status = "reached"
    wall = time.perf_counter() - t0
    return {"env": env, "client": "sb3-contrib", "method": s["method"], "seed": seed,
            "status": status, "episodes": cb.iters * 2 * s["N"], "final_return": cb.last,
            "steps": model.num_timesteps, "wall_s": wall}


def table(df: pd.DataFrame) -> pd.DataFrame:
    """Per environment, client and method: episodes to the threshold (mean, min, max over
    seeds; censored runs count at their budget, so the mean is then a lower bound)."""
    g = df.groupby(["env", "client", "method"], sort=False)
    return g.agg(seeds=("seed", "size"), reached=("status", lambda x: int((x == "reached").sum())),
                 episodes_mean=("episodes", "mean"), episodes_min=("episodes", "min"),
                 episodes_max=("episodes", "max"), final_return=("final_return", "mean"),
                 wall_s=("wall_s", "mean"), published_episodes=("published_episodes", "first")
                 ).reset_index()


def markdown(df: pd.DataFrame) -> str:
    """The table of :func:`table` as Markdown: episodes to the threshold, mean (min - max),
    runs that reached it, Mania et al.'s count, mean wall time per run."""
    lines = ["| environment | client | method | episodes to threshold: mean (min - max) | "
             "reached | Mania et al. (v1) | final return | wall per run |",
             "|---|---|---|---|---|---|---|---|"]
    for r in table(df).itertuples():
        lines.append(f"| {r.env} | {r.client} | {r.method} | {r.episodes_mean:,.0f} "
                     f"({r.episodes_min:,.0f} - {r.episodes_max:,.0f}) | {r.reached} of "
                     f"{r.seeds} | {r.published_episodes:,} | {r.final_return:,.0f} | "
                     f"{r.wall_s:,.0f} s |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="Swimmer-v5", help="comma list of: " + ", ".join(SETTINGS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--eval-iters", type=int, default=10, help="evaluate every K iterations")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--eval-every", type=int, default=100_000,
                    help="REINFORCE / ExAct: evaluate every this many steps")
    ap.add_argument("--max-episodes", type=int, default=4000)
    ap.add_argument("--sb3", action="store_true", help="sb3-contrib's ARS beside ours")
    ap.add_argument("--others", action="store_true", help="REINFORCE and ExAct beside")
    ap.add_argument("--sigma", choices=["mania", "sb3"], default="mania",
                    help="ours with Mania et al.'s sigma_R (np.std) or sb3-contrib's (ddof 1)")
    ap.add_argument("--eval-filter", choices=["updated", "rollout"], default="updated",
                    help="ours' V2-t evaluations with the filter after the iteration's push "
                         "(ours) or its rollouts' snapshot (Mania et al.'s code)")
    ap.add_argument("--skip-ours", action="store_true", help="only the other clients")
    ap.add_argument("--append", action="store_true", help="add to the rows already in --out")
    ap.add_argument("--out", default="benchmarks/ars_benchmark.csv")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table of the rows in --out as Markdown, run nothing")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown(pd.read_csv(args.out)))
        return 0
    envs = [e for e in args.envs.split(",") if e]
    for e in envs:
        if e not in SETTINGS:
            ap.error(f"--envs: {e!r} has no Mania et al. settings; allowed: {', '.join(SETTINGS)}")
    out = Path(args.out)
    rows = pd.read_csv(out).to_dict("records") if args.append and out.exists() else []
    out.parent.mkdir(parents=True, exist_ok=True)

    def add(row, env):
        row.update(threshold=SETTINGS[env]["threshold"],
                   published_episodes=SETTINGS[env]["published"])
        rows.append(row)
        print(f"{row['env']} {row['client']} {row['method']} seed {row['seed']}: "
              f"{row['status']} at {row['episodes']} episodes, return {row['final_return']:.1f}, "
              f"{row['wall_s']:.0f} s", flush=True)
        pd.DataFrame(rows, columns=COLUMNS).to_csv(out, index=False)  # after every run

    # with --append, a (env, client, method, seed) already in --out is not run again, so
    # raising --seeds adds only the new seeds
    have = {(r["env"], r["client"], r["method"], int(r["seed"])) for r in rows}
    for env in envs:
        s = SETTINGS[env]
        for seed in range(args.seeds):
            if not args.skip_ours and (env, _client(s["method"], args), s["method"],
                                       seed) not in have:
                add(ours(env, s["method"], seed, args.max_episodes * H, args), env)
            if args.sb3 and (env, "sb3-contrib", s["method"], seed) not in have:
                add(sb3(env, seed, args), env)
        if args.others:
            done = [r for r in rows if r["env"] == env and r["method"].startswith("ars")]
            budget = int(max(r["steps"] for r in done))
            for method in ("reinforce", "exact_coord"):
                for seed in range(args.seeds):
                    if (env, "actionspace", method, seed) not in have:
                        add(ours(env, method, seed, budget, args), env)
    df = pd.DataFrame(rows, columns=COLUMNS)
    print(table(df).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
