"""The protocol-effect table: flip one quirk of the authors' code alone, measure the change.

For every protocol field whose ``faithful`` (the code) and ``corrected`` values differ
(and every hyperparameter the preset sets per protocol, such as MNIST's REINFORCE batch
of Q7, named ``method.key``), the experiment is rerun under ``faithful`` with that one
field set to its ``corrected`` value, on the same seeds and budget, and the headline
metric is compared with the all-``faithful`` run:

- linear regression: the geometric mean over seeds of ARS V2-t's final test loss over
  REINFORCE's (how far REINFORCE is ahead; a ratio, so the half/full loss factor of
  Q11 cancels), effect = its ratio flipped / faithful;
- MNIST: REINFORCE's mean final accuracy minus ARS V2-t's, effect = the difference;
- LQG: the geometric mean over seeds of ARS V1-t's samples to 5% over REINFORCE's at
  one horizon (runs that do not get there count at the budget), effect = the ratio.

Each effect has a 95% paired bootstrap interval over the seeds (the flipped and the
faithful runs use the same seeds).  A field that no headline method reads is listed
as such, not run; a field that only one of them reads reruns that one alone (the
other's faithful run stands for it, bit for bit).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from .config import load_preset
from .experiments import EXPERIMENTS
from .experiments.linreg import _nearest_preset_dim
from .stats import bootstrap_ci, diff_ci

# which protocol fields the headline methods read (the others touch other methods only)
UNUSED = {"linreg": {"natural_step": "natural REINFORCE", "natural_fisher": "natural REINFORCE"},
          "lqr": {"exact_replay": "ExAct", "exact_noise": "ExAct"},
          "mnist": {}}
# fields only one headline method reads: the other method's flipped run is the faithful
# run bit for bit (it never looks at the field), so it is reused, not rerun
READ_ONLY_BY = {"linreg": {"reinforce_score": "reinforce"},
                "mnist": {"ars_dropout": "ars_v2t", "ars_ties": "ars_v2t"},
                "lqr": {"reinforce_score": "reinforce", "reinforce_average": "reinforce"}}
HEADLINE_METHODS = {"linreg": ("reinforce", "ars_v2t"), "mnist": ("reinforce", "ars_v2t"),
                    "lqr": ("ars_v1t", "reinforce")}


def flipped_methods(experiment: str, field: str | None) -> list[str]:
    """The headline methods rerun when ``field`` is flipped (None: the baseline, all)."""
    only = READ_ONLY_BY[experiment].get(field) or (reader(field) if field else None)
    return [only] if only else list(HEADLINE_METHODS[experiment])


def quirks(experiment: str, dim: int | None = None) -> list[tuple[str, object, object]]:
    """(field, faithful value, corrected value) for every field the two protocols differ in.

    Besides the ``[protocol.*]`` fields, a hyperparameter the preset sets per protocol
    (``[protocol_overrides.*]``, e.g. MNIST's REINFORCE batch, Q7) is a quirk named
    ``method.key``; linear regression's are per dimension, so they need ``dim``."""
    pre = load_preset(experiment)
    f, c = pre["protocol"]["faithful"], pre["protocol"]["corrected"]
    out = [(k, f[k], c[k]) for k in f if k in c and f[k] != c[k]]
    return out + _override_quirks(pre, experiment, dim)


def _override_quirks(pre: dict, experiment: str, dim: int | None) -> list:
    tables = pre.get("protocol_overrides", {})
    if EXPERIMENTS[experiment].per_dim_presets:  # [protocol_overrides.P.dD.method]
        if dim is None:
            return []

        d = f"d{_nearest_preset_dim(pre, dim)}"
        base = pre.get(d, {})
        tables = {p: t.get(d, {}) for p, t in tables.items()}
    else:
        base = pre.get("methods", {})
    out = []
    for method in sorted({m for t in tables.values() for m in t}):
        keys = sorted({k for t in tables.values() for k in t.get(method, {})})
        for key in keys:
            vals = [tables.get(p, {}).get(method, {}).get(key, base.get(method, {}).get(key))
                    for p in ("faithful", "corrected")]
            if vals[0] != vals[1]:
                out.append((f"{method}.{key}", vals[0], vals[1]))
    return out


def setting(field: str, value) -> str:
    """The ``--set`` item that gives ``field`` its ``value``."""
    return f"{field}={value}" if "." in field else f"protocol.{field}={value}"


def reader(field: str) -> str | None:
    """The one method a hyperparameter quirk belongs to (None for a protocol field)."""
    return field.split(".", 1)[0] if "." in field else None


def unused(experiment: str, fields) -> dict[str, str]:
    """{field: who reads it} for the ``quirks`` that no headline method reads: the
    protocol fields of UNUSED and the hyperparameters of methods outside the headline."""
    out = {f: who for f, who in UNUSED[experiment].items()}
    for f, _, _ in fields:
        m = reader(f)
        if m is not None and m not in HEADLINE_METHODS[experiment]:
            out[f] = m
    return out


def _log_ratio(num: dict, den: dict) -> np.ndarray:
    seeds = sorted(set(num) & set(den))
    return np.array([math.log(num[s] / den[s]) if num[s] > 0 and den[s] > 0 else math.nan
                     for s in seeds])


def headline(experiment: str, values: dict[str, dict[int, float]]) -> np.ndarray:
    """Per-seed headline terms from {method: {seed: final value}} (log ratio, or
    accuracy difference for MNIST)."""
    e = EXPERIMENTS[experiment]
    param, act = e.headline
    if not e.higher_is_better:
        return _log_ratio(values[param], values[act])
    seeds = sorted(set(values[act]) & set(values[param]))
    return np.array([values[act][s] - values[param][s] for s in seeds])


def effect_row(experiment: str, field: str, faithful, corrected, base: np.ndarray,
               flipped: np.ndarray) -> dict:
    ratio = not EXPERIMENTS[experiment].higher_is_better
    ok = np.isfinite(base) & np.isfinite(flipped)
    b, f = base[ok], flipped[ok]
    hb = bootstrap_ci(b)
    hf = bootstrap_ci(f)
    d = diff_ci(b, f, paired=True)
    tr: Callable[[float], float] = (lambda v: math.exp(v)) if ratio else (lambda v: v)
    # a change smaller than 1% (0.005 in accuracy) is reported as negligible even when the
    # interval excludes none: a ratio whose factors cancel (Q11's 1/2) moves by rounding
    small = 0.01 if ratio else 0.005
    if d[1] > 0 or d[2] < 0:
        matters = "yes" if abs(d[0]) >= small else "negligible (< 1%)" if ratio else \
            "negligible (< 0.005)"
    else:
        matters = "no (interval includes no change)"
    return {"experiment": experiment, "field": field, "faithful": faithful,
            "corrected": corrected, "seeds": int(ok.sum()),
            "headline_faithful": tr(hb[0]), "headline_flipped": tr(hf[0]),
            "effect": tr(d[0]), "effect_lo": tr(d[1]), "effect_hi": tr(d[2]),
            "effect_kind": "ratio" if ratio else "difference", "matters": matters}


HEADLINE_TEXT = {
    "linreg": "ARS V2-t / REINFORCE final test loss (geometric mean over seeds)",
    "mnist": "REINFORCE - ARS V2-t final accuracy",
    "lqr": "ARS V1-t / REINFORCE samples to 5% of J* (geometric mean over seeds)",
}


def effect_text(r) -> str:
    """A row's effect as the report writes it: "x 1.21 [0.846, 1.7]" (a ratio) or
    "+ 0.184 [0.0034, 0.364]" (a difference), its 95% interval in brackets."""
    e = f"{r.effect:.3g} [{r.effect_lo:.3g}, {r.effect_hi:.3g}]"
    return ("x " if r.effect_kind == "ratio" else "+ ") + e


def markdown(df: pd.DataFrame, unused: list[tuple[str, str, str]]) -> str:
    lines = ["| experiment | field | faithful -> corrected | headline, faithful | headline, "
             "this field flipped | effect (95% interval) | matters |",
             "|---|---|---|---|---|---|---|"]
    for r in df.itertuples():
        e = effect_text(r)
        lines.append(f"| {r.experiment} | `{r.field}` | {r.faithful} -> {r.corrected} | "
                     f"{r.headline_faithful:.3g} | {r.headline_flipped:.3g} | {e} | "
                     f"{r.matters} |")
    for exp, field, who in unused:
        lines.append(f"| {exp} | `{field}` | | | | not read by the headline methods (only "
                     f"{who}) | – |")
    lines += ["", "Headline metrics: " + "; ".join(f"{k}: {v}" for k, v in HEADLINE_TEXT.items()
                                                    if k in set(df.experiment)) + "."]
    return "\n".join(lines)
