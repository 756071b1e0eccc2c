"""The divergence rule, once, for the compiled runner (``train.py``: its evaluation grid
and its samples-to-threshold loop) and the host one (``host.py``).

A run has diverged when its value is not finite, or when it has gone beyond ``factor``
times the scale of a reference value on its bad side:

* a cost or loss (lower is better) above ``factor * max(|ref|, floor)``: the bandits'
  grid (ref: the metric at 0 samples, floor 1e-12, factor ``run.divergence_factor``),
  the threshold loop (ref: max(J(K0), J*), factor ``divergence_factor``, None: off);
* a return (higher is better) below ``ref - factor * max(|ref|, floor)``: ``run gym``
  (ref: the initial policy's return R0, floor 1, factor ``run.explode``).  The gain has
  grown until its actions' costs swamp every reward (an unbounded action space with a
  quadratic action cost, as MuJoCo's tasks have).

``xp`` is NumPy for the host and ``jax.numpy`` inside a compiled program: the same rule
either way.
"""

from __future__ import annotations

import numpy as np

EXPLODE = 1000.0  # run.explode's default (runs stored before it was a setting are judged by it)


def beyond(value, ref, factor: float | None, higher_is_better: bool, floor: float, xp=np):
    """``value`` past ``factor`` times the reference's scale on its bad side (False where
    ``factor`` is None)."""
    if factor is None:
        return xp.zeros(xp.shape(value), bool)
    scale = factor * xp.maximum(xp.abs(ref), floor)
    return value < ref - scale if higher_is_better else value > scale


def diverged(value, ref, factor: float | None, higher_is_better: bool, floor: float,
             xp=np):
    """Not finite, or :func:`beyond` the reference."""
    return ~xp.isfinite(value) | beyond(value, ref, factor, higher_is_better, floor, xp)


def exploded(value: float, initial: float, factor: float) -> bool:
    """A return more than ``factor`` x max(1, |R0|) below the initial policy's R0
    (:func:`beyond` for a return); recorded as diverged."""
    return bool(beyond(value, initial, factor, True, 1.0))
