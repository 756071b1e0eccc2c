"""One pipeline for every experiment: plan the runs, skip the finished ones, compute the
rest as jobs of the sweep engine, write one record per run, tabulate.

An experiment (``experiments/``) says what one run is and how runs share a job; this
module does everything else, once for all of them::

    configs --plan--> runs (method x seed x point: a horizon, a dimension)
            --group--> jobs (the runs one compiled program or one host loop computes)
            --store--> finished runs skipped; a job locked, so a second process on the
                       same folder waits for it, then skips what it finished
            --sweep--> inline | processes | Ray (``sweep.py``); each job's records go to
                       the store as it returns
            --tables-> curves.csv, runs.csv; the experiment's summary and figure

A run is named by its key (experiment id, protocol, method, seed, config hash): the
store files it under that key, and a run is computed only if no valid file is there.
A job is computed by its experiment's worker function (``Spec.worker``, a
"module:function" a pool process can import), which returns the job's records; workers
that run where ``out`` is (inline and the local processes) checkpoint into
``out/partial/`` through :class:`Checkpoint`, bound to the job by its identity.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import config_hash
from .settings import versions
from .store import Store, check_out_dir
from .sweep import Job, Progress, SweepError, check_executor, execute

RunKey = tuple  # (experiment id, protocol, method, seed, config hash): a run's name


@dataclass(frozen=True)
class Run:
    """One run the command asks for: a method at one seed and one point of the plan's axes
    (``point``: e.g. ``(("horizon", 40),)``), with the config it runs under."""

    key: RunKey
    cfg: Any
    method: str
    seed: int
    point: tuple = ()

    @property
    def group(self) -> tuple:
        return (self.key[0], self.key[1], self.method, self.key[4])


@dataclass
class Group:
    """Runs computed together as one job: ``spec.job(runs, out)`` makes its payload."""

    key: str
    runs: list[Run] = field(default_factory=list)


class Spec:
    """What the pipeline asks of an experiment (``experiments/``).  Subclasses set
    ``worker`` ("module:function" that computes a job's payload into its records) and
    implement :meth:`points`, :meth:`method_config`, :meth:`experiment_id` and
    :meth:`payload`; :meth:`group_key` says which runs share a job (default: every seed
    of one method at one point), :meth:`written` what else a written run leaves (a policy
    file), :meth:`cost` how long a job takes relative to the others (the longest first)."""

    worker: str = ""
    checkpoints: bool = True  # workers that see ``out`` checkpoint into it

    def points(self, cfg) -> list[tuple]:
        return [()]

    def experiment_id(self, cfg, point: tuple) -> str:
        raise NotImplementedError

    def method_config(self, cfg, method: str, point: tuple) -> dict:
        raise NotImplementedError

    def group_key(self, run: Run) -> tuple:
        return run.group

    def payload(self, runs: list[Run], out: str | None) -> dict:
        raise NotImplementedError

    def cost(self, runs: list[Run]) -> float:
        return float(len(runs) * getattr(runs[0].cfg, "budget", 1))

    def samples(self, runs: list[Run]) -> int:
        return int(len(runs) * getattr(runs[0].cfg, "budget", 0))

    def written(self, out: Path, run: Run, record: dict) -> None:
        """After ``record`` of ``run`` is stored (``run gym`` writes its policy file)."""

    def skipped(self, out: Path, run: Run, store: Store) -> None:
        """For a run already finished in ``out``."""

    def check(self, runs: list[Run]) -> None:
        """Refuse, before any job starts, a job that cannot run (a ConfigError)."""

    def job_key(self, runs: list[Run]) -> str | None:
        """A job's name (its lock and its checkpoint); None: a digest of its group."""
        return None

    def started(self, out: Path, runs: list[Run]) -> str | None:
        """The line said when a job is planned (e.g. that it resumes)."""
        return None

    def done(self, runs: list[Run], records: list[dict]) -> str | None:
        """The line said when a job's records are stored."""
        return None

    def title(self, runs: list[Run]) -> str:
        """A job's name on a progress bar."""
        return runs[0].method

    def describe(self, runs: list[Run]) -> str:
        r = runs[0]
        where = " ".join(f"{k} = {v}" for k, v in r.point)
        return f"{r.key[0]} {r.key[1]} {r.method}" + (f" {where}" if where else "")


def plan(spec: Spec, cfgs: Sequence[Any]) -> list[Run]:
    """Every run the configs ask for: method x point x seed, in that order."""
    runs = []
    for cfg in cfgs:
        for point in spec.points(cfg):
            exp_id = spec.experiment_id(cfg, point)
            for method in cfg.methods:
                chash = config_hash(spec.method_config(cfg, method, point))
                for seed in cfg.seeds:
                    runs.append(Run((exp_id, cfg.protocol_name, method, int(seed), chash), cfg,
                                    method, int(seed), point))
    return runs


def groups(spec: Spec, runs: list[Run]) -> list[Group]:
    """The runs by job, in plan order."""
    out: dict[tuple, Group] = {}
    for r in runs:
        k = spec.group_key(r)
        if k not in out:
            out[k] = Group("")
        out[k].runs.append(r)
    for k, g in out.items():
        g.key = spec.job_key(g.runs) or config_hash([str(x) for x in k])
    return list(out.values())


def unfinished(store: Store, runs: list[Run]) -> list[Run]:
    return [r for r in runs if not store.has_run(*r.key)]


def run_plan(spec: Spec, cfgs: Sequence[Any], out: str | Path, **kw) -> list[Run]:
    """Compute every run of ``cfgs`` not yet finished in ``out``; returns the plan
    (:func:`run_plans` with one output folder)."""
    return run_plans(spec, [(cfgs, out)], **kw)[0]


def run_plans(spec: Spec, items: Sequence[tuple[Sequence[Any], str | Path]], *,
              executor: str = "inline", workers: int | None = None,
              ray_address: str | None = None, log: Callable[[str], None] | None = None,
              progress: Callable | None = None, title: str = "runs",
              bar: Progress | None = None) -> list[list[Run]]:
    """Every (configs, output folder) pair as one sweep: one pool of workers for all their
    jobs, each job's records to its folder's store.  Returns each pair's plan.

    Jobs go to the executor the most work first; each job's runs are locked in the store
    while it is computed (``.locks/JOB.lock``), so a second process on the same folder
    first takes the jobs no one holds, then waits for the rest and skips what the first
    one finished.  ``progress(title, n_runs, budget)`` (inline jobs only) returns the
    ``on_chunk(done, total)`` a compiled worker calls after each chunk; ``bar``, a bar
    of a larger whole that these jobs advance (and the runs found finished)."""
    check_executor(executor, workers, ray_address)
    sweep = _Sweep(spec, executor, log or (lambda s: None), progress, bar)
    outs = [check_out_dir(out) for _, out in items]
    plans = [plan(spec, cfgs) for cfgs, _ in items]
    jobs = [job for runs, out in zip(plans, outs)
            for job in sweep.jobs(runs, out, salt=len(outs) > 1)]
    jobs.sort(key=lambda j: -sweep.cost[j.key])  # stable: one group's jobs keep their order
    if executor == "inline" or len(jobs) <= 1:
        sweep.inline(jobs)
    else:
        sweep.pool(jobs, workers, ray_address, title)
    asked: dict[Path, set] = {}
    for runs, out in zip(plans, outs):
        asked.setdefault(out, set()).update(r.key for r in runs)
    for out, keys in asked.items():
        Store(out).write_tables()
        _say_others(Store(out), keys, log or (lambda s: None))
    return plans


def _say_others(store: Store, asked: set, say: Callable[[str], None]) -> None:
    """The tables hold every finished run of the folder: say so when some are runs this
    command did not ask for (another --seeds, another setting, a copied file)."""
    others = [r for r in store.read_runs() if (r["experiment_id"], r["protocol"], r["method"],
                                               r["seed"], r["config_hash"]) not in asked]
    if others:
        r = others[0]
        say(f"{store.root}: curves.csv and runs.csv also hold {len(others)} run(s) of this "
            f"folder this command did not ask for (e.g. {r['method']} seed {r['seed']}, "
            f"config {r['config_hash']}); give a new --out to keep them apart")


class _Sweep:
    """One sweep's jobs: made from the plan, claimed in the store, computed, written."""

    def __init__(self, spec: Spec, executor: str, say: Callable[[str], None],
                 progress: Callable | None, bar: Progress | None = None):
        self.spec, self.executor, self.say, self.progress = spec, executor, say, progress
        self.bar = bar
        self.of: dict[str, tuple[Group, Path]] = {}
        self.cost: dict[str, float] = {}

    def make_job(self, g: Group, todo: list[Run], out: Path) -> Job:
        spec = self.spec
        self.of[g.key], self.cost[g.key] = (g, out), spec.cost(todo)
        where = None if self.executor == "ray" or not spec.checkpoints else str(out)
        payload = {**spec.payload(todo, where), "job": g.key,
                   "runs": [list(r.key) for r in todo]}
        return Job(g.key, spec.worker, payload, runs=len(todo), samples=spec.samples(todo))

    def jobs(self, runs: list[Run], out: Path, salt: bool) -> list[Job]:
        """The jobs of one folder's runs: each group's unfinished runs, checked."""
        spec, say, store, out_jobs = self.spec, self.say, Store(out), []
        for g in groups(spec, runs):
            g.key = f"{g.key}-{config_hash(str(out.resolve()))}" if salt else g.key
            todo = unfinished(store, g.runs)
            for r in g.runs:
                if r not in todo:
                    spec.skipped(out, r, store)
            if self.bar is not None and len(todo) < len(g.runs):
                done = [r for r in g.runs if r not in todo]
                self.bar.skip(len(done), spec.samples(done))
            if not todo:
                for part in _by_point(g.runs):
                    say(f"{spec.describe(part)}: all {len(part)} run(s) already finished, "
                        "skipped")
                continue
            if len(todo) < len(g.runs):
                say(f"{spec.describe(g.runs)}: {len(g.runs) - len(todo)} of {len(g.runs)} "
                    "run(s) already finished, skipped")
            spec.check(todo)
            line = spec.started(out, todo)
            if line:
                say(line)
            out_jobs.append(self.make_job(g, todo, out))
        return out_jobs

    def claim(self, job: Job, wait: bool):
        """(lock, the job still to do or None), or None when another process holds the
        lock and ``wait`` is False."""
        g, out = self.of[job.key]
        store = Store(out)
        fd = store.acquire(job.key, self.say) if wait else store.lock(job.key, wait=False)
        if fd is None:
            return None
        todo = unfinished(store, [r for r in g.runs if r.key in _keys(job)])
        if not todo:
            self.say(f"{self.spec.describe(g.runs)}: finished by another process, skipped")
            return fd, None
        return fd, job if len(todo) == job.runs else self.make_job(g, todo, out)

    def write(self, job: Job, records: list[dict]) -> None:
        g, out = self.of[job.key]
        store = Store(out)
        by_key = {r.key: r for r in g.runs}
        for rec in records:
            key = (rec["experiment_id"], rec["protocol"], rec["method"], rec["seed"],
                   rec["config_hash"])
            if key not in by_key:
                raise SweepError(f"a worker returned run {key}, which this sweep did not plan "
                                 "(did the package's code change while it ran?); the runs "
                                 "stored so far are kept: run the same command again")
            store.write_run(rec)
            self.spec.written(out, by_key[key], rec)
        Checkpoint(out, job.key).drop()
        line = self.spec.done(g.runs, records)
        if line:
            self.say(line)

    def inline(self, jobs: list[Job]) -> None:
        """In this process, one job after another: each with its progress bar and log."""
        for job in jobs:
            fd, job = self.claim(job, wait=True)
            try:
                if job is None:
                    continue
                g = self.of[job.key][0]
                if self.progress is not None:
                    job.payload["on_chunk"] = self.progress(
                        self.spec.title(g.runs), job.runs, getattr(g.runs[0].cfg, "budget", 0))
                job.payload["log"] = self.say
                execute([job], self.write, "inline",
                        progress=self.bar if self.bar is not None else False)
            finally:
                os.close(fd)

    def pool(self, jobs: list[Job], workers, ray_address, title: str) -> None:
        """In a pool: first the jobs no other process holds, then wait for the rest."""
        deferred = jobs
        while deferred:
            first = deferred is jobs
            held, later = [], []
            for job in deferred:
                got = self.claim(job, wait=not first)
                (held.append(got) if got is not None else later.append(job))
            try:
                todo = [j for _, j in held if j is not None]
                if todo:
                    self.say(f"{len(todo)} job(s) -> {self.executor}")
                    execute(todo, self.write, self.executor, workers, ray_address,
                            progress=self.bar if self.bar is not None
                            else self.progress is not None, title=title)
            finally:
                for fd, _ in held:
                    os.close(fd)
            deferred = later


def _by_point(runs: list[Run]) -> list[list[Run]]:
    out: dict[tuple, list[Run]] = {}
    for r in runs:
        out.setdefault(r.point, []).append(r)
    return list(out.values())


def _keys(job: Job) -> set:
    return {tuple(k) for k in job.payload["runs"]}


def run_record(experiment: str, experiment_id: str, protocol: str, method: str, seed: int,
               config: dict, chash: str, *, status: str, metric: str, samples: list,
               values: list, samples_used, wall_s: float, **fields) -> dict:
    """One run's record, as the store files it (``store.RUN_KEYS`` and the rest): what it
    ran (``config``, hashed to ``chash``), how it ended, its curve, and the versions of
    the code and the libraries that made it; ``fields`` are the experiment's own."""
    return {"experiment": experiment, "experiment_id": experiment_id, "protocol": protocol,
            "method": method, "seed": int(seed), "config_hash": chash, "config": config,
            "status": status, "metric": metric, "samples": samples, "values": values,
            "samples_used": samples_used, "wall_s": float(wall_s), "diverged_at": None,
            **fields, "versions": versions()}


def records_of(store: Store, runs: Sequence[Run]) -> list[dict]:
    """The stored records of ``runs`` (those finished), in plan order."""
    want = {r.key: i for i, r in enumerate(runs)}
    got = []
    for rec in store.read_runs():
        k = (rec["experiment_id"], rec["protocol"], rec["method"], rec["seed"],
             rec["config_hash"])
        if k in want:
            got.append((want[k], rec))
    return [rec for _, rec in sorted(got, key=lambda t: t[0])]


# ---------------------------------------------------------------------------------------
# Checkpoints: one mechanism for the compiled and the host backend


class Checkpoint:
    """The resumable state of one job in progress, ``OUT/partial/KEY.npz``: the worker's
    arrays (``leaves``), its outputs so far (pairs of arrays) and a JSON ``meta`` that
    holds what the job is (``identity``: its run keys, its config hashes, the code).  It is
    used only if its identity is the job's and ``check`` finds its arrays fit; anything
    else is set aside (``Store.load_partial``)."""

    def __init__(self, out: str | Path | None, key: str, identity: dict | None = None):
        self.store = None if out is None else Store(out)
        self.key = key
        self.identity = json.loads(json.dumps(identity or {}, default=str))

    def save(self, leaves: list, outputs: list[tuple], meta: dict | None = None) -> None:
        if self.store is None:
            return
        head = {"identity": self.identity, **(meta or {})}
        self.store.save_partial(self.key, int(head.get("next", len(outputs))),
                                [np.asarray(json.dumps(head))] + [np.asarray(x) for x in leaves],
                                outputs)

    def load(self, check: Callable[[dict, list, list], str | None] | None = None):
        """(meta, leaves, outputs), or None."""
        if self.store is None:
            return None

        def fits(next_chunk, leaves, outputs):
            try:
                head = json.loads(str(leaves[0]))
            except (ValueError, IndexError, TypeError):
                return "no identity"
            if head.get("identity") != self.identity:
                return "it belongs to another job (its identity differs)"
            head["next"] = int(next_chunk)
            return None if check is None else check(head, leaves[1:], outputs)

        part = self.store.load_partial(self.key, fits)
        if part is None:
            return None
        next_chunk, leaves, outputs = part
        head = json.loads(str(leaves[0]))
        head["next"] = int(next_chunk)
        return head, list(leaves[1:]), list(outputs)

    def exists(self) -> bool:
        return self.store is not None and self.store.partial_path(self.key).exists()

    def drop(self) -> None:
        if self.store is not None:
            self.store.drop_partial(self.key)
