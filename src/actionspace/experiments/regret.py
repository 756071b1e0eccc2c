"""Experiment ``regret``: the appendix's online learners, measured against its theorems.

For each d, all seeds run as one vmapped pass over the stream (``train.regret_loop``),
every learner and every horizon T of the grid at once.  The comparator is the best
fixed w in the ball on each realised prefix, computed exactly.  Outputs in ``out``:

* ``curves.csv``: experiment ``regret``, method, seed, ``samples`` = T (rounds),
  ``dim``, metric ``regret`` (the centres w_t) and ``regret_played`` (the points
  played), value; plus the theorem's bound at that T as ``bound``;
* ``summary.csv``: one row per fitted exponent (regret against T per d, regret at the
  largest T against d, rounds to an average regret ``target`` against d), the
  measured slope with a 95% bootstrap interval over seeds, and the theory's exponent;
* ``regret-vs-T.png``, ``regret-vs-d.png``, ``rounds-vs-d.png``; ``constants.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..cliargs import int_list
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError, evaluation_seeds
from ..plots import _save, finish, plt
from ..problems.regret import StreamParams, make_stream
from ..store import atomic_write_text, check_out_dir
from ..theory.fit import bootstrap_slope, first_crossing, slope
from ..theory.online import LEARNERS, THEORY, best_in_ball, bound, schedule
from ..train import regret_loop
from .base import Experiment

NAMES = {"ogd": "OGD (full information)", "bgd": "BGD (parameter space)",
         "rsas": "random search in action space"}


def plot_regret(curves: pd.DataFrame, summary: pd.DataFrame, out: Path,
                target: float) -> list[Path]:
    paths = []
    learners = list(dict.fromkeys(curves.method))
    dims = sorted(curves.dim.unique())
    cmap = plt.get_cmap("viridis")
    colors = {d: cmap(i / max(len(dims) - 1, 1)) for i, d in enumerate(dims)}
    # regret vs T, one panel per learner
    fig, axes = plt.subplots(1, len(learners), figsize=(4.2 * len(learners), 3.8), dpi=110,
                             squeeze=False)
    for ax, m in zip(axes[0], learners):
        for d in dims:
            g = curves[(curves.method == m) & (curves.dim == d)
                       & (curves.metric == "regret_played")]
            mean = g.groupby("samples").value.mean()
            fit = summary[(summary.fit == "regret vs T") & (summary.method == m)
                          & (summary.metric == "regret_played") & (summary.dim == d)]
            lab = f"d = {d}" + (f": slope {fit.measured.iloc[0]:.2f}" if len(fit) else "")
            ax.plot(mean.index, mean.values, marker="o", ms=3, color=colors[d], label=lab)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(NAMES.get(m, m), fontsize=9)
        ax.set_xlabel("rounds T")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("regret of the played points (mean over seeds)")
    fig.tight_layout()
    paths.append(_save(fig, out / "regret-vs-T.png"))
    # regret at the largest T vs d
    T_max = curves.samples.max()
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=110)
    for m in learners:
        g = curves[(curves.method == m) & (curves.samples == T_max)
                   & (curves.metric == "regret_played")]
        mean = g.groupby("dim").value.mean()
        fit = summary[(summary.fit == "regret at T_max vs d") & (summary.method == m)
                      & (summary.metric == "regret_played")]
        lab = NAMES.get(m, m) + (f": slope {fit.measured.iloc[0]:.2f}" if len(fit) else "")
        ax.plot(mean.index, mean.values, marker="o", label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    finish(fig, ax, "dimension d", f"regret at T = {T_max:,} (played)")
    paths.append(_save(fig, out / "regret-vs-d.png"))
    # rounds to reach the target average regret vs d
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=110)

    for m in learners:
        xs, ys = [], []
        for d in dims:
            g = curves[(curves.method == m) & (curves.dim == d)
                       & (curves.metric == "regret_played")]
            mean = g.groupby("samples").value.mean()
            r = first_crossing(mean.index.to_numpy(float), mean.values / mean.index, target)
            xs.append(d)
            ys.append(r)
        ys = np.asarray(ys, float)
        ok = np.isfinite(ys)
        line, = ax.plot(np.asarray(xs)[ok], ys[ok], marker="o", label=NAMES.get(m, m))
        if (~ok).any():
            ax.scatter(np.asarray(xs)[~ok], [T_max] * int((~ok).sum()), marker="^",
                       facecolors="white", edgecolors=line.get_color(), zorder=3)
    ax.axhline(T_max, color="gray", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    finish(fig, ax, "dimension d",
           f"rounds to average regret {target:g}\n(hollow triangle: not within T_max)")
    paths.append(_save(fig, out / "rounds-vs-d.png"))
    return paths


KEY_STREAM, KEY_LEARNER = 0, 1
DIMS = (10, 30, 100, 300, 1000)
ROUNDS = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)
CHUNK = 1000


@dataclass(frozen=True)
class RegretConfig:
    dims: tuple[int, ...] = DIMS
    rounds: tuple[int, ...] = ROUNDS
    seeds: tuple[int, ...] = field(default_factory=lambda: evaluation_seeds(10))
    learners: tuple[str, ...] = LEARNERS
    stream: StreamParams = StreamParams()
    target: float = 0.06  # the average regret (played points) for "rounds to target"

    def validate(self) -> None:
        if not self.dims or any(not isinstance(d, int) or d < 2 for d in self.dims):
            raise ConfigError("dims", list(self.dims), "integers >= 2")
        if len(self.rounds) < 2 or any(not isinstance(t, int) or t < CHUNK or t % CHUNK
                                       for t in self.rounds):
            raise ConfigError("rounds", list(self.rounds),
                              f"at least two horizons, each a multiple of {CHUNK}")
        if list(self.rounds) != sorted(set(self.rounds)):
            raise ConfigError("rounds", list(self.rounds), "increasing, without repeats")
        for m in self.learners:
            if m not in LEARNERS:
                raise ConfigError("learners", m, "allowed: " + ", ".join(LEARNERS))
        if len(set(self.seeds)) != len(self.seeds) or not self.seeds:
            raise ConfigError("seeds", list(self.seeds), "distinct, at least one")
        p = self.stream
        for name, v in (("radius", p.radius), ("feature_norm", p.feature_norm)):
            if not v > 0:
                raise ConfigError(f"stream.{name}", v, "must be positive")
        if not 0 <= p.planted < 1:
            raise ConfigError("stream.planted", p.planted, "must be in [0, 1)")
        if not self.target > 0:
            raise ConfigError("target", self.target, "must be positive")


def _compiled(d: int, learners: tuple, rounds: tuple, pt: tuple):
    return jax.jit(jax.vmap(lambda s, k: regret_loop(s, k, pt, d, learners, rounds, CHUNK)))


def run_regret(cfg: RegretConfig, out: str | Path,
               log: Callable[[str], None] | None = None) -> pd.DataFrame:
    """Run every d; write curves.csv, summary.csv, the figures; return the summary."""
    cfg.validate()
    say = log or (lambda s: None)
    out = check_out_dir(out)
    p = cfg.stream
    pt = (p.radius, p.feature_norm, p.noise, p.planted)
    rows = []
    say("stream constants: " + ", ".join(f"{k} = {v:g}" for k, v in p.constants().items()))
    done = _read_done(out / "curves.csv", cfg)
    for d in cfg.dims:
        if d in done:
            say(f"regret d={d}: already in {out}/curves.csv, skipped")
            rows.append(done[d])
            continue
        keys = [jax.random.key(int(s)) for s in cfg.seeds]
        streams = jax.vmap(lambda k, d=d: make_stream(jax.random.fold_in(k, KEY_STREAM), d, p))(
            jax.numpy.stack(keys))
        lkeys = jax.numpy.stack([jax.random.fold_in(k, KEY_LEARNER) for k in keys])
        t0 = time.time()
        lp, lc, (S, b, c) = jax.block_until_ready(
            _compiled(d, cfg.learners, cfg.rounds, pt)(streams, lkeys))
        S, b, c = np.asarray(S), np.asarray(b), np.asarray(c)
        t1 = time.time()
        best = np.array([[best_in_ball(S[i, k], b[i, k], c[i, k], p.radius)[0]
                          for k in range(len(cfg.rounds))] for i in range(len(cfg.seeds))])
        say(f"regret d={d}: {len(cfg.seeds)} seeds x {max(cfg.rounds):,} rounds in "
            f"{t1 - t0:.1f}s, comparators in {time.time() - t1:.1f}s")
        recs = []
        for m in cfg.learners:
            for i, s in enumerate(cfg.seeds):
                for k, T in enumerate(cfg.rounds):
                    for metric, arr in (("regret", lc), ("regret_played", lp)):
                        recs.append({"experiment": "regret", "protocol": "theory",
                                     "method": m, "seed": int(s), "samples": T,
                                     "metric": metric,
                                     "value": float(np.asarray(arr[m])[i, k]) - best[i, k],
                                     "dim": d, "bound": bound(m, p, d, T),
                                     "comparator_loss": best[i, k]})
        df = pd.DataFrame(recs)
        rows.append(df)
        curves = pd.concat(rows, ignore_index=True)
        atomic_write_text(out / "curves.csv", curves.to_csv(index=False))  # after every d
    curves = pd.concat(rows, ignore_index=True)
    atomic_write_text(out / "curves.csv", curves.to_csv(index=False))
    atomic_write_text(out / "constants.json", json.dumps(
        {"stream": asdict(p), **p.constants(), "target": cfg.target,
         "seeds": list(cfg.seeds), "rounds": list(cfg.rounds), "dims": list(cfg.dims),
         "schedules": _schedules(cfg)}, indent=1))
    summary = exponents(curves, cfg.target)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))

    for path in plot_regret(curves, summary, out, cfg.target):
        say(f"wrote {path}")
    return summary


def _schedules(cfg: RegretConfig) -> dict:

    return {m: {str(d): {str(T): dict(zip(("mu", "delta"), schedule(m, cfg.stream, d, T)))
                         for T in cfg.rounds} for d in cfg.dims} for m in cfg.learners}


def _read_done(path: Path, cfg: RegretConfig) -> dict[int, pd.DataFrame]:
    """Dimensions already finished in ``path`` with exactly this config's seeds, rounds,
    learners and bounds (the bound column pins the stream constants)."""
    if not path.exists():
        return {}
    df = pd.read_csv(path)
    out = {}
    for d, g in df.groupby("dim"):
        if d not in cfg.dims:
            continue
        ok = (set(g.seed) == set(cfg.seeds) and set(g.samples) == set(cfg.rounds)
              and set(g.method) == set(cfg.learners))
        if ok:
            b = {(m, T): bound(m, cfg.stream, int(d), int(T)) for m in cfg.learners
                 for T in cfg.rounds}
            ok = all(math.isclose(r.bound, b[(r.method, r.samples)], rel_tol=1e-9)
                     for r in g.itertuples())
        if ok:
            out[int(d)] = g
    return out


def exponents(curves: pd.DataFrame, target: float) -> pd.DataFrame:
    """The fitted exponents with bootstrap intervals, beside the theory's."""
    rows = []
    for (m, metric), g in curves.groupby(["method", "metric"]):
        T_max = int(g.samples.max())
        for d, gd in g.groupby("dim"):
            wide = gd.pivot_table(index="seed", columns="samples", values="value")
            est, lo, hi = bootstrap_slope(wide.columns.to_numpy(float), wide.to_numpy(float))
            ratio = (gd.groupby("samples").value.mean() / gd.groupby("samples").bound.first())
            rows.append({"fit": "regret vs T", "method": m, "metric": metric, "dim": int(d),
                         "at": "", "measured": est, "lo": lo, "hi": hi,
                         "theory": THEORY[m]["T"], "theory_kind": "upper bound",
                         "max_regret_over_bound": float(ratio.max())})
        at = g[g.samples == T_max].pivot_table(index="seed", columns="dim", values="value")
        if at.shape[1] >= 2:
            est, lo, hi = bootstrap_slope(at.columns.to_numpy(float), at.to_numpy(float))
            gT = g[g.samples == T_max]
            ratio = gT.groupby("dim").value.mean() / gT.groupby("dim").bound.first()
            rows.append({"fit": "regret at T_max vs d", "method": m, "metric": metric,
                         "dim": "", "at": f"T = {T_max}", "measured": est, "lo": lo, "hi": hi,
                         "theory": THEORY[m]["d"], "theory_kind": "upper bound",
                         "max_regret_over_bound": float(ratio.max())})
        if metric == "regret_played" and g.dim.nunique() >= 2:
            rows.append(_rounds_row(g, m, metric, target))
    df = pd.DataFrame(rows)
    if not df.empty:
        df["verdict"] = [_verdict(r) for r in df.itertuples()]
    return df


TOLERANCE = 0.05  # exponents closer than this to the theory's count as equal


def _verdict(r) -> str:
    """How a measured exponent sits against the theorem's (an upper bound on the rate);
    an interval within TOLERANCE of it counts as consistent."""
    if not np.isfinite(r.measured):
        return "undetermined (fewer than two d reached the target within T_max)"
    if np.isfinite(r.lo) and r.lo - TOLERANCE <= r.theory <= r.hi + TOLERANCE:
        return "consistent with the bound's exponent"
    if np.isfinite(r.hi) and r.hi < r.theory:
        return "below the bound's exponent"
    return ("above the bound's exponent (the regret itself stays below the bound: see "
            "max_regret_over_bound)")


def _rounds_row(g: pd.DataFrame, m: str, metric: str, target: float) -> dict:
    """Rounds until the mean average regret R_T / T falls to ``target``, against d: the
    slope over the dimensions that reach it within the grid, bootstrapped over seeds."""

    dims = sorted(g.dim.unique())
    Ts = np.sort(g.samples.unique()).astype(float)
    cube = np.stack([g[g.dim == d].pivot_table(index="seed", columns="samples",
                                               values="value").to_numpy(float)
                     for d in dims], axis=1)  # (seeds, dims, T)
    crossings = [first_crossing(Ts, cube[:, j].mean(0) / Ts, target)
                 for j in range(len(dims))]
    use = [j for j, r in enumerate(crossings) if np.isfinite(r)]

    def stat(x, mean_flat):
        mc = mean_flat.reshape(cube.shape[1:])
        r = [first_crossing(Ts, mc[j] / Ts, target) for j in use]
        ok = [k for k, v in enumerate(r) if np.isfinite(v)]
        return slope(np.asarray(dims, float)[use][ok], np.asarray(r)[ok]) \
            if len(ok) >= 2 else math.nan

    if len(use) >= 2:
        est, lo, hi = bootstrap_slope(np.asarray(dims, float), cube.reshape(cube.shape[0], -1),
                                      stat=stat)
    else:
        est = lo = hi = math.nan

    def fmt(r):
        if not np.isfinite(r):
            return f"> {Ts[-1]:,.0f}"
        return f"<= {Ts[0]:,.0f}" if r <= Ts[0] else f"{r:,.0f}"

    return {"fit": "rounds to average regret vs d", "method": m, "metric": metric, "dim": "",
            "at": f"target {target:g}; rounds " + ", ".join(
                f"d={d}: {fmt(r)}" for d, r in zip(dims, crossings)),
            "measured": est, "lo": lo, "hi": hi, "theory": THEORY[m]["rounds"],
            "theory_kind": "upper bound (O(d^2 / eps^4) / O(1 / eps^4))",
            "max_regret_over_bound": math.nan}


# ---------------------------------------------------------------------------------------
# The command line


def _flags(p) -> None:
    p.add_argument("--dims", default=None, metavar="D1,D2,...",
                   help="dimensions (default 10,30,100,300,1000)")
    p.add_argument("--rounds", default=None, metavar="T1,T2,...",
                   help="horizons T, multiples of 1000 (default 1e3,3e3,...,1e6)")
    p.add_argument("--target", type=float, default=None,
                   help=f"the average regret for 'rounds to target' (default "
                        f"{RegretConfig.target})")
    p.add_argument("--seeds", type=seeds_arg, default=None,
                   help="a count (the paper's evaluation seeds 5488, 7151, ...) or a comma "
                        "list (default 10)")
    p.add_argument("--out", default=None, help="output directory (default results/regret)")
    p.add_argument("--quiet", action="store_true", help="no log lines")


def _command(args) -> int:
    seeds = args.seeds if args.seeds is not None else 10
    seeds = evaluation_seeds(seeds) if isinstance(seeds, int) else tuple(seeds)
    kw = {"seeds": seeds}
    if args.dims is not None:
        kw["dims"] = int_list("--dims", args.dims)
    if args.rounds is not None:
        kw["rounds"] = int_list("--rounds", args.rounds)
    if args.target is not None:
        kw["target"] = args.target
    cfg = RegretConfig(**kw)
    out = args.out or "results/regret"
    summary = run_regret(cfg, out, log=cli_log(args.quiet))
    cols = ["fit", "method", "metric", "dim", "measured", "lo", "hi", "theory", "verdict"]
    show = summary[summary.metric == "regret_played"][cols]
    with pd.option_context("display.width", 200, "display.max_colwidth", 60):
        print(show.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if not args.quiet:
        print(f"wrote {out}/curves.csv, summary.csv, constants.json and the figures",
              file=sys.stderr)
    return 0


REGRET = Experiment("regret", "theory", "regret", "regret", False, False, None, None,
                    flags=_flags, command=_command,
                    summary="the appendix's online learners (OGD, BGD, random search in "
                            "action space) against its regret bounds")
