"""MNIST throughput: samples per second per method, GFLOP/s against the matmul peak,
and the ratio against a plain loop, in one process.

For SGD, REINFORCE and ARS V2-t on the built-in data (faithful protocol) this measures

* ours: the compiled training run of ``actionspace run mnist`` (1 seed and 10 seeds;
  compile excluded by a warm-up run of the same shapes), with the seeds mapped one
  after another in one stream (the program before) and split into two streams run at
  once from two threads (the default on 2 cores now), in the same run;
* reference: a plain loop doing what the authors' scripts do, with the same model
  code jitted: one compiled call per update from Python for SGD and REINFORCE, and for
  ARS a Python loop over the 2N perturbed networks, each run on its one image (the
  authors' ``for`` over directions), with the update in NumPy.  It runs for a fixed
  wall time.

GFLOP/s counts the network's multiply-adds only: a forward pass is 0.96 MFLOP
(conv1 288k, conv2 640k, fc 33k), a training sample (SGD, REINFORCE) 3 forward passes'
worth (forward, and backward through activations and weights), an ARS sample one
forward pass.  The peak is a 2048x2048 float32 matmul measured in the same run.

    python benchmarks/bench_mnist.py --out benchmarks/mnist_latest.csv [--quick]
        [--mnist-dir DIR] [--skip-reference]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import actionspace  # noqa: F401
from actionspace import rng
from actionspace.experiments.bandit import make_problem
from actionspace.experiments.mnist import mnist_config
from actionspace.methods import get_method
from actionspace.train import Runner, sample_grid, samples_per_update, seed_key, stack_instances

FWD_FLOPS = 2 * (576 * 25 * 10 + 64 * 250 * 20 + 320 * 50 + 50 * 10)
TRAIN_FACTOR = {"sgd": 3.0, "reinforce": 3.0, "ars_v2t": 1.0}
COLUMNS = ["benchmark", "method", "setting", "samples_per_s", "gflop_s", "peak_gflop_s",
           "fraction_of_peak", "reference_samples_per_s", "ratio", "eval_s"]


def matmul_peak() -> float:
    a = jnp.ones((2048, 2048), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    jax.block_until_ready(f(a))
    t = time.perf_counter()
    for _ in range(10):
        out = f(a)
    jax.block_until_ready(out)
    return 2 * 2048**3 * 10 / (time.perf_counter() - t) / 1e9


def batched_matmul() -> tuple[float, float]:
    """(plain, vmapped-with-batch-1) ms of conv1's im2col matmul for 256 images.

    What vmap over seeds makes of per-seed data times per-seed weights is a batched
    dot_general; XLA:CPU runs it slower than the plain matmul of the same shape."""
    a = jnp.ones((256 * 576, 25), jnp.float32)
    w = jnp.ones((25, 10), jnp.float32)
    out = []
    for f, args in ((jax.jit(lambda a, w: a @ w), (a, w)),
                    (jax.jit(jax.vmap(lambda a, w: a @ w)), (a[None], w[None]))):
        jax.block_until_ready(f(*args))
        t = time.perf_counter()
        for _ in range(100):
            r = f(*args)
        jax.block_until_ready(r)
        out.append((time.perf_counter() - t) / 100 * 1e3)
    return out[0], out[1]


def ours(method: str, n_seeds: int, budget: int, batching: str = "map", streams: int = 1,
         mnist_dir=None) -> tuple[float, float]:
    """(training samples/s, seconds per evaluation of all seeds) of the compiled run.

    Two runs with the same 10 evaluation points, of ``budget`` and ``2 * budget``
    samples: the difference of their times is pure training (compile, evaluation and
    fixed costs cancel).  The evaluation is timed alone: a run of the evaluation at 0
    samples only, one chunk of ``runner.chunk`` evaluations (the padding points are
    evaluated too), its start-up included, so an upper bound.  ``batching``: the seeds
    vmapped or mapped one after another; ``streams``: how many groups of mapped seeds
    run at once."""
    cfg = mnist_config([method], n_seeds, budget, "faithful", mnist_dir=mnist_dir)
    with rng.use(cfg.rng):
        prob = make_problem(cfg)
        est, opt = get_method(method).build(prob, cfg.methods[method], cfg.protocol)
        insts = stack_instances([()] * n_seeds)
        keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
        per = samples_per_update(prob, est, (), prob.init_params(jax.random.key(0), None))
        runner = Runner(prob, est, opt, cfg.divergence_factor, seed_batching=batching,
                        streams=streams)
        times, used = [], []
        for b in (budget, 2 * budget):
            grid = sample_grid(b, 9, "linear")  # 0 + 9 points: one chunk, no padding
            runner.run(insts, keys, grid[:1], per)  # compile (same program for both)
            t = time.perf_counter()
            _, samples, _ = runner.run(insts, keys, grid, per)
            times.append(time.perf_counter() - t)
            used.append(float(samples[:, -1].sum()))
        t = time.perf_counter()
        runner.run(insts, keys, grid[:1], per)  # one chunk: its padded points evaluate too
        eval_s = (time.perf_counter() - t) / runner.chunk
    rate = (used[1] - used[0]) / (times[1] - times[0])
    return rate, eval_s


def reference(method: str, seconds: float) -> float:
    """A plain loop: one jitted call per update (SGD, REINFORCE) or per network (ARS)."""
    cfg = mnist_config([method], 1, 1000, "faithful")
    prob = make_problem(cfg)
    inst = prob.bind(prob.shared_data(), ())
    hp = cfg.methods[method]
    theta = prob.init_params(jax.random.key(0), inst)
    spent, samples, i = 0.0, 0, 0
    if method in ("sgd", "reinforce"):
        est, opt = get_method(method).build(prob, hp, cfg.protocol)
        oracle_level = est.level

        @jax.jit
        def step(key, theta, opt_state):
            g, _, n = est.estimate(key, theta, est.init(theta), prob.oracle(oracle_level, inst))
            upd, opt_state = opt.update(g, opt_state, theta)
            return theta + upd, opt_state

        opt_state = opt.init(theta)
        step(jax.random.key(0), theta, opt_state)  # compile
        per = hp.batch_size
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            theta, opt_state = step(jax.random.key(i), theta, opt_state)
            jax.block_until_ready(theta)
            samples += per
            i += 1
        return samples / (time.perf_counter() - t0)
    # ARS: the authors' loop over directions, one network and one image per call
    score = jax.jit(lambda th, x, k: prob.param_policy(th, x, k, 1))
    draw = jax.jit(lambda k: prob.draw(inst, k, hp.num_directions))
    score(theta, jnp.zeros((1, 784), jnp.float32), jax.random.key(0))
    draw(jax.random.key(0))
    theta = np.asarray(theta)
    nprng = np.random.default_rng(0)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        deltas = nprng.standard_normal((hp.num_directions, theta.size)).astype(np.float32)
        x, y = draw(jax.random.key(i))
        x, y = np.asarray(x), np.asarray(y)
        r = np.zeros((hp.num_directions, 2))
        for k in range(hp.num_directions):
            for s, sign in enumerate((1.0, -1.0)):
                a = score(theta + sign * hp.perturbation * deltas[k], x[k:k + 1],
                          jax.random.key(i * 1000 + 2 * k + s))
                r[k, s] = 1.0 if int(a[0]) == int(y[k]) else -1.0
        top = np.argsort(r.max(axis=1))[-hp.num_top_directions:]
        sigma = r[top].std() or 1.0
        theta = theta + hp.step_size / (hp.num_top_directions * sigma) * (
            (r[top, 0] - r[top, 1]) @ deltas[top])
        samples += 2 * hp.num_directions
        i += 1
    spent = time.perf_counter() - t0
    return samples / spent


# (seed batching, streams): mapped in one stream (the program before), mapped in two
# streams at once (the default on 2 cores now).  Vmapped seeds, slower still, are in
# BENCHMARKS.md's earlier table.
MODES = (("map", 1), ("map", 2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/mnist_latest.csv")
    ap.add_argument("--quick", action="store_true", help="smaller budgets")
    ap.add_argument("--reference-seconds", type=float, default=8.0)
    ap.add_argument("--matmul-only", action="store_true",
                    help="only the matmul peak and the plain vs batched matmul rows")
    ap.add_argument("--mnist-dir", default=None,
                    help="full MNIST IDX files (default: the built-in subset)")
    ap.add_argument("--skip-reference", action="store_true",
                    help="no plain-loop reference (its column is left empty)")
    args = ap.parse_args(argv)
    data = "built-in data" if args.mnist_dir is None else "full MNIST"
    t_all = time.time()
    peak = matmul_peak()
    print(f"float32 matmul peak (2048^3): {peak:.1f} GFLOP/s", file=sys.stderr)
    plain_ms, batched_ms = batched_matmul()
    print(f"conv1 im2col matmul (147456x25 @ 25x10): plain {plain_ms:.2f} ms, vmapped "
          f"(batch 1) {batched_ms:.2f} ms", file=sys.stderr)
    mm_rows = [{"benchmark": "matmul_ms", "method": "conv1_im2col", "setting": kind,
                "samples_per_s": ms} for kind, ms in (("plain", plain_ms),
                                                      ("vmapped_batch1", batched_ms))]
    if args.matmul_only:
        print(pd.DataFrame(mm_rows, columns=COLUMNS).to_string(index=False))
        return 0
    budget = 5_000 if args.quick else 20_000
    rows = []
    for method in ("sgd", "reinforce", "ars_v2t"):
        ref = math.nan if args.skip_reference else reference(method, args.reference_seconds)
        for n_seeds in (1, 10):
            for batching, streams in MODES:
                if streams > n_seeds:  # one seed is one stream: the same program
                    continue
                rate, eval_s = ours(method, n_seeds, budget, batching, streams, args.mnist_dir)
                mode = f"seeds {batching}ped" + (f", {streams} streams" if batching == "map"
                                                  else "")
                gflops = rate * FWD_FLOPS * TRAIN_FACTOR[method] / 1e9
                rows.append({"benchmark": "throughput", "method": method,
                             "setting": f"{n_seeds} seed(s), {mode}, faithful, "
                                        f"{data}",
                             "samples_per_s": rate, "gflop_s": gflops, "peak_gflop_s": peak,
                             "fraction_of_peak": gflops / peak,
                             "reference_samples_per_s": ref, "ratio": rate / ref,
                             "eval_s": eval_s})
                print(f"{method:<10} {n_seeds:>2} seed(s), {mode}: {rate:>9,.0f} "
                      f"samples/s, {gflops:5.1f} GFLOP/s ({gflops / peak:5.1%} of peak); "
                      f"reference {ref:,.0f}/s -> {rate / ref:.1f}x; one evaluation of all "
                      f"seeds {eval_s:.2f} s", file=sys.stderr)
    df = pd.DataFrame(rows + mm_rows, columns=COLUMNS)
    # the paper-scale figure: 3 methods x 10 seeds x 1e6 samples at the 10-seed rates,
    # with 100 evaluation points and the one at 0 per method
    for batching, streams in MODES:
        mode = f"seeds {batching}ped" + (f", {streams} streams" if batching == "map" else "")
        ten = df[(df.benchmark == "throughput") & df.setting.str.startswith("10")
                 & df.setting.str.contains(mode, regex=False)]
        est_min = sum(1e7 / r + 101 * e for r, e in zip(ten.samples_per_s, ten.eval_s)) / 60
        df.loc[len(df)] = {"benchmark": "paper_scale_estimate_min", "method": "all",
                           "setting": f"3 methods x 10 seeds x 1e6 samples, {mode}, {data}",
                           "samples_per_s": 3e7 / (est_min * 60)}
        print(f"paper-scale figure, {mode}: {est_min:.0f} min", file=sys.stderr)
    print(f"whole benchmark {time.time() - t_all:.0f} s", file=sys.stderr)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    print(df.to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
