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
from typing import ClassVar

import jax
import numpy as np
import pandas as pd

from ..cliargs import int_list
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError, config_hash, evaluation_seeds
from ..pipeline import Spec, records_of, run_plan, run_record
from ..plots import _save, finish, pyplot
from ..problems.regret import StreamParams, make_stream
from ..settings import code_identity
from ..store import Store, atomic_write_text, check_out_dir, expect_metrics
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
    cmap = pyplot().get_cmap("viridis")
    colors = {d: cmap(i / max(len(dims) - 1, 1)) for i, d in enumerate(dims)}
    # regret vs T, one panel per learner
    fig, axes = pyplot().subplots(1, len(learners), figsize=(4.2 * len(learners), 3.8), dpi=110,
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
    fig, ax = pyplot().subplots(figsize=(5.2, 4.0), dpi=110)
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
    fig, ax = pyplot().subplots(figsize=(5.2, 4.0), dpi=110)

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
EXPERIMENT = "regret"
expect_metrics(EXPERIMENT, "regret_played")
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

    # what the pipeline reads of a config: the learners as its methods, one protocol
    protocol_name: ClassVar[str] = "theory"

    @property
    def methods(self) -> dict[str, None]:
        return dict.fromkeys(self.learners)

    def method_config(self, learner: str, dim: int) -> dict:
        """What determines one learner's regret curve at ``dim`` (hashed into its run id):
        the code, the stream, the horizons."""
        return {**code_identity(), "experiment": EXPERIMENT, "learner": learner, "dim": dim,
                "stream": asdict(self.stream), "rounds": list(self.rounds)}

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
    """Run every d (skipping the runs finished in ``out``'s store); write curves.csv,
    summary.csv, the figures; return the summary.  A run is one learner at one seed and
    one d (its regret at every T); a job is every learner and seed of one d, one vmapped
    pass over the stream."""
    cfg.validate()
    say = log or (lambda s: None)
    out = check_out_dir(out)
    p = cfg.stream
    say("stream constants: " + ", ".join(f"{k} = {v:g}" for k, v in p.constants().items()))
    runs = run_plan(PIPELINE, [cfg], out, log=say, title="regret")
    curves = _curves(records_of(Store(out), runs), cfg)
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


class _Regret(Spec):
    """The regret experiment in the pipeline: a run is (learner, seed, d); a job is every
    unfinished learner and seed of one d, one vmapped pass (``train.regret_loop``)."""

    worker = "actionspace.experiments.regret:_dim_job"
    checkpoints = False  # a pass is one compiled program: nothing to resume inside it

    def points(self, cfg):
        return [(("dim", d),) for d in cfg.dims]

    def experiment_id(self, cfg, point):
        return f"regret-d{dict(point)['dim']}"

    def method_config(self, cfg, method, point):
        return cfg.method_config(method, dict(point)["dim"])

    def group_key(self, run):
        return (run.point, config_hash(run.cfg.method_config("", 0)))

    def payload(self, runs, out):
        cfg = runs[0].cfg
        todo = {(r.method, r.seed) for r in runs}
        return {"cfg": cfg, "dim": dict(runs[0].point)["dim"],
                "learners": [m for m in cfg.learners if any(t[0] == m for t in todo)],
                "seeds": [s for s in cfg.seeds if any(t[1] == s for t in todo)]}

    def cost(self, runs):
        return float(len(runs) * dict(runs[0].point)["dim"] * max(runs[0].cfg.rounds))

    def describe(self, runs):
        return f"regret d={dict(runs[0].point)['dim']}"

    def done(self, runs, records):
        return (f"{self.describe(runs)}: {len(records)} runs "
                f"({records[0]['batch_seeds']} seeds) in {records[0]['pass_s']:.1f}s, "
                f"comparators in {records[0]['comparators_s']:.1f}s")


PIPELINE = _Regret()


def _dim_job(payload: dict) -> list[dict]:
    """Worker: every asked learner and seed at one d, one pass; their run records."""
    cfg, d, learners, seeds = (payload[k] for k in ("cfg", "dim", "learners", "seeds"))
    p = cfg.stream
    pt = (p.radius, p.feature_norm, p.noise, p.planted)
    keys = [jax.random.key(int(s)) for s in seeds]
    streams = jax.vmap(lambda k: make_stream(jax.random.fold_in(k, KEY_STREAM), d, p))(
        jax.numpy.stack(keys))
    lkeys = jax.numpy.stack([jax.random.fold_in(k, KEY_LEARNER) for k in keys])
    t0 = time.time()
    lp, lc, (S, b, c) = jax.block_until_ready(
        _compiled(d, tuple(learners), cfg.rounds, pt)(streams, lkeys))
    S, b, c = np.asarray(S), np.asarray(b), np.asarray(c)
    t1 = time.time()
    best = np.array([[best_in_ball(S[i, k], b[i, k], c[i, k], p.radius)[0]
                      for k in range(len(cfg.rounds))] for i in range(len(seeds))])
    t2 = time.time()
    want = {(k[2], k[3]) for k in payload["runs"]}
    records = []
    for m in learners:
        mcfg = cfg.method_config(m, d)
        for i, s in enumerate(seeds):
            if (m, int(s)) not in want:
                continue
            played = [float(np.asarray(lp[m])[i, k]) - best[i, k]
                      for k in range(len(cfg.rounds))]
            centres = [float(np.asarray(lc[m])[i, k]) - best[i, k]
                       for k in range(len(cfg.rounds))]
            records.append(run_record(
                EXPERIMENT, f"regret-d{d}", "theory", m, int(s), mcfg, config_hash(mcfg),
                status="finished", metric="regret_played", samples=list(cfg.rounds),
                values=played, samples_used=list(cfg.rounds),
                wall_s=(t2 - t0) / (len(learners) * len(seeds)), coords={"dim": d},
                regret=centres, bound=[bound(m, p, d, T) for T in cfg.rounds],
                comparator_loss=[float(v) for v in best[i]], batch_seeds=len(seeds),
                pass_s=t1 - t0, comparators_s=t2 - t1))
    return records


def _curves(records: list[dict], cfg: RegretConfig) -> pd.DataFrame:
    """curves.csv: one row per (d, learner, seed, T, metric), the regret of the centres
    (``regret``) and of the points played (``regret_played``), the bound, the comparator."""
    by = {(r["coords"]["dim"], r["method"], r["seed"]): r for r in records}
    rows = []
    for d in cfg.dims:
        for m in cfg.learners:
            for s in cfg.seeds:
                r = by[(d, m, int(s))]
                for k, T in enumerate(cfg.rounds):
                    for metric, vals in (("regret", r["regret"]), ("regret_played",
                                                                   r["values"])):
                        rows.append({"experiment": "regret", "protocol": "theory",
                                     "method": m, "seed": int(s), "samples": T,
                                     "metric": metric, "value": vals[k], "dim": d,
                                     "bound": r["bound"][k],
                                     "comparator_loss": r["comparator_loss"][k]})
    return pd.DataFrame(rows)


def _schedules(cfg: RegretConfig) -> dict:

    return {m: {str(d): {str(T): dict(zip(("mu", "delta"), schedule(m, cfg.stream, d, T)))
                         for T in cfg.rounds} for d in cfg.dims} for m in cfg.learners}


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
