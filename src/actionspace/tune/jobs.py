"""The tuner's jobs: what a pool process computes, and the one record every job leaves.

A job scores some grid points of one plan (a method at one horizon) on the tuning seeds.
Compiled experiments (bandits: ``train.Runner``; LQG: ``train.threshold_loop``) run
every point that shares a structure (``grids.structure``) and every seed in one
compiled program, vmapped over points; a host-stepped environment (``run gym``) runs one
(point, seed) per job.  Every job returns the same result: per point and seed, the
score's value, whether the seed diverged or was censored, the samples it used; per
point, its samples per update.  Results are plain data, stored as
``jobs/KEY.json`` and read back through :func:`read_job`, which sets aside anything
that is not this job's record.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .. import rng
from ..config import config_hash, with_values
from ..experiments.bandit import _instance_key, make_problem
from ..experiments.lqr import build_systems, make_loop, seed_keys
from ..host import run_one
from ..methods import build_episodic, get_method
from ..store import Store
from ..train import Runner, samples_per_update, seed_key, stack_instances

_WORKER_CACHE: dict[str, Any] = {}
RESULT_KEYS = ("value", "samples", "diverged", "censored")


def _remember(key: str, value: Any, keep: int = 4) -> None:
    """Keep the last few groups' compiled programs in this (worker) process."""
    while len(_WORKER_CACHE) >= keep:
        _WORKER_CACHE.pop(next(iter(_WORKER_CACHE)))
    _WORKER_CACHE[key] = value


_POINT = "_point"  # the array of point indices: what the points map over when none is traced


def _point_arrays(points: list[dict], dtype) -> dict[str, np.ndarray]:
    """One array per traced field: integers as int32, reals in the problem's dtype (a
    float64 step size would promote a float32 model's arithmetic).  With no traced
    field (a method of your own), the points' indices."""
    if not points[0]:
        return {_POINT: np.arange(len(points), dtype=np.int32)}
    return {k: np.array([pt[k] for pt in points],
                        np.int32 if isinstance(points[0][k], int) else dtype)
            for k in points[0]}


def _values(base, hpv: dict):
    """``base`` with the traced values of one point (the index array left out)."""
    return with_values(base, {k: v for k, v in hpv.items() if k != _POINT})


def bandit_job(p: dict) -> dict:
    """Every point of one structural group x every tuning seed, one compiled program."""
    cfg, method = p["cfg"], p["method"]
    t0 = time.time()
    with rng.use(cfg.rng):
        key = config_hash([cfg.method_config(method), list(cfg.seeds), p["structure"]])
        if key not in _WORKER_CACHE:  # jobs of one group in one worker share the program
            problem = make_problem(cfg)
            spec = get_method(method)
            base = dataclasses.replace(cfg.methods[method], **p["structure"])
            hp0 = with_values(base, p["points"][0])
            est0, _ = spec.build(problem, hp0, cfg.protocol)
            insts = [problem.make_instance(_instance_key(cfg, s)) for s in cfg.seeds]
            inst0 = problem.bind(problem.shared_data(), insts[0])
            per = samples_per_update(problem, est0, insts[0],
                                     problem.init_params(jax.random.key(0), inst0))
            runner = Runner(problem, None, None, cfg.divergence_factor,
                            build=lambda hpv: spec.build(problem, _values(base, hpv),
                                                         cfg.protocol))
            keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in cfg.seeds])
            _remember(key, (problem, runner, stack_instances(insts), keys, per))
        problem, runner, insts, keys, per = _WORKER_CACHE[key]
        points = _point_arrays(p["points"], np.dtype(problem.dtype))
        grid = np.array([0, p["threshold"]], np.int64)
        metric, samples, carry = runner.run(insts, keys, grid, per, points=points)
    # outputs are (seeds, points, ...): store them point-major
    diverged = np.asarray(carry.diverged).T
    return {"value": np.asarray(metric[..., -1]).T.tolist(),
            "initial": np.asarray(metric[..., 0]).T.tolist(),
            "samples": np.asarray(samples[..., -1]).T.tolist(),
            "diverged": diverged.tolist(), "censored": np.zeros_like(diverged).tolist(),
            "samples_per_update": [int(per)] * len(p["points"]), "wall_s": time.time() - t0}


def threshold_job(p: dict) -> dict:
    """Samples to the threshold for every point of one group x every tuning seed; a run
    that does not reach it counts at the budget (censored, a lower bound), a diverged
    one gets no value."""
    cfg, method, h = p["cfg"], p["method"], p["horizon"]
    t0 = time.time()
    with rng.use(cfg.rng):
        key = config_hash([cfg.method_config(method, h), list(cfg.seeds), p["structure"]])
        if key not in _WORKER_CACHE:
            base = dataclasses.replace(cfg.methods[method], **p["structure"])
            learner0 = build_episodic(method, with_values(base, p["points"][0]), cfg.protocol)
            per = int(learner0.samples_per_update(h))
            kds = seed_keys(cfg.seeds)
            systems, j_star_all, _, _ = build_systems(kds, cfg.dim, cfg.action_dim,
                                                      cfg.protocol, h)
            loop = make_loop(None, cfg.protocol, cfg.budget // per + 1, cfg.divergence_factor,
                             build=lambda hpv: build_episodic(method, _values(base, hpv),
                                                              cfg.protocol))
            _remember(key, (per, kds, systems, j_star_all, loop))
        per, kds, systems, j_star_all, loop = _WORKER_CACHE[key]
        points = _point_arrays(p["points"], np.dtype(np.float64))
        e, used, reached, bad, _, _ = jax.block_until_ready(
            loop(systems, j_star_all[:, h - 1], kds, h, cfg.budget, points=points))
    reached, bad, used = np.asarray(reached), np.asarray(bad), np.asarray(used)
    value = np.where(reached, used, np.where(bad, np.nan, cfg.budget)).astype(float)
    return {"value": value.tolist(), "samples": used.tolist(), "diverged": bad.tolist(),
            "censored": (~reached & ~bad).tolist(),
            "samples_per_update": [per] * len(p["points"]), "wall_s": time.time() - t0}


def host_job(p: dict) -> dict:
    """One tuning run of a host-stepped environment: its final evaluation return."""
    rec = run_one(p["cfg"], p["method"], p["seeds"][0])
    vals = [v for v in rec["values"] if v is not None]
    bad = rec["status"] == "diverged"
    final = vals[-1] if vals and not bad else float("nan")
    return {"value": [[final]], "samples": [[rec["samples_used"]]], "diverged": [[bad]],
            "censored": [[False]], "samples_per_update": [rec["samples_per_update"]],
            "wall_s": rec["wall_s"]}


WORKERS = {"bandit": "actionspace.tune.jobs:bandit_job",
           "threshold": "actionspace.tune.jobs:threshold_job",
           "host": "actionspace.tune.jobs:host_job"}


def read_job(out: Path, path: Path, key: str, n_points: int, n_seeds: int) -> dict | None:
    """A finished job's record, or None; one that is damaged or not this job's (another
    key, or results that do not cover its points and seeds) is set aside and redone."""
    def problem(record):
        if not isinstance(record, dict) or record.get("key") != key:
            return "not this job's record"
        r = record.get("result")
        if not isinstance(r, dict) or not isinstance(record.get("indices"), list):
            return "no result"
        if len(record["indices"]) != n_points:
            return f"{len(record['indices'])} points, the job has {n_points}"
        for k in RESULT_KEYS:
            rows = r.get(k)
            if not isinstance(rows, list) or len(rows) != n_points or any(
                    not isinstance(row, list) or len(row) != n_seeds for row in rows):
                return f"its {k} is not {n_points} x {n_seeds}"
        return None

    return Store(out).read_json(path, problem, "tuning job")
