"""Running the report's parts beside the bandits' sweep: LQG, the appendix's theory, the
protocol effects (each quirk flipped alone), the tuning grids first (``--tune``), and the
provenance of the whole run."""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import shutil
import sys
from pathlib import Path

import pandas as pd

from .. import effects
from ..config import config_hash, evaluation_seeds, lqr_seeds
from ..experiments import EXPERIMENTS
from ..experiments.bandit import run_configs
from ..experiments.dims import run_dims
from ..experiments.linreg import linreg_config
from ..experiments.lqr import aggregate, lqr_config, run_lqr, summary_table
from ..experiments.mnist import mnist_config
from ..experiments.norms import NormsConfig, run_norms
from ..experiments.regret import RegretConfig, run_regret
from ..plots import LABELS, plot_lqr_costs, plot_lqr_samples
from ..settings import versions
from ..store import Store, atomic_write_text
from ..sweep import default_workers
from ..tune import tune
from .claims import _complete, _finals, _lqr_finals
from .render import _toml


def _sweep_bandits(lin_cfgs, lin_dir, mn_cfgs, mn_dir, progress, log, ex) -> None:
    """Linear regression and MNIST as one sweep (one pool for all their jobs)."""

    run_configs([(c, lin_dir) for c in lin_cfgs] + [(c, mn_dir) for c in mn_cfgs], progress,
                log, **ex)


def _tune_first(out: Path, log, ex) -> dict:
    """Table I at d = 100 and Table V at H = 50 on the tuning seeds; their presets."""

    parts = []
    for exp, kw in (("linreg", {"dim": 100}), ("lqr", {"horizon": 50})):
        if log:
            log(f"== tune {exp} (the paper's grid, tuning seeds)")
        d = out / "tune" / exp
        tune(exp, d, progress=False, log=log, command=f"reproduce --tune: {exp}", **kw, **ex)
        summary = json.loads((d / "tuning.json").read_text())
        chosen = "; ".join(f"{m} {'/'.join(f'{v:g}' for v in e['chosen'].values())}"
                           for m, e in summary["methods"].items())
        parts.append(f"{exp}: {summary['tuning_samples']:,} samples, chose {chosen} "
                     f"(tune/{exp}/tuning.md)")
    return {"linreg": str(out / "tune" / "linreg" / "tuned.toml"),
            "lqr": str(out / "tune" / "lqr" / "tuned.toml"),
            "tuning": "rerun first (--tune): " + "; ".join(parts)}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def runs_wall(out: Path) -> float:
    """The wall time recorded by every run stored under ``out`` (each seed's share of its
    batch, compiles inside a run included; the theory experiments and the figures not):
    what the report's runs cost, however many passes of a resumed ``reproduce`` made them."""
    total = 0.0
    for p in Path(out).rglob("seed*.json"):
        if "runs" not in p.parts:
            continue
        try:
            total += float(json.loads(p.read_text()).get("wall_s") or 0.0)
        except (OSError, ValueError):
            continue
    return total


def reproduce_command(quick: bool, protocol: str, out, tune_first: bool = False,
                      executor: str = "inline", mnist_data=None, only=None) -> str:
    """The ``actionspace reproduce`` command line that reruns a report, ready to copy."""
    return " ".join(["actionspace", "reproduce", "--quick" if quick else "--paper",
                     "--protocol", protocol, "--out", shlex.quote(str(out))]
                    + (["--only", ",".join(only)] if only else [])
                    + (["--tune"] if tune_first else [])
                    + (["--executor", executor] if executor != "inline" else [])
                    + (["--mnist-dir", shlex.quote(str(mnist_data))] if mnist_data else []))


def provenance(command, wall, started, executor, quick, protocols, sizes, mnist, lqr,
               theory, tuning: str | None = None) -> dict:
    """What a reader needs to rerun this report: command, versions, machine, seeds."""
    import os
    import platform


    v = versions()
    for mod in ("scipy", "gymnasium", "ray"):
        try:
            v[mod] = __import__(mod).__version__
        except ImportError:
            v[mod] = "not installed"
    seeds = {f"linreg d = {d}": list(evaluation_seeds(n)) for d, (n, _) in sizes.items()}
    if mnist[0] > 0:
        seeds["mnist"] = list(evaluation_seeds(mnist[0]))
    if lqr[0] > 0:
        seeds["lqr"] = list(lqr_seeds(lqr[0]))
    return {"command": command or " ".join(shlex.quote(a) for a in sys.argv),
            "mode": "quick" if quick else "paper", "protocols": protocols,
            "started": started, "wall_s": wall, "executor": executor,
            "cpu": _cpu(), "cores": default_workers(), "platform": platform.platform(),
            "jax_backend": __import__("jax").default_backend(), "versions": v,
            "seeds": seeds, "sizes": {"linreg": {str(d): list(x) for d, x in sizes.items()},
                                      "mnist": list(mnist), "lqr": [lqr[0], list(lqr[1])],
                                      "theory": theory},
            "tuning": tuning or "none run: the presets hold the paper's tuned settings "
                                "(Tables II-V); `--tune` or `actionspace tune` reruns the "
                                "grids",
            "cwd": os.getcwd()}


def _run_lqr_section(out: Path, protocols, lqr, dim, budget, log, ex=None, preset="lqr",
                     methods=None):

    seeds, horizons = lqr
    store_dir = out / "lqr"
    results = {}
    for proto in protocols:
        cfg = lqr_config(list(horizons), dim, methods=list(methods) if methods else None,
                         seeds=seeds, budget=budget, protocol=proto, preset=preset)
        if log:
            log(f"== lqr d = {cfg.dim}, {proto}: {seeds} seeds, H = "
                f"{', '.join(map(str, cfg.horizons))}, budget {cfg.budget:,}")
        summary = run_lqr(cfg, store_dir, log=log, **(ex or {}))
        agg = aggregate(summary)
        systems = pd.read_csv(store_dir / "systems.csv")
        curves = Store(store_dir).curves()
        curves = curves[(curves.protocol == proto) & (curves.horizon == cfg.curve_horizon)]
        fig = plot_lqr_samples(agg, out / f"lqr-{proto}.png", budget=cfg.budget,
                               title=f"LQG d = {cfg.dim}: samples to 5% of J* ({proto}, mean "
                                     f"$\\pm$ SE, {seeds} seeds;\nhollow = some runs censored "
                                     "at the budget: a lower bound)")
        cost_fig = plot_lqr_costs(curves, out / f"lqr-cost-H{cfg.curve_horizon}-{proto}.png",
                                  threshold=cfg.protocol.threshold,
                                  title=f"LQG d = {cfg.dim}, H = {cfg.curve_horizon}: cost gap "
                                        f"before every update ({proto})")
        results[proto] = (cfg, summary, agg, systems, fig, cost_fig)
    return results, store_dir


def _run_theory(out: Path, sizes: dict, log) -> tuple[str, dict]:
    """The appendix's experiments at ``sizes``: their report section and summary tables."""
    tables: dict[str, pd.DataFrame] = {}
    lines = ["", "## The appendix's theory, measured", "",
             "None of this is in the authors' code (PROTOCOL 3): the online learners of the "
             "appendix with the theorems' step sizes, the estimator norms of appendix B, and "
             "the dimension sweep.", ""]
    for part, run in (("regret", _theory_regret), ("norms", _theory_norms),
                      ("dims", _theory_dims)):
        if part in sizes:
            tables[part], more = run(out, sizes[part], log)
            lines += more
    return "\n".join(lines), tables


def _theory_regret(out: Path, size: dict, log) -> tuple[pd.DataFrame, list[str]]:
    lines = []
    kw = dict(size)
    kw["seeds"] = evaluation_seeds(kw["seeds"])
    cfg = dataclasses.replace(RegretConfig(), **kw)
    if log:
        log(f"== regret: d = {', '.join(map(str, cfg.dims))}, T up to "
            f"{max(cfg.rounds):,}, {len(cfg.seeds)} seeds")
    summ = run_regret(cfg, out / "regret", log=log)
    for f in ("regret-vs-T.png", "regret-vs-d.png", "rounds-vs-d.png"):
        shutil.copy(out / "regret" / f, out / f)
    p = cfg.stream.constants()
    lines += ["### Online regret: OGD, BGD (parameter space), random search in action space",
              "", "Stream: " + ", ".join(f"{k} = {v:g}" for k, v in p.items())
              + f"; {len(cfg.seeds)} seeds; T = " + ", ".join(f"{t:,}" for t in cfg.rounds)
              + ".  Each T is its own run with the theorem's step size and perturbation "
              "for that T; the comparator is the exact best w in the ball.", "",
              "![regret vs T](regret-vs-T.png)", "",
              "![regret vs d](regret-vs-d.png) ![rounds vs d](rounds-vs-d.png)", "",
              "Measured exponents (played points; 95% bootstrap interval over seeds) "
              "beside the theorem's, which are upper bounds on the rate:", "",
              "| fit | method | d | measured | 95% interval | theory | verdict |",
              "|---|---|---|---|---|---|---|"]
    for r in summ[summ.metric == "regret_played"].itertuples():
        where = r.at if r.dim == "" else f"d = {r.dim}"
        lines.append(f"| {r.fit} | {r.method} | {where} | {r.measured:.3f} | "
                     f"[{r.lo:.3f}, {r.hi:.3f}] | {r.theory:g} | {r.verdict} |")
    lines += ["", "Where BGD's exponent in T exceeds 3/4 the learner is still in its "
              "first phase: the theorem's step size is so small that over these T it "
              "barely leaves w = 0, so its regret grows almost linearly; the bound itself "
              "(its constant included, `regret/curves.csv` column `bound`) is not "
              "violated.  Tables: `regret/summary.csv`, `regret/curves.csv`, "
              "`regret/constants.json`.", ""]
    return summ, lines


def _theory_norms(out: Path, size: dict, log) -> tuple[pd.DataFrame, list[str]]:
    lines = []
    cfg = dataclasses.replace(NormsConfig(), **size)
    if log:
        log(f"== estimator-norms: d, H in {cfg.dims}")
    summ = run_norms(cfg, out / "estimator-norms", log=log)
    shutil.copy(out / "estimator-norms" / "estimator-norms.png", out / "estimator-norms.png")
    lines += ["### Estimator norms: parameter space against action space (appendix B)", "",
              "![estimator norms](estimator-norms.png)", "",
              "Horizon H* where the two mean squared errors are equal, per d (the appendix "
              "predicts H* m = d):", "", "| rho | d | H* | H* m / d |", "|---|---|---|---|"]
    for r in summ[summ.dim != "all"].itertuples():
        lines.append(f"| {r.rho:g} | {r.dim} | {r.crossover_horizon:.3g} | "
                     f"{r.crossover_times_m_over_d:.3g} |")
    for r in summ[summ.dim == "all"].itertuples():
        lines.append(f"| {r.rho:g} | slope of log H* on log d | "
                     f"{r.slope_log_Hstar_vs_log_d:.3f} | theory 1 |")
    lines += ["", "rho = 1: norm-preserving dynamics; rho > 1: the unstable case, where the "
              "states' norm grows with H and the action-space estimator loses earlier.  "
              "Tables: `estimator-norms/norms.csv`, `estimator-norms/summary.csv`.", ""]
    return summ, lines


def _theory_dims(out: Path, size: dict, log) -> tuple[pd.DataFrame, list[str]]:
    lines = []
    kw = size
    if log:
        log(f"== linreg-dims: d = {kw['dims']}")
    summ = run_dims(out / "linreg-dims", kw["dims"], seeds=kw["seeds"], budget=kw["budget"],
                    log=log)
    shutil.copy(out / "linreg-dims" / "linreg-dims.png", out / "linreg-dims.png")
    lines += ["### Samples against d on linear regression (the paper's thesis)", "",
              "![linreg dims](linreg-dims.png)", "",
              f"Samples to 10% of the initial expected loss (`corrected`; budget "
              f"{kw['budget']:,}; hyperparameters of the nearest preset d), slope of log "
              "median samples on log d (over the d where most seeds reached it; past a "
              "censored d the growth is at least the last column):", "",
              "| method | slope | 95% interval | fitted d | runs by status | slope to the "
              "first censored d, at least |", "|---|---|---|---|---|---|"]
    for r in summ.itertuples():
        lb = r.slope_lower_bound_past_censoring
        lines.append(f"| {LABELS.get(r.method, r.method)} | {r.slope_vs_d:.3f} | "
                     f"[{r.lo:.3f}, {r.hi:.3f}] | {r.dims_fitted} | {r.statuses} | "
                     + ("–" if not math.isfinite(lb) else f"{lb:.2f}") + " |")
    lines += ["", "Tables: `linreg-dims/summary.csv`, `linreg-dims/samples_to_fraction.csv`.",
              ""]
    return summ, lines


def run_effects(out: Path, spec: dict, log=None, only: dict | None = None,
                mnist_dir=None, **ex) -> tuple[pd.DataFrame, list]:
    """Flip each quirk alone (``effects`` module); ``spec`` maps experiment -> sizes:
    linreg (dim, seeds, budget), lqr (horizon, seeds, dim, budget), mnist (seeds, budget,
    points); ``only`` (experiment -> fields) restricts the fields flipped; ``mnist_dir``
    the MNIST data (None: the built-in subset)."""

    rows, unused = [], []
    for exp in [e for e in EXPERIMENTS if e in spec]:  # the registry's order
        e = EXPERIMENTS[exp]
        fields = effects.quirks(exp, spec[exp][0] if e.per_dim_presets else None)
        skip = effects.unused(exp, fields)
        unused += [(exp, f, skip[f]) for f, _, _ in fields if f in skip]
        todo = [(f, a, b) for f, a, b in fields if f not in skip
                and (only is None or f in only.get(exp, ()))]
        store = out / "effects" / exp
        if log:
            log(f"== protocol effects, {exp}: {len(todo)} fields flipped alone")

        sets_of = {None: []} | {f: [effects.setting(f, _toml(b))] for f, _, b in todo}
        if e.kind == "bandit":
            cfgs = {}
            for f, sets in sets_of.items():
                methods = effects.flipped_methods(exp, f)
                if e.per_dim_presets:
                    dim, seeds, budget = spec[exp]
                    cfgs[f] = linreg_config(dim, methods, seeds, budget, "faithful", sets)
                else:
                    seeds, budget, points = spec[exp]
                    cfgs[f] = mnist_config(methods, seeds, budget, "faithful", sets,
                                           grid_points=points, mnist_dir=mnist_dir)
            def finals(df, c):
                return {m: _finals(df, m, config_hash(c.method_config(m))) for m in c.methods}

            vals = {}
            if (out / exp).is_dir():  # the all-faithful baseline may be in the main store
                vals[None] = _complete(finals(Store(out / exp).curves(), cfgs[None]),
                                       cfgs[None].seeds)
                if vals[None] is None:
                    del vals[None]
            run_configs([(c, store) for f, c in cfgs.items() if f not in vals], None, log,
                        **ex)  # one sweep
            df = Store(store).curves()
            vals.update({f: finals(df, c) for f, c in cfgs.items() if f not in vals})
        else:
            h, seeds, dim, budget = spec[exp]
            vals = {}
            for f, sets in sets_of.items():
                cfg = lqr_config([h], dim, None, effects.flipped_methods(exp, f), seeds,
                                 budget, "faithful", sets)

                def finals(summ, cfg=cfg, h=h):
                    return {m: _lqr_finals(summ, m, config_hash(cfg.method_config(m, h)))
                            for m in cfg.methods}

                if f is None and (out / "lqr").is_dir():  # the baseline: maybe in the main store
                    vals[f] = _complete(finals(summary_table(Store(out / "lqr"))), cfg.seeds)
                if vals.get(f) is None:
                    run_lqr(cfg, store, log=log, executor="inline")  # small: no pool start-up
                    vals[f] = finals(summary_table(Store(store)))
        for f in vals:  # a method the flipped field does not touch: its faithful run
            vals[f] = vals[None] | vals[f]
        base = effects.headline(exp, vals[None])
        for f, a, b in todo:
            rows.append(effects.effect_row(exp, f, a, b, base, effects.headline(exp, vals[f])))
    df = pd.DataFrame(rows)
    atomic_write_text(out / "protocol_effects.csv", df.to_csv(index=False))
    return df, unused
