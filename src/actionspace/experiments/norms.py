"""Experiment ``estimator-norms`` (appendix B): parameter-space vs action-space random
search for the policy gradient of a deterministic linear system, against d and H.

System: x_{t+1} = A x_t + B a_t, A = rho * (a random orthogonal matrix), so under
a = 0 every state has norm rho^(t-1) (rho = 1: norm-preserving; rho > 1: the unstable
case the appendix mentions); B ~ N(0, 1/d)^(d x m); a fixed x_1 on the unit sphere;
cost sum_t x_t'x_t + a_t'a_t; the linear policy a = w x evaluated at w = 0.

Estimators (one point, directions uniform on unit spheres, the paper's equations):

* parameter space (eq. parameter_space_rl): (n_w J(w + delta u) / delta) u, u on the
  sphere of R^(n_w), n_w = d m;
* action space (eq. action_space_rl): (H m J(a + delta u_H) / delta) X u_H, u_H on the
  sphere of R^(H m), a + delta u_H replayed open loop from x_1, X u_H = sum_t u_t x_t'
  over the visited states (at w = 0 open and closed loop agree, so this is unbiased
  for the smoothed objective's gradient);

each against the exact gradient jax.grad(J)(w).  Per (d, H) and seed (a new system per
seed): the mean norm, the bias ||E g - grad J||, and the mean squared error E||g - grad J||^2 over
``draws`` draws; the map shows the MSEs averaged over seeds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax import lax

from .. import rng
from ..cliargs import int_list, integer
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError, check_memory
from ..estimators.episodic import STATE_POLICY, ExAct, ExActParams
from ..plots import _save, pyplot
from ..problems.episodic import Episodic
from ..store import atomic_write_text, check_out_dir
from ..theory.fit import slope
from .base import Experiment


def plot_norms(df: pd.DataFrame, out: Path) -> list[Path]:
    """Heat maps of log10(MSE parameter / MSE action) over (d, H), one per rho, with
    the line H m = d; positive (red) = action space has the smaller error."""

    rhos = sorted(df.rho.unique())
    m = int(df.action_dim.iloc[0])
    fig, axes = pyplot().subplots(1, len(rhos), figsize=(5.0 * len(rhos), 4.2), dpi=110,
                             squeeze=False)
    for ax, rho in zip(axes[0], rhos):
        tab = ratio_table(df, rho)
        ds, hs = tab.index.to_numpy(float), tab.columns.to_numpy(float)
        v = tab.to_numpy(float)
        lim = max(np.nanmax(np.abs(v)), 1e-9)
        im = ax.pcolormesh(np.arange(len(hs) + 1), np.arange(len(ds) + 1), v, cmap="RdBu_r",
                           vmin=-min(lim, 6), vmax=min(lim, 6), shading="flat")
        for i in range(len(ds)):
            for j in range(len(hs)):
                ax.text(j + 0.5, i + 0.5, f"{v[i, j]:.1f}", ha="center", va="center",
                        fontsize=6)
        # the line H m = d in cell coordinates (log-interpolated positions)
        xs = np.interp(np.log(ds / m), np.log(hs), np.arange(len(hs))) + 0.5
        ax.plot(xs, np.arange(len(ds)) + 0.5, "k--", lw=1.2, label="H m = d")
        ax.set_xticks(np.arange(len(hs)) + 0.5, [f"{int(h)}" for h in hs])
        ax.set_yticks(np.arange(len(ds)) + 0.5, [f"{int(d)}" for d in ds])
        ax.set_xlabel("horizon H")
        ax.set_ylabel("state dimension d")
        ax.set_title(f"log10 MSE(parameter) / MSE(action), rho = {rho:g}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    return [_save(fig, out / "estimator-norms.png")]


GRID = (5, 10, 20, 50, 100, 200, 500)


@dataclass(frozen=True)
class NormsConfig:
    dims: tuple[int, ...] = GRID
    horizons: tuple[int, ...] = GRID
    action_dim: int = 1
    rhos: tuple[float, ...] = (1.0, 1.02)
    draws: int = 200
    delta: float = 0.01
    seeds: tuple[int, ...] = (0, 1)  # one random system per seed and cell

    def validate(self) -> None:
        for name, vals in (("dims", self.dims), ("horizons", self.horizons)):
            if not vals or any(not isinstance(v, int) or v < 1 for v in vals):
                raise ConfigError(name, list(vals), "positive integers")
        if not isinstance(self.action_dim, int) or self.action_dim < 1:
            raise ConfigError("action_dim", self.action_dim, "a positive integer")
        if not self.rhos or any(not r > 0 for r in self.rhos):
            raise ConfigError("rhos", list(self.rhos), "positive spectral radii")
        if not isinstance(self.draws, int) or self.draws < 2:
            raise ConfigError("draws", self.draws, "an integer >= 2")
        if not self.delta > 0:
            raise ConfigError("delta", self.delta, "must be positive")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError("seeds", list(self.seeds), "distinct, at least one")
        # one cell at a time: the draws' action-space directions (draws, H, m) and their
        # replays' states, traced for the longest H; a few copies live at once
        d, h, m = max(self.dims), max(self.horizons), self.action_dim
        check_memory(8.0 * 4 * self.draws * (h * (m + d) + m * d), 0, 1, "horizons",
                     f"{h} (with {self.draws} draws, d = {d}, m = {m})")


def make_system(key, d: int, m: int, rho: float):
    kA, kB, kx = jax.random.split(key, 3)
    Qo, R = jnp.linalg.qr(jax.random.normal(kA, (d, d), jnp.float64))
    Qo = Qo * jnp.sign(jnp.diag(R))  # Haar-distributed orthogonal
    B = jax.random.normal(kB, (d, m), jnp.float64) / jnp.sqrt(d)
    x1 = jax.random.normal(kx, (d,), jnp.float64)
    return rho * Qo, B, x1 / jnp.linalg.norm(x1)


class LinearSystem(Episodic):
    """x_{t+1} = A x_t + B a_t from the fixed x_1, no noise, reward -(x'x + a'a): the
    appendix's deterministic system as an episodic problem (instance (A, B, x_1)), so
    both estimators below get their rollouts from the shared oracles."""

    name = "linear-system"

    def reset(self, inst, key, n: int):
        return jnp.broadcast_to(inst[2], (n,) + inst[2].shape)

    def noise(self, inst, key, t, n: int):
        return jnp.zeros((n,) + inst[2].shape, inst[2].dtype)

    def step(self, inst, x, a, xi):
        A, B, _ = inst
        return x @ A.T + a @ B.T + xi, -(jnp.sum(x * x, -1) + jnp.sum(a * a, -1))


SYSTEM = LinearSystem()


def _sphere_masked(key, n, h_max, m, H):
    g = rng.normal(key, (n, h_max, m), jnp.float64)
    g = jnp.where((jnp.arange(h_max) < H)[None, :, None], g, 0.0)
    return g / jnp.sqrt(jnp.sum(g**2, axis=(1, 2), keepdims=True))


@partial(jax.jit, static_argnums=(1, 2, 3, 4))
def cell(key, d: int, m: int, h_max: int, draws: int, H, rho, delta):
    """The statistics of both estimators at one (d, H) (H traced, up to h_max)."""
    A, B, x1 = make_system(jax.random.fold_in(key, 0), d, m, 1.0)
    A = rho * A
    oracle = SYSTEM.oracle((A, B, x1))
    unused = jax.random.key(0)  # the system has no randomness of its own
    w = jnp.zeros((m, d))
    grad = jax.grad(lambda w_: _cost_scan(A, B, x1, w_, H, h_max))(w)
    J0 = -oracle.returns(STATE_POLICY.apply_each, w[None], None, unused, H).returns[0]
    # parameter space: J(w + delta u) of each direction, one rollout each (its oracle)
    U = rng.normal(jax.random.fold_in(key, 1), (draws, m, d), jnp.float64)
    U = U / jnp.sqrt(jnp.sum(U**2, axis=(1, 2), keepdims=True))
    Jp = -oracle.returns(STATE_POLICY.apply_each, w + delta * U, None, unused, H).returns
    Gp = (m * d) * (Jp / delta)[:, None, None] * U  # eq:parameter_space_rl
    # action space: the base rollout of w, its action sequence perturbed by delta v and
    # replayed open loop (ExAct's one-point replay, eq. action_space_rl), and
    # X u_H = sum_t v_t x_t' accumulated over the base's states (the replay oracle)
    V = _sphere_masked(jax.random.fold_in(key, 2), draws, h_max, m, H)
    ex = ExAct(ExActParams(perturbation=delta, num_directions=draws,
                           num_top_directions=draws),
               one_point=True, replay="open_loop")
    fb = oracle.replays(ex.base, lambda params, t: params[1][:, t], ex.perturb, ex.observe,
                        jnp.zeros((draws, m, d)), (w, V), draws, unused, H, True)
    Ja = -fb.rr
    Ga = (H * m) * (Ja / delta)[:, None, None] * fb.acc  # eq:action_space_rl

    def stats(G):
        err = G - grad
        return (jnp.mean(jnp.sqrt(jnp.sum(G**2, axis=(1, 2)))),
                jnp.sqrt(jnp.sum((jnp.mean(G, 0) - grad) ** 2)),
                jnp.mean(jnp.sum(err**2, axis=(1, 2))))

    x_norm = jnp.sqrt(J0)  # at w = 0 the actions are 0: J0 = sum_t ||x_t||^2 = ||X||^2
    return stats(Gp), stats(Ga), jnp.sqrt(jnp.sum(grad**2)), J0, x_norm


def _cost_scan(A, B, x1, w, H, h_max):
    """J(w) over H steps with a static-length scan (reverse-mode differentiable, masked at
    H): the exact gradient the estimators are measured against."""
    def body(c, t):
        x, J = c
        a = w @ x
        live = t < H
        return (jnp.where(live, A @ x + B @ a, x), J + jnp.where(live, x @ x + a @ a, 0.0)), None

    (_, J), _ = lax.scan(body, (x1, jnp.zeros(())), jnp.arange(h_max))
    return J


def run_norms(cfg: NormsConfig, out: str | Path,
              log: Callable[[str], None] | None = None) -> pd.DataFrame:
    cfg.validate()
    say = log or (lambda s: None)
    out = check_out_dir(out)
    h_max = max(cfg.horizons)
    rows = []
    t0 = time.time()
    for rho in cfg.rhos:
        for d in cfg.dims:
            for H in cfg.horizons:
                for seed in cfg.seeds:
                    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), d), H)
                    rows += _cell_rows(key, cfg, d, H, h_max, rho, seed)
        say(f"estimator-norms rho={rho:g}: {len(cfg.dims)} x {len(cfg.horizons)} cells, "
            f"{cfg.draws} draws each, {time.time() - t0:.1f}s so far")
    df = pd.DataFrame(rows)
    atomic_write_text(out / "norms.csv", df.to_csv(index=False))
    summary = crossover(df)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))

    for p in plot_norms(df, out):
        say(f"wrote {p}")
    return summary


def _cell_rows(key, cfg: NormsConfig, d: int, H: int, h_max: int, rho: float, seed: int):
    (pn, pb, pm), (an, ab, am), gn, J0, xn = jax.block_until_ready(
        cell(key, d, cfg.action_dim, h_max, cfg.draws, H, rho, cfg.delta))
    base = {"rho": rho, "dim": d, "horizon": H, "action_dim": cfg.action_dim, "seed": seed,
            "grad_norm": float(gn), "cost": float(J0), "states_norm": float(xn)}
    return [{**base, "estimator": "parameter", "mean_norm": float(pn), "bias": float(pb),
             "mse": float(pm)},
            {**base, "estimator": "action", "mean_norm": float(an), "bias": float(ab),
             "mse": float(am)}]


def ratio_table(df: pd.DataFrame, rho: float) -> pd.DataFrame:
    """log10(MSE parameter / MSE action), MSEs averaged over seeds; rows d, columns H."""
    g = df[df.rho == rho]
    wide = g.pivot_table(index=["dim", "horizon"], columns="estimator", values="mse",
                         aggfunc="mean")
    r = np.log10(wide["parameter"] / wide["action"])
    return r.unstack("horizon")


def crossover(df: pd.DataFrame) -> pd.DataFrame:
    """Per rho and d: the horizon H* where the two MSEs are equal (log-log interpolated
    along H), and the slope of log H* on log d (the appendix: H* m = d, slope 1)."""

    rows = []
    for rho in sorted(df.rho.unique()):
        tab = ratio_table(df, rho)
        m = int(df.action_dim.iloc[0])
        hs = tab.columns.to_numpy(float)
        stars = []
        for d, row in tab.iterrows():
            v = row.to_numpy(float)
            h_star = math.nan
            for i in range(len(v) - 1):
                if v[i] > 0 >= v[i + 1]:  # parameter worse below H*, better above
                    f = v[i] / (v[i] - v[i + 1])
                    h_star = float(np.exp(np.log(hs[i]) + f * (np.log(hs[i + 1]) - np.log(hs[i]))))
                    break
            stars.append((int(d), h_star))
            rows.append({"rho": rho, "dim": int(d), "crossover_horizon": h_star,
                         "crossover_times_m_over_d": h_star * m / d if np.isfinite(h_star)
                         else math.nan,
                         "log10_ratio_min": float(np.nanmin(v)),
                         "log10_ratio_max": float(np.nanmax(v))})
        ds = [d for d, h in stars if np.isfinite(h)]
        hs_ = [h for _, h in stars if np.isfinite(h)]
        rows.append({"rho": rho, "dim": "all", "crossover_horizon": math.nan,
                     "crossover_times_m_over_d": math.nan,
                     "slope_log_Hstar_vs_log_d": slope(ds, hs_) if len(ds) >= 2 else math.nan,
                     "theory_slope": 1.0})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------
# The command line


def _flags(p) -> None:
    p.add_argument("--dims", default=None, metavar="D1,D2,...",
                   help="state dimensions (default 5,10,...,500)")
    p.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="horizons (default 5,10,...,500)")
    p.add_argument("--action-dim", type=integer, default=None,
                   help="action dimension m (default 1)")
    p.add_argument("--seeds", type=seeds_arg, default=None,
                   help="a count (systems 0, 1, ...) or a comma list (default 2 systems per "
                        "cell)")
    p.add_argument("--out", default=None,
                   help="output directory (default results/estimator-norms)")
    p.add_argument("--quiet", action="store_true", help="no log lines")


def _command(args) -> int:
    kw = {}
    if args.dims is not None:
        kw["dims"] = int_list("--dims", args.dims)
    if args.horizons is not None:
        kw["horizons"] = int_list("--horizons", args.horizons)
    if args.action_dim is not None:
        kw["action_dim"] = args.action_dim
    if args.seeds is not None:
        kw["seeds"] = tuple(range(args.seeds)) if isinstance(args.seeds, int) \
            else tuple(args.seeds)
    cfg = NormsConfig(**kw)
    summary = run_norms(cfg, args.out or "results/estimator-norms", log=cli_log(args.quiet))
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    return 0


NORMS = Experiment("estimator-norms", "theory", "cells", "mse", False, False, None, None,
                   flags=_flags, command=_command,
                   summary="appendix B: parameter- against action-space gradient estimates of "
                           "a linear system, over d and H")
