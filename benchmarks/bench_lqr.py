"""LQG throughput: the whole paper sweep's wall time, environment steps per second per
method against a plain NumPy loop in the same process, and scaling with d and H.

* ``sweep``: ``actionspace run lqr`` at the paper's size (9 horizons x 10 seeds x ARS
  V1-t, REINFORCE, ExAct; faithful), into a fresh directory: wall time including every
  compile, and the time of a second sweep with the compiled loops warm (new seeds'
  stores, same shapes).
* ``throughput``: updates of one method run as a jitted fori_loop vmapped over 10 seeds
  (compile excluded by a warm-up), in environment steps per second, beside the authors'
  way: a Python loop over trajectories and time steps with NumPy matrix-vector
  products (one trajectory at a time, as ``ars/lqr_ars.py`` and
  ``reinforce/lqr_reinforce.py`` do), run for a fixed wall time.  Same process, so
  the ratio is meaningful even when the machine's speed drifts.
* ``scaling``: ARS V1-t steps per second against d (H = 40) and H (d = 100).
* ``cost``: one exact J(K) at d = 100 (the eigenbasis recursion, O(d^2 m) per step)
  against the plain O(d^3) recursion in NumPy.

    python benchmarks/bench_lqr.py --out benchmarks/lqr_latest.csv [--quick]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from jax import lax

import actionspace  # noqa: F401
from actionspace.config import KEY_ALG, KEY_ENV
from actionspace.experiments.lqr import build_systems, seed_keys
from actionspace.lqr import lqr_config, run_lqr
from actionspace.methods import build_episodic as build_learner
from actionspace.problems.lqr import LQR, policy_cost
from actionspace.train import seed_stream

COLUMNS = ["benchmark", "method", "setting", "seconds", "samples_per_s",
           "reference_samples_per_s", "ratio"]


def sweep(quick: bool) -> list[dict]:
    horizons = "10,40,160" if quick else None
    rows = []
    tmp = Path(tempfile.mkdtemp())
    try:
        for label, seeds in (("cold (compiles included)", 10),
                             ("warm (compiled, other seeds)", list(range(1, 11)))):
            cfg = lqr_config(horizons, seeds=seeds, protocol="faithful")
            t = time.perf_counter()
            run_lqr(cfg, tmp / label[:4])
            rows.append({"benchmark": "sweep", "method": "ars_v1t,reinforce,exact",
                         "setting": f"{len(cfg.horizons)} H x 10 seeds, {label}",
                         "seconds": time.perf_counter() - t})
    finally:
        shutil.rmtree(tmp)
    return rows


def _systems(dim: int, h_max: int, n_seeds: int = 10, protocol="faithful"):
    cfg = lqr_config([h_max], dim, seeds=n_seeds, protocol=protocol)
    kds = seed_keys(cfg.seeds)
    systems, _, _, _ = build_systems(kds, dim, 1, cfg.protocol, h_max)
    return cfg, kds, systems


def ours(method: str, dim: int, H: int, updates: int, n_seeds: int = 10) -> float:
    """Environment steps per second of ``updates`` updates for ``n_seeds`` seeds."""
    cfg, kds, systems = _systems(dim, H, n_seeds)
    cfg = lqr_config([H], dim, seeds=n_seeds, methods=method)
    learner = build_learner(method, cfg.methods[method], cfg.protocol)

    @jax.jit
    def run(systems, kds):
        def one(sys, kd):
            ke, ka = seed_stream(kd, KEY_ENV), seed_stream(kd, KEY_ALG)

            def body(e, c):
                st, n = c
                st, k = learner.update(st, LQR.oracle(sys), jax.random.fold_in(ka, e),
                                       jax.random.fold_in(ke, e), H)
                return st, n + k

            st, n = lax.fori_loop(0, updates, body, (learner.init(sys.K0), 0))
            return learner.gain(st), n  # return the gain: else XLA drops the rollouts

        return jax.vmap(one)(systems, kds)

    jax.block_until_ready(run(systems, kds))  # compile
    t = time.perf_counter()
    _, n = jax.block_until_ready(run(systems, kds))
    return float(np.sum(n)) / (time.perf_counter() - t)


def reference(method: str, dim: int, H: int, seconds: float) -> float:
    """The authors' way: one trajectory at a time, NumPy matvecs in Python loops."""
    cfg, _, systems = _systems(dim, H, 1)
    s = jax.tree_util.tree_map(lambda a: np.asarray(a[0]), systems)
    A, B, R = s.A, s.B, float(s.R[0, 0])
    r = np.random.RandomState(0)
    noise_std, m0, s0 = float(s.noise_std), s.m0, float(s.s0_std)
    K = s.K0.copy()

    def rollout(Kp, act_noise=None):
        x = m0 + s0 * r.randn(dim)
        ret = 0.0
        for t in range(H):
            a = Kp @ x
            if act_noise is not None:
                a = a + act_noise[t]
            ret -= x @ x + R * (a @ a)
            x = A @ x + B @ a + noise_std * r.randn(dim)
        return ret

    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if method == "ars_v1t":
            N, b = 20, 10
            deltas = r.randn(N, 1, dim)
            rp = np.array([rollout(K + 0.02 * d) for d in deltas])
            rm = np.array([rollout(K - 0.02 * d) for d in deltas])
            top = np.argsort(np.maximum(rp, rm))[-b:]
            sig = np.std(np.concatenate([rp[top], rm[top]])) or 1.0
            K = K + 0.03 / (b * sig) * np.tensordot(rp[top] - rm[top], deltas[top], 1)
            steps += 2 * N * H
        else:  # reinforce: 10 trajectories, the score terms formed per step
            for _ in range(10):
                rollout(K, act_noise=r.randn(H, 1))
            steps += 10 * H
    return steps / (time.perf_counter() - t0)


def cost_timing(dim: int = 100, H: int = 160) -> dict:
    _, _, systems = _systems(dim, H, 1)
    sys0 = jax.tree_util.tree_map(lambda a: a[0], systems)
    f = jax.jit(lambda s, K: policy_cost(s, K, H, False, False))
    jax.block_until_ready(f(sys0, sys0.K0))
    t = time.perf_counter()
    for _ in range(20):
        out = f(sys0, sys0.K0)
    jax.block_until_ready(out)
    ours_s = (time.perf_counter() - t) / 20
    A, B, K = (np.asarray(v) for v in (sys0.A, sys0.B, sys0.K0))
    t = time.perf_counter()
    for _ in range(3):
        S, mu = np.eye(dim) / dim, np.asarray(sys0.m0)
        for _ in range(H):
            S = A @ S @ A.T + B @ K @ S @ K.T @ B.T
            mu = (A + B @ K) @ mu
    ref_s = (time.perf_counter() - t) / 3
    return {"benchmark": "cost", "method": "J(K)", "setting": f"d = {dim}, H = {H}",
            "seconds": ours_s, "reference_samples_per_s": None,
            "ratio": ref_s / ours_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/lqr_latest.csv")
    ap.add_argument("--quick", action="store_true", help="fewer horizons and settings")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep timing")
    args = ap.parse_args(argv)
    rows = [] if args.no_sweep else sweep(args.quick)
    for r_ in rows:
        print(f"sweep {r_['setting']}: {r_['seconds']:.1f} s", flush=True)
    updates = {10: 40, 40: 10, 160: 3}
    for method in ("ars_v1t", "reinforce", "exact"):
        for H in ((40,) if args.quick else (10, 40, 160)):
            k = updates[H] * (4 if method == "reinforce" else 1)
            sps = ours(method, 100, H, k)
            ref = reference(method, 100, H, 2.0) if method != "exact" else None
            rows.append({"benchmark": "throughput", "method": method,
                         "setting": f"d = 100, H = {H}, 10 seeds", "samples_per_s": sps,
                         "reference_samples_per_s": ref, "ratio": sps / ref if ref else None})
            print(f"{method} H={H}: {sps:,.0f} steps/s"
                  + (f", reference {ref:,.0f}, ratio {sps / ref:.1f}x" if ref else ""), flush=True)
    for dim in ((30, 100) if args.quick else (30, 100, 300, 1000)):
        sps = ours("ars_v1t", dim, 40, 5)
        rows.append({"benchmark": "scaling_d", "method": "ars_v1t",
                     "setting": f"d = {dim}, H = 40, 10 seeds", "samples_per_s": sps})
        print(f"scaling d={dim}: {sps:,.0f} steps/s", flush=True)
    for H in ((10, 160) if args.quick else (10, 40, 160, 640)):
        sps = ours("ars_v1t", 100, H, max(1, 400 // H))
        rows.append({"benchmark": "scaling_H", "method": "ars_v1t",
                     "setting": f"d = 100, H = {H}, 10 seeds", "samples_per_s": sps})
        print(f"scaling H={H}: {sps:,.0f} steps/s", flush=True)
    c = cost_timing()
    rows.append(c)
    print(f"J(K) d=100 H=160: {1e3 * c['seconds']:.2f} ms, {c['ratio']:.0f}x the dense "
          "NumPy recursion", flush=True)
    df = pd.DataFrame(rows, columns=COLUMNS)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
