"""Tuning throughput: the full paper grid for ARS V2-t on linear regression at d = 100.

* actionspace: ``actionspace tune linreg --dim 100`` (Table I: 475 valid (alpha, N, b,
  nu) x 3 tuning seeds x 1e5 samples = 1,425 runs), timed from the command line in a
  fresh process with an empty output directory and no persistent compilation cache
  (so compiles are counted), under each executor asked for;
* the authors' approach: one process per grid point and seed (their shell script runs
  a Python script per setting), each doing what their ARS code does (bench_linreg's
  NumPy reference loop).  A sample of one grid point per N is run, each in its own
  process: its start-up time (interpreter, numpy, problem) and its samples per second
  are measured, and the whole grid's time is extrapolated as the sum over its 1,425
  runs of start-up + 1e5 / rate, divided by the cores (perfect parallelism: generous).

    python benchmarks/bench_tune.py --out benchmarks/tune_latest.csv [--executors processes,inline]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
COLUMNS = ["benchmark", "setting", "runs", "samples", "wall_s", "samples_per_s", "note"]

_REF = """
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, {here!r})
from bench_linreg import reference
from actionspace.config import ARSParams
hp = ARSParams({alpha}, {n}, {b}, {nu})
start = time.perf_counter() - t0
rate = reference(100, "ars_v2t", hp, {seconds})
print(json.dumps({{"startup_s": start, "rate": rate}}))
"""


def ours(executor: str, threshold: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    exe = Path(sys.executable).with_name("actionspace")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        subprocess.run([str(exe), "tune", "linreg", "--dim", "100", "--out", tmp,
                        "--threshold", str(threshold), "--executor", executor, "--quiet"],
                       check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.time() - t0
        summary = json.loads((Path(tmp) / "tuning.json").read_text())
    runs = summary["methods"]["ars_v2t"]["runs"]
    return {"benchmark": "tune", "setting": f"actionspace tune linreg --dim 100 --executor "
                                            f"{executor} (cold: no compilation cache)",
            "runs": runs, "samples": summary["tuning_samples"], "wall_s": wall,
            "samples_per_s": summary["tuning_samples"] / wall,
            "note": f"chosen {summary['methods']['ars_v2t']['chosen']}"}


def reference_sample(seconds: float) -> list[dict]:
    rows = []
    for n, b in [(10, 10), (50, 10), (100, 50), (200, 100), (500, 200)]:
        code = _REF.format(here=str(HERE), alpha=0.02, n=n, b=b, nu=0.02, seconds=seconds)
        t0 = time.time()
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                             text=True).stdout
        proc = time.time() - t0
        r = json.loads(out.strip().splitlines()[-1])
        # start-up = the process's life minus the measured loop
        startup = proc - seconds
        rows.append({"n": n, "b": b, "startup_s": startup, "rate": r["rate"]})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="benchmarks/tune_latest.csv")
    ap.add_argument("--executors", default="processes")
    ap.add_argument("--threshold", type=int, default=100_000)
    ap.add_argument("--ref-seconds", type=float, default=5.0)
    ap.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)))
    args = ap.parse_args(argv)
    rows = []
    for ex in args.executors.split(","):
        row = ours(ex, args.threshold)
        rows.append(row)
        print(f"{row['setting']}: {row['wall_s']:.1f}s, {row['samples_per_s']:,.0f} samples/s",
              file=sys.stderr)
    sample = reference_sample(args.ref_seconds)
    by_n = {r["n"]: r for r in sample}
    # the grid's runs per N (Table I with b <= N): 25 (alpha, nu) x valid b x 3 seeds
    bs = [5, 10, 50, 100, 200]
    total, runs = 0.0, 0
    for n, r in by_n.items():
        k = 25 * sum(b <= n for b in bs) * 3
        total += k * (r["startup_s"] + args.threshold / r["rate"])
        runs += k
        rows.append({"benchmark": "reference_sample",
                     "setting": f"one process, N = {n}, b = {r['b']}, alpha = nu = 0.02",
                     "runs": 1, "samples": args.threshold,
                     "wall_s": r["startup_s"] + args.threshold / r["rate"],
                     "samples_per_s": r["rate"],
                     "note": f"start-up {r['startup_s']:.2f}s + 1e5 samples at the "
                             "measured rate"})
        print(f"reference N={n}: start-up {r['startup_s']:.2f}s, {r['rate']:,.0f} samples/s",
              file=sys.stderr)
    wall = total / args.cores
    rows.append({"benchmark": "reference_grid",
                 "setting": f"one process per grid point and seed, {args.cores} cores in "
                            "parallel (extrapolated from the sample)",
                 "runs": runs, "samples": runs * args.threshold, "wall_s": wall,
                 "samples_per_s": runs * args.threshold / wall,
                 "note": "sum of start-up + 1e5/rate over the grid's runs / cores"})
    for r in rows[: len(args.executors.split(","))]:
        r["note"] += f"; {wall / r['wall_s']:.0f}x faster than the reference grid"
    df = pd.DataFrame(rows, columns=COLUMNS)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out, index=False, float_format="%.6g")
    with pd.option_context("display.width", 220, "display.max_colwidth", 80):
        print(df.to_string(index=False, float_format=lambda v: f"{v:,.1f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
