"""Judge stored runs against the numbers read off the authors' figures.

The report of ``actionspace reproduce`` does this for its own runs; this script does it
for any output folder of ``actionspace run linreg`` (one d each) or ``run mnist``, with
the same rule (``report.published_rows``): a published 10-seed mean is near ours when
it lies inside the central 95% of 10-seed means resampled from our seeds, widened by
the reading error of the PNGs.  ``--seeds N`` keeps the first N evaluation seeds (the
paper's first 10 are the same integers whatever N is).

    python scripts/published_check.py /tmp/lin10 /tmp/lin100 [--seeds 10] [--out check.csv]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd


def main(argv=None) -> int:
    from actionspace.config import evaluation_seeds, load_preset
    from actionspace.report.published import published_rows

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="run output folders (curves.csv)")
    ap.add_argument("--seeds", type=int, default=None, help="keep the first N seeds")
    ap.add_argument("--full-data", action="store_true",
                    help="MNIST runs used the full IDX files (no built-in-data excuse)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    pub = load_preset("published")
    rows = []
    for d in args.dirs:
        df = pd.read_csv(d / "curves.csv")
        df = df[df.protocol == "faithful"]
        if args.seeds:
            df = df[df.seed.isin(list(evaluation_seeds(args.seeds)))]
        for (exp, dim), g in df.groupby(["experiment", "dim"]):
            if exp == "linreg" and f"d{int(dim)}" in pub["linreg"]:
                rows += published_rows(g, pub["linreg"][f"d{int(dim)}"], "linreg", int(dim))
            elif exp == "mnist":
                rows += published_rows(g, pub["mnist"], "mnist", None,
                                       builtin=not args.full_data)
    t = pd.DataFrame(rows)
    if t.empty:
        print("no faithful run at a published setting in " + ", ".join(map(str, args.dirs)))
        return 1
    if args.out:
        t.to_csv(args.out, index=False)
    with pd.option_context("display.width", 200, "display.max_rows", 500):
        print(t[["experiment", "dim", "method", "samples", "published", "ours", "n",
                 "spread_lo", "spread_hi", "near"]].round(4).to_string(index=False))
    print(f"{int((t.near == 'yes').sum())} of {len(t)} published points near ours")
    return 0


if __name__ == "__main__":
    sys.exit(main())
