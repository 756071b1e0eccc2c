"""The results store: one JSON file per finished run, written atomically.

Layout under the output directory::

    runs/<experiment>/<protocol>/<method>/seed<SEED>-<CONFIGHASH>.json   finished runs
    partial/<batchid>.npz                                                 resumable state
    curves.csv                                                            the tidy table
    runs.csv                                                              one row per run

A run file holds the full resolved config, the curve, its status (``finished`` or
``diverged`` with the sample count) and provenance.  ``curves.csv`` is rebuilt from
the run files, so it never disagrees with them.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

CURVE_COLUMNS = ["experiment", "protocol", "method", "seed", "samples", "metric", "value"]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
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


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    # finished runs -------------------------------------------------------------------------
    def run_path(self, experiment: str, protocol: str, method: str, seed: int, chash: str) -> Path:
        return self.root / "runs" / experiment / protocol / method / f"seed{seed}-{chash}.json"

    def has_run(self, *key) -> bool:
        return self.run_path(*key).exists()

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
            with open(p) as fh:
                out.append(json.load(fh))
        return out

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

    def load_partial(self, batch_id: str):
        path = self.partial_path(batch_id)
        if not path.exists():
            return None
        with np.load(path) as z:
            leaves = [z[f"leaf{i}"] for i in range(int(z["n_leaves"]))]
            outputs = [(z[f"metric{i}"], z[f"samples{i}"]) for i in range(int(z["n_outputs"]))]
            return int(z["next_chunk"]), leaves, outputs

    def drop_partial(self, batch_id: str) -> None:
        path = self.partial_path(batch_id)
        if path.exists():
            path.unlink()

    # tidy tables -------------------------------------------------------------------------
    def curves(self) -> pd.DataFrame:
        rows = []
        for r in self.read_runs():
            n = len(r["samples"])
            df = pd.DataFrame({
                "experiment": r["experiment"], "protocol": r["protocol"], "method": r["method"],
                "seed": r["seed"], "samples": r["samples"], "metric": r["metric"],
                "value": np.array(r["values"], dtype=float),
            })
            for k, v in {**r.get("coords", {}), **r.get("columns", {})}.items():
                df[k] = v
            df["samples_used"] = r["samples_used"]
            df["status"] = r["status"]
            df["config"] = r["config_hash"]
            assert len(df) == n
            rows.append(df)
        if not rows:
            return pd.DataFrame(columns=CURVE_COLUMNS)
        return pd.concat(rows, ignore_index=True)

    def runs_table(self) -> pd.DataFrame:
        rows = []
        for r in self.read_runs():
            row = {k: r[k] for k in ("experiment", "protocol", "method", "seed", "status",
                                     "diverged_at", "config_hash", "wall_s")}
            row.update(r.get("coords", {}))
            vals = np.array(r["values"], dtype=float)
            row["final_samples"] = r["samples"][-1]
            row["final_value"] = vals[-1]
            rows.append(row)
        return pd.DataFrame(rows)

    def write_tables(self) -> pd.DataFrame:
        curves = self.curves()
        atomic_write_text(self.root / "curves.csv", curves.to_csv(index=False))
        atomic_write_text(self.root / "runs.csv", self.runs_table().to_csv(index=False))
        return curves


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")
