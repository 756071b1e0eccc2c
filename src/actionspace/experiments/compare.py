"""``actionspace compare``: the whole protocol on one task, and its verdict.

For each method and each horizon asked: tune on the tuning seeds (never the evaluation
seeds) over a grid (``default``: the step size, the perturbation and the direction
counts on log-spaced values around the preset's; ``code`` or ``FILE.toml`` as for
``tune``), pick the best point by the tuning score, then run the evaluation seeds with
the chosen settings, and read the final returns:

* per horizon, the methods ranked by mean final return with 95% bootstrap intervals;
* the difference between the best parameter-space and the best action-space method,
  with its 95% interval, and one sentence: apart, or not separated at this many seeds
  (and about how many would separate a difference of this size, from the spread seen);
* the crossover H* over the horizons (``crossover.csv`` of the evaluation);
* whether tuning chose a point at the edge of its grid (then the grid may be too narrow).

``OUT/tune/`` is the tuner's folder (``tuning.md``, ``tuned.toml``: the chosen settings,
a preset ``run gym --preset`` accepts), ``OUT/eval/`` the evaluation's (``run gym``'s
files), and ``OUT/verdict.md``, ``verdict.csv``, ``verdict.html`` (figures embedded).
Both stages resume from their stores: an interrupted comparison rerun with the same
command gives the same verdict.

Tuning cost: each tuning run gets the evaluation's per-run budget, unless that would
pass ``tuning_budget`` (default: the evaluation's environment steps); then each tuning
run is shortened to fit, and refused if that is shorter than one update.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from ..cliargs import command_line, executor_flags, int_list, integer, policy_flags, set_flag
from ..cliargs import log as cli_log
from ..cliargs import seeds as seeds_arg
from ..config import ConfigError, load_preset, parse_sets
from ..envs.faults import check_reset, check_step
from ..envs.make import JaxEpisodicEnv, make_env
from ..html import to_html
from ..methods import METHODS
from ..policyspec import check_sweep_sets, parse_policies, parse_policy
from ..stats import diff_ci
from ..store import Store, atomic_write_text, check_out_dir
from ..sweep import Progress
from ..tune.grids import tuning_seeds as tuning_seed_list
from .daxis import crossover_d, crossover_d_sentence, plot_map, policy_table
from .gym import GYM, action_size, gym_config, run_gym, run_gym_horizons, summary_table
from .horizons import crossover, crossover_sentence, finals, horizon_table, improved
from .sizing import TuningStage

DEFAULT_METHODS = ("ars_v1t", "ars_v2t", "reinforce", "exact")


def compare(env: str, out: str | Path, *, env_kwargs: dict | str | None = None,
            horizons: Sequence[int] | None = None, methods: Sequence[str] | str | None = None,
            seeds: int | Sequence[int] = 5, tuning_seeds: int | Sequence[int] | None = None,
            budget: int | None = None, tuning_budget: int | None = None,
            grid: str = "default", protocol: str = "corrected", sets: Sequence[str] = (),
            executor: str = "inline", workers: int | None = None,
            ray_address: str | None = None, log: Callable[[str], None] | None = None,
            command: str = "", progress: bool = True, preset: str = "gym",
            widen: int = 2) -> tuple[pd.DataFrame, list[Path]]:
    """Tune every method on the tuning seeds, evaluate the chosen settings on the
    evaluation seeds, write the verdict; returns (the verdict table, the files written).
    ``progress``: one bar for the whole protocol on a terminal (runs done of all, the
    time left from the rate so far); ``preset``: the settings to start from (the gym
    preset, ``followup``, or a FILE.toml); ``widen``: rounds that widen the default grid
    where a chosen point sits at its edge (``sizing``)."""
    table, paths, _ = _compare(env, out, env_kwargs=env_kwargs, horizons=horizons,
                               methods=methods, seeds=seeds, tuning_seeds=tuning_seeds,
                               budget=budget, tuning_budget=tuning_budget, grid=grid,
                               protocol=protocol, sets=sets, executor=executor,
                               workers=workers, ray_address=ray_address, log=log,
                               command=command, progress=progress, preset=preset,
                               widen=widen)
    return table, paths


def _compare(env, out, *, env_kwargs, horizons, methods, seeds, tuning_seeds, budget,
             tuning_budget, grid, protocol, sets, executor, workers, ray_address, log,
             command, progress, preset, widen, check_only=False):
    """:func:`compare`, and the evaluation runs' summary (``gym.summary_table``).
    ``check_only``: refuse bad settings as the real call would, then return None."""
    say = log or (lambda s: None)
    sets = _protocol_sets(protocol, sets)
    methods = list(DEFAULT_METHODS) if methods is None else methods
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    hs = list(horizons) if horizons else [None]

    def configs(methods):
        return [gym_config(env, env_kwargs, h, methods=methods, seeds=seeds, budget=budget,
                           protocol=protocol, sets=sets, preset=preset) for h in hs]

    # every setting checked before any work: the environment, its spaces, the methods
    # that can run on it, the budget, the seeds; then whether its replays meet the same
    # states (ExAct's need)
    cfgs = configs(methods)
    methods, notes = _replayable(env, env_kwargs, list(cfgs[0].methods), cfgs[0].horizon)
    if notes:
        cfgs = configs(methods)
    hs = [c.horizon for c in cfgs]
    tseeds = tuning_seed_list(GYM, tuning_seeds)
    stage = TuningStage(cfgs, tseeds, grid, sets, tuning_budget, preset, widen)
    if check_only:
        return None
    out = check_out_dir(out)
    say(f"compare {env}: {len(cfgs[0].methods)} methods x {len(hs)} horizon(s); tuning on "
        f"seeds {', '.join(map(str, tseeds))}: {stage.runs} runs at {stage.steps:,} steps "
        f"({stage.cap:,} planned in all, widening rounds included; each run may pass its "
        f"share by less than one update), then {len(cfgs[0].seeds)} evaluation seeds at "
        f"{cfgs[0].budget:,} steps a run")
    base = _base_preset(out, preset, cfgs[0], sets, hs if horizons else None,
                        stage.base_tables())
    eval_runs = sum(len(c.methods) * len(c.seeds) for c in cfgs)
    bar = Progress("compare: tuning", enabled=progress, total_runs=stage.runs + eval_runs,
                   total_samples=stage.runs * stage.steps + stage.evaluation)
    ex = dict(executor=executor, workers=workers, ray_address=ray_address)
    try:  # the two stages, each resumed from its store
        stage.run(out / "tune", bar, say, methods=list(cfgs[0].methods), protocol=protocol,
                  preset=str(base), **ex, command=command, env=env, env_kwargs=env_kwargs,
                  horizons=hs if horizons else None)
        tuned = out / "tune" / "tuned.toml"
        if not tuned.exists():
            raise ConfigError("grid", grid, "every point of some method's grid diverged on "
                              f"the tuning seeds (see {out / 'tune' / 'tuning.md'}): no "
                              "setting to evaluate; give a --grid FILE.toml with smaller "
                              "steps")
        evals = [gym_config(env, env_kwargs, h, methods=list(c.methods), seeds=seeds,
                            budget=c.budget, protocol=protocol, sets=sets, preset=str(tuned))
                 for h, c in zip(hs, cfgs)]
        bar.stage("compare: evaluation")
        ev = out / "eval"
        if len(evals) > 1:
            run_gym_horizons(evals, ev, log=say, bar=bar, **ex)
        else:
            run_gym(evals[0], ev, log=say, bar=bar, **ex)
    finally:
        bar.close()
    summary = pd.concat([summary_table(Store(ev), c, policies=True) for c in evals],
                        ignore_index=True)
    tuning = json.loads((out / "tune" / "tuning.json").read_text())
    table = verdict_table(summary)
    cross = _crossover(table, evals) if len(evals) > 1 else []
    paths = write_verdict(out, env, table, summary, cross, tuning, evals, command, notes)
    for line in (out / "verdict.md").read_text().splitlines():
        if line.startswith("- At H"):
            say(line[2:])
    return table, paths, summary


def compare_policies(env: str, out: str | Path, policies: Sequence[str] | str, *,
                     sets: Sequence[str] = (), log: Callable[[str], None] | None = None,
                     **kw) -> tuple[pd.DataFrame, list[dict], list[Path]]:
    """:func:`compare` once per policy class (``OUT/POLICY/``: each tuned on the tuning
    seeds for that policy, as the follow-up tuned per horizon), then the d axis over
    their evaluations: ``OUT/policies.csv``, ``crossover-d.csv``, ``map.png`` and
    ``policies.md``.  Returns (the policy table, the d* rows, the files written)."""
    specs = parse_policies(policies)
    check_sweep_sets(sets)
    args = {k: v for k, v in {**COMPARE_DEFAULTS, **kw, "log": log}.items() if k != "sets"}
    for spec in specs:  # every class checked (a file of yours called) before any work
        _compare(env, out, **args, sets=[*sets, f"run.policy={spec.text}"], check_only=True)
    out = check_out_dir(out)
    subs, summaries = [], []
    for spec in specs:
        sub = out / (spec.slug or "linear")
        if log:
            log(f"=== policy {spec.text}: {sub}")
        _, _, summary = _compare(env, sub, **args, sets=[*sets, f"run.policy={spec.text}"])
        subs.append(sub)
        summaries.append(summary)
    table = policy_table(pd.concat(summaries, ignore_index=True))
    cross = crossover_d(table, action_size(env, kw.get("env_kwargs")))
    atomic_write_text(out / "policies.csv", table.to_csv(index=False))
    atomic_write_text(out / "crossover-d.csv", pd.DataFrame(cross).to_csv(index=False))
    plot_map(table, out / "map.png", env)
    lines = [f"# How big may the policy be? {env}", "",
             "Each policy class was compared on its own (tuned on the tuning seeds, then "
             "evaluated): " + ", ".join(f"[{sp.text}]({sub.name}/verdict.md)"
                                        for sp, sub in zip(specs, subs, strict=True)) + ".",
             "", *(f"- {crossover_d_sentence(r)}" for r in cross), "",
             "![which exploration is ahead](map.png)", ""]
    atomic_write_text(out / "policies.md", "\n".join(lines))
    return table, cross, [out / "policies.md", out / "policies.csv", out / "crossover-d.csv",
                          out / "map.png"]


# compare's keyword defaults, which compare_policies passes on to _compare
COMPARE_DEFAULTS = {k: p.default for k, p in inspect.signature(compare).parameters.items()
                    if p.kind is inspect.Parameter.KEYWORD_ONLY}


# What compare adds to the corrected protocol unless --set says otherwise: REINFORCE
# subtracts the batch's mean return, the usual baseline (ARS and ExAct normalise by
# sigma_R; docs/protocol.md 5C.1 has what it changes on InvertedPendulum-v5)
COMPARE_PROTOCOL = {"reinforce_baseline": "batch_mean"}


def _protocol_sets(protocol: str, sets: Sequence[str]) -> list[str]:
    """``sets`` with ``COMPARE_PROTOCOL``'s values the user did not set (under
    ``corrected`` only: ``faithful`` stays the authors' code)."""
    if protocol != "corrected":
        return list(sets)
    given = {str(x).split("=", 1)[0].strip() for x in sets}
    return [*sets, *(f"protocol.{k}={v}" for k, v in COMPARE_PROTOCOL.items()
                     if f"protocol.{k}" not in given)]


def _base_preset(out: Path, preset: str, cfg, sets, horizons: list[int] | None,
                 tables: dict) -> Path:
    """``OUT/compare.toml``, the preset that tuning starts from and ``tuned.toml`` builds
    on: ``preset`` (the gym preset by default) with the evaluation's budget and seeds,
    the ``run.*`` and ``protocol.*`` values of ``--set``, and ``budget_rule = "used"``
    unless one was set (on an environment whose episodes end early, the worst-case rule
    stops ARS, whose update is the largest, with up to 2 N H steps of its budget left:
    no fair race).
    ``tables``: method settings on top (``TuningStage.base_tables``)."""
    p = load_preset(preset)
    exp = p.setdefault("experiment", {})
    exp.pop("horizon", None)
    exp.pop("horizons", None)
    exp.update(budget=cfg.budget, seeds=list(cfg.seeds), methods=list(cfg.methods),
               budget_rule="used")
    if horizons:
        exp.update({"horizon": horizons[0]} if len(horizons) == 1 else {"horizons": horizons})
    for section, key, value in parse_sets(list(sets)):
        if section == "run":
            exp[key] = value
        elif section == "protocol":
            p.setdefault("protocol", {}).setdefault(cfg.protocol_name, {})[key] = value
    for m, t in tables.items():
        p.setdefault("methods", {}).setdefault(m, {}).update(t)
    path = out / "compare.toml"
    atomic_write_text(path, "# Written by `actionspace compare`: the preset its tuning starts "
                      "from (tune/tuned.toml adds the chosen settings).\n" + tomli_w.dumps(p))
    return path


def _replayable(env: str, env_kwargs, methods: list[str], horizon) -> tuple[list, list]:
    """(the methods to compare, notes): ExAct's replays need an environment whose
    ``reset(seed)`` fixes its start and all of its noise; where two episodes from one
    seed with the same actions meet different states, the replay-level methods are
    dropped with a note (refused when they are all that was asked)."""
    replay = [m for m in methods if m in METHODS and METHODS[m].level == "replay"]
    if not replay:
        return methods, []
    e = make_env(env, env_kwargs if not isinstance(env_kwargs, str) else json.loads(env_kwargs))
    try:
        if isinstance(e, JaxEpisodicEnv):  # a JAX problem: its replays are exact
            return methods, []
        H = int(horizon or getattr(e.spec, "max_episode_steps", None) or 50)
        a = np.clip(np.zeros(e.action_space.shape), e.action_space.low, e.action_space.high)
        runs = []
        for _ in range(2):
            x, xs = check_reset(e, 12345, env, e.observation_space.shape), []
            for t in range(min(H, 200)):
                xs.append(x)
                x, _, term, trunc = check_step(e, a.astype(e.action_space.dtype), env, t,
                                               12345, e.observation_space.shape)
                if term or trunc:
                    break
            runs.append(np.array(xs))
    finally:
        e.close()
    if runs[0].shape == runs[1].shape and np.array_equal(runs[0], runs[1]):
        return methods, []
    note = (f"{', '.join(replay)} left out: two episodes of {env} from reset(seed=12345) "
            "with the same actions met different states, and ExAct's replays need a reset "
            "that fixes the start and all of the noise")
    kept = [m for m in methods if m not in replay]
    if not kept:
        raise ConfigError("methods", ",".join(methods), note)
    return kept, [note]


def verdict_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Per (H, method): the horizon table's seeds, mean final return, its 95% bootstrap
    interval, median and diverged runs (left out of the mean), with the method's space
    (parameter / action), the seeds' std and its rank at that H (1: the highest mean)."""
    t = horizon_table(summary)
    t["space"] = [METHODS[m].space for m in t.method]
    t["std"] = [float(np.std(x, ddof=1)) if x.size > 1 else math.nan for x in (
        finals(summary[(summary.method == m) & (summary.horizon == h)])
        for m, h in zip(t.method, t.horizon))]
    t["rank"] = t.groupby("horizon")["mean"].rank(ascending=False, method="min")
    return t.sort_values(["horizon", "rank", "method"], ignore_index=True)


def gap_rows(table: pd.DataFrame, summary: pd.DataFrame) -> list[dict]:
    """Per H: the best parameter-space method against the best action-space one (by
    mean), their difference (parameter - action) with its 95% interval, and the
    sentence that reads it (the lead of whichever is ahead, with its interval)."""
    rows = []
    for h, t in table.groupby("horizon"):
        par, act = t[t.space == "parameter"], t[t.space == "action"]
        if par.empty or act.empty or not (np.isfinite(par["mean"]).any()
                                          and np.isfinite(act["mean"]).any()):
            continue
        p = par.loc[par["mean"].idxmax()]
        a = act.loc[act["mean"].idxmax()]
        xa, xp = (finals(summary[(summary.horizon == h) & (summary.method == m)])
                  for m in (a.method, p.method))
        d, lo, hi = diff_ci(xa, xp)  # mean(parameter) - mean(action)
        rows.append({"horizon": int(h), "parameter_method": p.method,
                     "action_method": a.method, "difference": d, "ci_lo": lo, "ci_hi": hi,
                     "seeds": int(min(xa.size, xp.size)),
                     "sentence": _sentence(int(h), d, lo, hi, xa, xp)})
    return rows


TIE = 1e-6  # a difference (and its interval) this small next to the returns is a tie


def _sentence(h: int, d: float, lo: float, hi: float, xa, xp) -> str:
    if np.unique(np.concatenate([xa, xp])).size == 1:
        return (f"at H = {h}, parameter and action space tie: both reach {xa[0]:.4g} on "
                f"every seed")
    scale = max(1.0, float(np.max(np.abs(np.concatenate([xa, xp])))))
    if abs(d) <= TIE * scale and max(abs(lo), abs(hi)) <= TIE * scale:
        return (f"at H = {h}, parameter and action space tie: the difference, {d:.4g} "
                f"[{lo:.4g}, {hi:.4g}], is below {TIE:g} of the returns' scale")
    ahead = "parameter space" if d > 0 else "action space"
    if d < 0:  # the interval of the lead: action - parameter
        lo, hi = -hi, -lo
    n = min(len(xa), len(xp))
    head = f"at H = {h}, {ahead} ahead by {abs(d):.4g} [{lo:.4g}, {hi:.4g}]"
    if n < 2:
        return f"{head}: one seed, no interval to tell them apart"
    if lo > 0 or hi < 0:
        return f"{head}: the intervals are apart"
    var = np.var(xa, ddof=1) + np.var(xp, ddof=1)
    if d == 0 or not math.isfinite(var):
        return f"{head}: not separated at {n} seeds"
    need = math.ceil(1.96 ** 2 * var / d ** 2)  # seeds a side for a 95% interval to clear 0
    if need > 10_000:
        return (f"{head}: not separated at {n} seeds; a difference this small next to the "
                "spread seen would take more than 10,000 seeds a side to separate")
    return (f"{head}: not separated at {n} seeds; about {max(need, n + 1):,} seeds a side "
            "would separate a difference of this size, from the spread seen")


def _crossover(table: pd.DataFrame, evals) -> list[dict]:
    e = evals[0]
    env = make_env(e.env, e.env_kwargs)
    try:
        d, m = env.observation_space.shape[0], env.action_space.shape[0]
    finally:
        env.close()
    return crossover(table, d + int(e.bias), m)


def _flat(curves: Path, evals) -> dict[tuple[str, int], float]:
    """(method, H) -> the starting return, for each evaluated method whose mean return
    never rose above its start at that horizon."""
    c = pd.read_csv(curves) if curves.exists() else pd.DataFrame()
    if c.empty:
        return {}
    return {(m, int(e.horizon)): start for e in evals for m, (up, start, _) in improved(
        c[c.horizon == e.horizon], e.methods).items() if not up}


def _edges(tuning: dict, skip: set = frozenset()) -> list[str]:
    """A line per chosen point at an edge of its grid, but for the (method, H) in
    ``skip`` (those that learned nothing: their edge is no direction)."""
    out = []
    for p in tuning.get("plans", []):
        if (p["method"], p.get("horizon")) in skip:
            continue
        for edge in p.get("edges") or []:
            at = "" if p.get("horizon") is None else f" at H = {p['horizon']}"
            out.append(f"{p['method']}{at}: {edge}")
    return out


def write_verdict(out: Path, env: str, table: pd.DataFrame, summary: pd.DataFrame,
                  cross: list[dict], tuning: dict, evals, command: str,
                  notes: Sequence[str] = ()) -> list[Path]:
    """verdict.csv (the ranked table), verdict.md and verdict.html (the same, figures
    embedded)."""
    gaps = gap_rows(table, summary)
    eval_steps = int(summary["samples_used"].sum())
    lines = [f"# {env}: exploring in parameter or in action space", "",
             f"Command: `{command}`" if command else "", "",
             f"Protocol `{tuning['protocol']}` (docs/protocol.md"
             + (f"; REINFORCE's baseline `{evals[0].protocol.reinforce_baseline}`"
                if "reinforce" in evals[0].methods else "") + "). Tuned on seeds "
             f"{', '.join(map(str, tuning['tuning_seeds']))} "
             f"({tuning['runs']} runs, {tuning['tuning_samples']:,} environment steps, "
             f"grid `{tuning['grid']}`); evaluated on seeds "
             f"{', '.join(map(str, evals[0].seeds))} ({len(summary)} runs, {eval_steps:,} "
             "environment steps). The chosen settings: `tune/tuned.toml` "
             f"(`actionspace run gym --env {env} --preset {out / 'tune' / 'tuned.toml'}` "
             "reruns the evaluation).", "", "## The verdict", ""]
    lines += [f"- {g['sentence'][0].upper()}{g['sentence'][1:]} ({g['parameter_method']} "
              f"against {g['action_method']})." for g in gaps] or [
        "- No parameter-space and action-space method both finished: no comparison."]
    lines += ["", *[f"- {crossover_sentence(r)}" for r in cross]]
    lines += ["", *[f"- Note: {n}." for n in notes]] if notes else []
    flat = _flat(out / "eval" / "curves.csv", evals)
    edges = _edges(tuning, skip=set(flat))
    lines += ["", "## Tuning at the edge of its grid", ""]
    lines += [f"- {e}: widen the grid there (`--grid FILE.toml`)" for e in edges] or [
        "- No method's chosen point is at an edge of its grid."]
    lines += [f"- {m} at H = {h} never improved on its starting return ({start:.4g}) in the "
              "evaluation: no point of its grid learned here, so an edge it sits at is no "
              "direction to widen" for (m, h), start in flat.items()]
    lines += ["", "## Final return per method (mean of the seeds, 95% bootstrap interval)",
              "", "| H | rank | method | space | seeds | mean | 95% interval | diverged |",
              "|---|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        lines.append(f"| {r.horizon} | {int(r['rank'])} | {r.method} | {r.space} | "
                     f"{r.seeds} | {r['mean']:.4g} | [{r.ci_lo:.4g}, {r.ci_hi:.4g}] | "
                     f"{r.diverged} |")
    figures = [p for p in (out / "eval" / "horizons.png", out / "eval" / "gym.png")
               if p.exists()]
    lines += ["", *[f"![{p.stem}](eval/{p.name})" for p in figures]]
    text = "\n".join(lines) + "\n"
    paths = [out / "verdict.csv", out / "verdict.md", out / "verdict.html"]
    atomic_write_text(paths[0], table.to_csv(index=False))
    atomic_write_text(paths[1], text)
    atomic_write_text(paths[2], to_html(text, out, f"{env}: the verdict"))
    atomic_write_text(out / "gaps.csv", pd.DataFrame(gaps).to_csv(index=False))
    return paths + [out / "gaps.csv"]


# ---------------------------------------------------------------------------------------
# The command line: `actionspace compare`


def compare_flags(p) -> None:
    p.add_argument("--env", required=True, metavar="ID|module:Class|file.py:Class",
                   help="the environment (as for `run gym`)")
    p.add_argument("--env-kwargs", default=None, metavar="JSON")
    p.add_argument("--horizons", default=None, metavar="H1,H2,...",
                   help="compare at each of these horizons (default: the environment's "
                        "limit)")
    p.add_argument("--methods", default=None,
                   help="comma list (default: ars_v1t, ars_v2t, reinforce, exact)")
    p.add_argument("--seeds", type=seeds_arg, default=5,
                   help="evaluation seeds: a count (seeds 0, 1, 2, ...) or a comma list")
    p.add_argument("--tuning-seeds", default=None, metavar="N|S1,S2,...",
                   help="a count of the experiment's tuning seeds or a comma list of seeds "
                        "(never evaluation seeds; default 3)")
    p.add_argument("--budget", type=integer, default=None,
                   help="environment steps per evaluation run (default 100000)")
    p.add_argument("--tuning-budget", type=integer, default=None,
                   help="environment steps for all the tuning together (default: as many "
                        "as the evaluation takes); each tuning run is shortened to fit")
    p.add_argument("--grid", default="default",
                   help="default (log-spaced around the preset's), code (the follow-up's "
                        "grids) or FILE.toml")
    p.add_argument("--protocol", default="corrected", choices=["faithful", "corrected"],
                   help="corrected (default): the estimators as the paper states them; "
                        "faithful: with the authors' LQG code's defects (REINFORCE's biased "
                        "sigma score, docs/protocol.md Q21), for reproducing their figures")
    p.add_argument("--widen", type=integer, default=2, metavar="ROUNDS",
                   help="rounds that add a value beyond each edge of the default grid where "
                        "a chosen point sits, within the tuning budget (default 2; 0: none)")
    p.add_argument("--preset", default="gym", metavar="NAME|FILE.toml",
                   help="the settings tuning starts from: gym (default), followup (the "
                        "follow-up's MuJoCo protocol: no bias, 100 evaluation episodes, N = "
                        "b = 1) or a FILE.toml")
    policy_flags(p, "the policy class (default linear; as for `run gym`)",
                 "compare with each policy class (tuned for each) and map which exploration "
                 "is ahead as d grows: OUT/policies.md, map.png")
    set_flag(p, "run.KEY: see `run gym --help`")
    p.add_argument("--out", default="results/compare", help="output directory")
    executor_flags(p, "inline")
    p.add_argument("--quiet", action="store_true", help="no log lines")


def compare_command(args) -> int:
    """``actionspace compare``."""
    ts = args.tuning_seeds
    if ts is not None:
        ts = seeds_arg(ts)
    horizons = int_list("--horizons", args.horizons)
    sets = list(args.sets) + ([f"run.policy={parse_policy(args.policy).text}"]
                              if args.policy else [])
    kw = dict(env_kwargs=args.env_kwargs, horizons=horizons, methods=args.methods,
              seeds=args.seeds, tuning_seeds=ts, budget=args.budget,
              tuning_budget=args.tuning_budget, grid=args.grid, protocol=args.protocol,
              sets=sets, executor=args.executor, workers=args.workers,
              ray_address=args.ray_address, log=cli_log(args.quiet), command=command_line(),
              progress=not args.quiet, preset=args.preset, widen=args.widen)
    if args.policies is not None:
        table, cross, paths = compare_policies(args.env, args.out, args.policies, **kw)
        with pd.option_context("display.width", 160):
            print(table.to_string(index=False))
        for r in cross:
            print(crossover_d_sentence(r))
        for p in paths:
            print(p)
        return 0
    table, paths = compare(args.env, args.out, **kw)
    with pd.option_context("display.width", 160):
        print(table.drop(columns=["std"]).to_string(index=False))
    for p in paths:
        print(p)
    return 0
