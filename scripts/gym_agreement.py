"""The gymnasium path against the compiled one on the paper's LQG task.

For each of the first SEEDS LQR seeds (its own system), ``run lqr`` (compiled, JAX
noise) and ``run gym --env actionspace/LQR-v0`` (host side, the environment's NumPy
noise, the same estimators) measure the samples to 5% of J* for ARS V1-t and
REINFORCE at two horizons.  The two are different random streams of the same
process, so they agree in distribution, not draw by draw: a Mann-Whitney test per
(method, H), and the exact J(K) of both paths for the same K.

    python scripts/gym_agreement.py --seeds 20 --dim 100 --horizons 10,20
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np


def main(argv=None) -> int:
    from scipy.stats import mannwhitneyu

    from actionspace.config import lqr_seeds
    from actionspace.envs.lqr import LQREnv
    from actionspace.experiments.gym import gym_config
    from actionspace.host import run_one
    from actionspace.lqr import lqr_config, run_lqr

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--dim", type=int, default=100)
    ap.add_argument("--horizons", default="10,20")
    ap.add_argument("--methods", default="ars_v1t,reinforce")
    ap.add_argument("--budget", type=int, default=100_000)
    args = ap.parse_args(argv)
    hs = [int(h) for h in args.horizons.split(",")]
    methods = args.methods.split(",")
    seeds = lqr_seeds(args.seeds)
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = lqr_config(hs, args.dim, 1, methods, list(seeds), args.budget)
        jit = run_lqr(cfg, tmp)
    t_jit = time.time() - t0
    print(f"compiled: {len(jit)} runs in {t_jit:.1f}s", file=sys.stderr)
    rows = []
    worst_cost = 0.0
    t0 = time.time()
    for h in hs:
        for s in seeds:
            kw = {"dim": args.dim, "horizon": h, "seed": s}
            env = LQREnv(**kw)
            K = np.random.default_rng(s).normal(size=(1, args.dim)) * 0.05
            from actionspace.experiments.lqr import build_systems, seed_keys

            sys_, js, _, _ = build_systems(seed_keys([s]), args.dim, 1, cfg.protocol, h)
            import jax

            from actionspace.problems.lqr import policy_cost
            one = jax.tree_util.tree_map(lambda a: a[0], sys_)
            j_jit = float(policy_cost(one, K, h, False, False))
            worst_cost = max(worst_cost, abs(env.policy_cost(K) - j_jit) / j_jit)
            worst_cost = max(worst_cost, abs(env.optimal_cost - float(js[0, h - 1]))
                             / env.optimal_cost)
            for m in methods:
                g = gym_config("actionspace/LQR-v0", kw, methods=[m], seeds=[s],
                               budget=args.budget, sets=["run.bias=false"])
                rec = run_one(g, m, s, env=env)
                rows.append((m, h, s, rec["samples_to_threshold"]))
            env.close()
    t_gym = time.time() - t0
    print(f"gym: {len(rows)} runs in {t_gym:.1f}s", file=sys.stderr)
    print(f"largest relative difference of J(K) and J* between the paths: {worst_cost:.1e}")
    print("method     H  reached(jit) reached(gym)  median(jit)  median(gym)  Mann-Whitney p")
    for m in methods:
        for h in hs:
            a = jit[(jit.method == m) & (jit.horizon == h)]
            a = np.where(a.status == "reached", a.samples_to_threshold, args.budget)
            b = np.array([r[3] if r[3] is not None else args.budget for r in rows
                          if r[0] == m and r[1] == h], float)
            p = mannwhitneyu(a, b).pvalue if len(set(a) | set(b)) > 1 else 1.0
            print(f"{m:<10} {h:>3} {int((a < args.budget).sum()):>12} "
                  f"{int((b < args.budget).sum()):>12} {np.median(a):>12,.0f} "
                  f"{np.median(b):>12,.0f} {p:>15.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
