"""Trained policies as files a user keeps: one ``.npz`` per run, NumPy alone reads it.

``run gym`` writes ``OUT/policies/METHOD-HH-seedSEED-HASH.npz`` beside each run file, with
the run's final policy and its best one (the highest evaluation return, or the lowest
exact cost, among the run's evaluations; the evaluation episodes are the run's own, so
"best" is chosen on them).  The policy is linear, as trained:

    a = K [(x - mean) / std, 1]        (the 1 only with a bias; mean / std only with
                                        ARS V2's observation filter)

Keys of the file (``numpy.load(path)`` needs no pickle; strings are 0-d unicode
arrays, JSON where they hold a structure):

=====================  ==============================================================
``format``             1
``final_gain``         K of the final policy, (action_dim, obs_dim [+ 1])
``final_obs_mean``     the filter's mean at the end, (obs_dim,), or (0,): no filter
``final_obs_std``      the filter's std at the end, as ``final_obs_mean``
``best_gain``, ...     the same three for the best policy
``bias``               whether the last column of K multiplies a constant 1
``final_value``        its evaluation (``metric``) at ``final_samples`` samples
``best_value``         the best evaluation, at ``best_samples`` samples
``metric``             "return" (higher is better) or "cost" (exact J(K), lower)
``env_id``             the environment as ``run gym --env`` took it (id with version,
                       or ``module:Class``), ``env_kwargs`` (JSON), ``horizon``
``method``, ``seed``   the run; ``config`` (JSON) everything that determined it
``versions``           JSON: actionspace, gymnasium and, where loaded, mujoco
=====================  ==============================================================

Any other policy class (``run.policy``, ``policyspec``) is saved as its arrays: the keys
``final_layer{i}_weight`` (out, in) and ``final_layer{i}_bias`` (out,) of an MLP, layer 0
reading the (filtered) observation, tanh after every layer but the last (the same for
``best_``); ``final_params`` (the flat vector) for a policy file of yours; then ``policy``
(its name, e.g. "mlp:64,64"), ``obs_dim``, ``act_dim``, and ``format`` 2.  A linear
policy's file keeps format 1 and its keys above (``policy`` = "linear" added).

``load_policy(path)`` gives a :class:`Policy` (``act(obs)``), ``evaluate_policy`` runs
it on its environment with a plain gymnasium loop, and ``actionspace eval RUN_DIR``
does both from the command line.  This module needs NumPy only (gymnasium to evaluate).
"""

from __future__ import annotations

import io
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .config import ConfigError
from .envs.faults import check_reset, check_step
from .envs.make import make_env
from .policyspec import (  # noqa: F401  (linear_features, linear_action: their home before)
    LINEAR,
    linear_action,
    linear_features,
    mlp_forward,
    mlp_shapes,
    parse_policy,
    unflatten,
)
from .store import atomic_write_bytes


def policy_path(out: str | Path, rec: dict, legacy: bool = False) -> Path:
    """Where ``run gym`` keeps a run's policies: OUT/policies/METHOD-HH-seedSEED-HASH.npz
    (H: the run's horizon; ``legacy``: the name before it, without the horizon)."""
    h = (rec.get("config") or {}).get("horizon")
    tag = "" if legacy or h is None else f"-H{int(h)}"
    return Path(out) / "policies" / (f"{rec['method']}{tag}-seed{rec['seed']}-"
                                     f"{rec['config_hash']}.npz")


def write_policy(out: str | Path, cfg, rec: dict) -> Path:
    """The run's final and best policies as one ``.npz`` (``actionspace.policy``)."""

    pol, bp = rec["policy"], rec.get("best_policy") or rec["policy"]
    values = [v for v in rec["values"] if v is not None]

    def pair(p):
        return record_arrays(pol, p), None if p["filter"] is None else tuple(p["filter"])

    data = policy_bytes(
        final=pair(pol), best=pair(bp), bias=bool(pol["bias"]), metric=rec["metric"],
        spec=pol.get("spec", LINEAR), dims=(pol.get("obs_dim"), pol.get("act_dim")),
        env_id=cfg.env, env_kwargs=cfg.env_kwargs, horizon=cfg.horizon,
        method=rec["method"], seed=rec["seed"], config=rec["config"],
        final_value=rec["values"][-1] if rec["values"] and rec["values"][-1] is not None
        else math.nan, final_samples=rec["samples_used"],
        best_value=bp.get("value", values[-1] if values else math.nan),
        best_samples=bp.get("samples", rec["samples_used"]))
    path = policy_path(out, rec)
    atomic_write_bytes(path, data)
    return path


def record_arrays(pol: dict, p: dict) -> dict[str, np.ndarray]:
    """The arrays of a run record's policy ``p`` under their saved names (``pol``: the
    record's final policy, which names the class and sizes)."""
    spec = parse_policy(pol.get("spec", LINEAR))
    if spec.kind == "linear":
        return {"gain": np.asarray(p["gain"], np.float64)}
    theta = np.asarray(p["params"], np.float64)
    if spec.kind == "file":
        return {"params": theta}
    shapes = mlp_shapes(spec.widths, pol["obs_dim"], pol["act_dim"], bool(pol["bias"]))
    return dict(zip([n for n, _ in shapes], unflatten(theta, shapes), strict=True))


FORMAT = 1  # a linear policy's file
FORMATS = (1, 2)  # 2: any other policy class (its arrays by layer)
WHICH = ("final", "best")


@dataclass(frozen=True)
class Policy:
    """A trained policy and where it came from: a linear one's ``gain``, or any other
    class's ``arrays`` (by saved name) and ``spec``."""

    gain: np.ndarray | None
    obs_mean: np.ndarray | None
    obs_std: np.ndarray | None
    bias: bool
    env_id: str
    env_kwargs: dict = field(default_factory=dict)
    horizon: int = 0
    which: str = "final"
    method: str = ""
    seed: int = 0
    value: float = float("nan")
    metric: str = "return"
    spec: str = LINEAR
    arrays: dict = field(default_factory=dict)
    dims: tuple = (None, None)  # (obs_dim, act_dim) of a non-linear policy

    def act(self, obs) -> np.ndarray:
        """The action for one observation (float64), as the run evaluated it."""
        ps = None if self.obs_mean is None else (self.obs_mean, self.obs_std)
        if self.gain is not None:
            return linear_action(self.gain, obs, ps, self.bias)
        x = linear_features(obs, ps, False)
        spec = parse_policy(self.spec)
        if spec.kind == "mlp":
            names = list(self.arrays)
            return mlp_forward([self.arrays[n] for n in names], names, x)
        return file_action(spec, self.dims, self.bias, self.arrays["params"], x)

    __call__ = act


def file_action(spec, dims, bias: bool, theta, x) -> np.ndarray:
    """A policy file of yours acting on one observation: your ``apply`` (JAX; imported
    only here, the built-in classes act with NumPy)."""
    from .estimators.policies import make_policy

    pol = make_policy(spec, dims[0], dims[1], bias)
    return np.asarray(pol.numpy_each(theta[None], np.asarray(x)[None], None)[0], np.float64)


def _versions() -> dict[str, str]:

    out = {"actionspace": __version__}
    for mod in ("gymnasium", "mujoco"):
        if mod in sys.modules:
            out[mod] = getattr(sys.modules[mod], "__version__", "?")
    return out


def _filter_arrays(pstate) -> tuple[np.ndarray, np.ndarray]:
    if pstate is None:
        return np.zeros(0), np.zeros(0)
    mean, std = pstate
    return np.asarray(mean, np.float64), np.asarray(std, np.float64)


def policy_bytes(*, final: tuple, best: tuple, bias: bool, metric: str, env_id: str,
                 env_kwargs: dict, horizon: int, method: str, seed: int, config: dict,
                 final_value: float, final_samples: int, best_value: float,
                 best_samples: int, spec: str = LINEAR, dims: tuple = (None, None)) -> bytes:
    """The ``.npz`` of a run; ``final`` and ``best`` are (arrays by saved name, filter
    state or None); a linear policy's arrays are {"gain": K} (K alone is taken too)."""
    linear = spec == LINEAR
    arrays: dict[str, Any] = {"format": np.int64(FORMAT if linear else 2),
                              "bias": np.bool_(bias), "policy": np.str_(spec)}
    if not linear:
        arrays["obs_dim"], arrays["act_dim"] = np.int64(dims[0]), np.int64(dims[1])
    for name, (parts, pstate) in (("final", final), ("best", best)):
        mean, std = _filter_arrays(pstate)
        parts = parts if isinstance(parts, dict) else {"gain": parts}
        for key, value in parts.items():
            arrays[f"{name}_{key}"] = np.asarray(value, np.float64)
        arrays[f"{name}_obs_mean"], arrays[f"{name}_obs_std"] = mean, std
    arrays.update({
        "final_value": np.float64(final_value), "final_samples": np.int64(final_samples),
        "best_value": np.float64(best_value), "best_samples": np.int64(best_samples),
        "metric": np.str_(metric), "env_id": np.str_(env_id),
        "env_kwargs": np.str_(json.dumps(env_kwargs, sort_keys=True, default=_jsonable)),
        "horizon": np.int64(horizon), "method": np.str_(method), "seed": np.int64(seed),
        "config": np.str_(json.dumps(config, sort_keys=True, default=_jsonable)),
        "versions": np.str_(json.dumps(_versions(), sort_keys=True))})
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def load_policy(path: str | Path, which: str = "final") -> Policy:
    """The ``final`` or ``best`` policy of a policy file (see the module docstring)."""
    if which not in WHICH:
        raise ConfigError("which", which, "allowed: " + ", ".join(WHICH))
    path = Path(path)
    if not path.is_file():
        raise ConfigError("policy", str(path), "is not a file (a run's policies are in "
                                               "OUT/policies/*.npz)")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as err:  # noqa: BLE001  (any unreadable file gets the same answer)
        raise ConfigError("policy", str(path), f"is not a policy file ({err})") from None
    if int(d.get("format", -1)) not in FORMATS:
        raise ConfigError("policy", str(path), f"has format {d.get('format')}, this "
                                               f"version reads {', '.join(map(str, FORMATS))}")
    try:
        trained = json.loads(str(d["config"])).get("env")
    except (KeyError, ValueError, AttributeError):
        trained = None
    if trained is not None and trained != str(d["env_id"]):
        raise ConfigError("policy", str(path), f"names env_id {str(d['env_id'])!r} but its run "
                                               f"trained on {trained!r} (its config): the file "
                                               "was edited or damaged")
    mean, std = d[f"{which}_obs_mean"], d[f"{which}_obs_std"]
    spec = str(d.get("policy", LINEAR))
    pre = f"{which}_"
    arrays = {} if spec == LINEAR else {k[len(pre):]: v for k, v in d.items()
                                        if k.startswith(pre) and not k.startswith(pre + "obs_")
                                        and k not in (pre + "value", pre + "samples")}
    return Policy(gain=d[f"{which}_gain"] if spec == LINEAR else None,
                  spec=spec, arrays=arrays,
                  dims=(int(d.get("obs_dim", -1)), int(d.get("act_dim", -1))),
                  obs_mean=mean if mean.size else None,
                  obs_std=std if std.size else None, bias=bool(d["bias"]),
                  env_id=str(d["env_id"]), env_kwargs=json.loads(str(d["env_kwargs"])),
                  horizon=int(d["horizon"]), which=which, method=str(d["method"]),
                  seed=int(d["seed"]), value=float(d[f"{which}_value"]),
                  metric=str(d["metric"]))


def policy_files(path: str | Path) -> list[Path]:
    """The policy files of a run folder (``OUT/policies/*.npz``), or the one file given."""
    path = Path(path)
    if path.is_file():
        return [path]
    files = sorted((path / "policies").glob("*.npz")) if path.is_dir() else []
    if not files:
        raise ConfigError("path", str(path), "holds no policy: give a `run gym` output "
                                             "folder (OUT/policies/*.npz) or one .npz file")
    return files


def check_fits(policy: Policy, env, env_id: str) -> None:
    """Refuse, before acting, a policy whose sizes are not the environment's: its gain
    is (action_dim, obs_dim [+ 1]) and its filter (obs_dim,)."""
    obs, act = env.observation_space.shape, env.action_space.shape
    theirs = f"the policy ({policy.which} of {policy.method} seed {policy.seed}, trained " \
             f"on {policy.env_id})"
    if policy.gain is None:
        if len(obs) != 1 or len(act) != 1 or tuple(policy.dims) != (obs[0], act[0]):
            raise ConfigError("policy", policy.env_id,
                              f"{theirs} ({policy.spec}) reads observations of "
                              f"{policy.dims[0]} and acts in {policy.dims[1]}; {env_id} has "
                              f"observations of shape {tuple(obs)} and actions of shape "
                              f"{tuple(act)}")
        return
    want = (act[0] if act else 1, (obs[0] if obs else 1) + int(policy.bias))
    if len(obs) != 1 or len(act) != 1 or tuple(policy.gain.shape) != want or (
            policy.obs_mean is not None and policy.obs_mean.shape != obs):
        raise ConfigError("policy", policy.env_id,
                          f"{theirs} has a gain of shape {tuple(policy.gain.shape)} (action "
                          f"{policy.gain.shape[0]}, observation "
                          f"{policy.gain.shape[1] - int(policy.bias)}"
                          f"{' + bias' if policy.bias else ''}); {env_id} has observations "
                          f"of shape {tuple(obs)} and actions of shape {tuple(act)}")


def evaluate_policy(policy: Policy, episodes: int = 10, seed: int = 0,
                    horizon: int | None = None, video: str | Path | None = None,
                    env=None, env_id: str | None = None) -> list[float]:
    """Returns of ``episodes`` episodes, episode i from ``reset(seed=seed + i)``, each at
    most ``horizon`` steps (default: the run's); a plain gymnasium loop.  ``video``: the
    first episode's frames written to that file (``render_mode="rgb_array"``, written
    by gymnasium's ``save_video``, which needs moviepy).  ``env_id`` (with its own
    kwargs in ``env_kwargs``) evaluates on another environment than the one the policy
    was trained on, on purpose; either way the policy's sizes must fit it (else a
    ``ConfigError`` naming both) and a fault of the environment stops it with an
    ``EnvFault`` naming the step.  A JAX episodic problem's policy is evaluated on the
    instance its run trained on, episode i's draws from key(seed + i)."""

    if episodes < 1:
        raise ConfigError("episodes", episodes, "an integer of at least 1")
    horizon = horizon or policy.horizon
    if horizon < 1:
        raise ConfigError("horizon", horizon, "an integer of at least 1")
    frames: list = []
    own = env is None
    name = env_id or policy.env_id
    if own:
        kw = dict(policy.env_kwargs) if env_id is None else {}
        if video is not None:
            kw["render_mode"] = "rgb_array"
        try:
            env = make_env(name, kw)
        except ConfigError as err:
            if video is None:
                raise
            raise ConfigError("--video", str(video), f"{name} cannot be made with "
                                                     f"render_mode='rgb_array' ({err})") from None
    try:
        check_fits(policy, env, name)
        if hasattr(env.unwrapped, "for_run"):  # a JAX problem: the run's own instance
            env.unwrapped.for_run(policy.seed)
        out = []
        shape, dtype = env.observation_space.shape, env.action_space.dtype
        for i in range(episodes):
            x = check_reset(env, int(seed) + i, name, shape)
            total = 0.0
            for t in range(horizon):
                if video is not None and i == 0:
                    frames.append(_frame(env, name, video))
                a = policy.act(x).astype(dtype)
                x, r, term, trunc = check_step(env, a, name, t, int(seed) + i, shape)
                total += r
                if term or trunc:
                    break
            out.append(total)
    finally:
        if own:
            env.close()
    if video is not None:
        _write_video(frames, video, env)
    return out


def _frame(env, env_id: str, video):
    try:
        frame = env.render()
    except Exception as err:  # noqa: BLE001  (MuJoCo without an offscreen GL, and the like)
        raise ConfigError("--video", str(video), f"{env_id} could not render offscreen "
                                                 f"({type(err).__name__}: {err}); for MuJoCo "
                                                 "set MUJOCO_GL=egl or osmesa") from None
    if frame is None:
        raise ConfigError("--video", str(video), f"{env_id} renders no rgb_array frames")
    return frame


def _write_video(frames: list, video, env) -> None:
    try:
        from gymnasium.utils.save_video import save_video
    except ImportError as err:
        raise ConfigError("--video", str(video), f"needs moviepy to write frames ({err}); "
                                                 "pip install moviepy") from None
    video = Path(video)
    fps = (getattr(env, "metadata", None) or {}).get("render_fps", 30)
    save_video(frames, str(video.parent), fps=fps, name_prefix=video.stem,
               episode_trigger=lambda e: True)
    made = video.parent / f"{video.stem}-episode-0.mp4"  # save_video's own name
    if made != video:
        made.replace(video)


def policy_of_run(path: str | Path) -> Callable[[np.ndarray], np.ndarray]:
    """The trained policy of a run file: ``act(obs) -> action`` (NumPy), as evaluated."""
    rec = json.loads(Path(path).read_text())
    pol = rec["policy"]
    ps = None if pol["filter"] is None else tuple(np.asarray(v) for v in pol["filter"])
    if "gain" not in pol:  # any other policy class: as its saved file acts
        arrays = record_arrays(pol, pol)
        spec = pol["spec"]
        p = Policy(gain=None, obs_mean=None if ps is None else ps[0],
                   obs_std=None if ps is None else ps[1], bias=bool(pol["bias"]),
                   env_id=rec["config"]["env"], spec=spec, arrays=arrays,
                   dims=(pol["obs_dim"], pol["act_dim"]))
        return p.act
    K = np.asarray(pol["gain"], np.float64)
    return lambda obs: linear_action(K, np.asarray(obs, np.float64), ps, pol["bias"])
