"""The sweep engine: a list of jobs, run by one of three executors, results to the driver.

A :class:`Job` names a worker function (``"module:function"``) and its payload (plain
picklable data: configs, lists, numbers).  Each job is one compiled, vmapped batch of
runs (e.g. every seed of a method, or every (step size, perturbation) of one (N, b)
pair).  The executor only decides *where* a job runs:

- ``inline``: in this process, one job after another;
- ``processes`` (default): a pool of fresh (spawned) local processes, one per core;
- ``ray``: Ray tasks, on an existing cluster (``ray_address="auto"`` or ``HOST:PORT``)
  or on a local one started for the sweep (``pip install 'actionspace[ray]'``).

Workers return their result to the driver, and the driver alone writes the store
(``on_result`` runs here, in completion order), so no shared filesystem is needed.
Jobs are the same under every executor, so the numbers are too.  A finished job is
written as soon as it returns: an interrupted sweep (Ctrl-C, a killed worker) keeps
them, and the caller's skip-what-is-finished rule makes a rerun resume.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from .config import ConfigError
from .plugins import PLUGINS, load_plugins

EXECUTORS = ("inline", "processes", "ray")


class SweepError(RuntimeError):
    """A worker died; the jobs that finished before it are stored."""


@dataclass(frozen=True)
class Job:
    key: str  # unique within the sweep; names the job's result in the store
    fn: str  # "module:function", called as function(payload) in the worker
    payload: Any
    runs: int = 1  # runs inside the job (progress: finished / total runs)
    samples: int = 0  # samples the job's runs draw together (progress: samples per second)


def call(fn: str, payload: Any) -> Any:
    module, name = fn.split(":")
    return getattr(importlib.import_module(module), name)(payload)


def check_executor(executor: str, workers: int | None = None,
                   ray_address: str | None = None) -> None:
    """Bad executor settings are reported before any work starts."""
    if executor not in EXECUTORS:
        raise ConfigError("executor", executor, "allowed: " + ", ".join(EXECUTORS))
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool)
                                or workers < 1):
        raise ConfigError("workers", workers, "must be a positive integer")
    if ray_address is not None and executor != "ray":
        raise ConfigError("ray_address", ray_address, "only with executor = ray")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("executor", "ray", "Ray is not installed: pip install "
                              "'actionspace[ray]' (or use processes / inline)") from None


class Progress:
    """Live finished/total runs, samples per second and time left; silent off a terminal.

    One bar may span several ``execute`` calls (``compare``: the tuning, then the
    evaluation): make it with the totals of all of them and pass it as ``progress``; work
    found finished is ``skip``ped (counted done, not in the rate), and the time left is
    the samples still to run at the rate of the samples run so far."""

    def __init__(self, title: str, jobs: Sequence[Job] = (), enabled: bool = True, *,
                 total_runs: int | None = None, total_samples: int | None = None):
        self.total_runs = sum(j.runs for j in jobs) if total_runs is None else total_runs
        self.total_samples = sum(j.samples for j in jobs) if total_samples is None \
            else total_samples
        self.done_runs = self.done_samples = self.run_samples = 0
        self.counted: set[str] = set()
        self.t0 = time.time()
        self.bar = None
        if enabled and sys.stderr.isatty() and self.total_runs:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
            )
            from rich.progress import Progress as RichProgress

            self.bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                    MofNCompleteColumn(), TextColumn("runs"),
                                    TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
                                    TextColumn("{task.fields[left]}"))
            self.task = self.bar.add_task(title, total=self.total_runs, rate="", left="")
            self.bar.start()

    def stage(self, title: str) -> None:
        if self.bar is not None:
            self.bar.update(self.task, description=title)

    def skip(self, runs: int, samples: int, key: str | None = None) -> None:
        """Work found finished (a resumed store): done, but not run at this rate; a job
        (``key``) counted once however often it is found."""
        if key is not None:
            if key in self.counted:
                return
            self.counted.add(key)
        self.done_runs += runs
        self.done_samples += samples
        self._show()

    def extend(self, runs: int, samples: int) -> None:
        """More work than planned (compare's widened grid)."""
        self.total_runs += runs
        self.total_samples += samples
        if self.bar is not None:
            self.bar.update(self.task, total=self.total_runs)

    def advance(self, job: Job) -> None:
        self.counted.add(job.key)
        self.done_runs += job.runs
        self.done_samples += job.samples
        self.run_samples += job.samples
        self._show()

    def _show(self) -> None:
        if self.bar is None:
            return
        rate = self.run_samples / max(time.time() - self.t0, 1e-9)
        left = max(self.total_samples - self.done_samples, 0) / rate if rate > 0 else None
        self.bar.update(self.task, completed=self.done_runs,
                        rate=f"{rate:,.0f} samples/s" if rate else "",
                        left="" if left is None else f"~{_clock(left)} left")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def execute(jobs: Sequence[Job], on_result: Callable[[Job, Any], None],
            executor: str = "processes", workers: int | None = None,
            ray_address: str | None = None, progress: bool | Progress = True,
            title: str = "sweep") -> None:
    """Run ``jobs``; ``on_result(job, result)`` in this process as each one finishes.
    ``progress``: show a bar of these jobs, or advance a ``Progress`` of a larger whole."""
    check_executor(executor, workers, ray_address)
    jobs = list(jobs)
    if len({j.key for j in jobs}) != len(jobs):
        raise ValueError("job keys must be unique")
    if not jobs:
        return
    shared = isinstance(progress, Progress)
    bar = progress if shared else Progress(title, jobs, progress)
    try:
        if executor == "inline":
            for job in jobs:
                on_result(job, call(job.fn, job.payload))
                bar.advance(job)
        elif executor == "processes":
            _processes(jobs, on_result, workers, bar)
        else:
            _ray(jobs, on_result, workers, ray_address, bar)
    finally:
        if not shared:
            bar.close()


def default_workers() -> int:
    """The cores this process may run on (its affinity mask, where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _worker_start(parent: int, plugins: list[str], every: float = 1.0) -> None:
    """A pool worker imports the driver's plugins (``--plugin``: its methods, and the
    classes the jobs' payloads name), then ends itself once its driver is gone (killed,
    say), instead of computing a job nobody will collect."""
    import threading

    load_plugins(plugins)

    def watch():
        while True:
            time.sleep(every)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _processes(jobs, on_result, workers, bar) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    n = min(workers or default_workers(), len(jobs))
    # spawn, not fork: a forked JAX runtime (threads, XLA state) is not safe
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_start, initargs=(os.getpid(), PLUGINS))
    try:
        pending = {pool.submit(call, j.fn, j.payload): j for j in jobs}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise SweepError(
                        "a worker process died (killed, or out of memory); the finished "
                        "jobs are stored: run the same command again to resume") from None
                on_result(job, result)
                bar.advance(job)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


@contextlib.contextmanager
def _ray_session(workers, address):
    import ray

    started = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or default_workers(), include_dashboard=False,
                     log_to_driver=False)
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _call_with_plugins(plugins: list[str], fn: str, blob: bytes):
    load_plugins(plugins)
    return call(fn, pickle.loads(blob))


def _ray(jobs, on_result, workers, address, bar) -> None:
    with _ray_session(workers, address) as ray:
        remote = ray.remote(num_cpus=1)(_call_with_plugins)
        # the payload travels pickled: a Ray worker imports the plugins before it reads it
        pending = {remote.remote(list(PLUGINS), j.fn, pickle.dumps(j.payload)): j
                   for j in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                on_result(job, ray.get(ref))
                bar.advance(job)
