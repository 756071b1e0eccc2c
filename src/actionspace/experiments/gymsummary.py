"""``run gym``'s summary table: one row per stored run, with the settings that differ
between runs of one method at one horizon, and the policy class and its d."""

from __future__ import annotations

import math

import pandas as pd

from ..config import config_hash
from ..stoprules import EXPLODE, exploded
from ..store import Store, varying_settings

EXPERIMENT = "gym"  # the experiment's name in the registry and in stored runs


def summary_table(store: Store, cfg=None,
                  policies: bool = False) -> pd.DataFrame:
    """One row per stored run (of ``cfg``, a ``GymConfig``, only, if given), with a column
    for each setting that differs between runs of one method at one horizon
    (``hp.step_size``, ...): runs that differ in a setting are never told apart by their
    config hash alone.  The columns ``policy`` and ``d`` (its parameter count) are there
    when a run's policy is not linear, or ``policies``."""
    rows, settings = [], []
    runs = [r for r in store.read_runs() if r.get("experiment") == EXPERIMENT and (
        cfg is None or (r["experiment_id"] == cfg.experiment_id
                        and r["protocol"] == cfg.protocol_name
                        and r["method"] in cfg.methods and r["seed"] in cfg.seeds
                        and r["config_hash"] == config_hash(cfg.method_config(r["method"]))))]
    varying = varying_settings(runs)
    for r in runs:
        c = r["config"]
        vals = [v for v in r["values"] if v is not None]
        status = r["status"]
        if status != "diverged" and r["metric"] == "return" and len(vals) > 1 and any(
                exploded(v, vals[0], c.get("explode", EXPLODE)) for v in vals[1:]):
            status, vals = "diverged", vals[:1]  # stored before the rule: judged by it
        rows.append({"env": c["env"], "horizon": c["horizon"], "protocol": r["protocol"],
                     "method": r["method"], "seed": r["seed"], "status": status,
                     "metric": r["metric"],
                     "final": vals[-1] if vals and status != "diverged" else math.nan,
                     "samples_used": r["samples_used"], "updates": r["updates"],
                     "samples_to_threshold": r["samples_to_threshold"],
                     "episodes": r.get("episodes", math.nan),
                     "episodes_to_threshold": r.get("episodes_to_threshold"),
                     "wall_s": r["wall_s"], "config_hash": r["config_hash"],
                     "policy": c.get("policy", "linear"), "d": _policy_dim(r),
                     **varying.get(id(r), {})})
        settings += [k for k in varying.get(id(r), {}) if k not in settings]
    policies = policies or any(r["policy"] != "linear" for r in rows)
    cols = ["env", "horizon", *(["policy", "d"] if policies else []), "protocol", "method",
            *settings, "seed", "status", "metric",
            "final", "samples_used", "updates", "samples_to_threshold", "episodes",
            "episodes_to_threshold", "wall_s", "config_hash"]
    return pd.DataFrame(rows, columns=cols).sort_values(["env", "protocol", "method", "seed"],
                                                        ignore_index=True)


def _policy_dim(rec: dict) -> int:
    """d of a run (recorded since policy classes; before, the linear gain's size)."""
    if rec.get("policy_dim") is not None:
        return int(rec["policy_dim"])
    gain = (rec.get("policy") or {}).get("gain") or [[]]
    return len(gain) * len(gain[0])


