"""Mania et al.'s own ARS code (modestyachts/ARS, ``code/``) on gymnasium's MuJoCo v5: the
reference run of the ARS benchmark (``benchmarks/ars_benchmark.py``).

    python benchmarks/mania_ars.py --ars-dir PATH/TO/modestyachts/ARS --envs Swimmer-v5 \
        --seeds 5 [--max-episodes 1000] [--out benchmarks/ars_benchmark.csv]

Their code is not part of this repository: ``--ars-dir`` is a checkout of it (commit
4c8e24e was used).  This script copies its ``code/`` folder to a temporary one, makes
the edits below there (each must match exactly once, or it stops), and runs their
``ARSLearner`` with their Table 9 settings for the environment (``SETTINGS`` of
``ars_benchmark.py``: Swimmer V1-t, N = b = 1, alpha 0.02, nu 0.01, no filter;
HalfCheetah V2-t, N = 32, b = 4, alpha 0.02, nu 0.03, their MeanStdFilter; Hopper V2-t,
N = 8, b = 4, alpha 0.01, nu 0.025, shift 1), one Ray worker, seeds ``--first-seed``,
..., for at most ``--max-episodes`` training episodes.  Their own schedule and count: an
evaluation every 10 iterations, on 100 episodes with the current weights, no shift and
(V2) the filter snapshot that iteration's rollouts used; a training episode is one of the 2N
rollouts of an iteration.  A seed's count is 2N (i + 1) at the first evaluation whose
mean return reaches the threshold ("reached"), else the episodes run ("censored").

The edits, all forced by the APIs that moved since 2018 but the last:

1. ``import parser`` removed (the module left the standard library in Python 3.10;
   ars.py never uses it);
2. ``import gym`` -> ``import gymnasium as gym``;
3. ``self.env.seed(env_seed)`` -> ``self.env.reset(seed=env_seed)`` (gymnasium seeds at
   reset; later resets without a seed continue that stream, as ``env.seed`` did);
4. ``ob = self.env.reset()`` -> ``ob, _ = self.env.reset()``;
5. ``ob, reward, done, _ = self.env.step(action)`` -> the five-value step, done =
   terminated or truncated;
6. ``self.env.spec.timestep_limit`` -> ``self.env.spec.max_episode_steps`` (1000);
7. policies.py: ``np.asarray([self.weights, mu, std])`` -> the same with
   ``dtype=object`` (NumPy 1.24 refuses a ragged list without it; their code saves it
   every evaluation);
8. filter.py: ``RunningStat(shape=None)`` -> ``shape=()``: NumPy 2 refuses ``None`` as a
   shape, where older NumPy made the same 0-d array that ``()`` makes (only
   ``RunningStat.copy`` builds one without a shape, and overwrites its fields; only V2's
   ``MeanStdFilter`` reaches it);
9. not an API edit: the training loop stops after the evaluation that reaches the
   threshold (``train`` raises ``_Reached`` there, caught here), so a seed that gets
   there does not run on to the cap; nothing before that evaluation changes.

Ray is started in this process (``ray.init(num_cpus=2)``) instead of joining a cluster
at the machine's address (their ``__main__``, not used).  Their shared noise table
(250 million float64 normals, 2 GB) is built as they build it.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ars_benchmark import COLUMNS, SETTINGS, H  # noqa: E402

EDITS = [
    ("ars.py", "import parser\n", ""),
    ("ars.py", "import gym\n", "import gymnasium as gym\n"),
    ("ars.py", "self.env.seed(env_seed)", "self.env.reset(seed=env_seed)"),
    ("ars.py", "ob = self.env.reset()", "ob, _ = self.env.reset()"),
    ("ars.py", "ob, reward, done, _ = self.env.step(action)",
     "ob, reward, terminated, truncated, _ = self.env.step(action)\n"
     "            done = terminated or truncated"),
    ("ars.py", "self.env.spec.timestep_limit", "self.env.spec.max_episode_steps"),
    ("ars.py", '                logz.dump_tabular()\n',
     '                logz.dump_tabular()\n'
     '                if np.mean(rewards) >= REACH[0]:\n'
     '                    raise _Reached(i + 1)\n'),
    ("policies.py", "aux = np.asarray([self.weights, mu, std])",
     "aux = np.asarray([self.weights, mu, std], dtype=object)"),
    ("filter.py", "def __init__(self, shape=None):", "def __init__(self, shape=()):"),
    ("ars.py", "class ARSLearner(object):",
     "REACH = [float('inf')]\n\n\nclass _Reached(Exception):\n    pass\n\n\n"
     "class ARSLearner(object):"),
]


def patched(ars_dir: Path, into: Path) -> Path:
    """Their ``code/`` copied into ``into`` with ``EDITS`` made (each exactly once)."""
    src = ars_dir / "code"
    if not (src / "ars.py").is_file():
        raise SystemExit(f"--ars-dir {ars_dir}: no code/ars.py (a modestyachts/ARS checkout)")
    dst = into / "code"
    shutil.copytree(src, dst)
    for name, old, new in EDITS:
        f = dst / name
        text = f.read_text()
        if text.count(old) != 1:
            raise SystemExit(f"{name}: the edit of {old!r} matches {text.count(old)} times, "
                             "not once: another commit of their code")
        f.write_text(text.replace(old, new))
    return dst


def run_seed(ars, env: str, seed: int, max_episodes: int, logdir: Path) -> dict:
    s = SETTINGS[env]
    n_iter = max_episodes // (2 * s["N"])
    ars.REACH[0] = s["threshold"]
    policy = {"type": "linear", "ob_filter": "NoFilter" if s["method"].startswith("ars_v1")
              else "MeanStdFilter", "ob_dim": None, "ac_dim": None}
    import gymnasium as gym

    probe = gym.make(env)
    policy["ob_dim"], policy["ac_dim"] = probe.observation_space.shape[0], \
        probe.action_space.shape[0]
    probe.close()
    params = {"env_name": env, "n_iter": n_iter, "n_directions": s["N"],
              "deltas_used": s["b"], "step_size": s["step"], "delta_std": s["nu"],
              "n_workers": 1, "rollout_length": H, "shift": s["shift"], "seed": seed,
              "policy_type": "linear", "dir_path": str(logdir),
              "filter": policy["ob_filter"]}
    learner = ars.ARSLearner(env_name=env, policy_params=policy, num_workers=1,
                             num_deltas=s["N"], deltas_used=s["b"], step_size=s["step"],
                             delta_std=s["nu"], logdir=str(logdir), rollout_length=H,
                             shift=s["shift"], params=params, seed=seed)
    t0 = time.time()
    try:
        learner.train(n_iter)
        status, iters = "censored", n_iter
    except ars._Reached as hit:
        status, iters = "reached", hit.args[0]
    wall = time.time() - t0
    log = pd.read_csv(logdir / "log.txt", sep="\t")
    return {"env": env, "client": "Mania et al.'s code", "method": s["method"], "seed": seed,
            "status": status, "episodes": 2 * s["N"] * iters,
            "final_return": float(log.AverageReward.iloc[-1]) if len(log) else math.nan,
            "steps": int(learner.timesteps), "wall_s": wall, "threshold": s["threshold"],
            "published_episodes": s["published"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ars-dir", required=True, type=Path)
    ap.add_argument("--envs", default="Swimmer-v5")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--max-episodes", type=int, default=1000)
    ap.add_argument("--out", default="benchmarks/ars_benchmark.csv")
    args = ap.parse_args(argv)
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        code = patched(args.ars_dir.resolve(), Path(tmp))
        sys.path.insert(0, str(code))
        ars = importlib.import_module("ars")
        # Ray's workers import their module ``ars`` by name: the patched copy
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [str(code), *filter(None, [os.environ.get("PYTHONPATH")])])
        ray.init(num_cpus=2, include_dashboard=False)
        out = Path(args.out)
        for env in args.envs.split(","):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                row = run_seed(ars, env, seed, args.max_episodes, Path(tmp) / f"{env}-{seed}")
                print(f"{env} seed {seed}: {row['status']} at {row['episodes']} episodes, "
                      f"return {row['final_return']:.1f}, {row['wall_s']:.0f} s", flush=True)
                rows = pd.read_csv(out).to_dict("records") if out.exists() else []
                rows.append(row)
                pd.DataFrame(rows).reindex(columns=COLUMNS).to_csv(out, index=False)
        ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
