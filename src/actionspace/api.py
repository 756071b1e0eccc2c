"""The Python API: build a validated config from the presets, run it, return the table.

    >>> import actionspace
    >>> df = actionspace.run("linreg", dim=10, methods=["sgd", "ars_v2t"], seeds=2,
    ...                      budget=20_000, out="results/demo")      # doctest: +SKIP

Data flows one way: preset -> validated config -> runs (vmapped over seeds) -> store.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from . import rng
from .config import (
    ConfigError,
    LinRegProtocol,
    MNISTProtocol,
    RunConfig,
    coerce_top,
    config_hash,
    evaluation_seeds,
    load_run_preset,
    replace_fields,
    require_protocol,
)
from .experiments import EXPERIMENTS
from .methods import get_method, methods_in, resolve_settings
from .store import Store, check_out_dir
from .train import KEY_INSTANCE, Runner, sample_grid, samples_per_update, seed_key, stack_instances

PROTOCOLS = ("faithful", "corrected")


def _nearest_preset_dim(preset: dict, dim: int) -> int:
    dims = sorted(int(k[1:]) for k in preset if k.startswith("d") and k[1:].isdigit())
    return min(dims, key=lambda d: abs(math.log(d) - math.log(dim)))


def _method_list(methods, default: Sequence[str], unsupported: Sequence[str] = (),
                 experiment: str = "linreg") -> list[str]:
    if methods is None:
        methods = list(default)
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    bandit = methods_in("bandit")
    if not methods:
        raise ConfigError("methods", "", "name at least one method; allowed: " + ", ".join(bandit))
    for m in methods:
        get_method(m)  # unknown here: says where it runs and what is allowed
        if m in unsupported:
            ok = [k for k in bandit if k not in unsupported]
            raise ConfigError("methods", m, f"not available for {experiment}; allowed: "
                                            + ", ".join(ok))
    if len(set(methods)) != len(methods):
        raise ConfigError("methods", ",".join(methods), "each method at most once")
    return list(methods)


def _resolve(experiment: str, dim: int, table: dict, overrides: dict, fig: dict, exp: dict,
             proto, methods: list[str], seeds, budget, protocol: str, sets, grid, grid_points,
             xscale, extra: dict, data: str = "", default_dtype: str = "float64",
             tuning: dict | None = None) -> RunConfig:
    """Hyperparameters from the preset tables, then ``--set`` overrides; validated."""
    for m in methods:
        get_method(m)  # an unknown method, or one of another world, is named here
    hps, proto, top = resolve_settings(methods, methods_in("bandit"), table, proto, sets,
                                       ("divergence_factor", "dtype", "rng"), overrides)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seed_list = evaluation_seeds(seeds)
    else:
        seed_list = tuple(int(s) for s in seeds)
        if not seed_list:
            raise ConfigError("seeds", list(seeds), "name at least one seed")
    check_tuning_seeds(seed_list, tuning)
    top = coerce_top(RunConfig, top)
    top.setdefault("dtype", default_dtype)
    cfg = RunConfig(
        experiment=experiment, dim=dim, protocol_name=protocol, protocol=proto, methods=hps,
        seeds=seed_list,
        budget=budget if budget is not None else int(exp.get("budget", 300_000)),
        grid=grid or fig.get("grid") or exp.get("grid", "log"),
        grid_points=grid_points if grid_points is not None else int(exp.get("grid_points", 100)),
        xscale=xscale or fig.get("xscale", "log"), data=data, extra=extra, **top,
    )
    cfg.validate()
    return cfg


def check_tuning_seeds(seeds, tuning: dict | None) -> None:
    """A tuned preset records its tuning seeds: evaluating on them is refused (Q30)."""
    used = set((tuning or {}).get("seeds", []))
    both = sorted(set(seeds) & used)
    if both:
        raise ConfigError("seeds", list(seeds),
                          f"seeds {', '.join(map(str, both))} tuned this preset (its "
                          "[tuning] seeds); evaluation seeds must be disjoint from tuning "
                          "seeds (PROTOCOL Q30)")


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise ConfigError("protocol", protocol, "allowed: " + ", ".join(PROTOCOLS))


def linreg_config(dim: int, methods: Sequence[str] | None = None, seeds: int | Sequence[int] = 10,
                  budget: int | None = None, protocol: str = "faithful",
                  sets: Sequence[str] | Sequence[tuple[str, str, Any]] = (),
                  grid: str | None = None, grid_points: int | None = None,
                  preset: str = "linreg", xscale: str | None = None) -> RunConfig:
    """Resolve the linear-regression preset for ``dim`` into a validated RunConfig."""
    if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
        raise ConfigError("dim", dim, "must be a positive integer")
    _check_protocol(protocol)
    p = load_run_preset(preset, "linreg", LinRegProtocol)
    pdim = _nearest_preset_dim(p, dim)
    fig = p.get("figure", {}).get(f"d{pdim}", {})
    methods = _method_list(methods, fig.get("methods", ["sgd", "reinforce", "ars_v2t"]))
    proto = replace_fields(LinRegProtocol(), require_protocol(p, protocol, preset), "protocol")
    overrides = p.get("protocol_overrides", {}).get(protocol, {}).get(f"d{pdim}", {})
    return _resolve("linreg", dim, p[f"d{pdim}"], overrides, fig, p.get("experiment", {}), proto,
                    methods, seeds, budget, protocol, sets, grid, grid_points, xscale,
                    extra={"preset_dim": pdim}, tuning=p.get("tuning"))


def mnist_config(methods: Sequence[str] | None = None, seeds: int | Sequence[int] = 10,
                 budget: int | None = None, protocol: str = "faithful",
                 sets: Sequence[str] | Sequence[tuple[str, str, Any]] = (),
                 grid: str | None = None, grid_points: int | None = None,
                 preset: str = "mnist", xscale: str | None = None,
                 mnist_dir: str | Path | None = None) -> RunConfig:
    """Resolve the MNIST preset into a validated RunConfig.

    ``mnist_dir`` None uses the built-in 5,000-image subset; else the IDX files there
    (checked now, before any work starts).
    """
    from .data import load
    from .problems.mnist import MNIST

    _check_protocol(protocol)
    p = load_run_preset(preset, "mnist", MNISTProtocol)
    fig = p.get("figure", {})
    methods = _method_list(methods, fig.get("methods", ["sgd", "reinforce", "ars_v2t"]),
                           MNIST.unsupported, "mnist")
    proto = replace_fields(MNISTProtocol(), require_protocol(p, protocol, preset), "protocol")
    overrides = p.get("protocol_overrides", {}).get(protocol, {})
    data = load(mnist_dir)
    return _resolve("mnist", 784, p["methods"], overrides, fig, p.get("experiment", {}), proto,
                    methods, seeds, budget, protocol, sets, grid, grid_points, xscale,
                    extra={"mnist_dir": None if mnist_dir is None else str(mnist_dir)},
                    data=data.source, default_dtype="float32", tuning=p.get("tuning"))


def versions() -> dict[str, str]:
    import matplotlib
    import optax

    from . import __version__
    from .config import code_fingerprint

    return {"actionspace": __version__, "actionspace_code": code_fingerprint(),
            "python": sys.version.split()[0], "jax": jax.__version__,
            "optax": optax.__version__, "numpy": np.__version__, "pandas": pd.__version__,
            "matplotlib": matplotlib.__version__, "machine": platform.machine(),
            "processor": platform.processor() or platform.machine()}


def make_problem(cfg: RunConfig):
    """The bandit problem ``cfg`` runs on, built by its experiment's Problem class."""
    return EXPERIMENTS[cfg.experiment].problem_class().from_config(cfg)


def _instance_key(cfg: RunConfig, seed: int):
    fixed = getattr(cfg.protocol, "instance_seed", None)
    s = fixed if fixed is not None else seed
    return jax.random.fold_in(seed_key(s), KEY_INSTANCE)


_INSTANCES: dict = {}  # (problem, protocol, seed) -> instance: the methods of a config share


def _instance(cfg: RunConfig, problem, seed: int):
    """The seed's problem instance (at d = 1000 an eigendecomposition of a 1001 x 1001
    matrix), made once per process for every method that needs it."""
    key = (cfg.experiment, json.dumps(problem.coords(), sort_keys=True, default=str),
           repr(cfg.protocol), str(getattr(problem, "dtype", "")), cfg.rng, int(seed))
    if key not in _INSTANCES:
        if len(_INSTANCES) >= 16:
            _INSTANCES.pop(next(iter(_INSTANCES)))
        _INSTANCES[key] = problem.make_instance(_instance_key(cfg, seed))
    return _INSTANCES[key]


def n_params(cfg: RunConfig) -> int:
    """The learned parameters of the experiment's model (a rough cost per sample)."""
    return EXPERIMENTS[cfg.experiment].problem_class().params_of(cfg)


def experiment_id(cfg: RunConfig) -> str:
    """The name of a config's problem in the store (its dimension or its data)."""
    return EXPERIMENTS[cfg.experiment].problem_class().run_id(cfg)


def run_config(cfg: RunConfig, out: str | Path, progress: Callable | None = None,
               log: Callable[[str], None] | None = None, executor: str = "inline",
               workers: int | None = None, ray_address: str | None = None) -> pd.DataFrame:
    """Run every method of ``cfg`` over its seeds; skip finished runs; return the table.

    Each method with unfinished seeds is one job of the sweep engine (``executor``:
    inline, processes or ray).  Inline jobs also checkpoint after every chunk of
    evaluation points, so an interrupted method resumes mid-run; under the pools a
    method is redone from its start."""
    from .sweep import check_executor

    cfg.validate()
    check_executor(executor, workers, ray_address)
    with rng.use(cfg.rng):  # everything is traced inside: one generator per run
        return _run_config(cfg, out, progress, log, executor, workers, ray_address)


def _method_job(payload: dict) -> dict:
    """Worker: one method of ``cfg`` over ``seeds`` (no store access)."""
    cfg = payload["cfg"]
    with rng.use(cfg.rng):
        return run_method(cfg, payload["method"], payload["seeds"])


def _per_update(problem, est, inst) -> int:
    """The samples one update of ``est`` draws on instance ``inst``, as its oracle counts."""
    params = problem.init_params(jax.random.key(0), problem.bind(problem.shared_data(), inst))
    return samples_per_update(problem, est, inst, params)


def per_update(cfg: RunConfig, method: str) -> int:
    """The samples one update of ``method`` draws, as its oracle counts them."""
    problem = make_problem(cfg)
    est, _ = get_method(method).build(problem, cfg.methods[method], cfg.protocol)
    return _per_update(problem, est, _instance(cfg, problem, cfg.seeds[0]))


def check_updates(cfg: RunConfig, method: str) -> None:
    """A method that cannot make one update within the budget is refused, not run."""
    n = per_update(cfg, method)
    if n > cfg.budget:
        raise ConfigError("budget", cfg.budget,
                          f"{method} draws {n} samples per update, so it would make no update: "
                          f"raise the budget to at least {n} or make {method}'s batch smaller")


def run_method(cfg: RunConfig, method: str, seeds: Sequence[int], store: Store | None = None,
               batch_id: str | None = None, on_chunk: Callable | None = None,
               say: Callable[[str], None] | None = None) -> dict:
    """One method over ``seeds``, vmapped: curves, sample counts and statuses.

    With a ``store`` it checkpoints after each chunk (and resumes from one)."""
    problem = make_problem(cfg)
    spec = get_method(method)
    est, opt = spec.build(problem, cfg.methods[method], cfg.protocol)
    instances = [_instance(cfg, problem, s) for s in seeds]
    insts = stack_instances(instances)
    keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in seeds])
    per_update = _per_update(problem, est, instances[0])
    runner = Runner(problem, est, opt, cfg.divergence_factor)
    grid = sample_grid(cfg.budget, cfg.grid_points, cfg.grid)
    resume = checkpoint = None
    if store is not None:
        abstract = jax.eval_shape(runner._init, insts, keys)
        treedef = jax.tree_util.tree_structure(abstract)
        check = _checkpoint_check(jax.tree_util.tree_leaves(abstract), len(seeds),
                                  runner.n_chunks(len(grid)), runner.chunk)
        resume = _resume_tree(store.load_partial(batch_id, check), treedef)

        def checkpoint(next_chunk, carry, outputs):
            leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(carry)]
            store.save_partial(batch_id, next_chunk, leaves, outputs)
    if say:
        say(f"{method}: {len(seeds)} seed(s), {per_update} samples per update"
            + (f", resuming at chunk {resume[0]}" if resume else ""))
    t0 = time.time()
    metric, samples, carry = runner.run(insts, keys, grid, per_update, on_chunk=on_chunk,
                                        checkpoint=checkpoint, resume=resume)
    return {"metric": np.asarray(metric), "samples": np.asarray(samples),
            "diverged": np.asarray(carry.diverged), "diverged_at": np.asarray(carry.diverged_at),
            "per_update": int(per_update), "grid": grid, "wall": time.time() - t0,
            "coords": problem.coords(), "metric_name": problem.metric}


def _run_config(cfg: RunConfig, out, progress, log, executor, workers,
                ray_address) -> pd.DataFrame:
    run_configs([(cfg, out)], progress, log, executor, workers, ray_address, validated=True)
    return Store(out).curves()


def run_configs(items: Sequence[tuple[RunConfig, str | Path]],
                progress: Callable | None = None, log: Callable[[str], None] | None = None,
                executor: str = "inline", workers: int | None = None,
                ray_address: str | None = None, validated: bool = False) -> None:
    """Several (config, output directory) pairs as one sweep: every (config, method) with
    unfinished seeds is a job, all jobs share one pool (the most work first), and each
    result goes to its config's store."""
    from .sweep import Job, check_executor, execute

    if not validated:
        for cfg, _ in items:
            cfg.validate()
        check_executor(executor, workers, ray_address)
    say = log or (lambda s: None)
    for _, out in items:
        check_out_dir(out)
    jobs, cfg_of, store_of = [], {}, {}

    def unfinished(cfg, store, method):
        chash = config_hash(cfg.method_config(method))
        return [s for s in cfg.seeds if not store.has_run(experiment_id(cfg), cfg.protocol_name,
                                                          method, s, chash)]

    def make_job(cfg, store, method, todo):
        chash = config_hash(cfg.method_config(method))
        run_id = f"{experiment_id(cfg)}-{cfg.protocol_name}-{method}-{chash}"
        batch_id = f"{run_id}-{config_hash(list(todo))}"
        cfg_of[batch_id], store_of[batch_id] = cfg, store
        return Job(batch_id, "actionspace.api:_method_job",
                   {"cfg": cfg, "method": method, "seeds": todo, "run_id": run_id},
                   runs=len(todo), samples=len(todo) * cfg.budget)

    for cfg, out in items:
        store = Store(out)
        for method in cfg.methods:
            todo = unfinished(cfg, store, method)
            if not todo:
                say(f"{experiment_id(cfg)} {cfg.protocol_name} {method}: all "
                    f"{len(cfg.seeds)} seeds already finished, skipped")
                continue
            check_updates(cfg, method)
            jobs.append(make_job(cfg, store, method, todo))
    # the most work first, so the pool's last job is a short one
    jobs.sort(key=lambda j: -j.samples * n_params(cfg_of[j.key]))

    def claim(job, wait: bool):
        """Lock the job's runs in its store (a second process on the same folder waits,
        then skips what the first one finished): (lock, the job still to do or None), or
        None when another process holds the lock and ``wait`` is False."""
        cfg, store = cfg_of[job.key], store_of[job.key]
        method = job.payload["method"]
        fd = store.acquire(job.payload["run_id"], say) if wait else \
            store.lock(job.payload["run_id"], wait=False)
        if fd is None:
            return None
        todo = unfinished(cfg, store, method)
        if not todo:
            say(f"{experiment_id(cfg)} {cfg.protocol_name} {method}: finished by another "
                "process, skipped")
            return fd, None
        return fd, (job if todo == job.payload["seeds"] else make_job(cfg, store, method, todo))

    def write(job, res):
        cfg, store = cfg_of[job.key], store_of[job.key]
        exp_id = experiment_id(cfg)
        method, todo = job.payload["method"], job.payload["seeds"]
        mcfg = cfg.method_config(method)
        chash = config_hash(mcfg)
        for i, s in enumerate(todo):
            div = bool(res["diverged"][i])
            vals = [None if not np.isfinite(v) else float(v) for v in res["metric"][i]]
            store.write_run({
                "experiment": cfg.experiment, "experiment_id": exp_id,
                "coords": res["coords"], "protocol": cfg.protocol_name, "method": method,
                "seed": int(s), "config_hash": chash, "config": mcfg,
                "status": "diverged" if div else "finished",
                "diverged_at": int(res["diverged_at"][i]) if div else None,
                "samples_per_update": res["per_update"], "metric": res["metric_name"],
                "samples": [int(g) for g in res["grid"]],
                "samples_used": [int(x) for x in res["samples"][i]],
                "values": vals, "wall_s": res["wall"] / len(todo), "batch_seeds": len(todo),
                "versions": versions(),
            })
        store.drop_partial(job.key)
        n_div = int(np.sum(res["diverged"]))
        say(f"{exp_id} {cfg.protocol_name} {method}: done in {res['wall']:.1f}s"
            + (f"; {n_div} seed(s) diverged" if n_div else ""))

    if executor == "inline" or len(jobs) <= 1:
        # in this process: chunk checkpoints (resume mid-run) and a per-method display
        for job in jobs:
            fd, job = claim(job, wait=True)
            try:
                if job is None:
                    continue
                cfg = cfg_of[job.key]
                method, todo = job.payload["method"], job.payload["seeds"]
                on_chunk = progress(method, len(todo), cfg.budget) if progress else None
                write(job, run_method(cfg, method, todo, store_of[job.key], job.key, on_chunk,
                                      say))
            finally:
                os.close(fd)
    else:
        deferred = jobs
        while deferred:  # first the jobs no other process holds, then wait for the rest
            first = deferred is jobs
            held, later = [], []
            for job in deferred:
                got = claim(job, wait=not first)
                (held.append(got) if got is not None else later.append(job))
            try:
                todo = [j for _, j in held if j is not None]
                if todo:
                    say(f"{len(todo)} job(s) -> {executor}")
                    execute(todo, write, executor, workers, ray_address,
                            progress=progress is not None, title="runs")
            finally:
                for fd, _ in held:
                    os.close(fd)
            deferred = later
    for root in {str(out) for _, out in items}:
        Store(root).write_tables()


def _checkpoint_check(abstract_leaves, n_seeds: int, n_chunks: int, chunk: int):
    """``check`` for :meth:`Store.load_partial`: the checkpoint's carry has the run's
    leaves (count, shapes, dtypes), 1 <= next_chunk <= the run's chunks, and one output
    pair of shape (seeds, chunk) per chunk done."""
    def check(next_chunk, leaves, outputs):
        if not 1 <= next_chunk <= n_chunks:
            return f"next_chunk {next_chunk} outside 1..{n_chunks}"
        if len(leaves) != len(abstract_leaves):
            return f"{len(leaves)} state arrays, the run has {len(abstract_leaves)}"
        for i, (a, b) in enumerate(zip(leaves, abstract_leaves)):
            if a.shape != b.shape or a.dtype != b.dtype:
                return f"state array {i} is {a.dtype}{list(a.shape)}, the run's " \
                       f"{b.dtype}{list(b.shape)}"
        if len(outputs) != next_chunk:
            return f"{len(outputs)} chunks of output for next_chunk {next_chunk}"
        for m, s in outputs:
            if m.shape[:1] != (n_seeds,) or m.shape[-1] != chunk or s.shape != m.shape:
                return f"an output of shape {list(m.shape)}, the run's [{n_seeds}, ..., {chunk}]"
        return None
    return check


def _resume_tree(part, treedef):
    if part is None:
        return None
    next_chunk, leaves, outputs = part
    carry = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves])
    return next_chunk, carry, list(outputs)


def run(experiment: str = "linreg", *, out: str | Path = "results/run", dim: int = 100,
        methods: Sequence[str] | str | None = None, seeds: int | Sequence[int] = 10,
        budget: int | None = None, protocol: str = "faithful", sets: Sequence[str] = (),
        grid: str | None = None, grid_points: int | None = None,
        mnist_dir: str | Path | None = None, horizons: Sequence[int] | str | None = None,
        progress: Callable | None = None, log: Callable | None = None,
        executor: str = "inline", workers: int | None = None,
        ray_address: str | None = None, preset: str | None = None) -> pd.DataFrame:
    """Run an experiment and return its tidy curves table (also written to ``out``).

    ``lqr`` returns its summary table instead: one row per (method, horizon, seed) with
    the samples to the threshold and the run's status; ``dim`` is the state dimension.
    """
    if experiment not in _RUNS:
        raise ConfigError("experiment", experiment, "allowed: " + ", ".join(_RUNS))
    ex = dict(executor=executor, workers=workers, ray_address=ray_address)
    if EXPERIMENTS[experiment].stop == "threshold":
        cfg = _RUNS[experiment](horizons, dim, None, methods, seeds, budget, protocol, sets,
                                preset=preset or experiment)
        from .lqr import run_lqr

        return run_lqr(cfg, out, log=log, **ex)
    cfg = _RUNS[experiment](dim=dim, methods=methods, seeds=seeds, budget=budget,
                            protocol=protocol, sets=sets, grid=grid, grid_points=grid_points,
                            mnist_dir=mnist_dir, preset=preset or experiment)
    return run_config(cfg, out, progress=progress, log=log, **ex)


def _lqr_config(*args, **kw):
    from .lqr import lqr_config

    return lqr_config(*args, **kw)


# the config builder of each experiment `run` takes (gym runs through gymrun.run_gym)
_RUNS = {
    "linreg": lambda dim, mnist_dir, **kw: linreg_config(dim, **kw),
    "mnist": lambda dim, **kw: mnist_config(**kw),
    "lqr": _lqr_config,
}
