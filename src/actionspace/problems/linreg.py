"""Linear regression as a one-step contextual bandit (paper III-B, PROTOCOL 2.1-2.2).

Instance per seed (PROTOCOL 2.1): w* = randn(d+1)/sqrt(d+1); C0 = G'G with G a
(d+1)x(d+1) Gaussian; the first floor(d/2) eigenvalues (in ``covariance_order``) are
doubled and the rest halved.  A context is x = (1, z/sqrt(d)) with z the last d
coordinates of N(0, C), i.e. the non-bias features are N(0, C[1:,1:]/d): the code's
draw-then-overwrite and Q12's block draw are equal in distribution.  The target is
y = w*'x + eps, eps ~ N(0, noise_std^2), one scalar per batch (code) or per example.

The loss of a prediction is ``scale * (y_hat - y)^2`` with scale 1/2 (code) or 1.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import rng
from ..config import MAX_SEED, ConfigError, _choice, _nonnegative, _positive
from .base import Problem
from .episodic import Episodic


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
            or not 0 <= self.instance_seed <= MAX_SEED
        ):
            raise ConfigError("protocol.instance_seed", self.instance_seed,
                              f"must be an integer seed in [0, {MAX_SEED}] (an int64 key), "
                              "or omitted")
        _choice("protocol.reinforce_score", self.reinforce_score, ("code", "exact"))
        _choice("protocol.reinforce_baseline", self.reinforce_baseline, ("none", "batch_mean"))
        _choice("protocol.natural_step", self.natural_step, ("kl", "sgd"))
        _choice("protocol.natural_fisher", self.natural_fisher, ("code", "exact"))

    @property
    def loss_scale(self) -> float:
        return 0.5 if self.loss == "half" else 1.0


class LinRegInstance(NamedTuple):
    w_star: jax.Array  # (d+1,) true weights, bias first
    chol: jax.Array  # (d, d) lower Cholesky factor of the feature covariance C[1:,1:]/d
    chol32: jax.Array  # the same in float32: samples are drawn in float32 (see ``draw``)
    heldout_key: jax.Array  # raw key data of this seed's fixed held-out test set


def covariance(key: jax.Array, dim: int, order: str) -> np.ndarray:
    """The (d+1)x(d+1) covariance C of PROTOCOL 2.1 step 2 (host side, float64)."""
    p = dim + 1
    g = np.asarray(jax.random.normal(key, (p, p), dtype=jnp.float64))
    c0 = g.T @ g
    if order == "eig":  # the code: numpy eig's own order (about descending)
        s, u = np.linalg.eig(c0)
        s, u = s.real.copy(), u.real
    else:  # Q12's deterministic fix: eigh, sorted descending
        s, u = np.linalg.eigh(c0)
        idx = np.argsort(-s, kind="stable")
        s, u = s[idx], u[:, idx]
    half = dim // 2
    s[:half] *= 2.0
    s[half:] /= 2.0
    c = (u * s) @ u.T
    return 0.5 * (c + c.T)


class LinReg(Problem):
    """Single-output linear regression in d dimensions plus a bias feature."""

    name = "linreg"
    metric = "test_loss"
    higher_is_better = False
    obs_skip = 1  # the bias feature is not normalised by ARS V2

    def __init__(self, dim: int, protocol: LinRegProtocol, dtype: str = "float64"):
        self.dim = dim
        self.n_params = dim + 1
        self.obs_dim = dim + 1
        self.protocol = protocol
        self.dtype = jnp.dtype(dtype)
        self.scale = protocol.loss_scale

    # what the runner and the config ask of a bandit experiment's problem class -----------
    @classmethod
    def from_config(cls, cfg) -> LinReg:
        return cls(cfg.dim, cfg.protocol, cfg.dtype)

    @staticmethod
    def run_id(cfg) -> str:
        return f"{cfg.experiment}-d{cfg.dim}"

    @staticmethod
    def params_of(cfg) -> int:
        return cfg.dim + 1

    @staticmethod
    def memory(cfg, batch: int, dirs: int, item: int) -> tuple[int, int, str, int]:
        """(bytes per seed, bytes once, the setting that sets them, its value)."""
        d = cfg.dim + 1
        test = getattr(cfg.protocol, "test_size", 0) \
            if getattr(cfg.protocol, "test_set", "") == "heldout" else 0
        # per seed: the Cholesky factor in float64 and float32, a held-out set, the
        # contexts of a batch and ARS's perturbed parameters; once: the covariance's
        # eigendecomposition (about six d x d float64 arrays)
        per_seed = d * d * 12 + test * d * item + 3 * batch * d * 8 + 2 * dirs * d * item
        return per_seed, 6 * d * d * 8, "dim", cfg.dim

    def coords(self) -> dict:
        return {"dim": self.dim}

    # instance (host side, once per seed) ---------------------------------------------
    def make_instance(self, key: jax.Array) -> LinRegInstance:
        k_w, k_c, k_test = jax.random.split(key, 3)
        p = self.n_params
        w_star = np.asarray(jax.random.normal(k_w, (p,), dtype=jnp.float64)) / np.sqrt(p)
        c = covariance(k_c, self.dim, self.protocol.covariance_order)
        feat_cov = c[1:, 1:] / self.dim
        chol = np.linalg.cholesky(feat_cov)
        return LinRegInstance(
            w_star=jnp.asarray(w_star, self.dtype),
            chol=jnp.asarray(chol, self.dtype),
            chol32=jnp.asarray(chol, jnp.float32),
            heldout_key=jax.random.key_data(k_test),
        )

    def init_params(self, key: jax.Array, inst: LinRegInstance) -> jax.Array:
        """w0 = 5 randn(d+1)/sqrt(d+1) (PROTOCOL 2.1 step 5)."""
        p = self.n_params
        return (5.0 / float(np.sqrt(p))) * rng.normal(key, (p,), self.dtype)

    # the world -------------------------------------------------------------------------
    def draw(self, inst: LinRegInstance, key: jax.Array, n: int, noise: str | None = None):
        """n contexts x (n, d+1) and their hidden targets y (n,)."""
        k_z, k_e = jax.random.split(key)
        # Contexts are *drawn* in float32 (normals 2.4x and the d^2 matmul 2x faster on
        # CPU; relative error 1e-7 in a random sample), then learned on in self.dtype.
        z = rng.normal(k_z, (n, self.dim))
        feats = (z @ inst.chol32.T).astype(self.dtype)
        x = jnp.concatenate([jnp.ones((n, 1), self.dtype), feats], axis=1)
        mode = noise or self.protocol.label_noise
        shape = (1,) if mode == "per_batch" else (n,)
        eps = rng.normal(k_e, shape, self.dtype)
        eps = self.protocol.noise_std * eps
        return x, x @ inst.w_star + eps

    def apply(self, params: jax.Array, x: jax.Array) -> jax.Array:
        """The linear predictor's output (the mean action)."""
        return x @ params

    def loss(self, pred: jax.Array, y: jax.Array) -> jax.Array:
        return self.scale * (pred - y) ** 2

    def reward(self, action: jax.Array, y: jax.Array) -> jax.Array:
        """r = -loss (PROTOCOL 2.2; r = -(y_hat - y)^2 in the paper's text)."""
        return -self.loss(action, y)

    # evaluation (never counted as samples) --------------------------------------------
    @staticmethod
    def effective_weights(params: jax.Array, obs_norm) -> jax.Array:
        """Raw-feature weights of x~'theta with x~ = (1, (x[1:] - mean)/std)."""
        if obs_norm is None:
            return params
        mean, std = obs_norm
        w = params[1:] / std
        return jnp.concatenate([(params[0] - w @ mean)[None], w])

    def expected_loss(self, inst: LinRegInstance, w: jax.Array) -> jax.Array:
        """E[loss] = scale * ((w - w*)' E[x x'] (w - w*) + noise_std^2), exactly."""
        delta = w - inst.w_star
        quad = delta[0] ** 2 + jnp.sum((inst.chol.T @ delta[1:]) ** 2)
        return self.scale * (quad + self.protocol.noise_std**2)

    def evaluate(self, inst: LinRegInstance, key, params, obs_norm, test_batch: int):
        """The test metric of PROTOCOL 2.2 under ``protocol.test_set`` (Q9)."""
        w = self.effective_weights(params, obs_norm)
        mode = self.protocol.test_set
        if mode == "expected":
            return self.expected_loss(inst, w)
        if mode == "heldout":
            k = jax.random.wrap_key_data(inst.heldout_key)
            x, y = self.draw(inst, k, self.protocol.test_size, noise="per_example")
        else:  # "train_batch": a fresh batch of the training batch size (the code)
            x, y = self.draw(inst, key, test_batch)
        return jnp.mean(self.loss(x @ w, y))


class LinRegEpisodic(Episodic):
    """Linear regression as an episodic problem with H = 1: the same bandit, seen by the
    episodic estimators and ``run gym``'s one runner (ARS on the gain, REINFORCE with its
    learned exploration, and ExAct, which at H = 1 is random search in action space with
    the base's context and noise replayed: common random numbers).

    One episode is one context: reset draws the features z C^(1/2)' / sqrt(d) (the bias
    is the runner's ``run.bias`` column, so a = K [x, 1] is the linear predictor), the
    step's noise is the label noise, and the reward is -scale (a - y)^2 with
    y = w*'(1, x) + eps, exactly :meth:`LinReg.reward`; one step, one sample.  The
    instance is :meth:`LinReg.make_instance`'s (w*, C) for the same key.  What differs
    from ``run linreg``: the runner's zero initial gain (not 5 randn / sqrt(d + 1)), the
    evaluation (the mean return of ``run.eval_episodes`` fresh contexts, not the test
    loss) and the estimators' update rules (those of the episodic problems).

        actionspace run gym --env actionspace.problems.linreg:LinRegEpisodic \\
            --env-kwargs '{"dim": 10}' --methods ars_v1t,reinforce,exact
    """

    action_dim, horizon = 1, 1

    def __init__(self, dim: int = 10, noise_std: float | None = None, loss: str | None = None,
                 covariance_order: str | None = None):

        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ConfigError("env-kwargs dim", dim, "a positive integer")
        base = LinRegProtocol()
        proto = dataclasses.replace(
            base, noise_std=base.noise_std if noise_std is None else noise_std,
            loss=loss or base.loss, covariance_order=covariance_order or base.covariance_order)
        proto.validate()
        self.bandit = LinReg(dim, proto)
        self.obs_dim = dim

    def make_instance(self, key) -> LinRegInstance:
        return self.bandit.make_instance(key)

    def reset(self, inst: LinRegInstance, key, n: int):
        x, _ = self.bandit.draw(inst, key, n, noise="per_example")
        return x[:, 1:]  # the features; the runner's bias column is the 1

    def noise(self, inst: LinRegInstance, key, t, n: int):
        eps = rng.normal(jax.random.fold_in(key, t), (n,), self.bandit.dtype)
        return self.bandit.protocol.noise_std * eps

    def step(self, inst: LinRegInstance, x, a, xi):
        y = inst.w_star[0] + x @ inst.w_star[1:] + xi
        return x, self.bandit.reward(a[:, 0], y)
