"""A setting that moves only float round-off, against the default: are MNIST's curves
the same in distribution?

Round-off is enough to change a trajectory where an action is sampled (REINFORCE's
labels, ARS's under Q5), so a setting that computes the same function in another order
(``protocol.ars_scoring = "linear"``) is checked on the built-in data, ``faithful``,
per method: how many seeds stay bit-identical, the largest difference, and Mann-Whitney
between the two sets of seeds at a half, three quarters and all of ``--budget``.

    python scripts/mnist_roundoff.py --set protocol.ars_scoring=linear --methods ars_v2t \
        --seeds 30 --budget 40000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mnist_seed_batching import curves  # noqa: E402


def main(argv=None) -> int:
    from scipy.stats import mannwhitneyu

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", dest="sets", action="append", required=True,
                    metavar="SECTION.KEY=VALUE", help="the setting to compare (repeatable)")
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--budget", type=int, default=40_000)
    ap.add_argument("--methods", default="ars_v2t")
    args = ap.parse_args(argv)
    label = " ".join(args.sets)
    for m in args.methods.split(","):
        old, grid, t_old = curves(m, args.seeds, args.budget, None)
        new, _, t_new = curves(m, args.seeds, args.budget, None, args.sets)
        same = int(np.sum(~np.any(old != new, axis=1)))
        print(f"{m}: {args.seeds} seeds, default {t_old:.0f} s, {label} {t_new:.0f} s (with "
              f"compile); {same} seeds bit-identical, largest difference "
              f"{np.max(np.abs(old - new)):.4g}")
        for j in (2, 3, 4):  # grid = 0, B/4, B/2, 3B/4, B
            p = mannwhitneyu(old[:, j], new[:, j]).pvalue if np.any(old[:, j] != new[:, j]) \
                else 1.0
            print(f"  {int(grid[j]):>8,} samples: default {old[:, j].mean():.4f} (median "
                  f"{np.median(old[:, j]):.4f}), {label} {new[:, j].mean():.4f} (median "
                  f"{np.median(new[:, j]):.4f}), Mann-Whitney p = {p:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
