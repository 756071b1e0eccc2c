"""Configuration as data: validated dataclasses, TOML presets and ``--set`` overrides.

Every setting a user can change is a field of a frozen dataclass.  A bad value is
rejected by :class:`ConfigError` *before any work starts*; the message names the
setting, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

# PROTOCOL 0.2: the authors' ten evaluation seeds are floor(1e4 * u) for the first
# uniforms of numpy's legacy RNG seeded with 0; more seeds continue that stream.
PAPER_SEEDS = (5488, 7151, 6027, 5448, 4236, 6458, 4375, 8917, 9636, 3834)
TUNING_SEEDS = (283, 457, 623)
# PROTOCOL 0.2: LQR/LQG evaluation seeds = numpy RandomState(1000).randint(1, 1e8, n);
# tuning seeds = RandomState(100).randint(1, 1e8, 3).
LQR_SEEDS = (77402712, 91297864, 71438017, 54902012, 44058975, 57730397, 73237250,
             26795649, 58396206, 40628777)
LQR_TUNING_SEEDS = (52205065, 64019225, 24895336)

# The purposes of the keys a run derives from its seed, fold_in(seed key, purpose): one
# set for every runner (PROTOCOL Q27: separate streams).
KEY_INSTANCE = 0  # the problem instance: a bandit's w* and data, an LQR system
KEY_ENV = 1  # an episodic problem's environment: start states, process noise
KEY_INIT = 1  # a bandit's initial parameters (its contexts are drawn from the learner's key)
KEY_ALG = 2  # the learner: directions, action noise, a bandit's contexts
KEY_EVAL = 3  # the evaluation: test batches, evaluation episodes


class ConfigError(ValueError):
    """A setting has a value that is not allowed.  ``str(err)`` is one line."""

    def __init__(self, setting: str, value: Any, allowed: str):
        self.setting, self.value, self.allowed = setting, value, allowed
        super().__init__(f"{setting} = {value!r}: {allowed}")


# floor(1e4 u) takes 10,000 values, three of which are the tuning seeds
MAX_EVALUATION_SEEDS = 10_000 - len(TUNING_SEEDS)
MAX_SEED = 2**63 - 1  # a seed is an int64 (JAX's keys, the stores' JSON)
MAX_BUDGET = 10**15  # int64 sample counters, and grid points exact in float64


def evaluation_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` evaluation seeds: the paper's ten, then the same stream onward."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError("seeds", n, "must be a positive integer count of seeds")
    if n > MAX_EVALUATION_SEEDS:
        raise ConfigError("seeds", n, f"at most {MAX_EVALUATION_SEEDS} evaluation seeds exist "
                          "(floor(1e4 u) takes 10,000 values, less the 3 tuning seeds); "
                          "name others as a comma list")
    if n <= len(PAPER_SEEDS):
        return PAPER_SEEDS[:n]
    import numpy as np

    out: list[int] = []
    seen = set(TUNING_SEEDS)
    rng = np.random.RandomState(0)
    while len(out) < n:
        s = int(math.floor(1e4 * rng.rand()))
        if s not in seen:
            out.append(s)
            seen.add(s)
    return tuple(out)


def lqr_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` LQR evaluation seeds: the authors' ten, then the same stream onward."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError("seeds", n, "must be a positive integer count of seeds")
    if n > MAX_LQR_SEEDS:
        raise ConfigError("seeds", n, f"at most {MAX_LQR_SEEDS} LQR evaluation seeds; name "
                          "others as a comma list")
    if n <= len(LQR_SEEDS):
        return LQR_SEEDS[:n]
    import numpy as np

    drawn = np.random.RandomState(1000).randint(1, int(1e8), 4 * n)
    out: list[int] = []
    seen = set(LQR_TUNING_SEEDS)
    for s in drawn:
        if int(s) not in seen:
            out.append(int(s))
            seen.add(int(s))
        if len(out) == n:
            break
    return tuple(out)


MAX_LQR_SEEDS = 100_000  # 4 n draws from 1e8 values always hold n distinct ones


def check_seeds(seeds) -> None:
    """Every seed an integer in 0 .. 2^63 - 1, and distinct."""
    for s in seeds:
        if not isinstance(s, int) or isinstance(s, bool) or not 0 <= s <= MAX_SEED:
            raise ConfigError("seeds", s, "each seed must be an integer in 0 .. 2^63 - 1")
    if len(set(seeds)) != len(seeds):
        raise ConfigError("seeds", list(seeds), "seeds must be distinct")


def check_budget(budget) -> None:
    _positive("budget", budget, integer=True)
    if budget > MAX_BUDGET:
        raise ConfigError("budget", budget, f"at most {MAX_BUDGET:.0e} samples (int64 sample "
                          "counters)")


def physical_memory() -> int:
    """Bytes of memory on this machine."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**40


def check_memory(per_seed: float, once: float, n_seeds: int, size_setting: str,
                 size: Any) -> None:
    """Refuse, before any work, a run whose arrays cannot fit in this machine's memory.

    ``per_seed`` bytes grow with the seeds (they are vmapped together), ``once`` do not;
    an estimate of the largest arrays, not a bound."""
    have = physical_memory()
    need = per_seed * n_seeds + once
    if need <= have:
        return
    gib = 2**30
    if per_seed + once > have:
        raise ConfigError(size_setting, size, f"needs about {need / gib:,.1f} GiB of memory "
                          f"even for one seed; this machine has {have / gib:,.1f} GiB")
    fit = int((have - once) // per_seed)
    raise ConfigError("seeds", n_seeds, f"{n_seeds} seeds need about {need / gib:,.1f} GiB of "
                      f"memory (they run together); this machine has {have / gib:,.1f} GiB: "
                      f"at most about {fit} seeds at this size")


# --------------------------------------------------------------------------------------
# Field helpers


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(name, value, "allowed: " + ", ".join(allowed))


def _positive(name: str, value: Any, integer: bool = False) -> None:
    kind = int if integer else (int, float)
    ok = isinstance(value, kind) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value <= 0:
        what = "a positive integer" if integer else "a positive finite number"
        raise ConfigError(name, value, f"must be {what}")


def _nonnegative(name: str, value: Any) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < 0:
        raise ConfigError(name, value, "must be a non-negative finite number")


# --------------------------------------------------------------------------------------
# Linear-regression protocol: one field per quirk of PROTOCOL section 9 (Q9 to Q19).


@dataclass(frozen=True)
class LinRegProtocol:
    """The quirks of the authors' linear-regression code, one field each.

    ``faithful`` sets every field to what the authors' code did, ``corrected`` to the
    paper's text with the mathematical defects fixed.  Flip any one alone with
    ``--set protocol.FIELD=VALUE``.
    """

    # Q9: "train_batch" = a fresh test batch of the method's training batch size at
    # every evaluation (code); "heldout" = a fixed held-out set of ``test_size`` points
    # per seed; "expected" = the exact expected loss (w - w*)' E[x x'] (w - w*) + noise.
    test_set: str = "expected"
    test_size: int = 10_000
    # Q10: one label-noise scalar per batch (code) or per example (paper).
    label_noise: str = "per_example"
    noise_std: float = 0.001
    # Q11: "half" = 1/2 (y_hat - y)^2 in rewards, gradients and the metric (code);
    # "full" = (y_hat - y)^2 (paper's text).
    loss: str = "full"
    # Q12: order of the eigenvalues that are doubled/halved: numpy ``eig`` order
    # (code) or ``eigh`` sorted descending (deterministic fix).
    covariance_order: str = "sorted"
    # Q13: None = a new problem instance (w*, C) for every seed (code); an integer
    # fixes one instance for all seeds so the spread is the algorithm's alone.
    instance_seed: int | None = None
    # Q14: "code" drops REINFORCE's 1/beta^2 score factor; "exact" keeps it.
    reinforce_score: str = "exact"
    # Q14: no baseline (code and paper) or the batch-mean reward as a baseline.
    reinforce_baseline: str = "none"
    # Q15: "kl" = code's step sqrt(kappa_t / g'F^-1 g), kappa_t = lr/sqrt(t);
    # "sgd" = paper's text, w -= lr/sqrt(t) * F^-1 g.
    natural_step: str = "kl"
    # Q15: "code" Fisher X'X/n (1/beta^2 dropped); "exact" X'X/(n beta^2).
    natural_fisher: str = "exact"

    def validate(self) -> None:
        _choice("protocol.test_set", self.test_set, ("train_batch", "heldout", "expected"))
        _positive("protocol.test_size", self.test_size, integer=True)
        _choice("protocol.label_noise", self.label_noise, ("per_batch", "per_example"))
        _nonnegative("protocol.noise_std", self.noise_std)
        _choice("protocol.loss", self.loss, ("half", "full"))
        _choice("protocol.covariance_order", self.covariance_order, ("eig", "sorted"))
        if self.instance_seed is not None and (
            not isinstance(self.instance_seed, int) or isinstance(self.instance_seed, bool)
        ):
            raise ConfigError("protocol.instance_seed", self.instance_seed,
                              "must be an integer seed or omitted")
        _choice("protocol.reinforce_score", self.reinforce_score, ("code", "exact"))
        _choice("protocol.reinforce_baseline", self.reinforce_baseline, ("none", "batch_mean"))
        _choice("protocol.natural_step", self.natural_step, ("kl", "sgd"))
        _choice("protocol.natural_fisher", self.natural_fisher, ("code", "exact"))

    @property
    def loss_scale(self) -> float:
        return 0.5 if self.loss == "half" else 1.0


@dataclass(frozen=True)
class MNISTProtocol:
    """The quirks of the authors' MNIST code (PROTOCOL 1 and Q1 to Q8), one field each."""

    # Q1: "raw" = pixel values 0-255 as float (the code: its Normalize transform is never
    # applied); "standardized" = (x/255 - 0.1307)/0.3081 for every method.
    pixels: str = "standardized"
    # Q2: "bootstrap" = accuracy on ``test_draws`` indices drawn with replacement from the
    # test set at every evaluation (code); "full" = the whole fixed test set (paper).
    test_set: str = "full"
    test_draws: int = 10_000
    # Q4: dropout in ARS's perturbation scoring: "first_iteration" (code: the model is
    # switched to eval mode at the first test and never back), "off", or "on".
    ars_dropout: str = "off"
    # Q5: ARS scores a perturbed network by one "sample"d action per image (code) or by
    # its "argmax" prediction; either way one image, one +-1 reward, one sample.
    ars_action: str = "sample"
    # Q6: ties in ARS's top-b selection: "index" (lower index first; the code's sort is
    # arbitrary, and directions are exchangeable, so this is equal in distribution) or
    # "random" (a fresh random order among ties at every update).
    ars_ties: str = "random"
    # REINFORCE: no baseline (code and paper) or the batch-mean reward.
    reinforce_baseline: str = "none"

    def validate(self) -> None:
        _choice("protocol.pixels", self.pixels, ("raw", "standardized"))
        _choice("protocol.test_set", self.test_set, ("bootstrap", "full"))
        _positive("protocol.test_draws", self.test_draws, integer=True)
        _choice("protocol.ars_dropout", self.ars_dropout, ("first_iteration", "off", "on"))
        _choice("protocol.ars_action", self.ars_action, ("sample", "argmax"))
        _choice("protocol.ars_ties", self.ars_ties, ("index", "random"))
        _choice("protocol.reinforce_baseline", self.reinforce_baseline, ("none", "batch_mean"))


@dataclass(frozen=True)
class EpisodicProtocol:
    """The episodic estimators' choices (REINFORCE's Q21 and ExAct's replay), for any
    episodic problem; :class:`LQRProtocol` adds the LQG system's fields.

    REINFORCE's log-std score: "code" (a - mu)^2 / s^2 (the -1 is missing) or "exact"
    (a - mu)^2 / s^2 - 1; the return weighting each step: the whole trajectory's
    ("total", code) or the reward to go ("to_go"); "none" (code) or "batch_mean"
    baseline; gradients averaged over all steps ("steps", code) or summed over time and
    averaged over trajectories ("trajectories").  ExAct (appendix eq. action_space_rl):
    the perturbed action sequence is replayed "open_loop" (the paper: a_t + nu delta_t,
    whatever the states do) or "closed_loop" (a_t = K y_t + nu delta_t on the perturbed
    trajectory, whose derivative is the true policy gradient); with the base rollout's
    start state and process noise ("common") or fresh noise ("fresh")."""

    reinforce_score: str = "exact"
    reinforce_return: str = "total"
    reinforce_baseline: str = "none"
    reinforce_average: str = "trajectories"
    exact_replay: str = "closed_loop"
    exact_noise: str = "common"

    def validate(self) -> None:
        _choice("protocol.reinforce_score", self.reinforce_score, ("code", "exact"))
        _choice("protocol.reinforce_return", self.reinforce_return, ("total", "to_go"))
        _choice("protocol.reinforce_baseline", self.reinforce_baseline, ("none", "batch_mean"))
        _choice("protocol.reinforce_average", self.reinforce_average,
                ("steps", "trajectories"))
        _choice("protocol.exact_replay", self.exact_replay, ("open_loop", "closed_loop"))
        _choice("protocol.exact_noise", self.exact_noise, ("common", "fresh"))


@dataclass(frozen=True)
class LQRProtocol(EpisodicProtocol):
    """The finite-horizon LQG system and the quirks of the authors' LQG code (PROTOCOL 5A,
    Q21 to Q27), one field each."""

    # PROTOCOL 5A.1 and D1: control cost R = r I (code 0.01, paper 1e-3); process noise
    # xi_t ~ N(0, noise_var I); A = U diag(s) U' with s the eigenvalues of T'T scaled to
    # norm ``a_norm`` and the smaller half multiplied by ``a_low_factor``; K0 = k0 * ones.
    control_cost: float = 1e-3
    noise_var: float = 0.01
    a_norm: float = 0.9
    a_low_factor: float = 0.1
    initial_gain: float = 0.01
    # Q23: the cost J(K) of a stationary policy: "code" propagates the covariance as
    # A S A' + B K S K' B' (cross terms missing); "exact" uses (A + BK) S (A + BK)'.
    policy_cost: str = "exact"
    # Q23/D21: process noise in J(K) and in the optimum J* ("included" adds W to the
    # covariance and sum_k tr(W P_k) to J*), or "ignored" (code).
    cost_noise: str = "included"
    # 5A.6: "within 5%" = |J(K) - J*| / J* < threshold, tested before every update.
    threshold: float = 0.05
    # the REINFORCE and ExAct fields (Q21, eq. action_space_rl): see EpisodicProtocol

    def validate(self) -> None:
        _positive("protocol.control_cost", self.control_cost)
        _nonnegative("protocol.noise_var", self.noise_var)
        _positive("protocol.a_norm", self.a_norm)
        _nonnegative("protocol.a_low_factor", self.a_low_factor)
        _nonnegative("protocol.initial_gain", self.initial_gain)
        _choice("protocol.policy_cost", self.policy_cost, ("code", "exact"))
        _choice("protocol.cost_noise", self.cost_noise, ("ignored", "included"))
        _positive("protocol.threshold", self.threshold)
        EpisodicProtocol.validate(self)


# --------------------------------------------------------------------------------------
# Method hyperparameters (the paper's Tables II to IV live in presets/linreg.toml).


@dataclass(frozen=True)
class SGDParams:
    """Supervised minibatch SGD on the mean loss (paper section III-B)."""

    lr: float = 0.1
    batch_size: int = 64
    momentum: float = 0.0  # heavy ball v <- momentum v + g (PyTorch's SGD; MNIST uses 0.5)
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr",)

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _nonnegative(f"{m}.momentum", self.momentum)
        if self.momentum >= 1:
            raise ConfigError(f"{m}.momentum", self.momentum, "must be in [0, 1)")


@dataclass(frozen=True)
class NewtonParams:
    """Newton's method on a minibatch: w -= (H + ridge I)^-1 g, full step (PROTOCOL 2.4)."""

    batch_size: int = 64
    ridge: float = 1e-8
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("ridge",)

    def validate(self, m: str) -> None:
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _positive(f"{m}.ridge", self.ridge)


@dataclass(frozen=True)
class ReinforceParams:
    """Gaussian REINFORCE with Adam (paper Table III, PROTOCOL 2.5)."""

    lr: float = 0.03
    batch_size: int = 512
    exploration_std: float = 0.5
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "exploration_std")

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.batch_size", self.batch_size, integer=True)
        _positive(f"{m}.exploration_std", self.exploration_std)


@dataclass(frozen=True)
class NaturalReinforceParams(ReinforceParams):
    """Natural REINFORCE: Fisher solve and a decaying step (paper Table IV, PROTOCOL 2.6)."""

    lr: float = 2.0
    damping: float = 1e-3
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "exploration_std", "damping")

    def validate(self, m: str) -> None:
        super().validate(m)
        _nonnegative(f"{m}.damping", self.damping)


def _validate_search(m: str, hp) -> None:
    """alpha, N, b, nu of a random search (ARS, ExAct): positive, and b <= N."""
    _positive(f"{m}.step_size", hp.step_size)
    _positive(f"{m}.num_directions", hp.num_directions, integer=True)
    _positive(f"{m}.num_top_directions", hp.num_top_directions, integer=True)
    _positive(f"{m}.perturbation", hp.perturbation)
    if hp.num_top_directions > hp.num_directions:
        raise ConfigError(f"{m}.num_top_directions", hp.num_top_directions,
                          f"must be <= {m}.num_directions ({hp.num_directions})")


def with_values(hp, values: dict[str, Any]):
    """``hp`` with some of its ``traced`` fields set to (possibly traced) array values;
    no validation (the values were validated before tracing)."""
    bad = [k for k in values if k not in hp.traced]
    if bad:
        raise ConfigError(bad[0], values[bad[0]], f"not a traced field of {type(hp).__name__}; "
                          "traced: " + ", ".join(hp.traced))
    return dataclasses.replace(hp, **values)


def validate_run_parts(methods: dict, seeds, protocol) -> None:
    """What every experiment's config checks: methods named and valid, seeds distinct,
    the protocol valid."""
    if not methods:
        raise ConfigError("methods", "", "name at least one method")
    check_seeds(seeds)
    protocol.validate()
    for name, hp in methods.items():
        validate_hp(hp, name)


def validate_hp(hp, name: str) -> None:
    """``hp.validate(name)``: a ConfigError for a bad value (a method of your own may
    have no ``validate``)."""
    if hasattr(hp, "validate"):
        hp.validate(name)


@dataclass(frozen=True)
class ARSParams:
    """Augmented random search (Mania et al.; PROTOCOL 0.5): alpha, N, b, nu."""

    step_size: float = 0.03
    num_directions: int = 10
    num_top_directions: int = 10
    perturbation: float = 0.02
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("step_size", "perturbation", "num_top_directions")

    def validate(self, m: str) -> None:
        _validate_search(m, self)
        if not m.endswith("t") and self.num_top_directions != self.num_directions:
            raise ConfigError(f"{m}.num_top_directions", self.num_top_directions,
                              f"{m} uses every direction: must equal num_directions "
                              f"({self.num_directions}); use {m}t for top-b selection")


@dataclass(frozen=True)
class LQRReinforceParams:
    """REINFORCE for LQG: a ~ N(K x, exp(log_std)^2), Adam on (K, log_std) (PROTOCOL 5A.2)."""

    lr: float = 0.005
    trajectories: int = 10
    init_log_std: float = 0.0  # the paper: "set alpha = 0", i.e. initial std 1 (Q22)
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("lr", "init_log_std")

    def validate(self, m: str) -> None:
        _positive(f"{m}.lr", self.lr)
        _positive(f"{m}.trajectories", self.trajectories, integer=True)
        if not isinstance(self.init_log_std, (int, float)) or not math.isfinite(
                self.init_log_std):
            raise ConfigError(f"{m}.init_log_std", self.init_log_std, "must be a finite number")


@dataclass(frozen=True)
class ExActParams:
    """ExAct: random search over the action sequence (appendix eq. action_space_rl), with
    ARS's machinery (N Gaussian directions in R^(H m), top b, sigma_R) and step alpha."""

    step_size: float = 0.001
    num_directions: int = 20
    num_top_directions: int = 10
    perturbation: float = 0.02
    # fields that change no shape: one compiled program serves many values
    traced: ClassVar[tuple[str, ...]] = ("step_size", "perturbation", "num_top_directions")

    def validate(self, m: str) -> None:
        _validate_search(m, self)


# --------------------------------------------------------------------------------------
# The whole run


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
        from .experiments import EXPERIMENTS

        item = 4 if self.dtype == "float32" else 8
        hps = list(self.methods.values())
        batch = max([getattr(h, "batch_size", 1) for h in hps] + [1])
        dirs = max([getattr(h, "num_directions", 0) for h in hps] + [0])
        per_seed, once, setting, value = EXPERIMENTS[self.experiment].problem_class().memory(
            self, batch, dirs, item)
        check_memory(per_seed, once, len(self.seeds), setting, value)

    def method_config(self, method: str) -> dict[str, Any]:
        """Everything that determines one method's curves (hashed into run ids).

        The package version and the code fingerprint are part of it
        (:func:`code_identity`), so runs are reused only by the code that made them."""
        return {
            **code_identity(method),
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


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """The first 12 hex digits of a SHA-256 over every Python source of the installed
    package (relative path and bytes, in path order).

    Any edit to the package changes it, a docstring's included: it is there so that a
    stored run is never reused by code other than the code that made it."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def code_identity(method: str | None = None) -> dict[str, str]:
    """What every run's config carries about the code that made it: the package version
    and :func:`code_fingerprint`, and for a ``method`` of yours (registered from a file
    of yours) that file's digest."""
    from . import __version__

    out = {"actionspace_version": __version__, "code": code_fingerprint()}
    if method is not None:
        from .methods import method_code

        out.update(method_code(method))
    return out


def config_hash(cfg: dict[str, Any]) -> str:
    blob = json.dumps(cfg, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:10]


# --------------------------------------------------------------------------------------
# Presets and overrides


def load_preset(name: str, setting: str = "preset") -> dict[str, Any]:
    """Read a shipped preset (``presets/NAME.toml``) or a TOML file path.

    A file that is missing, a folder, unreadable or not TOML is a one-line ConfigError."""
    if name.endswith(".toml"):
        path = Path(name)
        if not path.exists():
            raise ConfigError(setting, name, "no such file")
        if path.is_dir():
            raise ConfigError(setting, name, "is a folder; name a .toml file")
        try:
            text = path.read_bytes().decode()
        except OSError as err:
            raise ConfigError(setting, name, f"cannot read it ({err.strerror})") from None
        except UnicodeDecodeError:
            raise ConfigError(setting, name, "not a text file (TOML is UTF-8)") from None
    else:
        res = resources.files("actionspace.presets").joinpath(f"{name}.toml")
        if not res.is_file():
            shipped = sorted(p.name[:-5] for p in resources.files("actionspace.presets")
                             .iterdir() if p.name.endswith(".toml"))
            raise ConfigError(setting, name, "no such shipped preset (allowed: "
                              + ", ".join(shipped) + ", or a FILE.toml)")
        text = res.read_text()
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(setting, name, f"not valid TOML ({err})") from None


# what a run preset may hold: experiment -> top-level table -> allowed keys (None: any)
_EXPERIMENT_KEYS = {
    "linreg": {"budget", "grid", "grid_points", "seeds"},
    "mnist": {"budget", "grid", "grid_points", "seeds"},
    "lqr": {"dim", "action_dim", "horizons", "budget", "seeds", "methods", "curve_horizon"},
    "gym": {"budget", "seeds", "methods", "eval_every", "eval_episodes", "bias", "threshold",
            "horizon", "horizons", "budget_per_step"},
}
_FIGURE_KEYS = {"methods", "xscale", "grid"}
_TUNING_KEYS = {"seeds", "grid", "criterion", "threshold", "protocol", "tuning_samples",
                "command", "methods", "dim", "horizon"}


def _method_classes(experiment: str) -> dict[str, type]:
    """Preset table name -> hyperparameter class: every method and every shared table."""
    from .experiments import experiment as spec_of

    spec = spec_of(experiment)
    if spec.kind == "episodic":
        from .methods import methods_in

        # the compiled threshold loop runs the methods that need no visited states
        specs = methods_in("episodic", compiled=spec.stop == "threshold")
    else:
        from .methods import methods_in

        specs = methods_in("bandit")
    out = {name: s.params_cls for name, s in specs.items()}
    out.update({s.preset_key: s.params_cls for s in specs.values()})
    return out


def load_run_preset(name: str, experiment: str, protocol_cls: type) -> dict[str, Any]:
    """A run preset (shipped or a file), checked whole before any work: unknown tables or
    keys and mistyped values are refused like unknown ``--set`` keys, not ignored."""
    from .experiments import experiment as spec_of

    per_dim = spec_of(experiment).per_dim_presets
    per_horizon = spec_of(experiment).per_horizon_presets
    p = load_preset(name)
    where = "preset" if not name.endswith(".toml") else f"preset {name}"

    def bad(table: str, value: Any, allowed: str):
        raise ConfigError(f"{where} [{table}]", value, allowed)

    def table_of(value: Any, table: str) -> dict:
        if not isinstance(value, dict):
            bad(table, value, "must be a table")
        return value

    def methods_table(tables: Any, prefix: str) -> None:
        classes = _method_classes(experiment)
        for m, values in table_of(tables, prefix).items():
            if m not in classes:
                bad(f"{prefix}.{m}", m, "unknown method table; allowed: "
                    + ", ".join(sorted(classes)))
            replace_fields(classes[m](), table_of(values, f"{prefix}.{m}"),
                           f"{where} [{prefix}.{m}]")

    def keys(table: str, values: Any, allowed: set[str]) -> None:
        for k in table_of(values, table):
            if k not in allowed:
                bad(table, k, "unknown key; allowed: " + ", ".join(sorted(allowed)))

    dims = [k for k in p if k.startswith("d") and k[1:].isdigit()]
    allowed = {"experiment", "protocol", "protocol_overrides", "tuning", "figure"}
    allowed |= set(dims) if per_dim else {"methods"}
    if per_horizon:  # `tune gym` writes the values chosen at each horizon
        allowed.add("horizons")
    for k in p:
        if k not in allowed:
            bad(k, k, "unknown table; allowed: " + ", ".join(
                sorted(allowed - set(dims)) + (["dN (e.g. d100)"] if per_dim
                                               else [])))
    if "protocol" not in p:
        bad("protocol", None, "the preset has no [protocol.faithful] / [protocol.corrected] "
                              "tables")
    for pname, values in table_of(p["protocol"], "protocol").items():
        if pname not in ("faithful", "corrected"):
            bad(f"protocol.{pname}", pname, "unknown protocol; allowed: faithful, corrected")
        replace_fields(protocol_cls(), table_of(values, f"protocol.{pname}"),
                       f"{where} [protocol.{pname}]")
    keys("experiment", p.get("experiment", {}), _EXPERIMENT_KEYS[experiment])
    keys("tuning", p.get("tuning", {}), _TUNING_KEYS)
    if per_dim:
        if not dims:
            bad("d100", None, "the preset has no [dN.METHOD] tables (e.g. [d100.sgd])")
        for d in dims:
            methods_table(p[d], d)
        for d, values in table_of(p.get("figure", {}), "figure").items():
            if d not in dims:
                bad(f"figure.{d}", d, "a figure for a d with no [dN] tables; have: "
                    + ", ".join(dims))
            keys(f"figure.{d}", values, _FIGURE_KEYS)
    else:
        if "methods" not in p:
            bad("methods", None, "the preset has no [methods.METHOD] tables")
        methods_table(p["methods"], "methods")
        keys("figure", p.get("figure", {}), _FIGURE_KEYS)
        for h, tables in table_of(p.get("horizons", {}), "horizons").items():
            if not str(h).isdigit() or int(h) < 1:
                bad(f"horizons.{h}", h, "a table per horizon: [horizons.H.METHOD], H >= 1")
            methods_table(tables, f"horizons.{h}")
    for pname, tables in table_of(p.get("protocol_overrides", {}),
                                  "protocol_overrides").items():
        if pname not in ("faithful", "corrected"):
            bad(f"protocol_overrides.{pname}", pname,
                "unknown protocol; allowed: faithful, corrected")
        if per_dim:
            for d, t in table_of(tables, f"protocol_overrides.{pname}").items():
                if d not in dims:
                    bad(f"protocol_overrides.{pname}.{d}", d, "no [dN] tables for this d; "
                        "have: " + ", ".join(dims))
                methods_table(t, f"protocol_overrides.{pname}.{d}")
        else:
            methods_table(tables, f"protocol_overrides.{pname}")
    return p


def require_protocol(p: dict[str, Any], protocol: str, name: str) -> dict[str, Any]:
    """The preset's table for ``protocol``, or a one-line error."""
    tables = p.get("protocol", {})
    if protocol not in tables:
        raise ConfigError("protocol", protocol, f"preset {name} has no [protocol.{protocol}] "
                          "table; it has: " + (", ".join(tables) or "none"))
    return tables[protocol]


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (number, bool, string, array) or a bare string."""
    if text.lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: list[str]) -> list[tuple[str, str, Any]]:
    """``["ars_v2t.step_size=0.02", ...]`` -> ``[("ars_v2t", "step_size", 0.02), ...]``."""
    out = []
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", item,
                              "expected SECTION.KEY=VALUE, e.g. ars_v2t.step_size=0.02")
        key, raw = item.split("=", 1)
        if "." not in key:
            raise ConfigError("--set", item, "expected SECTION.KEY=VALUE, e.g. protocol.loss=half")
        section, name = key.strip().split(".", 1)
        out.append((section, name.strip(), parse_value(raw.strip())))
    return out


_TYPE_WORDS = {"int": "an integer", "float": "a number", "str": "a string",
               "bool": "true or false", "None": "none"}


def coerce(setting: str, ftype: str, value: Any) -> Any:
    """``value`` as a field of type ``ftype`` (its annotation: ``int``, ``float``, ``str``,
    ``bool``, unions with ``None``), or a ConfigError that names the setting.

    The one typed path of every setting (presets, ``--set``, the API): an int is a
    float (``lr=1``), a float with no fraction an int (``budget=1e5``); nothing else is
    converted: ``1.5`` is no integer, ``true`` no number, ``abc`` no integer."""
    kinds = [k.strip() for k in ftype.split("|")]
    if any(k not in _TYPE_WORDS for k in kinds):
        return value  # a structured field (dicts, tuples, Any): checked by its validate()
    if value is None:
        if "None" in kinds:
            return None
    elif isinstance(value, bool):
        if "bool" in kinds:
            return value
    elif isinstance(value, int):
        if "int" in kinds:
            return value
        if "float" in kinds:
            return float(value)
    elif isinstance(value, float):
        if "float" in kinds:
            return value
        if "int" in kinds and math.isfinite(value) and value.is_integer():
            return int(value)
    elif isinstance(value, str) and "str" in kinds:
        return value
    want = " or ".join(_TYPE_WORDS[k] for k in kinds)
    raise ConfigError(setting, value, f"must be {want}")


def replace_fields(obj: Any, updates: dict[str, Any], section: str) -> Any:
    """``dataclasses.replace`` with unknown keys and mistyped values reported as a
    ConfigError."""
    known = {f.name: f for f in fields(obj)}
    clean = {}
    for key, value in updates.items():
        if key not in known:
            raise ConfigError(f"{section}.{key}", value,
                              "unknown key; allowed: " + ", ".join(sorted(known)))
        clean[key] = coerce(f"{section}.{key}", str(known[key].type), value)
    return dataclasses.replace(obj, **clean)


def coerce_top(cls: type, updates: dict[str, Any], section: str = "run") -> dict[str, Any]:
    """``run.KEY`` overrides typed by the fields of the config class ``cls``."""
    known = {f.name: f for f in fields(cls)}
    return {k: coerce(f"{section}.{k}", str(known[k].type), v) for k, v in updates.items()}
