"""``actionspace reproduce``: every experiment that exists, figures, tables, a report.

Every number in the report is computed from this run's store; the published numbers
(presets/published.toml, read off the authors' PNGs) are shown beside ours, labelled.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pandas as pd

from ..config import ConfigError, load_preset
from ..data import load
from ..experiments import EXPERIMENTS
from ..experiments.linreg import linreg_config
from ..experiments.mnist import mnist_config
from ..html import to_html
from ..plots import plot_curves
from ..store import CURVE_COLUMNS, Store, atomic_write_text, check_out_dir
from ..sweep import check_executor
from .claims import linreg_claims, lqr_claims, mnist_claims, theory_claims
from .parts import (
    _run_lqr_section,
    _run_theory,
    _sweep_bandits,
    _tune_first,
    provenance,
    reproduce_command,
    run_effects,
    runs_wall,
)
from .published import published_rows
from .render import (
    _data_name,
    _head_md,
    _lqr_md,
    _mnist_md,
    _published_md,
    _report_md,
    final_table,
    markdown_table,
)

# (seeds, budget) per d.  Quick: minutes on 2 cores.  Paper: PROTOCOL 0.1 budgets.
QUICK = {10: (3, 100_000), 100: (3, 100_000), 1000: (3, 100_000)}
# what --quick runs under `faithful` only: on a fresh clone half of a quick run is XLA
# compiling (one program per protocol x method x d, 2-10 s each), so `corrected` gets
# the headline run (linreg d = 100) and the protocol-effect table; --paper runs both
# protocols everywhere.  QUICK_EFFECTS: the experiments whose quirks quick flips alone.
QUICK_FAITHFUL_ONLY = {"linreg_dims": (10, 1000), "mnist": True, "lqr": True}
QUICK_EFFECTS = ("linreg",)
PAPER = {10: (10, 300_000), 100: (10, 300_000), 1000: (10, 300_000)}
# MNIST (seeds, budget) on the built-in data: quick shows the ordering, paper is 1e6
QUICK_MNIST = (2, 10_000)
# 10 seeds x 1e6 samples x 3 methods is ~73 min per protocol on 2 cores (BENCHMARKS.md,
# 10-seed rates 6,400-7,600 samples/s, seeds mapped): two protocols are over the
# 90-minute --paper budget, so 2 seeds (--mnist-seeds 10 for the paper's count)
PAPER_MNIST = (2, 1_000_000)
PAPER_MNIST_EFFECTS = (2, 100_000, 50)  # the MNIST quirks flipped at a tenth of the budget
# evaluation points of the quick MNIST runs (`run mnist` and --paper: the preset's 100):
# each is a pass over the test images, half of a quick MNIST run's time at 50 points
QUICK_MNIST_POINTS = 25
# LQG (seeds, horizons): quick keeps five horizons; paper is the figure's nine and 10 seeds
QUICK_LQR = (5, (10, 20, 40, 80, 160))
# quick runs the paper's LQG figure (ARS V1-t, REINFORCE); --paper adds ExAct (preset)
QUICK_LQR_METHODS = ("ars_v1t", "reinforce")
PAPER_LQR = (10, (10, 20, 40, 60, 80, 100, 120, 140, 160))
# the appendix's theory, measured (not in the paper's code): quick sizes and full sizes
QUICK_THEORY = {"regret": dict(dims=(10, 30, 100), rounds=(1_000, 3_000, 10_000, 30_000,
                                                          100_000), seeds=5),
                "norms": dict(dims=(5, 10, 20, 50, 100), horizons=(5, 10, 20, 50, 100),
                              seeds=(0,), draws=100)}  # linreg-dims: --paper only
# --paper's theory sizes are ours (the paper ran none of it): T to 3e5 and linreg-dims at
# 5 seeds keep --paper near its time budget (T = 1e6 and 10 seeds: `run regret` defaults)
PAPER_THEORY = {"regret": dict(dims=(10, 30, 100, 300),  # d = 1000 alone: 20 min
                               rounds=(1_000, 3_000, 10_000, 30_000, 100_000, 300_000),
                               seeds=10),
                "norms": dict(dims=(5, 10, 20, 50, 100, 200, 500),
                              horizons=(5, 10, 20, 50, 100, 200, 500), seeds=(0, 1), draws=200),
                "dims": dict(dims=(10, 30, 100, 300, 1000), seeds=5, budget=300_000)}


def reproduce(out: str | Path = "results", quick: bool = True, protocol: str = "both",
              progress=None, log=None, sizes: dict | None = None,
              mnist: tuple[int, int] | None = None, mnist_points: int | None = None,
              lqr: tuple[int, tuple[int, ...]] | None = None,
              lqr_dim: int | None = None, lqr_budget: int | None = None,
              theory: dict | None = None, effects: dict | None = None,
              effect_fields: dict | None = None, executor: str = "inline",
              workers: int | None = None, ray_address: str | None = None,
              command: str | None = None, tune_first: bool = False,
              faithful_only: dict | None = None,
              lqr_methods: tuple[str, ...] | None = None,
              mnist_data: str | Path | None = None,
              only: tuple[str, ...] | None = None) -> Path:
    """Run every experiment; write figures, tables, ``report.md`` and ``report.html``.

    ``sizes`` maps linreg d -> (seeds, budget); ``mnist`` is (seeds, budget), or (0, 0)
    to leave MNIST out; ``mnist_points`` its number of evaluation points (preset: 100);
    ``lqr`` is (seeds, horizons), or (0, ()) to leave LQG out, ``lqr_methods`` its methods
    (default: QUICK_LQR_METHODS when quick, the preset's otherwise); ``lqr_dim`` its state
    dimension and ``lqr_budget`` its censoring budget (preset: 100, 100,000);
    ``theory`` the sizes of the regret / estimator-norms / linreg-dims experiments
    (QUICK_THEORY's keys; ``{}`` leaves them out); ``effects`` which experiments get
    the protocol-effect table (default: those run, MNIST in --paper only; ``{}`` none).
    ``mnist_data`` is a folder of the four MNIST IDX files (``actionspace data mnist``);
    None uses the built-in 5,000-image subset.  The report says which data it used.
    ``only`` (some of PARTS) runs those experiments alone, their claims, published
    numbers and protocol effects with them (``("mnist",)``: the MNIST figure on full data
    without the rest's hour).
    ``faithful_only`` ({"linreg_dims": (d, ...), "mnist": bool, "lqr": bool}) names the
    parts run under ``faithful`` alone (default: QUICK_FAITHFUL_ONLY when quick, none
    otherwise).  ``tune_first`` reruns the tuning grids first (linreg ARS V2-t at d = 100,
    Table I; LQG ARS V1-t at H = 50, Table V) and uses the chosen settings.  Finished runs
    in ``out`` are reused, so an interrupted reproduce resumes."""
    check_executor(executor, workers, ray_address)
    _check_protocol_choice(protocol)
    if only is not None:  # what is left out runs nothing
        only = check_only(only)
        sizes, mnist, lqr, theory = (sizes if "linreg" in only else {},
                                     mnist if "mnist" in only else (0, 0),
                                     lqr if "lqr" in only else (0, ()),
                                     theory if "theory" in only else {})
    if mnist_data is not None:  # the IDX files are read and checked before any work
        load(mnist_data)
    ex = {"executor": executor, "workers": workers, "ray_address": ray_address}
    out, t0 = check_out_dir(out), time.time()
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    sizes, mnist, mnist_points, protocols, only_f = _sizes(quick, sizes, mnist, mnist_points,
                                                           protocol, faithful_only)
    presets = _tune_first(out, log, ex) if tune_first else \
        {"linreg": "linreg", "lqr": "lqr", "tuning": None}
    bandits = _bandits(out, protocols, sizes, mnist, mnist_points, mnist_data, only_f,
                       presets, progress, log, ex)
    lqr = lqr or (QUICK_LQR if quick else PAPER_LQR)
    lqr_parts = None
    if lqr[0] > 0:
        lqr_parts = _run_lqr_section(
            out, ["faithful"] if only_f.get("lqr") and "faithful" in protocols else protocols,
            lqr, lqr_dim, lqr_budget, log, ex, presets["lqr"],
            QUICK_LQR_METHODS if lqr_methods is None and quick else lqr_methods)
    theory = (QUICK_THEORY if quick else PAPER_THEORY) if theory is None else theory
    theory_md, theory_tables = _run_theory(out, theory, log) if theory else ("", {})
    eff_df, unused = _effects(out, effects, quick, sizes, mnist, lqr, lqr_parts, log,
                              effect_fields, mnist_data, ex)
    claims_df = _claims(out, protocols, bandits, lqr_parts, theory_tables, mnist_data)
    wall = time.time() - t0
    if command is None:  # called from Python: the equivalent command line, to copy
        command = reproduce_command(quick, protocol, out, tune_first, executor, mnist_data,
                                    only)
    prov = provenance(command, wall, started, executor, quick, protocols, sizes, mnist, lqr,
                      theory, presets["tuning"])
    prov.update({"mnist_data": _data_name(mnist_data)} if bandits["mn_cfgs"] else {},
                **({"only": list(only)} if only is not None else {}),
                runs_wall_s=runs_wall(out))
    atomic_write_text(out / "provenance.json", json.dumps(prov, indent=1, default=str))
    pub_rows = _published(bandits["df"], bandits["mnist_df"], mnist_data)
    atomic_write_text(out / "published_check.csv", pd.DataFrame(pub_rows).to_csv(index=False))
    report = _head_md(prov, claims_df, eff_df, unused) + _published_md(pub_rows)
    report += _bandit_md(bandits, sizes, protocols, wall, quick, mnist_data, out)
    return _write_report(out, report + (_lqr_md(*lqr_parts) if lqr_parts is not None
                                        else "") + theory_md)


def _write_report(out: Path, report: str) -> Path:
    path = out / "report.md"
    atomic_write_text(path, report)
    atomic_write_text(out / "report.html", to_html(report, out))
    return path


def _sizes(quick: bool, sizes, mnist, mnist_points, protocol: str, faithful_only):
    """The sizes a reproduce runs at: the quick or the paper's, unless given."""
    sizes = (QUICK if quick else PAPER) if sizes is None else sizes
    mnist = mnist or (QUICK_MNIST if quick else PAPER_MNIST)
    if mnist_points is None and quick:
        mnist_points = QUICK_MNIST_POINTS
    protocols = ["faithful", "corrected"] if protocol == "both" else [protocol]
    # under --protocol both, quick runs the costly parts under faithful alone; a single
    # protocol asked for is run everywhere
    only_f = QUICK_FAITHFUL_ONLY if (quick and faithful_only is None and
                                     len(protocols) == 2) else (faithful_only or {})
    return sizes, mnist, mnist_points, protocols, only_f


def _bandits(out: Path, protocols, sizes, mnist, mnist_points, mnist_data, only_f, presets,
             progress, log, ex) -> dict:
    """Linear regression and MNIST, one sweep: their runs, figures and final table."""
    store_dir, mnist_dir = out / "linreg", out / "mnist"
    lin_cfgs = [linreg_config(dim, None, seeds, budget, proto, preset=presets["linreg"])
                for proto in protocols for dim, (seeds, budget) in sizes.items()
                if proto == "faithful" or dim not in only_f.get("linreg_dims", ())]
    mn_cfgs = [mnist_config(None, mnist[0], mnist[1], proto, grid_points=mnist_points,
                            mnist_dir=mnist_data)
               for proto in protocols if proto == "faithful" or not only_f.get("mnist")] \
        if mnist[0] > 0 else []
    if log:
        for c in lin_cfgs + mn_cfgs:
            log(f"== {c.experiment} " + (f"d = {c.dim} "
                                         if EXPERIMENTS[c.experiment].per_dim_presets
                                         else f"({_data_name(mnist_data)}) ")
                + f"{c.protocol_name}: {len(c.seeds)} seeds, budget {c.budget:,}")
    _sweep_bandits(lin_cfgs, store_dir, mn_cfgs, mnist_dir, progress, log, ex)
    # the runs of this report's configs: a part left out (``only``) reads none
    df = Store(store_dir).curves() if lin_cfgs else pd.DataFrame(columns=CURVE_COLUMNS
                                                                 + ["dim"])
    figures = []
    for (dim, proto), g in df.groupby(["dim", "protocol"]):
        cfg = linreg_config(int(dim), None, 1, None, proto, preset=presets["linreg"])
        path = out / f"linreg-d{int(dim)}-{proto}.png"
        plot_curves(g, path, xscale=cfg.xscale,
                    title=f"linear regression, d = {int(dim)} ({proto}, "
                          f"{g['seed'].nunique()} seeds)")
        figures.append((int(dim), proto, path))
    summary = final_table(df)
    summary.insert(0, "experiment", "linreg")
    mnist_df, mnist_figs = pd.DataFrame(), []
    if mn_cfgs:
        mnist_df = Store(mnist_dir).curves()
        for proto, g in mnist_df.groupby("protocol"):
            path = out / f"mnist-{proto}.png"
            plot_curves(g, path, xscale="linear", ylim=(0.0, 1.0),
                        title=f"MNIST contextual bandit ({proto}, {g['seed'].nunique()} seeds)")
            mnist_figs.append((proto, path))
        ms = final_table(mnist_df)
        ms.insert(0, "experiment", "mnist")
        summary = pd.concat([summary, ms], ignore_index=True)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))
    return {"lin_cfgs": lin_cfgs, "mn_cfgs": mn_cfgs, "df": df, "figures": figures,
            "summary": summary, "mnist_df": mnist_df, "mnist_figs": mnist_figs,
            "store_dir": store_dir}


def _effects(out, effects, quick, sizes, mnist, lqr, lqr_parts, log, effect_fields,
             mnist_data, ex):
    """The protocol-effect table (each quirk flipped alone) and the quirks no run reads."""
    if effects is None:
        effects = _default_effects(quick, sizes, mnist, lqr, lqr_parts)
    if not effects:
        return pd.DataFrame(), []
    return run_effects(out, effects, log, effect_fields, mnist_dir=mnist_data, **ex)


def _default_effects(quick: bool, sizes, mnist, lqr, lqr_parts) -> dict:
    """The protocol-effect tables a report runs: linreg at d = 100, LQG and MNIST where
    they run (``--quick``: QUICK_EFFECTS only)."""
    effects = {}
    if 100 in sizes:
        effects["linreg"] = (100,) + tuple(sizes[100])
    if lqr_parts is not None:
        cfg0 = next(iter(lqr_parts[0].values()))[0]
        effects["lqr"] = (cfg0.curve_horizon, lqr[0], cfg0.dim, cfg0.budget)
    if mnist[0] > 0:
        effects["mnist"] = PAPER_MNIST_EFFECTS
    if quick:
        effects = {k: v for k, v in effects.items() if k in QUICK_EFFECTS}
    return effects


def _claims(out: Path, protocols, bandits: dict, lqr_parts, theory_tables: dict,
            mnist_data) -> pd.DataFrame:
    """Every claim under every protocol, written to claims.csv; a failing claim says why,
    or that nothing known explains it."""
    rows = []
    df, mnist_df = bandits["df"], bandits["mnist_df"]
    for proto in protocols:
        rows += linreg_claims(df, proto)
        rows += mnist_claims(mnist_df, proto, builtin=mnist_data is None) \
            if not mnist_df.empty else []
        if lqr_parts is not None:
            rows += lqr_claims(pd.read_csv(out / "lqr" / "summary.csv"), proto)
    rows += theory_claims(theory_tables.get("regret"), theory_tables.get("norms"),
                          theory_tables.get("dims"))
    claims_df = pd.DataFrame(rows)
    if not claims_df.empty:  # every failing claim says why, or that nothing explains it
        unexplained = (claims_df.verdict == "fails") & ~claims_df.note.fillna("").str.contains(
            "why: ", regex=False)
        claims_df.loc[unexplained, "note"] = [
            "why: not explained by any known cause" + (f"; {n}" if n else "")
            for n in claims_df.loc[unexplained, "note"].fillna("")]
    atomic_write_text(out / "claims.csv", claims_df.to_csv(index=False))
    return claims_df


def _published(df: pd.DataFrame, mnist_df: pd.DataFrame, mnist_data) -> list:
    """Our faithful curves at the published figures' points."""
    pub_rows, published = [], load_preset("published")
    lin_pub = published["linreg"]
    for dim in sorted(df.dim.unique()) if not df.empty else []:
        if f"d{int(dim)}" in lin_pub:
            g = df[(df.dim == dim) & (df.protocol == "faithful")]
            if not g.empty:
                pub_rows += published_rows(g, lin_pub[f"d{int(dim)}"], "linreg", int(dim))
    if not mnist_df.empty and (mnist_df.protocol == "faithful").any():
        pub_rows += published_rows(mnist_df[mnist_df.protocol == "faithful"],
                                   published["mnist"], "mnist", None,
                                   builtin=mnist_data is None)
    return pub_rows


def _bandit_md(b: dict, sizes, protocols, wall, quick, mnist_data, out) -> str:
    text = ""
    if b["lin_cfgs"]:
        text += _report_md(b["df"], b["summary"], b["figures"], sizes, protocols, wall, quick,
                           b["store_dir"])
    text += _mnist_md(b["mnist_df"], b["mnist_figs"], protocols, mnist_data)
    if not b["lin_cfgs"] and not b["summary"].empty:  # else the linreg section has it
        text += "\n".join(["", "## Final metrics", "", markdown_table(b["summary"]), ""]) + "\n"
    return text


PARTS = ("linreg", "mnist", "lqr", "theory")  # what ``reproduce(only=...)`` can pick


def check_only(only) -> tuple[str, ...]:
    """``only`` as a tuple of PARTS (a comma string or a sequence), checked."""

    given = only if isinstance(only, str) else ",".join(map(str, only))
    names = [p.strip() for p in given.split(",") if p.strip()]
    if not names or any(p not in PARTS for p in names):
        raise ConfigError("--only", given, "name one or more of " + ", ".join(PARTS))
    return tuple(p for p in PARTS if p in names)


def _check_protocol_choice(protocol: str) -> None:

    if protocol not in ("faithful", "corrected", "both"):
        raise ConfigError("protocol", protocol, "allowed: faithful, corrected, both")


# ---------------------------------------------------------------------------------------
# The claims table: every row computed from this run's tables


# ---------------------------------------------------------------------------------------
# The protocol-effect table


