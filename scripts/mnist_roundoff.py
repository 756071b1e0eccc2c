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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mnist_seed_batching import compare, curves  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", dest="sets", action="append", required=True,
                    metavar="SECTION.KEY=VALUE", help="the setting to compare (repeatable)")
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--budget", type=int, default=40_000)
    ap.add_argument("--methods", default="ars_v2t")
    args = ap.parse_args(argv)
    for m in args.methods.split(","):
        compare(m, args.seeds, "default", " ".join(args.sets),
                [curves(m, args.seeds, args.budget, None, sets) for sets in ((), args.sets)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
