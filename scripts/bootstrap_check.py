"""Check MNIST's bootstrap test accuracy (protocol.test_set = "bootstrap", Q2) inside the
compiled training loop against a plain recomputation.

It runs SGD with a step of 1e-30 (the network stays at its initial weights, to the last
bit), ``faithful`` (bootstrap evaluations), and recomputes every evaluation point of
every seed as NumPy's mean of the initial network's 0/1 correctness over that
evaluation's own 10,000 draws (``jax.random.randint`` of ``fold_in(KEY_EVAL stream, j)``,
as ``train.Runner`` draws them).  Any difference is printed and the exit status is 1.

    python scripts/bootstrap_check.py --mnist-dir DIR [--seeds 2] [--points 50]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from actionspace.config import KEY_EVAL, KEY_INIT
from actionspace.experiments.bandit import run_config
from actionspace.experiments.mnist import mnist_config
from actionspace.problems.mnist import MNIST
from actionspace.train import seed_key


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mnist-dir", default=None, help="IDX folder (default: built-in data)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--points", type=int, default=50)
    args = ap.parse_args(argv)
    # one config for the run and for the recomputation: the same data, protocol and seeds
    cfg = mnist_config(["sgd"], args.seeds, 64 * args.points, "faithful", ["sgd.lr=1e-30"],
                       grid_points=args.points, mnist_dir=args.mnist_dir)
    with tempfile.TemporaryDirectory() as tmp:
        curves = run_config(cfg, Path(tmp))
    prob = MNIST.from_config(cfg)
    proto = prob.protocol
    inst = prob.bind(prob.shared_data(), ())
    n, bad = len(prob.data.test_y), 0
    for seed, g in curves.groupby("seed"):
        theta = prob.init_params(jax.random.fold_in(seed_key(int(seed)), KEY_INIT), inst)
        ok = np.asarray(prob.correct(inst, theta, None))[:n]
        ek = jax.random.fold_in(seed_key(int(seed)), KEY_EVAL)
        got = g.sort_values("samples").value.to_numpy()
        want = np.array([ok[np.asarray(jax.random.randint(
            jax.random.fold_in(ek, j), (proto.test_draws,), 0, n))].mean()
            for j in range(len(got))])
        off = np.nonzero(np.abs(got - want) > 1e-6)[0]
        bad += len(off)
        print(f"seed {seed}: {len(got)} evaluations, {len(off)} differ"
              + (f" (at {off.tolist()})" if len(off) else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
