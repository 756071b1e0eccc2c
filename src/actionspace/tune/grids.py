"""Tuning seeds and grids: the one rule for each.

Seeds: a count is the experiment's own tuning stream (``Experiment.tuning_pool``: the
authors' tuning seeds where they published some, then a stream that cannot collide
with the evaluation seeds); a list is taken as given.  Either way they are checked
disjoint from the experiment's first 100 evaluation seeds (PROTOCOL Q30).

Grids: ``paper`` and ``code`` are the shipped tables (``presets/grids.toml``: the
paper's Tables I and V, the authors' tuning scripts, the follow-up's MuJoCo scripts),
``default`` is a log-spaced grid around each method's own setting (for a problem no
one tuned before), and ``FILE.toml`` has one ``[KEY]`` table per method (its name or
its preset key) of value lists.  A table that lists ``num_directions`` without
``num_top_directions`` ties b to N at every point, as the follow-up's scripts did;
otherwise random-search points with b > N are skipped and counted, as the authors'
scripts did.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..config import ConfigError, load_preset, replace_fields, validate_hp
from ..experiments import experiment as experiment_spec
from ..methods import METHODS

GRID_SOURCES = ("paper", "code", "default")
# the default grid: these fields of a method's own setting, times these factors
DEFAULT_FACTORS = (0.1, 0.3, 1.0, 3.0, 10.0)
DEFAULT_FIELDS = ("step_size", "lr", "perturbation")
# compare's default grid, sized from the budget: its levels, finest first, each (the
# factors of the step size / learning rate, of the perturbation, how many direction or
# trajectory counts); compare takes the finest whose tuning runs fit its tuning budget
SIZED_LEVELS = (((0.1, 0.3, 1.0, 3.0, 10.0), (0.1, 0.3, 1.0, 3.0, 10.0), 3),
                ((0.1, 0.3, 1.0, 3.0, 10.0), (0.1, 1.0, 10.0), 3),
                ((0.1, 1.0, 10.0), (0.1, 1.0, 10.0), 2),
                ((0.1, 1.0, 10.0), (0.1, 1.0, 10.0), 1),
                ((0.3, 1.0, 3.0), (1.0,), 1))
COUNT_FIELDS = ("num_directions", "trajectories")
MIN_UPDATES = 10  # the largest count of a sized grid leaves this many worst-case updates
COUNT_CAP = 16  # ... and is at most this, or the base setting's count where that is more


def tuning_seeds(spec, seeds: int | Sequence[int] | None) -> tuple[int, ...]:
    """The tuning seeds of experiment ``spec``: a count (default: its own, e.g. Table V's
    two) from its tuning stream, or an explicit list; never evaluation seeds (Q30)."""
    spec = experiment_spec(spec) if isinstance(spec, str) else spec
    if seeds is None:
        seeds = spec.tuning_seeds
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        chosen = spec.tuning_pool(seeds)
    else:
        chosen = tuple(int(s) for s in seeds)
        if not chosen:
            raise ConfigError("tuning_seeds", list(seeds), "name at least one seed")
        if len(set(chosen)) != len(chosen):
            raise ConfigError("tuning_seeds", list(seeds), "seeds must be distinct")
    check_disjoint(chosen, spec.seed_pool(100), "tuning_seeds", "evaluation")
    return chosen


def check_disjoint(seeds: Sequence[int], others: Sequence[int], setting: str,
                   what: str) -> None:
    """Q30: tuning and evaluation seeds never overlap."""
    both = sorted(set(seeds) & set(others))
    if both:
        raise ConfigError(setting, list(seeds),
                          f"seeds {', '.join(map(str, both))} are {what} seeds; tuning and "
                          "evaluation seeds must be disjoint (PROTOCOL Q30)")


def preset_key(m: str) -> str:
    return METHODS[m].preset_key if m in METHODS else m


def load_grid(grid: str, spec, methods: Sequence[str], cfg: Any = None,
              bases: dict | None = None) -> dict[str, dict[str, list]]:
    """method -> {field: candidate values}: the shipped ``paper`` / ``code`` grids of the
    experiment (its ``grid_tables`` hook, else ``[GRID.EXPERIMENT.KEY]``), the
    ``default`` grid around ``bases`` (each method's setting), or a TOML file."""
    spec = experiment_spec(spec) if isinstance(spec, str) else spec
    if isinstance(grid, dict):  # tables made by the caller (compare's sized grid)
        return grid_tables(grid, "the grid given", "tables", methods, preset_key)
    if grid == "default":
        return {m: default_grid(bases[m]) for m in methods}
    if grid in GRID_SOURCES:
        if spec.grid_tables is not None:
            tables, where = spec.grid_tables(grid, cfg)
        else:
            tables = load_preset("grids").get(grid, {}).get(spec.name, {})
            where = f"the {grid} grids for {spec.name}"
    elif grid.endswith(".toml"):
        if not Path(grid).exists():
            raise ConfigError("grid", grid, "no such file")
        tables, where = load_preset(grid, "grid"), grid
        known = set(METHODS) | {m.preset_key for m in METHODS.values()} | set(methods)
        unknown = sorted(k for k in tables if k not in known)
        if unknown:
            raise ConfigError("grid", grid, f"[{unknown[0]}] names no method or preset key "
                              "(a table per method: its name, e.g. [ars_v2t], or its "
                              "preset key, e.g. [ars])")
    else:
        raise ConfigError("grid", grid, "allowed: " + ", ".join(GRID_SOURCES)
                          + ", or a FILE.toml")
    return grid_tables(tables, where, grid, methods, preset_key)


def grid_tables(tables: dict, where: str, grid: str, methods: Sequence[str],
                key: Callable[[str], str] = preset_key) -> dict[str, dict[str, list]]:
    """Each method's table of ``tables`` (its name, else its preset key), checked."""
    out = {}
    for m in methods:
        t = tables.get(m, tables.get(key(m)))
        if t is None:
            have = ", ".join(sorted(tables)) or "none"
            raise ConfigError("grid", grid, f"{where} have no table for {m} (or "
                              f"{key(m)}); tables there: {have}")
        if not isinstance(t, dict) or not t:
            raise ConfigError(f"grid {m}", t, "must be a table of value lists")
        for k, v in t.items():
            if not isinstance(v, list) or not v:
                raise ConfigError(f"grid {m}.{k}", v, "must be a non-empty list of values")
        out[m] = dict(t)
    return out


def default_grid(base) -> dict[str, list]:
    """Log-spaced values around ``base``'s own step size, learning rate and perturbation
    (x 0.1, 0.3, 1, 3, 10): a first grid for a problem no one has tuned."""
    fields = [f for f in DEFAULT_FIELDS if hasattr(base, f)]
    if not fields:
        raise ConfigError("grid", "default", f"{type(base).__name__} has none of "
                          f"{', '.join(DEFAULT_FIELDS)}: give --grid FILE.toml")
    return {f: [float(f"{getattr(base, f) * x:.6g}") for x in DEFAULT_FACTORS] for f in fields}


def sized_grid(base, level: int, per_update: int, budget: int,
               fixed: Sequence[str] = ()) -> dict[str, list]:
    """compare's default grid for one method at ``level`` of ``SIZED_LEVELS``: the step
    size (or learning rate) and the perturbation at its factors of ``base``'s, and the
    direction (or trajectory) count on up to three log-spaced values from 1 to the
    largest that leaves ``MIN_UPDATES`` updates of ``per_update`` (the worst case of
    ``base``'s count) in ``budget``, and at most ``COUNT_CAP`` (``base``'s if more).  A
    listed count without ``num_top_directions`` ties b to N (``expand``).  ``fixed``:
    fields a ``--set`` fixed, left out."""
    steps, perts, k = SIZED_LEVELS[level]
    out = {}
    for f, factors in (("step_size", steps), ("lr", steps), ("perturbation", perts)):
        if hasattr(base, f) and f not in fixed and len(factors) > 1:
            out[f] = [float(f"{getattr(base, f) * x:.6g}") for x in factors]
    c = next((f for f in COUNT_FIELDS if hasattr(base, f)), None)
    if c is not None and c not in fixed and not (c == "num_directions"
                                                 and "num_top_directions" in fixed):
        n = getattr(base, c)
        hi = max(1, min(max(n, COUNT_CAP), n * budget // (MIN_UPDATES * max(per_update, 1))))
        vals = [hi] if k == 1 else sorted({-(-hi // 4), hi}) if k == 2 else \
            sorted({1, max(1, round(hi ** 0.5)), hi})
        if len(vals) > 1 or vals[0] != n:
            out[c] = vals
    if not out:
        raise ConfigError("grid", "default", f"{type(base).__name__} has none of "
                          f"{', '.join(DEFAULT_FIELDS + COUNT_FIELDS)} left to tune: give "
                          "--grid FILE.toml")
    return out


def expand(method: str, base, fields: dict[str, list]) -> tuple[list[Any], int]:
    """The cartesian product of ``fields`` on top of ``base``: (valid points, skipped).

    A table with ``num_directions`` and no ``num_top_directions`` ties b to N; random
    search with b > N is skipped and counted (the authors' scripts did the same);
    methods without top-b selection (ARS V1, V2) use b = N, so their b values collapse.
    Any other invalid value is a ConfigError, before work starts."""
    tie = "num_directions" in fields and "num_top_directions" not in fields and \
        hasattr(base, "num_top_directions")
    if tie:  # b <= N holds for every N while expanding; b = N afterwards
        base = dataclasses.replace(base, num_top_directions=1)
    names = list(fields)
    points, skipped, seen = [], 0, set()
    for combo in itertools.product(*(fields[n] for n in names)):
        hp = replace_fields(base, dict(zip(names, combo)), f"grid {method}")
        if hasattr(hp, "num_top_directions"):
            if tie or (method.startswith("ars") and not method.endswith("t")):
                hp = dataclasses.replace(hp, num_top_directions=hp.num_directions)
            elif hp.num_top_directions > hp.num_directions:
                skipped += 1
                continue
        try:
            validate_hp(hp, method)
        except ConfigError as err:  # name the grid as the source of the bad value
            raise ConfigError(f"grid {err.setting}", err.value, err.allowed) from None
        key = tuple(sorted(dataclasses.asdict(hp).items()))
        if key in seen:
            continue
        seen.add(key)
        points.append(hp)
    return points, skipped


def structure(hp) -> tuple:
    """The fields that change shapes: points agreeing on them share a compiled program
    (a method of your own without ``traced``: every field, one program per point)."""
    return tuple((k, v) for k, v in dataclasses.asdict(hp).items() if k not in traced(hp))


def traced(hp) -> tuple[str, ...]:
    """The fields of ``hp`` that change no shape (its ``traced`` class variable)."""
    return tuple(getattr(hp, "traced", ()))


def edges(points: Sequence[Any], chosen) -> list[str]:
    """The fields whose chosen value is the smallest or largest the grid tried (where the
    grid has more than one value): the best may lie beyond it (not a count of 1, nor b
    where every point ties b to N)."""
    out = []
    tied = all(getattr(p, "num_top_directions", 0) == getattr(p, "num_directions", 1)
               for p in points)
    for f in dataclasses.fields(chosen):
        vals = sorted({getattr(p, f.name) for p in points})
        v = getattr(chosen, f.name)
        if (f.name in COUNT_FIELDS and v == 1 == vals[0]) or (
                f.name == "num_top_directions" and tied):
            continue  # a count of 1 has nothing below it; b tied to N is N's edge
        if len(vals) > 1 and isinstance(v, (int, float)) and v in (vals[0], vals[-1]):
            out.append(f"{f.name} = {v:g} ({'smallest' if v == vals[0] else 'largest'} of "
                       f"{len(vals)})")
    return out
