"""MNIST with the seeds vmapped (the old program) against one seed after another (the
default since it ran 1.6-2x faster): the same random streams, round-off apart.

Round-off is enough to change a trajectory where an action is sampled: one REINFORCE
label drawn from a softmax that moved in the last bit, and the run goes its own way.
So this checks two things on the built-in data, ``faithful``:

* bits: per method, the largest difference between the two curves of the same seeds;
* distribution: the accuracies of ``--seeds`` seeds under both, Mann-Whitney per method
  at three sample counts (a half, three quarters and all of ``--budget``).

    python scripts/mnist_seed_batching.py --seeds 30 --budget 40000 --methods reinforce
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np


def curves(method: str, n_seeds: int, budget: int, batching: str):
    from actionspace import rng
    from actionspace.experiments.bandit import make_problem
    from actionspace.experiments.mnist import mnist_config
    from actionspace.methods import get_method
    from actionspace.train import Runner, sample_grid, samples_per_update, seed_key, stack_instances

    cfg = mnist_config([method], n_seeds, budget, "faithful")
    with rng.use(cfg.rng):
        prob = make_problem(cfg)
        est, opt = get_method(method).build(prob, cfg.methods[method], cfg.protocol)
        keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
        per = samples_per_update(prob, est, (), prob.init_params(jax.random.key(0), None))
        runner = Runner(prob, est, opt, cfg.divergence_factor, seed_batching=batching)
        grid = sample_grid(budget, 4, "linear")
        t = time.perf_counter()
        metrics, _, _ = runner.run(stack_instances([()] * n_seeds), keys, grid, per)
        return np.asarray(metrics), grid, time.perf_counter() - t


def main(argv=None) -> int:
    from scipy.stats import mannwhitneyu

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--budget", type=int, default=40_000)
    ap.add_argument("--methods", default="sgd,reinforce,ars_v2t")
    args = ap.parse_args(argv)
    for m in args.methods.split(","):
        old, grid, t_old = curves(m, args.seeds, args.budget, "vmap")
        new, _, t_new = curves(m, args.seeds, args.budget, "map")
        same = np.sum(np.any(old != new, axis=1) == 0)
        print(f"{m}: {args.seeds} seeds, vmap {t_old:.0f} s, map {t_new:.0f} s (with compile); "
              f"{same} seeds bit-identical, largest difference {np.max(np.abs(old - new)):.4g}")
        for j in (2, 3, 4):  # grid = 0, B/4, B/2, 3B/4, B
            p = mannwhitneyu(old[:, j], new[:, j]).pvalue if np.any(old[:, j] != new[:, j]) \
                else 1.0
            print(f"  {int(grid[j]):>8,} samples: vmap {old[:, j].mean():.4f} "
                  f"(median {np.median(old[:, j]):.4f}), map {new[:, j].mean():.4f} "
                  f"(median {np.median(new[:, j]):.4f}), Mann-Whitney p = {p:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
