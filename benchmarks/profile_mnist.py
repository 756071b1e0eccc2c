"""Where an MNIST update spends its time: each piece of SGD, REINFORCE and ARS V2-t
jitted alone at the run's shapes (one seed, ``faithful``), with XLA's own count of its
FLOPs and bytes, against a float32 matmul peak and a memory-bandwidth peak measured in
the same run (a roofline row per piece).

Pieces: drawing the images; conv1 / conv2 blocks (im2col matmul, 2x2 max-pool, ReLU)
forward, and their backward (the vjp of the block, the weights' and the input's
cotangents); the fully connected head; the whole forward and the whole update; for
ARS the 50 x 21,840 direction normals and the 100 perturbed networks scoring one
image each; and one evaluation pass over the test set.

    python benchmarks/profile_mnist.py [--out benchmarks/mnist_profile.csv] [--mnist-dir DIR]

Times are medians of repeated calls (``--seconds`` per piece).  The pieces overlap (a
whole update is not the sum of its parts: XLA fuses across them), so the "of update"
column is a share, not a partition.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import actionspace  # noqa: F401  (float64 on, as in a run)
from actionspace import rng
from actionspace.experiments.bandit import make_problem
from actionspace.experiments.mnist import mnist_config
from actionspace.methods import get_method
from actionspace.problems import mnist as M
from actionspace.train import own_step

COLUMNS = ["method", "piece", "ms", "of_update", "gflop", "mbytes", "gflop_s", "gbyte_s",
           "of_flop_peak", "of_byte_peak"]


def _timed(f, *args, seconds: float) -> float:
    """Median seconds of one call of the compiled ``f``."""
    jax.block_until_ready(f(*args))
    ts, t_end = [], time.perf_counter() + seconds
    while time.perf_counter() < t_end or len(ts) < 5:
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _cost(f, *args) -> tuple[float, float]:
    """(FLOPs, bytes accessed) of the compiled ``f``, as XLA counts them."""
    c = f.lower(*args).compile().cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return float(c.get("flops", np.nan)), float(c.get("bytes accessed", np.nan))


def peaks(seconds: float) -> tuple[float, float]:
    """(GFLOP/s of a 2048^3 float32 matmul, GB/s of summing a 256 MiB float32 array:
    a streaming read, the memory side of the roofline)."""
    a = jnp.ones((2048, 2048), jnp.float32)
    mm = jax.jit(lambda a: a @ a)
    t = _timed(mm, a, seconds=seconds)
    b = jnp.ones((64 * 2**20,), jnp.float32)
    rd = jax.jit(lambda b: jnp.sum(b))
    tb = _timed(rd, b, seconds=seconds)
    return 2 * 2048**3 / t / 1e9, b.nbytes / tb / 1e9


def pieces(mnist_dir=None):
    """(method, piece, jitted function, args) at the faithful run's shapes."""
    return [row for method in ("sgd", "reinforce", "ars_v2t")
            for row in _method_pieces(method, mnist_dir)]


def _method_pieces(method: str, mnist_dir) -> list:
    out = []
    key = jax.random.key(0)
    if True:  # one scope per method: the closures below bind this method's objects
        cfg = mnist_config([method], 1, 1000, "faithful", mnist_dir=mnist_dir)
        with rng.use(cfg.rng):
            prob = make_problem(cfg)
            inst = prob.bind(prob.shared_data(), ())
            hp = cfg.methods[method]
            est, _ = get_method(method).build(prob, hp, cfg.protocol)
            theta = prob.init_params(key, inst)
            params = M.unravel(theta)
            state = est.init(theta)
            oracle = prob.oracle(est.level, inst)
            b = hp.batch_size if method != "ars_v2t" else 2 * hp.num_directions
            x, _ = prob.draw(inst, key, b)
            img = x.reshape(b, 28, 28, 1)
            h1 = M._conv_pool_relu(img, params["conv1"])
            h2 = M._conv_pool_relu(h1, params["conv2"]).reshape(b, -1)

            def block_vjp(layer, h, with_input):
                def f(lay, h_):
                    return M._conv_pool_relu(h_, lay)
                y, vjp = jax.vjp(f, layer, h)
                g = vjp(jnp.ones_like(y))
                return g if with_input else g[0]

            def head(p, h):
                z = jax.nn.relu(h @ p["fc1"]["w"] + p["fc1"]["b"])
                return z @ p["fc2"]["w"] + p["fc2"]["b"]

            def update(k, th):
                if own_step(est):  # ARS: one update of its own state
                    k_alg, k_env = jax.random.split(k)
                    st = state._replace(params=th)
                    return est.update(st, oracle, k_alg, k_env, 1, k)[0].params
                return est.estimate(k, th, state, oracle)[0]

            rows = [("draw", jax.jit(lambda k: prob.draw(inst, k, b)), (key,))]
            if method == "ars_v2t":
                n, p = hp.num_directions, theta.size
                rows += [
                    ("normals (50 x 21,840)",
                     jax.jit(lambda k: rng.normal(k, (n, p), theta.dtype)), (key,)),
                    ("perturbed forward (100 nets x 1 image)",
                     jax.jit(jax.vmap(lambda th, xi: prob.apply(th, xi[None]))),
                     (theta + 0.03 * rng.normal(key, (b, p), theta.dtype), x)),
                ]
            else:
                rows += [
                    ("conv1 block forward", jax.jit(M._conv_pool_relu), (img, params["conv1"])),
                    ("conv2 block forward", jax.jit(M._conv_pool_relu), (h1, params["conv2"])),
                    ("fc head forward", jax.jit(head), (params, h2)),
                    ("whole forward", jax.jit(prob.apply), (theta, x)),
                    ("conv1 block backward (weights)",
                     jax.jit(lambda lay, h: block_vjp(lay, h, False)), (params["conv1"], img)),
                    ("conv2 block backward (weights, input)",
                     jax.jit(lambda lay, h: block_vjp(lay, h, True)), (params["conv2"], h1)),
                ]
            rows.append(("whole update", jax.jit(update), (key, theta)))
            rows.append((f"evaluation ({int(inst.n_test):,} test images)",
                         jax.jit(lambda th: prob.correct(inst, th, None)), (theta,)))
            out += [(method, name, f, args) for name, f, args in rows]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/mnist_profile.csv")
    ap.add_argument("--mnist-dir", default=None)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing per piece")
    args = ap.parse_args(argv)
    flop_peak, byte_peak = peaks(args.seconds)
    print(f"peaks: {flop_peak:.1f} GFLOP/s (float32 matmul), {byte_peak:.1f} GB/s (copy)")
    rows = []
    for method, name, f, fargs in pieces(args.mnist_dir):
        t = _timed(f, *fargs, seconds=args.seconds)
        flops, nbytes = _cost(f, *fargs)
        rows.append({"method": method, "piece": name, "ms": 1e3 * t,
                     "gflop": flops / 1e9, "mbytes": nbytes / 1e6,
                     "gflop_s": flops / t / 1e9, "gbyte_s": nbytes / t / 1e9,
                     "of_flop_peak": flops / t / 1e9 / flop_peak,
                     "of_byte_peak": nbytes / t / 1e9 / byte_peak})
        print(f"{method:10s} {name:42s} {1e3 * t:8.2f} ms", flush=True)
    df = pd.DataFrame(rows)
    upd = df[df.piece == "whole update"].set_index("method")["ms"]
    df["of_update"] = df.ms / df.method.map(upd)
    df["flop_peak_gflop_s"], df["byte_peak_gbyte_s"] = flop_peak, byte_peak
    df = df[COLUMNS + ["flop_peak_gflop_s", "byte_peak_gbyte_s"]]
    df.to_csv(args.out, index=False)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(df.round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
