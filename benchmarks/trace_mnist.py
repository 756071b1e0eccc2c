"""Where one MNIST update's wall time goes, op by op: XLA:CPU's own trace of the
compiled program (``jax.profiler``, written as a Perfetto trace and read back here).

It runs ``--updates`` SGD or REINFORCE-sized updates (the ``faithful`` LeNet, cross-
entropy gradient, batch ``--batch``) in one ``fori_loop``, traces three calls, and
prints per update: the executor's wall time, the sum of the ops' own times, and the
ops that take the most, each with the shape and kind of the optimised HLO instruction
that names it and the JAX operation it came from.  (An op's time is its wall time on
the thread that ran it: the trace does not say how much of it used the second core.)

    python benchmarks/trace_mnist.py [--batch 64] [--updates 50] [--top 15]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import sys
import tempfile

import jax
import jax.numpy as jnp

import actionspace  # noqa: F401  (float64 on, as in a run)
from actionspace.data import load
from actionspace.problems import mnist as M

SKIP = ("$", "ThunkExecutor", "Slinky", "TfrtCpu", "PjRt", "Execute")


def program(batch: int, updates: int):
    d = load(None)
    tx, ty = jnp.asarray(d.train_x), jnp.asarray(d.train_y, jnp.int32)

    def loss(p, idx):
        x = (tx[idx].astype(jnp.float32) / 255.0 - M.PIXEL_MEAN) / M.PIXEL_STD
        logits = M.lenet_apply(p, x)
        return -jnp.mean(jnp.take_along_axis(jax.nn.log_softmax(logits), ty[idx][:, None], 1))

    @jax.jit
    def run(p, key):
        def body(i, c):
            p, k = c
            k, s = jax.random.split(k)
            g = jax.grad(loss)(p, jax.random.randint(s, (batch,), 0, ty.shape[0]))
            return jax.tree_util.tree_map(lambda a, b: a - 0.01 * b, p, g), k
        return jax.lax.fori_loop(0, updates, body, (p, key))[0]

    return run, M.lenet_init(jax.random.key(0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--updates", type=int, default=50)
    ap.add_argument("--top", type=int, default=15)
    args = ap.parse_args(argv)
    run, params = program(args.batch, args.updates)
    key = jax.random.key(1)
    jax.block_until_ready(run(params, key))
    calls = 3
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(run(params, key))
        (path,) = glob.glob(f"{tmp}/**/*.trace.json.gz", recursive=True)
        trace = json.load(gzip.open(path))
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    n = calls * args.updates
    ops, wall = collections.Counter(), 0.0
    for e in events:
        if e.get("ph") != "X":
            continue
        if e["name"] == "ThunkExecutor::Execute (wait for completion)":
            wall += e.get("dur", 0)
        elif not e["name"].startswith(SKIP) and "::" not in e["name"]:
            ops[e["name"]] += e.get("dur", 0)
    hlo = run.lower(params, key).compile().as_text()
    print(f"batch {args.batch}: {wall / 1000 / n:.2f} ms of wall time per update, "
          f"{sum(ops.values()) / 1000 / n:.2f} ms in ops")
    for name, us in ops.most_common(args.top):
        line = re.search(rf"^\s*(?:ROOT )?%{re.escape(name)} = ([^\n]*)", hlo, re.M)
        what = "" if line is None else line.group(1)
        meta = re.search(r'op_name="([^"]*)"', what)
        print(f"{us / 1000 / n:7.3f} ms  {name:<28} {what.split('(')[0][:40]:<40} "
              f"{meta.group(1).split('/')[-1] if meta else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
