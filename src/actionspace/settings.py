"""Presets and code identity: what a run's settings come from and which code made it.

This module sits above the method registry (``methods.py``) and below every experiment:
it reads a run preset whole and checks it against the experiment's spec (its tables and
keys, each method's hyperparameter class), resolves an episodic experiment's methods and
protocol with ``--set`` overrides, refuses evaluation seeds that tuned a preset, and
stamps every run with the code that made it (the package's fingerprint, a method file's
digest).
"""

from __future__ import annotations

import platform
import sys
from typing import Any

import jax
import numpy as np
import pandas as pd

from . import __version__
from .config import ConfigError, code_fingerprint, load_preset, replace_fields, require_protocol
from .methods import _OWN_HINT, method_code, methods_in, resolve_settings


def horizon_values(p: dict, horizon: int, hps: dict, where: str) -> dict:
    """``hps`` with a tuned preset's ``[horizons.H.METHOD]`` values for this horizon."""
    table = p.get("horizons", {}).get(str(horizon), {})
    out = dict(hps)
    for m, values in table.items():
        if m in out:
            out[m] = replace_fields(out[m], values, f"{where} [horizons.{horizon}.{m}]")
    return out


def run_protocol(flag: str | None, preset: str) -> str:
    """The protocol a run uses: ``--protocol`` if given, else the one a preset written by
    ``actionspace tune`` (or ``compare``) was tuned under (its ``[tuning] protocol``), so
    ``run --preset tuned.toml`` reruns what was tuned; else ``faithful``."""
    if flag:
        return flag
    try:
        tuned = load_preset(preset).get("tuning", {}).get("protocol")
    except ConfigError:  # the run's own preset loader names what is wrong, before any work
        return "faithful"
    return tuned if tuned in ("faithful", "corrected") else "faithful"


def check_tuning_seeds(seeds, tuning: dict | None) -> None:
    """A tuned preset records its tuning seeds: evaluating on them is refused (Q30)."""
    used = set((tuning or {}).get("seeds", []))
    both = sorted(set(seeds) & used)
    if both:
        raise ConfigError("seeds", list(seeds),
                          f"seeds {', '.join(map(str, both))} tuned this preset (its "
                          "[tuning] seeds); evaluation seeds must be disjoint from tuning "
                          "seeds (PROTOCOL Q30)")


def versions() -> dict[str, str]:
    import matplotlib
    import optax


    return {"actionspace": __version__, "actionspace_code": code_fingerprint(),
            "python": sys.version.split()[0], "jax": jax.__version__,
            "optax": optax.__version__, "numpy": np.__version__, "pandas": pd.__version__,
            "matplotlib": matplotlib.__version__, "machine": platform.machine(),
            "processor": platform.processor() or platform.machine()}


def resolve_episodic(preset: str, spec, protocol_cls: type, protocol: str,
                     methods, registry: dict, sets, run_keys: tuple[str, ...]):
    """An episodic experiment's preset, methods and protocol, with ``--set`` overrides.

    ``methods``: a list or comma string (None: the preset's [experiment] methods);
    each method's hyperparameters are its preset table ([methods.ars] for every ARS
    variant), then a table of its own name (a tuned preset), then ``--set``.
    Returns (the preset, hyperparameters by method, protocol, the ``run.*`` overrides)."""

    if protocol not in ("faithful", "corrected"):
        raise ConfigError("protocol", protocol, "allowed: faithful, corrected")
    p = load_run_preset(preset, spec, protocol_cls)
    proto = replace_fields(protocol_cls(), require_protocol(p, protocol, preset), "protocol")

    if methods is None:
        methods = list(p.get("experiment", {}).get("methods", ["ars_v1t", "reinforce", "exact"]))
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    if not methods:
        raise ConfigError("methods", "", "name at least one method; allowed: "
                          + ", ".join(registry))
    if len(set(methods)) != len(methods):
        raise ConfigError("methods", ",".join(methods), "each method at most once")
    for m in methods:
        if m not in registry:
            raise ConfigError("methods", m, f"unknown method for {spec.name}; allowed: "
                              + ", ".join(registry) + _OWN_HINT)
    hps, proto, run = resolve_settings(methods, registry, p.get("methods", {}), proto, sets,
                                       run_keys)
    return p, hps, proto, run


def code_identity(method: str | None = None) -> dict[str, str]:
    """What every run's config carries about the code that made it: the package version
    and :func:`code_fingerprint`, and for a ``method`` of yours (registered from a file
    of yours) that file's digest."""

    out = {"actionspace_version": __version__, "code": code_fingerprint()}
    if method is not None:

        out.update(method_code(method))
    return out


_FIGURE_KEYS = {"methods", "xscale", "grid"}


_TUNING_KEYS = {"seeds", "grid", "criterion", "threshold", "protocol", "tuning_samples",
                "command", "methods", "dim", "horizon"}


def _method_classes(spec) -> dict[str, type]:
    """Preset table name -> hyperparameter class: every method and every shared table."""
    if spec.kind == "episodic":
        # the compiled threshold loop runs the methods that need no visited states
        specs = methods_in("episodic", compiled=spec.stop == "threshold")
    else:
        specs = methods_in("bandit")
    out = {name: s.params_cls for name, s in specs.items()}
    out.update({s.preset_key: s.params_cls for s in specs.values()})
    return out


def load_run_preset(name: str, spec, protocol_cls: type,
                    protocols: bool = True) -> dict[str, Any]:
    """A run preset (shipped or a file) of the experiment ``spec``
    (:class:`~actionspace.experiments.base.Experiment`), checked whole before any work:
    unknown tables or keys and mistyped values are refused like unknown ``--set`` keys,
    not ignored.  ``protocols``: the preset has [protocol.faithful] / [protocol.corrected]
    tables (the built-in problems); else at most a [protocol.default] one (a problem of
    yours), and no [methods] table is needed."""
    p = load_preset(name)
    _PresetCheck(p, name, spec, protocol_cls, protocols).run()
    return p


class _PresetCheck:
    """The checks of :func:`load_run_preset`, table by table."""

    def __init__(self, p: dict, name: str, spec, protocol_cls: type, protocols: bool):
        self.p, self.spec, self.protocol_cls, self.protocols = p, spec, protocol_cls, protocols
        self.where = "preset" if not name.endswith(".toml") else f"preset {name}"
        self.dims = [k for k in p if k.startswith("d") and k[1:].isdigit()]

    def bad(self, table: str, value: Any, allowed: str):
        raise ConfigError(f"{self.where} [{table}]", value, allowed)

    def table_of(self, value: Any, table: str) -> dict:
        if not isinstance(value, dict):
            self.bad(table, value, "must be a table")
        return value

    def methods_table(self, tables: Any, prefix: str) -> None:
        classes = _method_classes(self.spec)
        for m, values in self.table_of(tables, prefix).items():
            if m not in classes:
                self.bad(f"{prefix}.{m}", m, "unknown method table; allowed: "
                         + ", ".join(sorted(classes)))
            replace_fields(classes[m](), self.table_of(values, f"{prefix}.{m}"),
                           f"{self.where} [{prefix}.{m}]")

    def keys(self, table: str, values: Any, allowed: set[str]) -> None:
        for k in self.table_of(values, table):
            if k not in allowed:
                self.bad(table, k, "unknown key; allowed: " + ", ".join(sorted(allowed)))

    def run(self) -> None:
        p, spec, per_dim = self.p, self.spec, self.spec.per_dim_presets
        allowed = {"experiment", "protocol", "protocol_overrides", "tuning", "figure"}
        allowed |= set(self.dims) if per_dim else {"methods"}
        if spec.per_horizon_presets:  # `tune gym` writes the values chosen at each horizon
            allowed.add("horizons")
        for k in p:
            if k not in allowed:
                self.bad(k, k, "unknown table; allowed: " + ", ".join(
                    sorted(allowed - set(self.dims)) + (["dN (e.g. d100)"] if per_dim
                                                        else [])))
        self.protocol_tables()
        self.keys("experiment", p.get("experiment", {}), set(spec.preset_keys))
        self.experiment_values(p.get("experiment", {}))
        self.keys("tuning", p.get("tuning", {}), _TUNING_KEYS)
        if per_dim:
            self.per_dim_tables()
        else:
            self.flat_tables()
        self.overrides()

    def protocol_tables(self) -> None:
        p = self.p
        names = ("faithful", "corrected") if self.protocols else ("default",)
        if "protocol" not in p and self.protocols:
            self.bad("protocol", None, "the preset has no [protocol.faithful] / "
                                       "[protocol.corrected] tables")
        for pname, values in self.table_of(p.get("protocol", {}), "protocol").items():
            if pname not in names:
                self.bad(f"protocol.{pname}", pname, "unknown protocol; allowed: "
                         + ", ".join(names))
            replace_fields(self.protocol_cls(), self.table_of(values, f"protocol.{pname}"),
                           f"{self.where} [protocol.{pname}]")

    def experiment_values(self, exp: dict) -> None:
        """The [experiment] values' types and ranges, checked whether or not a flag of the
        command overrides them (a preset is read whole)."""
        def count(v) -> bool:
            return isinstance(v, int) and not isinstance(v, bool) and v >= 1

        for k, v in exp.items():
            if k in ("budget", "grid_points", "horizon", "dim", "action_dim") and not count(v):
                self.bad("experiment", {k: v}, f"{k} must be a positive integer")
            if k == "grid" and v not in ("log", "linear"):
                self.bad("experiment", {k: v}, "grid must be log or linear")
            if k == "seeds" and not (count(v) or (
                    isinstance(v, list) and v and all(count(s) or s == 0 for s in v))):
                self.bad("experiment", {k: v}, "seeds must be a count (a positive integer) "
                                               "or a list of seeds (integers >= 0)")
            if k == "horizons" and not (isinstance(v, list) and v and all(map(count, v))):
                self.bad("experiment", {k: v}, "horizons must be a list of positive integers")

    def per_dim_tables(self) -> None:
        p, dims = self.p, self.dims
        if not dims:
            self.bad("d100", None, "the preset has no [dN.METHOD] tables (e.g. [d100.sgd])")
        for d in dims:
            if int(d[1:]) < 1:
                self.bad(d, d, "a table for the dimension N of [dN.METHOD] needs N >= 1")
            self.methods_table(p[d], d)
        for d, values in self.table_of(p.get("figure", {}), "figure").items():
            if d not in dims:
                self.bad(f"figure.{d}", d, "a figure for a d with no [dN] tables; have: "
                         + ", ".join(dims))
            self.keys(f"figure.{d}", values, _FIGURE_KEYS)

    def flat_tables(self) -> None:
        p = self.p
        if "methods" not in p and self.protocols:
            self.bad("methods", None, "the preset has no [methods.METHOD] tables")
        self.methods_table(p.get("methods", {}), "methods")
        self.keys("figure", p.get("figure", {}), _FIGURE_KEYS)
        for h, tables in self.table_of(p.get("horizons", {}), "horizons").items():
            if not str(h).isdigit() or int(h) < 1:
                self.bad(f"horizons.{h}", h, "a table per horizon: [horizons.H.METHOD], "
                                             "H >= 1")
            self.methods_table(tables, f"horizons.{h}")

    def overrides(self) -> None:
        p, dims = self.p, self.dims
        for pname, tables in self.table_of(p.get("protocol_overrides", {}),
                                           "protocol_overrides").items():
            if pname not in ("faithful", "corrected"):
                self.bad(f"protocol_overrides.{pname}", pname,
                         "unknown protocol; allowed: faithful, corrected")
            if not self.spec.per_dim_presets:
                self.methods_table(tables, f"protocol_overrides.{pname}")
                continue
            for d, t in self.table_of(tables, f"protocol_overrides.{pname}").items():
                if d not in dims:
                    self.bad(f"protocol_overrides.{pname}.{d}", d, "no [dN] tables for this "
                             "d; have: " + ", ".join(dims))
                self.methods_table(t, f"protocol_overrides.{pname}.{d}")
