"""The stop rules' pieces that the compiled runner (``train.py``) and the host one
(``host.py``) share: when a run counts as diverged."""

from __future__ import annotations

EXPLODE = 1000.0  # run.explode's default (runs stored before it was a setting are judged by it)


def exploded(value: float, initial: float, factor: float) -> bool:
    """A return more than ``factor`` x max(1, |R0|) below the initial policy's R0: the
    gain has grown until its actions' costs swamp every reward (an unbounded action space
    with a quadratic action cost, as MuJoCo's tasks have).  Recorded as diverged."""
    return value < initial - factor * max(1.0, abs(initial))
