"""The LQG experiment: samples until the stationary policy is within 5% of the optimum.

For each horizon H and method, all seeds run as one compiled program of the runner's
samples-to-threshold rule (``train.threshold_loop``): before every update the exact cost
J(K) is compared with J* (no sample cost, PROTOCOL Q26); the loop stops when the gap is
under the threshold ("reached"), when the next update would pass the budget
("censored"), or when J(K) or the learner's state (gain, Adam moments) is non-finite or
J(K) is above an optional ``divergence_factor`` times max(J(K0), J*) ("diverged").  H
is a traced argument, so a method compiles once for the whole sweep.

Outputs in the output directory: ``runs/lqr-dD-HH/PROTOCOL/METHOD/seedS-HASH.json``
(one per run), ``curves.csv`` (J(K) before every update, metric ``cost``),
``summary.csv`` (one row per method, horizon and seed), ``aggregate.csv`` (per method
and horizon), ``systems.csv`` (J*, J(K0), J(0) per seed and horizon), ``lqr.png`` and
``lqr-cost-H{H}.png``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from .. import rng
from ..cliargs import common_flags, int_list, integer, set_flag
from ..cliargs import log as cli_log
from ..config import (
    KEY_INSTANCE,
    ConfigError,
    _choice,
    _positive,
    check_budget,
    check_memory,
    coerce,
    coerce_top,
    config_hash,
    lqr_seeds,
    tuning_seeds_lqr,
    validate_run_parts,
)
from ..methods import build_episodic, methods_in
from ..pipeline import Spec, run_plan, run_record
from ..plots import figure_paths, plot_lqr_costs, plot_lqr_samples
from ..problems.lqr import LQRProblem, make_system, spectral_radius
from ..problems.protocols import LQRProtocol
from ..settings import check_tuning_seeds, code_identity, resolve_episodic, run_protocol
from ..store import Store, atomic_write_text, check_out_dir, expect_metrics
from ..sweep import check_executor
from ..train import Threshold, seed_stream, threshold_loop
from .base import Experiment


def plot_lqr(root: str | Path, out: str | Path | None = None) -> list[Path]:
    """``lqr[-PROTOCOL].png`` and ``lqr-cost-H{H}[-PROTOCOL].png`` from a store (``out``:
    as for :func:`plot_store`)."""

    root = Path(root)
    store = Store(root)
    summary = summary_table(store)
    if summary.empty:
        return []
    curves = store.curves()
    curves = curves[curves["experiment"] == EXPERIMENT]
    figs = []  # (name, draw(path))
    protocols = summary["protocol"].unique()
    for (protocol, dim, m), g in summary.groupby(["protocol", "dim", "action_dim"]):
        suffix = "" if len(protocols) == 1 else f"-{protocol}"
        agg = aggregate(g)
        n_seeds = g["seed"].nunique()
        budget = int(g["budget"].max())
        what = f"LQG d = {dim}" + (f", m = {m}" if m != 1 else "")
        figs.append((f"lqr{suffix}", lambda p, agg=agg, budget=budget, what=what,
                     protocol=protocol, n_seeds=n_seeds: plot_lqr_samples(
            agg, p, budget=budget,
            title=f"{what}: samples to 5% of J* ({protocol}, mean $\\pm$ SE, {n_seeds} seeds;"
                  "\nhollow = some runs censored at the budget: a lower bound)")))
        hs = sorted(g["horizon"].unique())
        h = 40 if 40 in hs else hs[0]
        c = curves[(curves["protocol"] == protocol) & (curves["horizon"] == h)
                   & (curves["dim"] == dim)]
        if not c.empty:
            figs.append((f"lqr-cost-H{h}{suffix}", lambda p, c=c, what=what, h=h,
                         protocol=protocol: plot_lqr_costs(
                c, p, title=f"{what}, H = {h}: cost gap before every update ({protocol})")))
    return [draw(path) for path, (_, draw) in zip(figure_paths(root, [f[0] for f in figs],
                                                               out), figs)]


STATUSES = ("reached", "censored", "diverged")
EXPERIMENT = "lqr"  # its name in the registry (experiments/) and in stored runs
expect_metrics(EXPERIMENT, "cost")
# the episodic methods the compiled loop runs (a view of the one registry, methods.METHODS)
LQR_METHODS = methods_in("episodic", compiled=True)


@dataclass(frozen=True)
class LQRConfig:
    dim: int
    action_dim: int
    horizons: tuple[int, ...]
    protocol_name: str
    protocol: LQRProtocol
    methods: dict[str, Any]
    seeds: tuple[int, ...]
    budget: int = 100_000
    # None: only a non-finite cost or gain is divergence.  A factor f also stops a run
    # whose J(K) exceeds f max(J(K0), J*).  Off by default: one wrong-signed Adam step
    # of REINFORCE raises J(K) by 1e3 at H = 10 and 1e50 at H = 160, and it recovers.
    divergence_factor: float | None = None
    rng: str = "philox"
    curve_horizon: int = 40

    def validate(self) -> None:
        _positive("dim", self.dim, integer=True)
        _positive("action_dim", self.action_dim, integer=True)
        check_budget(self.budget)
        if not self.horizons:
            raise ConfigError("horizons", "", "name at least one horizon")
        for h in self.horizons:
            _positive("horizons", h, integer=True)
        if len(set(self.horizons)) != len(self.horizons):
            raise ConfigError("horizons", list(self.horizons), "each horizon at most once")
        if self.divergence_factor is not None:
            _positive("divergence_factor", self.divergence_factor)
        _choice("rng", self.rng, ("philox", "threefry"))
        validate_run_parts(self.methods, self.seeds, self.protocol)
        d, m, h = self.dim, self.action_dim, max(self.horizons)
        trajectories = max([getattr(hp, "trajectories", 1) for hp in self.methods.values()]
                           + [getattr(hp, "num_directions", 1) * 2
                              for hp in self.methods.values()])
        # per seed: the system's d x d matrices (A, its eigenvectors, Riccati's P and the
        # covariance of J(K)), its m x m ones (R, B'PB and its inverse), Riccati's gains
        # and values at every step, and one update's rollouts (states and actions)
        size = "action_dim" if m * m > d * d else "dim"
        check_memory(8 * (6 * d * d + 2 * d * m + 4 * m * m + h * (d * d + m * d)
                          + trajectories * h * (d + 2 * m)), 0, len(self.seeds), size,
                     getattr(self, size))
        for name, hp in self.methods.items():
            learner = build_episodic(name, hp, self.protocol)
            for h in self.horizons:
                if learner.samples_per_update(h) > self.budget:
                    raise ConfigError("budget", self.budget,
                                      f"{name} needs {learner.samples_per_update(h)} samples "
                                      f"per update at H = {h}: raise the budget or drop H")

    def method_config(self, method: str, horizon: int) -> dict[str, Any]:
        return {
            **code_identity(method), "experiment": EXPERIMENT, "dim": self.dim,
            "action_dim": self.action_dim, "horizon": horizon,
            "protocol_name": self.protocol_name,
            "protocol": dataclasses.asdict(self.protocol), "method": method,
            "hyperparameters": dataclasses.asdict(self.methods[method]),
            "budget": self.budget, "divergence_factor": self.divergence_factor,
            "rng": self.rng,
        }


def _int_list(name: str, value) -> tuple[int, ...]:
    if isinstance(value, str):
        try:
            value = [int(v) for v in value.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(name, value, "expected a comma list of integers") from None
    return tuple(coerce(name, "int", v) for v in value)


def lqr_config(horizons: Sequence[int] | str | None = None, dim: int | None = None,
               action_dim: int | None = None, methods: Sequence[str] | str | None = None,
               seeds: int | Sequence[int] = 10, budget: int | None = None,
               protocol: str | None = None, sets: Sequence[str] = (),
               preset: str = "lqr") -> LQRConfig:
    """Resolve the LQR preset (plus ``--set`` overrides) into a validated LQRConfig
    (``protocol`` None: ``settings.run_protocol``)."""
    protocol = run_protocol(protocol, preset)
    p, hps, proto, top = resolve_episodic(preset, LQR, LQRProtocol, protocol, methods,
                                          LQR_METHODS, sets,
                                          ("divergence_factor", "rng", "curve_horizon"))
    exp = p.get("experiment", {})
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seed_list = lqr_seeds(seeds)
    else:
        seed_list = tuple(int(s) for s in seeds)
        if not seed_list:
            raise ConfigError("seeds", list(seeds), "name at least one seed")

    check_tuning_seeds(seed_list, p.get("tuning"))
    hs = _int_list("horizons", horizons if horizons is not None else exp.get("horizons"))
    top = coerce_top(LQRConfig, top)
    curve_h = top.pop("curve_horizon", coerce("curve_horizon", "int",
                                              exp.get("curve_horizon", 40)))
    if curve_h not in hs:
        curve_h = hs[0] if hs else curve_h
    cfg = LQRConfig(
        dim=coerce("dim", "int", dim if dim is not None else exp.get("dim", 100)),
        action_dim=coerce("action_dim", "int",
                          action_dim if action_dim is not None else exp.get("action_dim", 1)),
        horizons=hs, protocol_name=protocol, protocol=proto, methods=hps, seeds=seed_list,
        budget=coerce("budget", "int",
                      budget if budget is not None else exp.get("budget", 100_000)),
        curve_horizon=curve_h, **top)
    cfg.validate()
    return cfg


# ---------------------------------------------------------------------------------------
# The compiled loop


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    return jnp.stack([jax.random.key_data(jax.random.key(int(s))) for s in seeds])


@partial(jax.jit, static_argnums=(1, 2, 3, 4))
def build_systems(kds, dim, action_dim, protocol, h_max):
    """Systems, J*(1..h_max) and the spectral data for a batch of seed keys."""
    problem = LQRProblem.of(protocol)

    def one(kd):
        sys = make_system(seed_stream(kd, KEY_INSTANCE), dim, action_dim, protocol)
        return (sys, problem.optimal_costs(sys, h_max),
                spectral_radius(sys.A + sys.B @ sys.K0), jnp.max(jnp.abs(sys.s)))

    return jax.vmap(one)(kds)


def make_loop(learner, protocol, max_checks: int, divergence_factor: float | None,
              build=None):
    """The runner's samples-to-threshold loop (``train.threshold_loop``) on the LQG
    problem as ``protocol`` evaluates it: ``loop(systems, j_star, key_data, H, budget,
    points=None)``."""
    return threshold_loop(LQRProblem.of(protocol),
                          Threshold(protocol.threshold, max_checks, divergence_factor),
                          learner, build)


# ---------------------------------------------------------------------------------------
# Driver


def experiment_id(cfg: LQRConfig, horizon: int) -> str:
    m = "" if cfg.action_dim == 1 else f"-m{cfg.action_dim}"
    return f"lqr-d{cfg.dim}{m}-H{horizon}"


def systems_table(cfg: LQRConfig, systems, j_star_all, rho, max_eig) -> pd.DataFrame:
    cost = jax.jit(jax.vmap(LQRProblem.of(cfg.protocol).exact_cost, in_axes=(0, 0, None)))
    rows = []
    for h in cfg.horizons:
        jk0 = np.asarray(cost(systems, systems.K0, h))
        j0 = np.asarray(cost(systems, jnp.zeros_like(systems.K0), h))
        js = np.asarray(j_star_all[:, h - 1])
        for i, s in enumerate(cfg.seeds):
            rows.append({"protocol": cfg.protocol_name, "dim": cfg.dim,
                         "action_dim": cfg.action_dim, "seed": s, "horizon": h,
                         "optimal_cost": js[i], "k0_cost": jk0[i],
                         "zero_cost": j0[i], "zero_gap": (j0[i] - js[i]) / js[i],
                         "k0_gap": (jk0[i] - js[i]) / js[i],
                         "rho_closed_loop_k0": float(rho[i]), "max_eig_A": float(max_eig[i])})
    return pd.DataFrame(rows)


def run_lqr(cfg: LQRConfig, out: str | Path,
            log: Callable[[str], None] | None = None, executor: str = "inline",
            workers: int | None = None, ray_address: str | None = None) -> pd.DataFrame:
    """Run the sweep (skipping finished runs in ``out``); write tables; return summary.

    Each method is one job of the pipeline (``executor``: inline, processes, ray): every
    horizon and every unfinished seed of it, one compiled loop; a job's runs are written as
    soon as it returns, so an interruption loses at most the jobs in flight, and rerunning
    the same command resumes."""
    cfg.validate()
    check_executor(executor, workers, ray_address)
    out = check_out_dir(out)
    say = log or (lambda s: None)
    with rng.use(cfg.rng):
        kds, systems, j_star_all, rho, max_eig = _systems(cfg)
        sys_tab = systems_table(cfg, systems, j_star_all, rho, max_eig)
        _merge_csv(out / "systems.csv", sys_tab,
                   ["protocol", "dim", "action_dim", "seed", "horizon"])
        say(_q24_line(sys_tab, cfg))
        run_plan(PIPELINE, [cfg], out, executor=executor, workers=workers,
                 ray_address=ray_address, log=say, title="lqr")
    store = Store(out)
    everything = summary_table(store)  # the files cover every run in the store
    atomic_write_text(out / "summary.csv", everything.to_csv(index=False))
    atomic_write_text(out / "aggregate.csv", aggregate(everything).to_csv(index=False))
    return summary_table(store, cfg)


class _LQG(Spec):
    """LQG in the pipeline: a run is (method, horizon, seed); a job is every horizon and
    unfinished seed of one method, one compiled threshold loop (H is traced)."""

    worker = "actionspace.experiments.lqr:_method_job"
    checkpoints = False  # a job is one compiled loop per horizon: nothing to resume inside

    def points(self, cfg):
        return [(("horizon", h),) for h in cfg.horizons]

    def experiment_id(self, cfg, point):
        return experiment_id(cfg, dict(point)["horizon"])

    def method_config(self, cfg, method, point):
        return cfg.method_config(method, dict(point)["horizon"])

    def group_key(self, run):
        return (run.key[1], run.method, config_hash(run.cfg.method_config(run.method, 0)))

    def payload(self, runs, out):
        cfg = runs[0].cfg
        index = {s: i for i, s in enumerate(cfg.seeds)}
        todo: dict[int, list[int]] = {}
        for r in runs:
            todo.setdefault(dict(r.point)["horizon"], []).append(index[r.seed])
        return {"cfg": cfg, "method": runs[0].method, "todo": todo}

    def describe(self, runs):
        hs = sorted({dict(r.point)["horizon"] for r in runs})
        return f"{runs[0].method} H={','.join(map(str, hs))}"

    def done(self, runs, records):
        lines = []
        for h in sorted({r["config"]["horizon"] for r in records}):
            rs = [r for r in records if r["config"]["horizon"] == h]
            reached = sum(r["status"] == "reached" for r in rs)
            div = sum(r["status"] == "diverged" for r in rs)
            lines.append(f"{runs[0].method} H={h}: {len(rs)} seed(s), "
                         f"{rs[0]['samples_per_update']} samples/update, "
                         f"{sum(r['wall_s'] for r in rs):.1f}s; reached {reached}/{len(rs)}"
                         + (f", diverged {div}" if div else ""))
        return "\n".join(lines)


PIPELINE = _LQG()


def _systems(cfg: LQRConfig):
    kds = seed_keys(cfg.seeds)
    return (kds,) + tuple(build_systems(kds, cfg.dim, cfg.action_dim, cfg.protocol,
                                        max(cfg.horizons)))


def _method_job(payload: dict) -> list[dict]:
    """Worker: one method at every horizon, for the seeds not yet finished at each; the
    run records."""
    cfg, method, todo = payload["cfg"], payload["method"], payload["todo"]
    records = []
    with rng.use(cfg.rng):
        kds, systems, j_star_all, _, _ = _systems(cfg)
        learner = build_episodic(method, cfg.methods[method], cfg.protocol)
        max_checks = max(cfg.budget // learner.samples_per_update(h) for h in cfg.horizons) + 1
        loop = make_loop(learner, cfg.protocol, max_checks, cfg.divergence_factor)
        for h, idx in todo.items():
            ix = np.asarray(idx)
            sub = jax.tree_util.tree_map(lambda a, ix=ix: a[ix], systems)
            js = np.asarray(j_star_all[ix, h - 1])
            t0 = time.time()
            res = jax.block_until_ready(loop(sub, js, kds[ix], h, cfg.budget))
            e, used, reached, bad, costs, gains = (np.asarray(v) for v in res)
            wall, per = time.time() - t0, int(learner.samples_per_update(h))
            records += [_record(cfg, method, h, cfg.seeds[i], per, wall / len(idx), len(idx),
                                e[j], used[j], reached[j], bad[j], costs[j], gains[j], js[j])
                        for j, i in enumerate(idx)]
    return records


def _record(cfg, method, h, seed, per, wall, batch, e, used, reached, bad, costs, gain,
            j_star) -> dict:
    mcfg = cfg.method_config(method, h)
    status = "reached" if reached else ("diverged" if bad else "censored")
    n_checks = int(e) + 1
    return run_record(
        EXPERIMENT, experiment_id(cfg, h), cfg.protocol_name, method, int(seed), mcfg,
        config_hash(mcfg), status=status, metric="cost",
        samples=[k * per for k in range(n_checks)],
        values=[float(v) if np.isfinite(v) else None for v in costs[:n_checks]],
        samples_used=int(used), wall_s=wall,
        coords={"dim": cfg.dim, "action_dim": cfg.action_dim, "horizon": h},
        columns={"optimal_cost": float(j_star)}, updates=int(e),
        samples_to_threshold=int(used) if reached else None,
        diverged_at=int(used) if status == "diverged" else None, samples_per_update=per,
        optimal_cost=float(j_star), final_gain=gain.tolist(), batch_seeds=batch)


def _merge_csv(path: Path, new: pd.DataFrame, key: list[str]) -> None:
    """Write ``new`` into ``path``, replacing the rows with the same ``key``."""
    if path.exists():
        old = pd.read_csv(path)
        if set(key) <= set(old.columns):
            keys = set(map(tuple, new[key].to_numpy().tolist()))
            keep = [tuple(r) not in keys for r in old[key].to_numpy().tolist()]
            new = pd.concat([old[keep], new], ignore_index=True)
    atomic_write_text(path, new.to_csv(index=False))


def _q24_line(sys_tab: pd.DataFrame, cfg: LQRConfig) -> str:
    g = sys_tab["zero_gap"]
    inside = float((g.abs() < cfg.protocol.threshold).mean())
    return (f"K = 0 costs {100 * g.min():.2f}% to {100 * g.max():.2f}% above J* over these "
            f"systems ({100 * inside:.0f}% of (seed, H) within {100 * cfg.protocol.threshold:g}%"
            "): the task measures how fast a method removes K0's unstable part (Q24)")


def summary_table(store: Store, cfg: LQRConfig | None = None) -> pd.DataFrame:
    """One row per (method, horizon, seed) run in the store (filtered to ``cfg``'s)."""
    rows = []
    for r in store.read_runs():
        if r.get("experiment") != EXPERIMENT:
            continue
        c = r["config"]
        if cfg is not None and (c["dim"] != cfg.dim or c["action_dim"] != cfg.action_dim
                                or r["protocol"] != cfg.protocol_name
                                or r["method"] not in cfg.methods
                                or c["horizon"] not in cfg.horizons
                                or r["seed"] not in cfg.seeds
                                or r["config_hash"] != config_hash(
                                    cfg.method_config(r["method"], c["horizon"]))):
            continue
        vals = [v for v in r["values"] if v is not None]
        last = vals[-1] if vals else math.nan
        rows.append({
            "protocol": r["protocol"], "method": r["method"], "dim": c["dim"],
            "action_dim": c["action_dim"], "horizon": c["horizon"], "seed": r["seed"],
            "status": r["status"], "censored": r["status"] != "reached",
            "samples_to_threshold": r["samples_to_threshold"],
            "samples_used": r["samples_used"], "budget": c["budget"],
            "updates": r["updates"], "samples_per_update": r["samples_per_update"],
            "optimal_cost": r["optimal_cost"], "final_cost": last,
            "final_gap": (last - r["optimal_cost"]) / r["optimal_cost"],
            "max_gap": (max(vals) - r["optimal_cost"]) / r["optimal_cost"] if vals else math.nan,
            "wall_s": r["wall_s"], "config_hash": r["config_hash"],
        })
    cols = ["protocol", "method", "dim", "action_dim", "horizon", "seed", "status", "censored",
            "samples_to_threshold", "samples_used", "budget", "updates", "samples_per_update",
            "optimal_cost", "final_cost", "final_gap", "max_gap", "wall_s", "config_hash"]
    df = pd.DataFrame(rows, columns=cols)
    return df.sort_values(["protocol", "method", "horizon", "seed"], ignore_index=True)


def aggregate(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (protocol, method, dim, horizon, config): counts by status and statistics.

    A run that did not reach the threshold (censored or diverged) enters ``mean`` and
    ``se`` at the budget, so wherever ``n_censored`` > 0 they are lower bounds
    (``mean_is_lower_bound``).  ``median`` is reported only when more than half of the
    runs reached the threshold (a censored median is unknown), ``mean_reached`` only
    over the runs that reached it."""
    rows = []
    keys = [k for k in ("protocol", "method", "dim", "action_dim", "horizon", "config_hash")
            if k in summary.columns]
    for vals, g in summary.groupby(keys, sort=False):
        key = dict(zip(keys, vals))
        cap = g["budget"].astype(float)
        val = np.where(g["status"] == "reached", g["samples_to_threshold"].astype(float), cap)
        n = len(g)
        ok = g["status"] == "reached"
        med = float(np.median(val)) if ok.sum() > n / 2 else math.nan
        rows.append({
            **key, "n": n,
            "n_reached": int(ok.sum()), "n_censored": int((g["status"] == "censored").sum()),
            "n_diverged": int((g["status"] == "diverged").sum()),
            "censored_fraction": float(1 - ok.mean()),
            "mean": float(val.mean()),
            "se": float(val.std(ddof=0) / math.sqrt(n)),  # PROTOCOL 0.3: population std
            "mean_is_lower_bound": bool((~ok).any()),
            "median": med,
            "mean_reached": float(g.loc[ok, "samples_to_threshold"].mean()) if ok.any()
            else math.nan,
            "min": float(val.min()), "max": float(val.max()),
        })
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------
# The command line


def _flags(p) -> None:
    p.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="horizons (default 10,20,40,...,160)")
    p.add_argument("--dim", type=integer, default=None, help="state dimension (default 100)")
    p.add_argument("--action-dim", type=integer, default=None,
                   help="action dimension m (default 1)")
    common_flags(p, methods="ars_v1t, reinforce, exact",
                 seeds_help="a count (the authors' evaluation seeds 77402712, ... in order) "
                            "or a comma list of seeds (default 10)",
                 budget="the censoring budget in samples (default 100000)", out="results/lqr")
    set_flag(p, "divergence_factor, rng, curve_horizon")


def _command(args) -> int:
    cfg = lqr_config(args.horizons, args.dim, args.action_dim, args.methods,
                     10 if args.seeds is None else args.seeds, args.budget,
                     args.protocol, args.sets, preset=args.preset or "lqr")
    out = args.out or "results/lqr"
    log = cli_log(args.quiet)
    summary = run_lqr(cfg, out, log=log, executor=args.executor, workers=args.workers,
                      ray_address=args.ray_address)
    paths = plot_lqr(out)
    agg = aggregate(summary)
    cols = ["method", "horizon", "n", "n_reached", "n_censored", "n_diverged", "mean", "se",
            "median"]
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(agg[cols].to_string(index=False, float_format=lambda v: f"{v:,.0f}"))
    if log:
        log("mean and se count a run that did not reach the threshold at the budget (a lower "
            "bound); median only where more than half reached it")
        for p in paths:
            log(f"wrote {p}")
        log(f"wrote {out}/summary.csv, aggregate.csv, systems.csv, curves.csv, runs.csv")
    return 0


def _api(out, horizons=None, dim=None, methods=None, seeds=10, budget=None, protocol="faithful",
         sets=(), preset=None, log=None, executor="inline", workers=None, ray_address=None,
         **_):
    cfg = lqr_config(horizons, dim, None, methods, seeds, budget, protocol, sets,
                     preset=preset or "lqr")
    return run_lqr(cfg, out, log=log, executor=executor, workers=workers,
                   ray_address=ray_address)


def _tune_flags(p) -> None:
    p.add_argument("--dim", type=integer, default=None, help="state dimension (default 100)")
    h = p.add_mutually_exclusive_group()
    h.add_argument("--horizon", type=integer, default=None,
                   help="the tuning horizon H (default 50, Table V's)")
    h.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="tune at each of these horizons (each its own choice)")


def _tune_configs(methods=None, seeds=2, threshold=None, protocol="faithful", sets=(),
                  preset=None, dim=None, horizon=None, horizons=None, **_):
    hs = int_list("--horizons", horizons) if isinstance(horizons, str) else horizons
    return [lqr_config([h], dim, None, methods or ["ars_v1t"], seeds, threshold or 100_000,
                       protocol, sets, preset=preset or "lqr")
            for h in (hs or [horizon or 50])]


LQR = Experiment("lqr", "episodic", "threshold", "cost", False, False, ("ars_v1t", "reinforce"),
                 2, preset_keys=frozenset({"dim", "action_dim", "horizons", "budget", "seeds",
                                           "methods", "curve_horizon"}),
                 flags=_flags, command=_command, tune_flags=_tune_flags, api=_api,
                 seed_pool=lqr_seeds, tuning_pool=tuning_seeds_lqr,
                 tune_configs=_tune_configs,
                 summary="LQG: samples until the policy is within 5% of J*, against H")
