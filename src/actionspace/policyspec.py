"""Policy classes by name, in NumPy: what ``--policy`` accepts and how a saved policy acts.

A policy class is a pure pair over a parameter pytree (``estimators/policies.py`` holds
the JAX side every estimator uses):

    init(key, obs_dim, act_dim) -> params      apply(params, obs_normalized) -> action

Its name (``--policy``, ``--policies``, ``run.policy``):

``linear``          a = K [x, 1] (the 1 unless ``run.bias=false``): today's policy, with
                    ARS V2's filter applied to x first.  d = m (n + 1).
``mlp:W1,W2,...``   tanh hidden layers of widths W1, W2, ..., a linear output layer.
                    Hidden layers start from U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for their
                    weights and biases (PyTorch's default); the output layer starts at
                    zero, so the first policy is the zero policy, as for ``linear``.  The
                    output layer has a bias unless ``run.bias=false``.
``FILE.py:NAME``    your own: ``NAME()`` returns the pair ``(init, apply)``: ``init(key,
                    obs_dim, act_dim)`` a pytree of arrays (``key`` a JAX key),
                    ``apply(params, obs)`` the action (act_dim,) for ONE normalised
                    observation (obs_dim,), written with ``jax.numpy``.

d, the number of parameters, is the length of the flattened params; every run records
it.  An MLP's flat vector holds, layer by layer, the weight (out, in) row by row and
then the bias (out,); a saved policy file has each as ``layer{i}_weight`` /
``layer{i}_bias`` (``policy.py``), so NumPy alone can act with it (:func:`mlp_forward`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import ConfigError, physical_memory
from .plugins import file_digest

LINEAR = "linear"
MAX_WIDTH = 1 << 16  # a hidden layer wider than this is a typo, not a policy


@dataclass(frozen=True)
class PolicySpec:
    """A parsed policy name: ``kind`` "linear", "mlp" (``widths``) or "file" (``file``,
    ``name``); ``text`` as given, normalised ("mlp:8,8")."""

    kind: str
    widths: tuple[int, ...] = ()
    file: str = ""
    name: str = ""

    @property
    def text(self) -> str:
        if self.kind == "mlp":
            return "mlp:" + ",".join(map(str, self.widths))
        if self.kind == "file":
            return f"{self.file}:{self.name}"
        return LINEAR

    @property
    def slug(self) -> str:
        """The spec in a folder name: "" (linear), "mlp8-8", "file-NAME"."""
        if self.kind == "mlp":
            return "mlp" + "-".join(map(str, self.widths))
        return "" if self.kind == "linear" else f"file-{self.name}"


def parse_policy(text, setting: str = "policy") -> PolicySpec:
    """The policy named ``text``, or a one-line error naming ``setting`` and the value."""
    allowed = "linear, mlp:W1,W2,... (positive integer widths) or path/to/file.py:NAME"
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(setting, text, "name a policy: " + allowed)
    t = text.strip()
    if t == LINEAR:
        return PolicySpec(LINEAR)
    if t.startswith("mlp:") or t == "mlp":
        # widths comma-separated, or joined by x as in a --policies list (mlp:64x64)
        parts = t[4:].replace("x", ",").split(",") if t.startswith("mlp:") else [""]
        widths = []
        for p in parts:
            p = p.strip()
            if not p.isdigit() or int(p) < 1 or int(p) > MAX_WIDTH:
                raise ConfigError(setting, text, f"hidden widths must be integers from 1 to "
                                  f"{MAX_WIDTH:,}, comma-separated, e.g. mlp:64,64; "
                                  f"allowed: {allowed}")
            widths.append(int(p))
        return PolicySpec("mlp", tuple(widths))
    file, _, name = t.rpartition(":")
    if file.endswith(".py") and name.isidentifier():
        return PolicySpec("file", file=file, name=name)
    if t.endswith(".py"):
        raise ConfigError(setting, text, "a policy file needs :NAME, the function in it that "
                                         "returns (init, apply): path/to/file.py:NAME")
    raise ConfigError(setting, text, "unknown policy class; allowed: " + allowed)


def parse_policies(text, setting: str = "policies") -> list[PolicySpec]:
    """A ``--policies`` list: comma-separated names, ``mlp`` widths joined by ``x``
    ("linear,mlp:8,mlp:32x32") or the list itself; distinct."""
    items = text if isinstance(text, list | tuple) else _split(text, setting)
    specs = [parse_policy(p, setting) for p in items]
    seen = [s.text for s in specs]
    dup = sorted({s for s in seen if seen.count(s) > 1})
    if not specs or dup:
        raise ConfigError(setting, text, "name each policy once" if dup else
                          "name at least one policy")
    return specs


def check_sweep_sets(sets) -> None:
    """A sweep over ``--policies`` sets ``run.policy`` itself: refuse a ``--set`` of it."""
    given = [str(x) for x in sets if str(x).startswith("run.policy=")]
    if given:
        raise ConfigError("--set run.policy", given, "--policies names the policies; leave "
                                                     "run.policy out")


def _split(text, setting: str) -> list[str]:
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(setting, text, "a comma list of policies, e.g. "
                                         "linear,mlp:8,mlp:32x32")
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            raise ConfigError(setting, text, "an empty item; a comma list of policies, e.g. "
                                             "linear,mlp:8,mlp:32x32")
        if out and item.isdigit() and out[-1].startswith("mlp:"):
            raise ConfigError(setting, text, "join an MLP's widths with x in a list "
                                             "(mlp:64x64), commas separate policies")
        out.append(item.replace("x", ",") if item.startswith("mlp:") else item)
    return out


def linear_features(obs, pstate, bias: bool) -> np.ndarray:
    """[(x - mean) / std, 1] in NumPy for one state or rows of states (``pstate`` (mean,
    std) or None; the 1 only with ``bias``)."""
    x = np.asarray(obs, np.float64)
    if pstate is not None:
        x = (x - pstate[0]) / pstate[1]
    if bias:
        x = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)
    return x


def linear_action(K, obs, pstate, bias: bool) -> np.ndarray:
    """a = K [(x - mean) / std, 1] in NumPy: the trained policy, as evaluated and as
    saved."""
    return K @ linear_features(obs, pstate, bias)


def policy_code(text: str) -> dict[str, str]:
    """``{"policy_code": DIGEST}`` for a policy file of yours (editing it reruns its
    runs), ``{}`` for a built-in class."""
    spec = parse_policy(text)
    return {} if spec.kind != "file" else {"policy_code": file_digest(spec.file)}


def mlp_shapes(widths, obs_dim: int, act_dim: int, bias: bool) -> list[tuple[str, tuple]]:
    """(name, shape) of every array of an MLP, in flat-vector order."""
    sizes = [int(obs_dim), *map(int, widths), int(act_dim)]
    out = []
    for i in range(len(sizes) - 1):
        out.append((f"layer{i}_weight", (sizes[i + 1], sizes[i])))
        if i < len(sizes) - 2 or bias:
            out.append((f"layer{i}_bias", (sizes[i + 1],)))
    return out


def policy_dim(spec: PolicySpec, obs_dim: int, act_dim: int, bias: bool) -> int:
    """d, for a linear or MLP policy (a file's is known once its init has run)."""
    if spec.kind == "linear":
        return act_dim * (obs_dim + int(bias))
    return sum(math.prod(s) for _, s in mlp_shapes(spec.widths, obs_dim, act_dim, bias))


def unflatten(theta, shapes) -> list:
    """The arrays of flat vector(s) ``theta`` (..., d), in ``shapes``' order (NumPy or JAX:
    slices and reshapes only)."""
    out, lo = [], 0
    lead = theta.shape[:-1]
    for _, shape in shapes:
        n = math.prod(shape)
        out.append(theta[..., lo:lo + n].reshape(lead + tuple(shape)))
        lo += n
    return out


def mlp_forward(arrays, names, x, xp=np):
    """The MLP's action for rows x (..., n) with one set of arrays (no leading batch) or
    one set per row (weights (rows, out, in)): tanh after every layer but the last."""
    layers = _layers(arrays, names)
    h = x
    for i, (w, b) in enumerate(layers):
        h = xp.einsum("...oi,...i->...o", w, h) if w.ndim > 2 else h @ w.T
        if b is not None:
            h = h + b
        if i < len(layers) - 1:
            h = xp.tanh(h)
    return h


def _layers(arrays, names) -> list[tuple]:
    by = dict(zip(names, arrays, strict=True))
    out, i = [], 0
    while f"layer{i}_weight" in by:
        out.append((by[f"layer{i}_weight"], by.get(f"layer{i}_bias")))
        i += 1
    return out


def check_policy_memory(spec: PolicySpec, d: int, rows: int) -> None:
    """Refuse a d whose per-update arrays (``rows`` parameter vectors: ARS's candidates
    and directions, REINFORCE's per-trajectory scores, about three sets of them) cannot
    fit in memory."""
    need, have = 8.0 * d * max(rows, 1) * 3, physical_memory()
    if need > have:
        raise ConfigError("policy", spec.text, f"d = {d:,} parameters, {rows} vectors of d "
                          f"per update: about {need / 2**30:,.1f} GiB of memory, this "
                          f"machine has {have / 2**30:,.1f} GiB")
