"""The results store: one JSON file per finished run, written atomically.

Layout under the output directory::

    runs/<experiment>/<protocol>/<method>/seed<SEED>-<CONFIGHASH>.json   finished runs
    partial/<batchid>.npz                                                 resumable state
    curves.csv                                                            the tidy table
    runs.csv                                                              one row per run

A run file holds the full resolved config (with the code fingerprint of
:func:`actionspace.config.code_fingerprint`, so other code files its runs under other
ids and never reuses these), the curve, its status (``finished`` or
``diverged`` with the sample count) and provenance.  ``curves.csv`` is rebuilt from
the run files, so it never disagrees with them.

A run file counts as finished only if it parses and validates (its keys, its lengths,
and the config hash it is filed under); a checkpoint is used only if it validates
against its run.  Anything else is named on stderr, moved to ``damaged/`` (same
relative path) and recomputed: a damaged store never locks its user out and is never
silently used.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .config import ConfigError, config_hash

CURVE_COLUMNS = ["experiment", "protocol", "method", "seed", "samples", "metric", "value"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, then rename: a reader sees the old file or
    the new one, never a part.  The file gets the mode a plain ``open`` would (0666 less
    the umask), not mkstemp's 0600."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


RUN_KEYS = {"experiment": str, "experiment_id": str, "protocol": str, "method": str,
            "seed": int, "config_hash": str, "config": dict, "status": str, "metric": str,
            "samples": list, "values": list, "samples_used": (list, int)}
RUN_STATUSES = ("finished", "diverged", "reached", "censored")
# experiment -> the metrics its runs record, as each experiment declares them
# (``expect_metrics``): a run file of a known experiment with another metric was not
# written by it
METRICS: dict[str, tuple[str, ...]] = {}


def expect_metrics(experiment: str, *metrics: str) -> None:
    """Declare the metrics the runs of ``experiment`` record."""
    METRICS[experiment] = tuple(dict.fromkeys(METRICS.get(experiment, ()) + metrics))


def run_problem(record: Any, path: Path | None = None) -> str | None:
    """Why ``record`` is not a valid finished run (filed at ``path``), or None if it is."""

    if not isinstance(record, dict):
        return "not a JSON object"
    for key, kind in RUN_KEYS.items():
        if key not in record:
            return f"no '{key}'"
        if not isinstance(record[key], kind) or isinstance(record[key], bool):
            return f"'{key}' has the wrong type"
    if record["status"] not in RUN_STATUSES:
        return f"unknown status {record['status']!r}"
    n = len(record["samples"])
    if n == 0 or len(record["values"]) != n:
        return f"{len(record['values'])} values for {n} evaluation points"
    used = record["samples_used"]
    if isinstance(used, list) and len(used) != n:
        return f"{len(used)} sample counts for {n} evaluation points"
    if not all(v is None or isinstance(v, (int, float)) for v in record["values"]):
        return "a value that is not a number"
    if not all(v is None or math.isfinite(v) for v in record["values"]):
        return "a non-finite value (runs record a diverged point as null, never NaN or inf)"
    allowed = METRICS.get(record["experiment"])
    if allowed is not None and record["metric"] not in allowed:
        return f"metric {record['metric']!r} is not one of {record['experiment']}'s " \
               f"({', '.join(allowed)})"
    if config_hash(record["config"]) != record["config_hash"]:
        return "its config does not hash to its config_hash"
    if path is not None and path.name != f"seed{record['seed']}-{record['config_hash']}.json":
        return f"filed as {path.name}, but it is seed {record['seed']}, config " \
               f"{record['config_hash']}"
    if path is not None and path.parent.name != record["method"]:
        return f"filed under {path.parent.name}, but it is method {record['method']}"
    return None


def warn(message: str) -> None:
    print(f"actionspace: warning: {message}", file=sys.stderr, flush=True)


_READ_ONLY: list[bool] = [False]


@contextlib.contextmanager
def reading_only():
    """Inside: stores are only read (``actionspace plot``): a damaged file is named on
    stderr and left out, never moved."""
    _READ_ONLY.append(True)
    try:
        yield
    finally:
        _READ_ONLY.pop()


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def set_aside(self, path: Path, why: str) -> Path:
        """Move a damaged file to ``damaged/`` (its path relative to the root kept) and say so
        on stderr; it will be recomputed.  Under :func:`reading_only`, it is left where it
        is (and not read)."""
        if _READ_ONLY[-1]:
            warn(f"{path}: {why}; left out (a command that runs would set it aside and "
                 "recompute it)")
            return path
        try:
            rel = path.relative_to(self.root)
        except ValueError:
            rel = Path(path.name)
        dest = self.root / "damaged" / rel
        if dest.exists():
            dest = dest.with_name(f"{dest.name}.{time.time_ns()}")
        dest.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):  # another process moved it first
            os.replace(path, dest)
        warn(f"{path}: {why}; moved to {dest} and recomputed")
        return dest

    def read_json(self, path: Path, problem, what: str) -> Any:
        """The JSON record in ``path`` if it parses and ``problem(record)`` finds nothing
        wrong with it (returns None); else the file is set aside and None returned."""
        try:
            record = json.loads(path.read_bytes().decode())
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            self.set_aside(path, f"damaged {what} ({type(err).__name__}: "
                                 f"{str(err).splitlines()[0][:80] if str(err) else ''})")
            return None
        why = problem(record)
        if why is not None:
            self.set_aside(path, f"invalid {what} ({why})")
            return None
        return record

    def _read_valid(self, path: Path) -> dict[str, Any] | None:
        return self.read_json(path, lambda r: run_problem(r, path), "run file")

    # finished runs -------------------------------------------------------------------------
    def run_path(self, experiment: str, protocol: str, method: str, seed: int, chash: str) -> Path:
        return self.root / "runs" / experiment / protocol / method / f"seed{seed}-{chash}.json"

    def has_run(self, *key) -> bool:
        """A valid finished run is filed under ``key`` (a damaged one is set aside)."""
        path = self.run_path(*key)
        return path.exists() and self._read_valid(path) is not None

    def write_run(self, record: dict[str, Any]) -> Path:
        path = self.run_path(record["experiment_id"], record["protocol"], record["method"],
                             record["seed"], record["config_hash"])
        atomic_write_text(path, json.dumps(record, indent=1, default=_json_default))
        return path

    def read_runs(self) -> list[dict[str, Any]]:
        base = self.root / "runs"
        if not base.exists():
            return []
        out = []
        for p in sorted(base.rglob("seed*.json")):
            record = self._read_valid(p)
            if record is not None:
                out.append(record)
        return out

    # locks: one process computes a run, a second one on the same folder waits ---------
    def lock(self, name: str, wait: bool) -> int | None:
        """An exclusive lock ``.locks/NAME.lock`` (``fcntl.flock``: released when the holder
        closes it or dies); None if another process holds it and ``wait`` is False."""
        import fcntl

        path = self.root / ".locks" / f"{name}.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            return None
        return fd

    def acquire(self, name: str, say) -> int:
        """:meth:`lock`, waiting (and saying so) while another process holds it."""
        fd = self.lock(name, wait=False)
        if fd is None:
            say(f"{name}: another process is computing these runs; waiting for it")
            fd = self.lock(name, wait=True)
        return fd

    # partial (resumable) state ---------------------------------------------------------
    def partial_path(self, batch_id: str) -> Path:
        return self.root / "partial" / f"{batch_id}.npz"

    def save_partial(self, batch_id: str, next_chunk: int, leaves: list[np.ndarray],
                     outputs: list[tuple[np.ndarray, np.ndarray]]) -> None:
        arrays = {f"leaf{i}": np.asarray(a) for i, a in enumerate(leaves)}
        for i, (m, s) in enumerate(outputs):
            arrays[f"metric{i}"], arrays[f"samples{i}"] = m, s
        import io

        buf = io.BytesIO()
        np.savez(buf, next_chunk=np.int64(next_chunk), n_leaves=np.int64(len(leaves)),
                 n_outputs=np.int64(len(outputs)), **arrays)
        atomic_write_bytes(self.partial_path(batch_id), buf.getvalue())

    def load_partial(self, batch_id: str, check: Any = None):
        """The checkpoint ``(next_chunk, leaves, outputs)`` of a batch, or None.

        ``check(next_chunk, leaves, outputs)`` returns why the checkpoint does not fit its
        run (or None); a checkpoint that does not load or does not fit is set aside."""
        path = self.partial_path(batch_id)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                leaves = [z[f"leaf{i}"] for i in range(int(z["n_leaves"]))]
                outputs = [(z[f"metric{i}"], z[f"samples{i}"])
                           for i in range(int(z["n_outputs"]))]
                part = int(z["next_chunk"]), leaves, outputs
        except FileNotFoundError:
            return None
        except Exception as err:  # zip, npy, key and value errors of a damaged file
            self.set_aside(path, f"damaged checkpoint ({type(err).__name__}: "
                                 f"{str(err).splitlines()[0][:80] if str(err) else ''})")
            return None
        why = check(*part) if check is not None else None
        if why is not None:
            self.set_aside(path, f"checkpoint does not fit its run ({why})")
            return None
        return part

    def drop_partial(self, batch_id: str) -> None:
        path = self.partial_path(batch_id)
        if path.exists():
            path.unlink()
        with contextlib.suppress(OSError):  # leave no empty partial/ behind
            path.parent.rmdir()

    # tidy tables -------------------------------------------------------------------------
    def curves(self, runs: list[dict] | None = None) -> pd.DataFrame:
        """The tidy table: one row per (run, evaluation point), with a column for each
        setting that differs between the runs of one method (``hp.step_size``,
        ``protocol.loss``, ``run.budget``, ...)."""
        runs = self.read_runs() if runs is None else runs
        varying = varying_settings(runs)
        rows = []
        for r in runs:
            n = len(r["samples"])
            df = pd.DataFrame({
                "experiment": r["experiment"], "protocol": r["protocol"], "method": r["method"],
                "seed": r["seed"], "samples": r["samples"], "metric": r["metric"],
                "value": np.array(r["values"], dtype=float),
            })
            for k, v in {**r.get("coords", {}), **r.get("columns", {})}.items():
                df[k] = v
            # a curve of sample counts (bandits), or one total (LQR, whose k-th point is
            # the cost after k updates: samples used there = the point's samples)
            used = r["samples_used"]
            df["samples_used"] = used if isinstance(used, list) else r["samples"]
            df["status"] = r["status"]
            df["config_hash"] = r["config_hash"]
            for k, v in varying.get(id(r), {}).items():
                df[k] = v
            assert len(df) == n
            rows.append(df)
        if not rows:
            return pd.DataFrame(columns=CURVE_COLUMNS)
        return pd.concat(rows, ignore_index=True)

    def runs_table(self, runs: list[dict] | None = None) -> pd.DataFrame:
        runs = self.read_runs() if runs is None else runs
        varying = varying_settings(runs)
        rows = []
        for r in runs:
            row = {k: r[k] for k in ("experiment", "protocol", "method", "seed", "status",
                                     "diverged_at", "config_hash", "wall_s")}
            row.update(r.get("coords", {}))
            row.update(varying.get(id(r), {}))
            vals = np.array(r["values"], dtype=float)
            row["final_samples"] = r["samples"][-1]
            row["final_value"] = vals[-1]
            rows.append(row)
        return pd.DataFrame(rows)

    def write_tables(self) -> pd.DataFrame:
        runs = self.read_runs()
        curves = self.curves(runs)
        atomic_write_text(self.root / "curves.csv", curves.to_csv(index=False))
        atomic_write_text(self.root / "runs.csv", self.runs_table(runs).to_csv(index=False))
        return curves


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


# config keys that name the run or its code, not a setting that tells runs apart
_NOT_SETTINGS = ("actionspace_version", "code", "method_code", "env_code", "problem_code",
                 "experiment", "method", "protocol_name")


def _flat_settings(config: dict) -> dict[str, Any]:
    """A run's config as ``--set``-style names: ``hp.KEY``, ``protocol.KEY``, ``run.KEY``."""
    out = {}
    for k, v in config.items():
        if k == "hyperparameters" and isinstance(v, dict):
            out.update({f"hp.{a}": b for a, b in v.items()})
        elif k == "protocol" and isinstance(v, dict):
            out.update({f"protocol.{a}": b for a, b in v.items()})
        elif k not in _NOT_SETTINGS and not isinstance(v, (dict, list)):
            out[f"run.{k}"] = v
    return out


def varying_settings(runs: list[dict]) -> dict[int, dict[str, Any]]:
    """For each run (by ``id``), the settings that take more than one value among the runs
    of its (experiment id, protocol, method): the columns that tell a sweep's lines apart."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["experiment_id"], r["protocol"], r["method"]), []).append(r)
    out: dict[int, dict[str, Any]] = {}
    for members in groups.values():
        flat = [_flat_settings(r["config"]) for r in members]
        keys = sorted({k for f in flat for k in f})
        differ = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True)
                                          for f in flat}) > 1]
        for r, f in zip(members, flat):
            if differ:
                out[id(r)] = {k: f.get(k) for k in differ}
    return out


def check_out_dir(path: str | os.PathLike, setting: str = "out") -> Path:
    """``path`` is, or can be made, a folder this process can write: checked before any work
    (a file, a path under a file or a read-only folder is refused in one line)."""
    if str(path).strip() == "":
        raise ConfigError(setting, str(path), "is empty: name a folder")
    try:
        return _check_out_dir(Path(path), path, setting)
    except OSError as err:  # a name too long for the file system, and the like
        raise ConfigError(setting, str(path)[:60] + ("..." if len(str(path)) > 60 else ""),
                          f"cannot be made or written ({err.strerror or err})") from None


def _check_out_dir(p: Path, path, setting: str) -> Path:
    if p.exists() and not p.is_dir():
        raise ConfigError(setting, str(path), "is a file, not a folder: name a folder")
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ConfigError(setting, str(path), f"{probe} is a file: the folder cannot be made "
                                              "under it")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=p, prefix=".write-check.", suffix=".tmp")
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise ConfigError(setting, str(path), f"cannot write there ({err.strerror or err})") \
            from None
    return p
