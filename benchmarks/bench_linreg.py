"""Linear-regression throughput: actionspace against a plain NumPy loop, in one process.

For each method at d = 100 and d = 1000 this measures samples per second of

* actionspace: the jitted, vmapped training run (one seed; compile excluded by a
  warm-up run of the same shapes), with evaluation on the shared 100-point grid;
* reference: a NumPy loop that does what the authors' scripts do (PROTOCOL 2): every
  batch is drawn with ``np.random.multivariate_normal`` (which refactors C every call),
  ARS scores one direction on one example at a time, and the test loss is computed on a
  fresh batch after every update.  It runs for a fixed wall time and its rate is measured.

It also measures the Philox normals against JAX's threefry, and Philox at its rounds
per loop iteration against one round per iteration (``rng`` rows; their "samples" are
normals; ``--rng-only`` runs only these), 10 vmapped seeds against 1 seed, and the
d^2-flop bound on drawing one example (matmul GFLOP/s / d^2).  Writes a CSV with the columns
benchmark, problem, method, setting, samples_per_s, reference_samples_per_s, ratio.

    python benchmarks/bench_linreg.py --out benchmarks/latest.csv [--quick] [--rng-only]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

import actionspace  # noqa: F401  (float64)
from actionspace import rng
from actionspace.experiments.bandit import make_problem
from actionspace.experiments.linreg import linreg_config
from actionspace.methods import get_method
from actionspace.train import Runner, sample_grid, samples_per_update, seed_key, stack_instances

COLUMNS = ["benchmark", "problem", "method", "setting", "samples_per_s",
           "reference_samples_per_s", "ratio"]
METHODS = ["sgd", "newton", "reinforce", "natural_reinforce", "ars_v2t"]


# ---- actionspace ---------------------------------------------------------------------------

RNG = ["philox"]


def bench_config(dim: int, method: str, n_seeds: int, budget: int):
    """The faithful preset, except SGD at d >= 1000 uses the paper's lr 0.01: the code's
    0.1 diverges there (every seed), and a stopped run would not measure throughput."""
    sets = ["sgd.lr=0.01"] if method == "sgd" and dim >= 1000 else []
    sets.append(f"run.rng={RNG[0]}")
    return linreg_config(dim, [method], n_seeds, budget, "faithful", sets)


def ours(dim: int, method: str, budget: int, n_seeds: int = 1):
    """Samples per second (all seeds together) of one jitted, vmapped run."""
    cfg = bench_config(dim, method, n_seeds, budget)
    with rng.use(cfg.rng):
        return _ours(cfg, dim, method, budget)


def _ours(cfg, dim, method, budget):
    problem = make_problem(cfg)
    est, opt = get_method(method).build(problem, cfg.methods[method], cfg.protocol)
    insts = [problem.make_instance(jax.random.fold_in(seed_key(s), 0)) for s in cfg.seeds]
    stacked = stack_instances(insts)
    keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
    per = samples_per_update(problem, est, insts[0], problem.init_params(jax.random.key(0),
                                                                         insts[0]))
    runner = Runner(problem, est, opt, cfg.divergence_factor)
    warm = sample_grid(per * 10, cfg.grid_points, cfg.grid)
    runner.run(stacked, keys, warm, per)  # compile (same shapes as the timed run)
    grid = sample_grid(budget, cfg.grid_points, cfg.grid)
    t0 = time.perf_counter()
    _, samples, _ = runner.run(stacked, keys, grid, per)
    dt = time.perf_counter() - t0
    return float(samples[:, -1].sum()) / dt


# ---- the authors' way, in NumPy ------------------------------------------------------------

class RefEnv:
    """PROTOCOL 2.1 as the authors' code does it (multivariate_normal at every batch)."""

    def __init__(self, d: int, rng: np.random.RandomState):
        self.d, self.rng = d, rng
        self.w = rng.randn(d + 1) / np.sqrt(d + 1)
        g = rng.randn(d + 1, d + 1)
        s, u = np.linalg.eig(g.T @ g)
        s, u = s.real, u.real
        s[: d // 2] *= 2
        s[d // 2:] /= 2
        self.cov = (u * s) @ u.T
        self.mean = np.zeros(d + 1)

    def batch(self, n: int):
        x = self.rng.multivariate_normal(self.mean, self.cov, size=n) / np.sqrt(self.d)
        x[:, 0] = 1.0
        y = x @ self.w + 0.001 * self.rng.randn()
        return x, y


def reference(dim: int, method: str, hp, seconds: float) -> float:
    """Samples per second of the authors'-style loop, run for about ``seconds``."""
    rng = np.random.RandomState(0)
    env = RefEnv(dim, rng)
    w = 5 * rng.randn(dim + 1) / np.sqrt(dim + 1)
    samples, t0 = 0, time.perf_counter()
    m = v = np.zeros(dim + 1)
    t = 0
    n_stat, s_mean, s_m2 = 0, np.zeros(dim), np.zeros(dim)
    while time.perf_counter() - t0 < seconds:
        t += 1
        if method in ("sgd", "newton"):
            x, y = env.batch(hp.batch_size)
            g = x.T @ (x @ w - y) / len(y)
            if method == "sgd":
                w = w - hp.lr * g
            else:
                hess = x.T @ x / len(y) + hp.ridge * np.eye(dim + 1)
                w = w - np.linalg.inv(hess) @ g
            samples += len(y)
            test_n = hp.batch_size
        elif method in ("reinforce", "natural_reinforce"):
            x, y = env.batch(hp.batch_size)
            mu = x @ w
            a = mu + hp.exploration_std * rng.randn(len(y))
            r = -0.5 * (a - y) ** 2
            g = -(x.T @ (r * (a - mu))) / len(y)
            if method == "reinforce":  # numpy Adam (PROTOCOL 0.4)
                m = 0.9 * m + 0.1 * g
                v = 0.999 * v + 0.001 * g**2
                w = w - hp.lr * (m / (1 - 0.9**t)) / (np.sqrt(v / (1 - 0.999**t)) + 1e-8)
            else:
                fisher = x.T @ x / len(y) + hp.damping * np.eye(dim + 1)
                u = np.linalg.lstsq(fisher, g, rcond=None)[0]
                w = w - np.sqrt(hp.lr / np.sqrt(t) / (g @ u)) * u
            samples += len(y)
            test_n = hp.batch_size
        else:  # ARS V2-t: an env batch of N examples, then one direction at a time
            n_dir, b, nu = hp.num_directions, hp.num_top_directions, hp.perturbation
            deltas = rng.randn(n_dir, dim + 1)
            mean = s_mean.copy()
            std = np.sqrt(s_m2 / (n_stat - 1)) if n_stat > 1 else np.ones(dim)
            std = np.where(std == 0, 1.0, std)
            rets = np.zeros((n_dir, 2))
            xb, yb = env.batch(n_dir)
            for k in range(n_dir):
                x, y = xb[k:k + 1], yb[k:k + 1]
                n_stat += 1
                delta = x[0, 1:] - s_mean
                s_mean = s_mean + delta / n_stat
                s_m2 = s_m2 + delta * (x[0, 1:] - s_mean)
                xn = x.copy()
                xn[0, 1:] = (x[0, 1:] - mean) / std
                for j, sign in enumerate((1, -1)):
                    rets[k, j] = -0.5 * ((xn @ (w + sign * nu * deltas[k]))[0] - y[0]) ** 2
            top = np.argsort(rets.max(axis=1))[-b:]
            sig = rets[top].std() or 1.0
            w = w + hp.step_size / (b * sig) * (rets[top, 0] - rets[top, 1]) @ deltas[top]
            samples += 2 * n_dir
            test_n = n_dir
        xt, yt = env.batch(test_n)  # evaluation after every update, fresh test batch
        float(np.mean(0.5 * (xt @ w - yt) ** 2))
    return samples / (time.perf_counter() - t0)


def normals_per_s(generator: str, size: int, n_iter: int = 2000) -> float:
    """Standard normals per second drawn ``size`` at a time inside a compiled loop."""
    from jax import lax

    key = jax.random.key(0)
    with rng.use(generator):
        f = jax.jit(lambda c: lax.fori_loop(
            0, n_iter, lambda i, a: a + rng.normal(jax.random.fold_in(key, i), (size,)).sum(), c))
        zero = jax.numpy.zeros((), jax.numpy.float32)
        f(zero).block_until_ready()
        t0 = time.perf_counter()
        f(zero).block_until_ready()
    return size * n_iter / (time.perf_counter() - t0)


def matmul_gflops(dtype=np.float64, n: int = 2000) -> float:
    a = np.random.default_rng(0).standard_normal((n, n)).astype(dtype)
    a @ a
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        a @ a
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="benchmarks/latest.csv")
    ap.add_argument("--quick", action="store_true", help="shorter runs (for a smoke test)")
    ap.add_argument("--dims", default="100,1000")
    ap.add_argument("--ref-seconds", type=float, default=4.0)
    ap.add_argument("--rng", choices=rng.GENERATORS, default="philox",
                    help="the generator of actionspace's runs")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--no-seeds", action="store_true", help="skip the 10-seed runs")
    ap.add_argument("--no-reference", action="store_true", help="skip the NumPy loop")
    ap.add_argument("--rng-only", action="store_true", help="only the rng rows")
    args = ap.parse_args(argv)
    RNG[0] = args.rng
    dims = [int(d) for d in args.dims.split(",")]
    budgets = {100: 300_000, 1000: 100_000}
    if args.quick:
        budgets = {100: 30_000, 1000: 10_000}
        args.ref_seconds = min(args.ref_seconds, 1.0)
    rows = []
    gf = matmul_gflops()
    print(f"numpy float64 matmul: {gf:.1f} GFLOP/s; jax {jax.__version__}; "
          f"{platform.processor() or platform.machine()}", file=sys.stderr)
    for size in (1_000, 10_000):
        fast, slow = normals_per_s("philox", size), normals_per_s("threefry", size)
        rows.append({"benchmark": "rng", "problem": "normals", "method": "philox",
                     "setting": f"{size:,} normals per call, reference = jax threefry",
                     "samples_per_s": fast, "reference_samples_per_s": slow,
                     "ratio": fast / slow})
        print(f"normals, {size:,} per call: philox {fast:,.0f}/s  threefry {slow:,.0f}/s",
              file=sys.stderr)
    # Philox's rounds per loop iteration (the same integers either way): at 1,000, at
    # 10,000 and at ARS's 50 x 21,840 directions of an MNIST update
    for size, n_iter in ((1_000, 2000), (10_000, 2000), (1_092_000, 20)):
        rates = {}
        for unroll in (rng._UNROLL, 1):
            old_unroll, rng._UNROLL = rng._UNROLL, unroll
            try:
                rates[unroll] = normals_per_s("philox", size, n_iter)
            finally:
                rng._UNROLL = old_unroll
        now = rng._UNROLL
        rows.append({"benchmark": "rng", "problem": "normals", "method": "philox",
                     "setting": f"{size:,} normals per call, {now} rounds per loop iteration, "
                                "reference = 1 round per iteration",
                     "samples_per_s": rates[now], "reference_samples_per_s": rates[1],
                     "ratio": rates[now] / rates[1]})
        print(f"normals, {size:,} per call: {now} rounds per iteration {rates[now]:,.0f}/s, "
              f"1 round {rates[1]:,.0f}/s", file=sys.stderr)
    for dim in ([] if args.rng_only else dims):
        budget = budgets.get(dim, 100_000)
        rows.append({"benchmark": "bound", "problem": f"linreg-d{dim}", "method": "draw_x",
                     "setting": f"matmul {gf:.1f} GFLOP/s / d^2 flops per example",
                     "samples_per_s": gf * 1e9 / dim**2, "reference_samples_per_s": np.nan,
                     "ratio": np.nan})
        for method in args.methods.split(","):
            hp = bench_config(dim, method, 1, budget).methods[method]
            one = ours(dim, method, budget)
            ref = np.nan if args.no_reference else reference(dim, method, hp, args.ref_seconds)
            rows.append({"benchmark": "throughput", "problem": f"linreg-d{dim}", "method": method,
                         "setting": f"1 seed, {budget:,} samples, faithful preset, {args.rng}"
                                    + (", lr 0.01" if method == "sgd" and dim >= 1000 else ""),
                         "samples_per_s": one, "reference_samples_per_s": ref,
                         "ratio": one / ref})
            ten = np.nan if args.no_seeds else ours(dim, method, budget, n_seeds=10)
            if not args.no_seeds:
                rows.append({"benchmark": "seeds", "problem": f"linreg-d{dim}", "method": method,
                             "setting": "10 seeds vmapped vs 1 seed (reference = 1 seed)",
                             "samples_per_s": ten, "reference_samples_per_s": one,
                             "ratio": ten / one})
            print(f"d={dim:<5} {method:<18} ours {one:>12,.0f}/s  ref {ref:>10,.0f}/s  "
                  f"x{one / ref:>7.1f}   10 seeds {ten:>12,.0f}/s (x{ten / one:.1f})",
                  file=sys.stderr)
    df = pd.DataFrame(rows, columns=COLUMNS)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out, index=False, float_format="%.6g")
    with pd.option_context("display.width", 200, "display.max_colwidth", 60):
        print(df.to_string(index=False, float_format=lambda v: f"{v:,.1f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
