"""``actionspace reproduce``: every experiment that exists, figures, tables, a report.

Every number in the report is computed from this run's store; the published numbers
(presets/published.toml, read off the authors' PNGs) are shown beside ours, labelled.
"""

from __future__ import annotations

import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .api import linreg_config, mnist_config, run_config, versions
from .config import load_preset
from .plots import LABELS, band_stats, plot_curves
from .store import Store, atomic_write_text

# (seeds, budget) per d.  Quick: minutes on 2 cores.  Paper: PROTOCOL 0.1 budgets.
QUICK = {10: (3, 150_000), 100: (3, 100_000), 1000: (3, 100_000)}
PAPER = {10: (10, 300_000), 100: (10, 300_000), 1000: (10, 300_000)}
# MNIST (seeds, budget) on the built-in data: quick shows the ordering, paper is 1e6
QUICK_MNIST = (2, 20_000)
PAPER_MNIST = (10, 1_000_000)
QUICK_MNIST_POINTS = 50  # the minimum: evaluation is most of a quick run's cost
# LQG (seeds, horizons): quick keeps five horizons; paper is the figure's nine and 10 seeds
QUICK_LQR = (5, (10, 20, 40, 80, 160))
PAPER_LQR = (10, (10, 20, 40, 60, 80, 100, 120, 140, 160))
# the appendix's theory, measured (not in the paper's code): quick sizes and full sizes
QUICK_THEORY = {"regret": dict(dims=(10, 30, 100), rounds=(1_000, 3_000, 10_000, 30_000,
                                                          100_000), seeds=5),
                "norms": dict(dims=(5, 10, 20, 50, 100), horizons=(5, 10, 20, 50, 100),
                              seeds=(0,), draws=100),
                "dims": dict(dims=(10, 30, 100), seeds=3, budget=50_000)}
PAPER_THEORY = {"regret": dict(dims=(10, 30, 100, 300, 1000),
                               rounds=(1_000, 3_000, 10_000, 30_000, 100_000, 300_000,
                                       1_000_000), seeds=10),
                "norms": dict(dims=(5, 10, 20, 50, 100, 200, 500),
                              horizons=(5, 10, 20, 50, 100, 200, 500), seeds=(0, 1), draws=200),
                "dims": dict(dims=(10, 30, 100, 300, 1000), seeds=10, budget=300_000)}


def mean_at(df: pd.DataFrame, samples: float) -> tuple[float, float, int]:
    """Mean and std over seeds of the curve value at ``samples`` (linear interpolation)."""
    wide = df.pivot_table(index="seed", columns="samples", values="value", dropna=False)
    x = wide.columns.to_numpy(dtype=float)
    if samples > x.max():
        return math.nan, math.nan, 0
    vals = np.array([np.interp(samples, x, row) for row in wide.to_numpy(dtype=float)])
    if not np.all(np.isfinite(vals)):
        return math.nan, math.nan, int(np.sum(np.isfinite(vals)))
    return float(vals.mean()), float(vals.std()), len(vals)


def _fmt(m: float, s: float) -> str:
    if not math.isfinite(m):
        return "n/a"
    return f"{m:.3g} ± {s:.2g}"


def comparison_table(df: pd.DataFrame, published: dict, methods: list[str]) -> str:
    budget = float(df["samples"].max())
    keep = [i for i, x in enumerate(published["samples"]) if x <= budget]
    xs = [published["samples"][i] for i in keep]
    published = {k: ([v[i] for i in keep] if isinstance(v, list) else v)
                 for k, v in published.items()}
    head = "| method | " + " | ".join(f"{x:,}" for x in xs) + " |"
    rows = [head, "|" + "---|" * (len(xs) + 1)]
    for m in methods:
        g = df[df.method == m]
        if g.empty:
            continue
        ours = [_fmt(*mean_at(g, x)[:2]) for x in xs]
        rows.append(f"| {LABELS.get(m, m)} (ours) | " + " | ".join(ours) + " |")
        if m in published:
            pub = ["–" if (isinstance(v, float) and math.isnan(v)) else f"{v:g}"
                   for v in published[m]]
            rows.append(f"| {LABELS.get(m, m)} (published) | " + " | ".join(pub) + " |")
    return "\n".join(rows)


def ordering_check(df: pd.DataFrame, samples: float, order: list[str]) -> str:
    """'holds' if the mean metrics at ``samples`` are increasing in ``order``."""
    means = []
    for m in order:
        g = df[df.method == m]
        if g.empty:
            return f"not run ({m} missing)"
        means.append(mean_at(g, samples)[0])
    if not all(math.isfinite(v) for v in means):
        return "undetermined (budget too small or a run diverged)"
    text = " < ".join(f"{LABELS.get(m, m)} {v:.3g}" for m, v in zip(order, means))
    ok = all(a < b for a, b in zip(means, means[1:]))
    return ("holds: " if ok else "does not hold: ") + text


def final_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (proto, dim, method), g in df.groupby(["protocol", "dim", "method"]):
        wide = g.pivot_table(index="seed", columns="samples", values="value", dropna=False)
        vals = wide.to_numpy(dtype=float)
        finite = np.all(np.isfinite(vals), axis=1)
        last = vals[finite, -1]
        st = band_stats(vals[finite]) if finite.any() else None
        rows.append({"protocol": proto, "dim": int(dim), "method": method,
                     "seeds": vals.shape[0], "diverged": int((~finite).sum()),
                     "budget": int(wide.columns.max()),
                     "final_mean": float(last.mean()) if len(last) else math.nan,
                     "final_std": float(st["std"][-1]) if st else math.nan,
                     "final_min": float(last.min()) if len(last) else math.nan,
                     "final_max": float(last.max()) if len(last) else math.nan})
    return pd.DataFrame(rows)


def reproduce(out: str | Path = "results", quick: bool = True, protocol: str = "both",
              progress=None, log=None, sizes: dict | None = None,
              mnist: tuple[int, int] | None = None, mnist_points: int | None = None,
              lqr: tuple[int, tuple[int, ...]] | None = None,
              lqr_dim: int | None = None, lqr_budget: int | None = None,
              theory: dict | None = None) -> Path:
    """Run every experiment; write figures, ``summary.csv`` and ``report.md`` into ``out``.

    ``sizes`` maps linreg d -> (seeds, budget); ``mnist`` is (seeds, budget), or (0, 0)
    to leave MNIST out; ``mnist_points`` its number of evaluation points (preset: 100);
    ``lqr`` is (seeds, horizons), or (0, ()) to leave LQG out; ``lqr_dim`` its state
    dimension and ``lqr_budget`` its censoring budget (preset: 100, 100,000);
    ``theory`` the sizes of the regret / estimator-norms / linreg-dims experiments
    (QUICK_THEORY's keys; ``{}`` leaves them out)."""
    out = Path(out)
    t0 = time.time()
    sizes = sizes or (QUICK if quick else PAPER)
    mnist = mnist or (QUICK_MNIST if quick else PAPER_MNIST)
    if mnist_points is None and quick:
        mnist_points = QUICK_MNIST_POINTS
    protocols = ["faithful", "corrected"] if protocol == "both" else [protocol]
    store_dir = out / "linreg"
    for proto in protocols:
        for dim, (seeds, budget) in sizes.items():
            cfg = linreg_config(dim, None, seeds, budget, proto)
            if log:
                log(f"== linreg d = {dim}, {proto}: {seeds} seeds, budget {budget:,}")
            run_config(cfg, store_dir, progress=progress, log=log)
    df = Store(store_dir).curves()
    figures = []
    for (dim, proto), g in df.groupby(["dim", "protocol"]):
        cfg = linreg_config(int(dim), None, 1, None, proto)
        path = out / f"linreg-d{int(dim)}-{proto}.png"
        plot_curves(g, path, xscale=cfg.xscale,
                    title=f"linear regression, d = {int(dim)} ({proto}, "
                          f"{g['seed'].nunique()} seeds)")
        figures.append((int(dim), proto, path))
    summary = final_table(df)
    summary.insert(0, "experiment", "linreg")
    mnist_dir = out / "mnist"
    mnist_df, mnist_figs = pd.DataFrame(), []
    if mnist[0] > 0:
        for proto in protocols:
            cfg = mnist_config(None, mnist[0], mnist[1], proto, grid_points=mnist_points)
            if log:
                log(f"== mnist (built-in data), {proto}: {mnist[0]} seeds, budget {mnist[1]:,}")
            run_config(cfg, mnist_dir, progress=progress, log=log)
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
    lqr = lqr or (QUICK_LQR if quick else PAPER_LQR)
    lqr_parts = None
    if lqr[0] > 0:
        lqr_parts = _run_lqr_section(out, protocols, lqr, lqr_dim, lqr_budget, log)
    theory = (QUICK_THEORY if quick else PAPER_THEORY) if theory is None else theory
    theory_md = _run_theory(out, theory, log) if theory else ""
    wall = time.time() - t0
    report = _report_md(df, summary, figures, sizes, protocols, wall, quick, store_dir)
    report += _mnist_md(mnist_df, mnist_figs, protocols)
    if lqr_parts is not None:
        report += _lqr_md(*lqr_parts)
    report += theory_md
    path = out / "report.md"
    atomic_write_text(path, report)
    return path


def _run_lqr_section(out: Path, protocols, lqr, dim, budget, log):
    from .lqr import aggregate, lqr_config, run_lqr
    from .plots import plot_lqr_costs, plot_lqr_samples

    seeds, horizons = lqr
    store_dir = out / "lqr"
    results = {}
    for proto in protocols:
        cfg = lqr_config(list(horizons), dim, seeds=seeds, budget=budget, protocol=proto)
        if log:
            log(f"== lqr d = {cfg.dim}, {proto}: {seeds} seeds, H = "
                f"{', '.join(map(str, cfg.horizons))}, budget {cfg.budget:,}")
        summary = run_lqr(cfg, store_dir, log=log)
        agg = aggregate(summary)
        systems = pd.read_csv(store_dir / "systems.csv")
        curves = Store(store_dir).curves()
        curves = curves[(curves.protocol == proto) & (curves.horizon == cfg.curve_horizon)]
        fig = plot_lqr_samples(agg, out / f"lqr-{proto}.png", budget=cfg.budget,
                               title=f"LQG d = {cfg.dim}: samples to 5% of J* ({proto}, mean "
                                     f"$\\pm$ SE, {seeds} seeds;\nhollow = some runs censored "
                                     "at the budget: a lower bound)")
        cost_fig = plot_lqr_costs(curves, out / f"lqr_cost_H{cfg.curve_horizon}-{proto}.png",
                                  threshold=cfg.protocol.threshold,
                                  title=f"LQG d = {cfg.dim}, H = {cfg.curve_horizon}: cost gap "
                                        f"before every update ({proto})")
        results[proto] = (cfg, summary, agg, systems, fig, cost_fig)
    return results, store_dir


def _cell_lqr(row) -> str:
    lb = "≥ " if row["mean_is_lower_bound"] else ""
    med = "n/a" if math.isnan(row["median"]) else f"{row['median']:,.0f}"
    return (f"{lb}{row['mean']:,.0f} ± {row['se']:,.0f} (med {med}; "
            f"{row['n_reached']}/{row['n']})")


def lqr_checks(agg: pd.DataFrame, ars: str = "ars_v1t", rf: str = "reinforce") -> list[str]:
    """The paper's LQG claims (section III-C), each computed from the aggregate table."""
    out = []
    a = agg[agg.method == ars].set_index("horizon")
    r = agg[agg.method == rf].set_index("horizon")
    hs = sorted(set(a.index) & set(r.index))
    if not hs:
        return ["LQG checks: not run (ARS V1-t or REINFORCE missing)"]
    small = [h for h in hs if h <= 40]
    if small:
        ok = all(r.loc[h, "mean"] < a.loc[h, "mean"] for h in small)
        okm = all(_lt(r.loc[h, "median"], a.loc[h, "median"]) for h in small)
        out.append(f"REINFORCE needs fewer samples than ARS V1-t for every H <= 40 (mean, "
                   f"censored at the budget): {'holds' if ok else 'does not hold'}; by "
                   f"median: {'holds' if okm else 'does not hold'} ("
                   + "; ".join(f"H = {h}: {r.loc[h, 'mean']:,.0f} vs {a.loc[h, 'mean']:,.0f}"
                               for h in small) + ")")
    hi = hs[-1]
    out.append("Spread across seeds (standard error, unreached runs at the budget) by H = "
               + " / ".join(str(h) for h in hs) + ": REINFORCE "
               + " / ".join(f"{r.loc[h, 'se']:,.0f}" for h in hs) + "; ARS V1-t "
               + " / ".join(f"{a.loc[h, 'se']:,.0f}" for h in hs)
               + f"; runs not reaching 5% over all H: REINFORCE "
               f"{int(r['n'].sum() - r['n_reached'].sum())} of {int(r['n'].sum())}, ARS V1-t "
               f"{int(a['n'].sum() - a['n_reached'].sum())} of {int(a['n'].sum())}")
    ahead = a.loc[hi, "mean"] < r.loc[hi, "mean"]
    hit = r.loc[hi, "n_reached"] < r.loc[hi, "n"]
    out.append(f"At H = {hi}, ARS V1-t ahead of REINFORCE or REINFORCE failing in some run: "
               f"{'holds' if (ahead or hit) else 'does not hold'} (ARS "
               f"{a.loc[hi, 'mean']:,.0f}, REINFORCE {r.loc[hi, 'mean']:,.0f}, REINFORCE "
               f"reached {int(r.loc[hi, 'n_reached'])}/{int(r.loc[hi, 'n'])})")
    for m in agg.method.unique():
        if m in (ars, rf):
            continue
        g = agg[agg.method == m].set_index("horizon")
        out.append(f"{LABELS.get(m, m)} reaches 5% in "
                   + ", ".join(f"{int(g.loc[h, 'n_reached'])}/{int(g.loc[h, 'n'])} at H = {h}"
                               for h in g.index))
    return out


def _lt(x: float, y: float) -> bool:
    """x < y where NaN (a median unknown because of censoring) is +infinity."""
    x = math.inf if math.isnan(x) else x
    y = math.inf if math.isnan(y) else y
    return x < y


def _lqr_md(results: dict, store_dir: Path) -> str:
    lines = ["", "## LQG: samples to within 5% of the optimum against the horizon", ""]
    for proto, (cfg, _, agg, systems, fig, cost_fig) in results.items():
        sysp = systems[(systems.protocol == proto) & (systems.dim == cfg.dim)
                       & (systems.action_dim == cfg.action_dim)
                       & systems.horizon.isin(cfg.horizons)]
        p = cfg.protocol
        lines += [f"### LQG ({proto})", "",
                  f"d = {cfg.dim}, m = {cfg.action_dim}, R = {p.control_cost:g}, process noise "
                  f"variance {p.noise_var:g}, J(K) by the {p.policy_cost} covariance recursion "
                  f"with noise {p.cost_noise}; {len(cfg.seeds)} seeds (a new random system "
                  f"each), budget {cfg.budget:,} environment steps.  J* = "
                  f"{sysp.optimal_cost.min():.4g} to {sysp.optimal_cost.max():.4g}; (J(K0) - J*) / "
                  f"J* = {sysp.k0_gap.min():.3g} to {sysp.k0_gap.max():.3g}, the "
                  f"spectral radius of A + B K0 is {sysp.rho_closed_loop_k0.min():.3f} to "
                  f"{sysp.rho_closed_loop_k0.max():.3f}, and **K = 0 is already within "
                  f"{100 * sysp.zero_gap.abs().max():.2g}% of J*** (Q24): the task measures how "
                  "fast a method removes K0's unstable part.", "",
                  f"![lqr {proto}]({fig.name})", ""]
        lines += [f"- {c}" for c in lqr_checks(agg)] + [""]
        methods = list(dict.fromkeys(agg.method))
        lines += ["Samples to 5% (mean ± SE over seeds, median, reached / seeds; '≥': some "
                  "runs did not reach it and count at the budget, so the mean is a lower bound; "
                  "a median is shown only when more than half reached it):", "",
                  "| H | " + " | ".join(LABELS.get(m, m) for m in methods) + " |",
                  "|" + "---|" * (len(methods) + 1)]
        for h in cfg.horizons:
            cells = []
            for m in methods:
                row = agg[(agg.method == m) & (agg.horizon == h)]
                cells.append(_cell_lqr(row.iloc[0]) if len(row) else "–")
            lines.append(f"| {h} | " + " | ".join(cells) + " |")
        lines += ["", f"![lqr cost {proto}]({cost_fig.name})", ""]
    lines += ["The paper gives no LQG numbers (no PNG exists; PROTOCOL 7): only the pattern "
              "checked above.  LQG tables: `lqr/summary.csv` (one row per method, horizon and "
              "seed), `lqr/aggregate.csv`, `lqr/systems.csv` (J*, J(K0), J(0) per seed and H), "
              "`lqr/curves.csv` (J(K) before every update).", ""]
    return "\n".join(lines)


def _run_theory(out: Path, sizes: dict, log) -> str:
    """The appendix's experiments at ``sizes``; their report section."""
    import dataclasses
    import shutil

    from .config import evaluation_seeds
    from .theory.dims import run_dims
    from .theory.norms import NormsConfig, run_norms
    from .theory.regret import RegretConfig, run_regret

    lines = ["", "## The appendix's theory, measured", "",
             "None of this is in the authors' code (PROTOCOL 3): the online learners of the "
             "appendix with the theorems' step sizes, the estimator norms of appendix B, and "
             "the dimension sweep.", ""]
    if "regret" in sizes:
        kw = dict(sizes["regret"])
        kw["seeds"] = evaluation_seeds(kw["seeds"])
        cfg = dataclasses.replace(RegretConfig(), **kw)
        if log:
            log(f"== regret: d = {', '.join(map(str, cfg.dims))}, T up to "
                f"{max(cfg.rounds):,}, {len(cfg.seeds)} seeds")
        summ = run_regret(cfg, out / "regret", log=log)
        for f in ("regret_vs_T.png", "regret_vs_d.png", "rounds_vs_d.png"):
            shutil.copy(out / "regret" / f, out / f)
        p = cfg.stream.constants()
        lines += ["### Online regret: OGD, BGD (parameter space), random search in action space",
                  "", "Stream: " + ", ".join(f"{k} = {v:g}" for k, v in p.items())
                  + f"; {len(cfg.seeds)} seeds; T = " + ", ".join(f"{t:,}" for t in cfg.rounds)
                  + ".  Each T is its own run with the theorem's step size and perturbation "
                  "for that T; the comparator is the exact best w in the ball.", "",
                  "![regret vs T](regret_vs_T.png)", "",
                  "![regret vs d](regret_vs_d.png) ![rounds vs d](rounds_vs_d.png)", "",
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
    if "norms" in sizes:
        cfg = dataclasses.replace(NormsConfig(), **sizes["norms"])
        if log:
            log(f"== estimator-norms: d, H in {cfg.dims}")
        summ = run_norms(cfg, out / "estimator-norms", log=log)
        shutil.copy(out / "estimator-norms" / "estimator_norms.png", out / "estimator_norms.png")
        lines += ["### Estimator norms: parameter space against action space (appendix B)", "",
                  "![estimator norms](estimator_norms.png)", "",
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
    if "dims" in sizes:
        kw = sizes["dims"]
        if log:
            log(f"== linreg-dims: d = {kw['dims']}")
        summ = run_dims(out / "linreg-dims", kw["dims"], seeds=kw["seeds"], budget=kw["budget"],
                        log=log)
        shutil.copy(out / "linreg-dims" / "linreg_dims.png", out / "linreg_dims.png")
        lines += ["### Samples against d on linear regression (the paper's thesis)", "",
                  "![linreg dims](linreg_dims.png)", "",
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
    return "\n".join(lines)


def _mnist_md(df: pd.DataFrame, figures, protocols) -> str:
    if df.empty:
        return ""
    pub = load_preset("published")["mnist"]
    end = float(df["samples"].max())
    lines = ["", "## MNIST contextual bandit (built-in 5,000-image subset)", "",
             "Test accuracy of the argmax prediction; `faithful`: raw 0-255 pixels and a "
             "10,000-draw bootstrap of the test set at every evaluation (the code), "
             "`corrected`: standardised pixels and the whole fixed test set.  The built-in "
             "data have 4,000 training and 1,000 test images (the paper: 60,000 / 10,000); "
             "use `actionspace run mnist --mnist-dir DIR` for the full set.", ""]
    for proto in protocols:
        g = df[df.protocol == proto]
        if g.empty:
            continue
        lines.append(f"- {proto}, at {end:,.0f} samples, ARS V2-t < REINFORCE < SGD: "
                     + ordering_check(g, end, ["ars_v2t", "reinforce", "sgd"]))
    lines.append("")
    for proto, path in figures:
        g = df[df.protocol == proto]
        lines += [f"### MNIST ({proto})", "", f"![mnist, {proto}]({path.name})", "",
                  f"Mean ± std over seeds at the published sample counts up to the budget "
                  f"(published: `{pub['source']}`, 60,000 training images):", "",
                  comparison_table(g, pub, list(dict.fromkeys(g.method))), ""]
    lines += ["MNIST tables: `mnist/curves.csv`, `mnist/runs.csv`, `mnist/runs/**.json`.", ""]
    return "\n".join(lines)


def _report_md(df, summary, figures, sizes, protocols, wall, quick, store_dir) -> str:
    pub = load_preset("published")["linreg"]
    v = versions()
    lines = ["# actionspace reproduction report", "",
             f"Command: `{' '.join(shlex.quote(a) for a in sys.argv)}`  ",
             f"Mode: {'quick' if quick else 'paper'}; protocols: {', '.join(protocols)}; "
             f"wall time {wall:.0f} s.  ",
             "Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()) + ".", "",
             "Losses are the test metric of each protocol: `faithful` reports the code's half "
             "squared loss on a fresh test batch of the training batch size (so they can be "
             "laid on the published PNGs); `corrected` reports the exact expected full squared "
             "loss (twice the half loss).  Published numbers were read off the authors' PNGs "
             "(PROTOCOL section 7, about ±0.3) and are comparable with `faithful` only.", ""]
    lines += ["## Headline checks (computed from this run)", ""]
    for proto in protocols:
        d100 = df[(df.dim == 100) & (df.protocol == proto)]
        d1000 = df[(df.dim == 1000) & (df.protocol == proto)]
        lines.append(f"- {proto}, d = 100 at 5e4 samples, SGD < REINFORCE < ARS V2-t: "
                     + ordering_check(d100, 5e4, ["sgd", "reinforce", "ars_v2t"]))
        if not d1000.empty:
            end = float(d1000["samples"].max())
            vals = {}
            for m in ("ars_v2t", "reinforce"):
                g = d1000[d1000.method == m]
                vals[m] = [mean_at(g, x)[0] for x in (0, 1e4, end)]
            a, r = vals["ars_v2t"], vals["reinforce"]
            lines.append(
                f"- {proto}, d = 1000, mean loss at 0 / 10,000 / {end:,.0f} samples: ARS V2-t "
                f"{a[0]:.3g} / {a[1]:.3g} / {a[2]:.3g} ({100 * (a[2] / a[1] - 1):+.0f}% after "
                f"10,000; its first drop is the input filter switching on), REINFORCE "
                f"{r[0]:.3g} / {r[1]:.3g} / {r[2]:.3g} ({100 * (r[2] / r[1] - 1):+.0f}%)")
    lines.append("")
    runs = Store(store_dir).runs_table()
    div = runs[runs.status == "diverged"] if not runs.empty else runs
    if len(div):
        lines += ["## Diverged runs", "",
                  "Stopped at the first evaluation with a NaN, inf or a loss 1e6 times its "
                  "start; they are not averaged into any number above.", ""]
        for (proto, dim, method), g in div.groupby(["protocol", "dim", "method"]):
            n = len(runs[(runs.protocol == proto) & (runs.dim == dim) & (runs.method == method)])
            at = ", ".join(f"{int(v):,}" for v in sorted(g.diverged_at))
            lines.append(f"- {proto}, d = {int(dim)}, {LABELS.get(method, method)}: {len(g)} of "
                         f"{n} seeds diverged, at {at} samples")
        lines.append("")
    for dim, proto, path in sorted(figures):
        g = df[(df.dim == dim) & (df.protocol == proto)]
        methods = list(dict.fromkeys(g.method))
        lines += [f"## Linear regression, d = {dim} ({proto})", "",
                  f"![d = {dim}, {proto}]({path.name})", ""]
        p = pub.get(f"d{dim}")
        if p:
            lines += [f"Mean ± std over seeds at the published sample counts "
                      f"(published: `{p['source']}`):", "", comparison_table(g, p, methods), ""]
    lines += ["## Final metrics", "", markdown_table(summary), ""]
    lines += ["Tables: `summary.csv` (final metrics), `linreg/curves.csv` (every curve), "
              "`linreg/runs.csv` (one row per run), `linreg/runs/**.json` (each run's config "
              "and curve)."]
    return "\n".join(lines) + "\n"


def markdown_table(df: pd.DataFrame) -> str:
    def cell(v):
        if isinstance(v, float):
            return "n/a" if math.isnan(v) else f"{v:.4g}"
        return str(v)

    rows = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    rows += ["| " + " | ".join(cell(v) for v in rec) + " |" for rec in df.itertuples(index=False)]
    return "\n".join(rows)
