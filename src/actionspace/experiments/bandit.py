"""The bandit experiments (linear regression, MNIST, a bandit problem of yours): one
compiled runner over the seeds of a method, the evaluation grid as its stop rule."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from .. import rng
from ..cliargs import common_flags, integer, progress_display, set_flag
from ..cliargs import log as cli_log
from ..config import (
    ConfigError,
    _choice,
    _positive,
    check_budget,
    check_memory,
    coerce_top,
    config_hash,
    evaluation_seeds,
    validate_run_parts,
)
from ..methods import get_method, methods_in, resolve_settings
from ..pipeline import Checkpoint, Spec, run_plans, run_record
from ..plots import figure_paths, plot_curves
from ..plugins import load_object, source_digest
from ..settings import check_tuning_seeds, code_identity
from ..store import Store, expect_metrics
from ..train import KEY_INSTANCE, Runner, sample_grid, samples_per_update, seed_key, stack_instances


def final_table(cfg, curves) -> str:
    """The final metric of this command's runs, per method over its seeds (a diverged seed
    is counted, never averaged)."""
    rows = []
    for m in cfg.methods:
        c = curves[(curves["method"] == m) & (curves["protocol"] == cfg.protocol_name)
                   & (curves["config_hash"] == config_hash(cfg.method_config(m)))
                   & curves["seed"].isin(cfg.seeds)]
        last = c[c["samples"] == c["samples"].max()]
        vals = last["value"].to_numpy(float)
        ok = vals[np.isfinite(vals)]
        rows.append({"method": m, "seeds": len(last), "diverged": int((last["status"]
                                                                        == "diverged").sum()),
                     "samples": int(c["samples"].max()) if len(c) else 0,
                     f"mean {last['metric'].iloc[0] if len(last) else ''}":
                         ok.mean() if ok.size else np.nan,
                     "std": ok.std() if ok.size else np.nan,
                     "min": ok.min() if ok.size else np.nan,
                     "max": ok.max() if ok.size else np.nan})
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        table = pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.4g}")
    return f"{experiment_id(cfg)} {cfg.protocol_name}: final values at the budget\n{table}"


def figures(root: Path, df: pd.DataFrame, xscale: str | None = None,
            yscale: str | None = None, out: str | Path | None = None,
            styles: Callable[[str], Callable | None] = lambda exp: None) -> list[Path]:
    """The bandit experiments' figures of a store, from its curves ``df`` (their rows):
    one per experiment, dimension and protocol, named and titled by the experiment's
    ``figure_style`` (``styles(experiment)``; a problem of yours: ``EXPERIMENT.png``)
    (``out``: one file, or a stem for several, in the format its suffix names)."""
    if df.empty:
        return []
    protocols = df["protocol"].unique()
    df = df.assign(dim=df["dim"].fillna(0) if "dim" in df else 0)  # a problem without a size
    jobs = []
    for (exp, dim, protocol), g in df.groupby(["experiment", "dim", "protocol"]):
        style = (styles(exp) or _generic_style(exp))(int(dim), protocol, g["seed"].nunique())
        suffix = "" if len(protocols) == 1 else f"-{protocol}"
        kw = dict(title=style["title"], xscale=xscale or style["xscale"], yscale=yscale)
        if "ylim" in style:
            kw["ylim"] = style["ylim"]
        jobs.append((style["name"] + suffix, g, kw))
    return [plot_curves(g, path, **kw)
            for path, (_, g, kw) in zip(figure_paths(root, [j[0] for j in jobs], out), jobs)]


def bandit_flags(p, out: str, protocol: bool = True) -> None:
    """The ``run`` flags of every bandit experiment."""
    common_flags(p, methods="those of the paper's figure",
                 seeds_help="a count (the paper's evaluation seeds 5488, 7151, ... in order) "
                            "or a comma list of seeds (default 10)",
                 budget="samples per run (default: the preset's; the paper's linreg 300000, "
                        "mnist 1000000)", out=out, protocol=protocol)
    set_flag(p, "divergence_factor, dtype, rng")
    p.add_argument("--grid", choices=["log", "linear"], default=None,
                   help="spacing of the evaluation points (default log)")
    p.add_argument("--grid-points", type=integer, default=None,
                   help="number of evaluation points after 0 (default 100)")
    p.add_argument("--xscale", choices=["log", "linear"], default=None,
                   help="x axis of the figure (default: the paper's for that d)")
    p.add_argument("--yscale", choices=["log", "linear"], default=None,
                   help="y axis of the figure (default: log for losses, linear for accuracies)")


def run_bandit_command(args, cfg: RunConfig, out: str, lines: Sequence[str] = (),
                       style: Callable | None = None) -> int:
    """``actionspace run`` for a bandit config: the runs, the final table, the figures."""
    log = cli_log(args.quiet)
    for line in lines if log else ():
        log(line)
    with progress_display(not args.quiet) as prog:
        curves = run_config(cfg, out, progress=prog, log=log, executor=args.executor,
                            workers=args.workers, ray_address=args.ray_address)
    print(final_table(cfg, curves))
    df = curves[curves["experiment"] == cfg.experiment]
    for path in figures(Path(out), df, cfg.xscale, args.yscale,
                        styles=lambda e: style):
        if log:
            log(f"wrote {path}")
    if log:
        log(f"wrote {out}/curves.csv and {out}/runs.csv")
    return 0


def _generic_style(exp: str):
    def style(dim: int, protocol: str, n_seeds: int) -> dict:
        return {"name": exp, "title": f"{exp} bandit ({protocol}, {n_seeds} seeds)",
                "xscale": "log"}
    return style


TUNING_BUDGET = 100_000  # samples per tuning run of a bandit (PROTOCOL 1.7 / 2.8)
GRID_KEYS = frozenset({"budget", "grid", "grid_points", "seeds"})  # a preset's [experiment]

PROTOCOLS = ("faithful", "corrected")


def _method_list(methods, default: Sequence[str], unsupported: Sequence[str] = (),
                 experiment: str = "linreg") -> list[str]:
    if methods is None:
        methods = list(default)
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    bandit = methods_in("bandit")
    if not methods:
        raise ConfigError("methods", "", "name at least one method; allowed: " + ", ".join(bandit))
    for m in methods:
        get_method(m)  # unknown here: says where it runs and what is allowed
        if m in unsupported:
            ok = [k for k in bandit if k not in unsupported]
            raise ConfigError("methods", m, f"not available for {experiment}; allowed: "
                                            + ", ".join(ok))
    if len(set(methods)) != len(methods):
        raise ConfigError("methods", ",".join(methods), "each method at most once")
    return list(methods)


def _resolve(experiment: str, dim: int, table: dict, overrides: dict, fig: dict, exp: dict,
             proto, methods: list[str], seeds, budget, protocol: str, sets, grid, grid_points,
             xscale, extra: dict, data: str = "", default_dtype: str = "float64",
             tuning: dict | None = None, problem: str = "") -> RunConfig:
    """Hyperparameters from the preset tables, then ``--set`` overrides; validated."""
    for m in methods:
        get_method(m)  # an unknown method, or one of another world, is named here
    hps, proto, top = resolve_settings(methods, methods_in("bandit"), table, proto, sets,
                                       ("divergence_factor", "dtype", "rng"), overrides)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seed_list = evaluation_seeds(seeds)
    else:
        seed_list = tuple(int(s) for s in seeds)
        if not seed_list:
            raise ConfigError("seeds", list(seeds), "name at least one seed")
    check_tuning_seeds(seed_list, tuning)
    top = coerce_top(RunConfig, top)
    top.setdefault("dtype", default_dtype)
    cfg = RunConfig(
        experiment=experiment, dim=dim, protocol_name=protocol, protocol=proto, methods=hps,
        seeds=seed_list,
        budget=budget if budget is not None else int(exp.get("budget", 300_000)),
        grid=grid or fig.get("grid") or exp.get("grid", "log"),
        grid_points=grid_points if grid_points is not None else int(exp.get("grid_points", 100)),
        xscale=xscale or fig.get("xscale", "log"), data=data, extra=extra, problem=problem,
        **top,
    )
    cfg.validate()
    return cfg


def _check_protocol(protocol: str) -> None:  # the built-in problems' two protocols
    if protocol not in PROTOCOLS:
        raise ConfigError("protocol", protocol, "allowed: " + ", ".join(PROTOCOLS))


def problem_class(cfg) -> type:
    """The Problem class a bandit config runs on: its ``problem`` ("module:Class" or
    "file.py:Class")."""
    cls = load_object(cfg.problem, "problem")
    expect_metrics(cfg.experiment, cls.metric)  # what its run files must say
    return cls


def make_problem(cfg: RunConfig):
    """The bandit problem ``cfg`` runs on, built by its experiment's Problem class."""
    return problem_class(cfg).from_config(cfg)


def _instance_key(cfg: RunConfig, seed: int):
    fixed = getattr(cfg.protocol, "instance_seed", None)
    s = fixed if fixed is not None else seed
    return jax.random.fold_in(seed_key(s), KEY_INSTANCE)


_INSTANCES: dict = {}  # (problem, protocol, seed) -> instance: the methods of a config share


def _instance(cfg: RunConfig, problem, seed: int):
    """The seed's problem instance (at d = 1000 an eigendecomposition of a 1001 x 1001
    matrix), made once per process for every method that needs it."""
    key = (cfg.experiment, json.dumps(problem.coords(), sort_keys=True, default=str),
           repr(cfg.protocol), str(getattr(problem, "dtype", "")), cfg.rng, int(seed))
    if key not in _INSTANCES:
        if len(_INSTANCES) >= 16:
            _INSTANCES.pop(next(iter(_INSTANCES)))
        _INSTANCES[key] = problem.make_instance(_instance_key(cfg, seed))
    return _INSTANCES[key]


def n_params(cfg: RunConfig) -> int:
    """The learned parameters of the experiment's model (a rough cost per sample)."""
    return problem_class(cfg).params_of(cfg)


def experiment_id(cfg: RunConfig) -> str:
    """The name of a config's problem in the store (its dimension or its data)."""
    return problem_class(cfg).run_id(cfg)


def run_config(cfg: RunConfig, out: str | Path, progress: Callable | None = None,
               log: Callable[[str], None] | None = None, executor: str = "inline",
               workers: int | None = None, ray_address: str | None = None) -> pd.DataFrame:
    """Run every method of ``cfg`` over its seeds; skip finished runs; return the table.

    Each method with unfinished seeds is one job of the pipeline (``executor``: inline,
    processes or ray), checkpointed after every chunk of evaluation points where the
    worker sees ``out`` (inline, processes), so an interrupted method resumes mid-run."""
    run_configs([(cfg, out)], progress, log, executor, workers, ray_address)
    return Store(out).curves()


def run_configs(items: Sequence[tuple[RunConfig, str | Path]],
                progress: Callable | None = None, log: Callable[[str], None] | None = None,
                executor: str = "inline", workers: int | None = None,
                ray_address: str | None = None) -> None:
    """Several (config, output directory) pairs as one sweep: every (config, method) with
    unfinished seeds is a job, all jobs share one pool (the most work first), and each
    result goes to its config's store."""
    for cfg, _ in items:
        cfg.validate()
    with rng.use(items[0][0].rng if items else "philox"):
        run_plans(PIPELINE, [([cfg], out) for cfg, out in items], executor=executor,
                  workers=workers, ray_address=ray_address, log=log, progress=progress)


class _Bandits(Spec):
    """The bandit experiments in the pipeline: a job is every unfinished seed of one
    method of one config, one compiled program (``train.Runner``)."""

    worker = "actionspace.experiments.bandit:_method_job"

    def experiment_id(self, cfg, point):
        return experiment_id(cfg)

    def method_config(self, cfg, method, point):
        return cfg.method_config(method)

    def payload(self, runs, out):
        return {"cfg": runs[0].cfg, "method": runs[0].method, "seeds": [r.seed for r in runs],
                "out": out}

    def check(self, runs):
        check_updates(runs[0].cfg, runs[0].method)

    def cost(self, runs):
        return float(len(runs) * runs[0].cfg.budget * n_params(runs[0].cfg))

    def done(self, runs, records):
        r = runs[0]
        n_div = sum(rec["status"] == "diverged" for rec in records)
        wall = sum(rec["wall_s"] for rec in records)
        return (f"{r.key[0]} {r.key[1]} {r.method}: done in {wall:.1f}s"
                + (f"; {n_div} seed(s) diverged" if n_div else ""))


PIPELINE = _Bandits()


def _method_job(payload: dict) -> list[dict]:
    """Worker: one method of ``cfg`` over ``seeds``; its run records."""
    cfg, method, seeds = payload["cfg"], payload["method"], payload["seeds"]
    with rng.use(cfg.rng):
        ckpt = Checkpoint(payload.get("out"), payload["job"], {"runs": payload["runs"]})
        res = run_method(cfg, method, seeds, ckpt, payload.get("on_chunk"), payload.get("log"))
    exp_id = experiment_id(cfg)
    mcfg = cfg.method_config(method)
    chash = config_hash(mcfg)
    out = []
    for i, s in enumerate(seeds):
        div = bool(res["diverged"][i])
        out.append(run_record(
            cfg.experiment, exp_id, cfg.protocol_name, method, int(s), mcfg, chash,
            status="diverged" if div else "finished", metric=res["metric_name"],
            samples=[int(g) for g in res["grid"]],
            values=[None if not np.isfinite(v) else float(v) for v in res["metric"][i]],
            samples_used=[int(x) for x in res["samples"][i]], wall_s=res["wall"] / len(seeds),
            coords=res["coords"], diverged_at=int(res["diverged_at"][i]) if div else None,
            samples_per_update=res["per_update"], batch_seeds=len(seeds)))
    return out


def _per_update(problem, est, inst) -> int:
    """The samples one update of ``est`` draws on instance ``inst``, as its oracle counts."""
    params = problem.init_params(jax.random.key(0), problem.bind(problem.shared_data(), inst))
    return samples_per_update(problem, est, inst, params)


def per_update(cfg: RunConfig, method: str) -> int:
    """The samples one update of ``method`` draws, as its oracle counts them."""
    problem = make_problem(cfg)
    est, _ = get_method(method).build(problem, cfg.methods[method], cfg.protocol)
    return _per_update(problem, est, _instance(cfg, problem, cfg.seeds[0]))


def check_updates(cfg: RunConfig, method: str) -> None:
    """A method that cannot make one update within the budget is refused, not run."""
    n = per_update(cfg, method)
    if n > cfg.budget:
        raise ConfigError("budget", cfg.budget,
                          f"{method} draws {n} samples per update, so it would make no update: "
                          f"raise the budget to at least {n} or make {method}'s batch smaller")
    if cfg.grid_points > cfg.budget:
        raise ConfigError("grid_points", cfg.grid_points, f"at most {cfg.budget} (the budget: "
                          "an evaluation point is a sample count)")


def run_method(cfg: RunConfig, method: str, seeds: Sequence[int],
               checkpoint: Checkpoint | None = None, on_chunk: Callable | None = None,
               say: Callable[[str], None] | None = None) -> dict:
    """One method over ``seeds``, vmapped: curves, sample counts and statuses.

    With a ``checkpoint`` it saves the runner's carry after each chunk (and resumes from
    a checkpoint that fits)."""
    problem = make_problem(cfg)
    spec = get_method(method)
    est, opt = spec.build(problem, cfg.methods[method], cfg.protocol)
    instances = [_instance(cfg, problem, s) for s in seeds]
    insts = stack_instances(instances)
    keys = np.stack([np.asarray(jax.random.key_data(seed_key(s))) for s in seeds])
    per_update = _per_update(problem, est, instances[0])
    runner = Runner(problem, est, opt, cfg.divergence_factor)
    grid = sample_grid(cfg.budget, cfg.grid_points, cfg.grid)
    resume = save = None
    if checkpoint is not None:
        abstract = jax.eval_shape(runner._init, insts, keys)
        treedef = jax.tree_util.tree_structure(abstract)
        check = _checkpoint_check(jax.tree_util.tree_leaves(abstract), len(seeds),
                                  runner.n_chunks(len(grid)), runner.chunk)
        resume = _resume_tree(checkpoint.load(check), treedef)

        def save(next_chunk, carry, outputs):
            leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(carry)]
            checkpoint.save(leaves, outputs, {"next": next_chunk})
    if say:
        say(f"{method}: {len(seeds)} seed(s), {per_update} samples per update"
            + (f", resuming at chunk {resume[0]}" if resume else ""))
    t0 = time.time()
    metric, samples, carry = runner.run(insts, keys, grid, per_update, on_chunk=on_chunk,
                                        checkpoint=save, resume=resume)
    return {"metric": np.asarray(metric), "samples": np.asarray(samples),
            "diverged": np.asarray(carry.diverged), "diverged_at": np.asarray(carry.diverged_at),
            "per_update": int(per_update), "grid": grid, "wall": time.time() - t0,
            "coords": problem.coords(), "metric_name": problem.metric}


def _checkpoint_check(abstract_leaves, n_seeds: int, n_chunks: int, chunk: int):
    """``check`` for :meth:`Checkpoint.load`: the checkpoint's carry has the run's leaves
    (count, shapes, dtypes), 1 <= next chunk <= the run's chunks, and one output pair of
    shape (seeds, chunk) per chunk done."""
    def check(meta, leaves, outputs):
        next_chunk = meta.get("next")
        if not isinstance(next_chunk, int) or not 1 <= next_chunk <= n_chunks:
            return f"next_chunk {next_chunk} outside 1..{n_chunks}"
        if len(leaves) != len(abstract_leaves):
            return f"{len(leaves)} state arrays, the run has {len(abstract_leaves)}"
        for i, (a, b) in enumerate(zip(leaves, abstract_leaves)):
            if a.shape != b.shape or a.dtype != b.dtype:
                return f"state array {i} is {a.dtype}{list(a.shape)}, the run's " \
                       f"{b.dtype}{list(b.shape)}"
        if len(outputs) != next_chunk:
            return f"{len(outputs)} chunks of output for next_chunk {next_chunk}"
        for m, s in outputs:
            if m.shape[:1] != (n_seeds,) or m.shape[-1] != chunk or s.shape != m.shape:
                return f"an output of shape {list(m.shape)}, the run's [{n_seeds}, ..., {chunk}]"
        return None
    return check


def _resume_tree(part, treedef):
    if part is None:
        return None
    meta, leaves, outputs = part
    carry = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves])
    return meta["next"], carry, list(outputs)


GRID_KINDS = ("log", "linear")


@dataclass(frozen=True)
class RunConfig:
    """One experiment invocation: problem coordinates, protocol, methods, seeds, budget."""

    experiment: str
    dim: int
    protocol_name: str
    protocol: Any  # LinRegProtocol or MNISTProtocol
    methods: dict[str, Any]
    seeds: tuple[int, ...]
    budget: int = 300_000
    grid: str = "log"
    grid_points: int = 100
    divergence_factor: float = 1e6
    xscale: str = "log"
    dtype: str = "float64"
    rng: str = "philox"
    data: str = ""  # the data set's id (MNIST); part of every run id
    extra: dict[str, Any] = field(default_factory=dict)
    # the Problem class, "module:Class" or "file.py:Class" (a problem of yours: its file's
    # digest goes into every run's config)
    problem: str = ""

    def validate(self) -> None:
        _positive("dim", self.dim, integer=True)
        check_budget(self.budget)
        _choice("grid", self.grid, GRID_KINDS)
        _positive("grid_points", self.grid_points, integer=True)
        if self.grid_points < 2:
            raise ConfigError("grid_points", self.grid_points, "must be at least 2")
        _positive("divergence_factor", self.divergence_factor)
        _choice("xscale", self.xscale, ("log", "linear"))
        _choice("dtype", self.dtype, ("float64", "float32"))
        _choice("rng", self.rng, ("philox", "threefry"))
        validate_run_parts(self.methods, self.seeds, self.protocol)
        self.check_memory()

    def check_memory(self) -> None:
        """Refuse sizes whose largest arrays (estimated by the problem class) cannot fit
        in memory."""

        item = 4 if self.dtype == "float32" else 8
        hps = list(self.methods.values())
        batch = max([getattr(h, "batch_size", 1) for h in hps] + [1])
        dirs = max([getattr(h, "num_directions", 0) for h in hps] + [0])
        per_seed, once, setting, value = problem_class(self).memory(
            self, batch, dirs, item)
        check_memory(per_seed, once, len(self.seeds), setting, value)

    def method_config(self, method: str) -> dict[str, Any]:
        """Everything that determines one method's curves (hashed into run ids).

        The package version and the code fingerprint are part of it
        (:func:`code_identity`), so runs are reused only by the code that made them; a
        problem of yours adds its file's digest (``problem_code``)."""
        digest = source_digest(problem_class(self)) if self.problem.endswith(".py") or \
            ".py:" in self.problem else None
        return {
            **code_identity(method),
            **({"problem_code": digest} if digest else {}),
            "experiment": self.experiment,
            "dim": self.dim,
            "protocol_name": self.protocol_name,
            "protocol": dataclasses.asdict(self.protocol),
            "method": method,
            "hyperparameters": dataclasses.asdict(self.methods[method]),
            "budget": self.budget,
            "grid": self.grid,
            "grid_points": self.grid_points,
            "divergence_factor": self.divergence_factor,
            "dtype": self.dtype,
            "rng": self.rng,
            "data": self.data,
        }
