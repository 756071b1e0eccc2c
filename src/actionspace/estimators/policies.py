"""The policy classes every episodic estimator acts with (JAX; names in ``policyspec``).

A policy maps its parameters theta and an observation x to an action.  The estimators
need four things of it, for rows of observations x (n, obs):

* ``apply(theta, x, pstate)`` (n, m): one theta for every row; ``apply_each(thetas, x,
  pstate)``: one theta per row (ARS's candidates), ``numpy_each`` the same in NumPy
  for the host oracle, which calls it every environment step;
* ``score_rows(theta, x, v)`` (n, ...theta): row i is J_i' v_i, J_i = d apply(theta,
  x_i) / d theta, the vector-Jacobian product (REINFORCE's score: v = eps / s);
* ``pullback_at(theta, x, V)``: J(x)' V_k for each row V_k at ONE state x (1, obs)
  (ExAct's chain rule, eq. action_space_rl's X u_H);
* ``init(key)`` the starting theta, ``action_dim(theta)``, ``filter_dim(theta)``.

:class:`LinearPolicy` is a = K [(x - mean) / std, 1] with K the (m, obs [+ 1]) gain, its
products written out (the arithmetic every stored result was made with);
:class:`MLPPolicy` and :class:`FilePolicy` hold a flat vector theta (d,) and get their
products from ``jax.vjp``.  ``pstate`` is ARS V2's filter snapshot (mean, std) or None.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..config import ConfigError
from ..plugins import load_object
from ..policyspec import (
    PolicySpec,
    linear_features,
    mlp_forward,
    mlp_shapes,
    parse_policy,
    unflatten,
)


class LinearPolicy(NamedTuple):
    """a = K phi(x) with phi(x) = [(x - mean) / std, 1]: the filter when ``pstate`` is
    (mean, std), the 1 when ``bias``.  K has shape (m, d + bias)."""

    bias: bool = False

    spec = PolicySpec("linear")

    def features(self, x, pstate=None):
        if pstate is not None:
            x = (x - pstate[0]) / pstate[1]
        if self.bias:
            x = jnp.concatenate([x, jnp.ones(x.shape[:-1] + (1,), x.dtype)], axis=-1)
        return x

    def apply(self, K, x, pstate=None):
        """One gain K (m, p) for rows x (n, d): actions (n, m)."""
        return self.features(x, pstate) @ K.T

    def apply_each(self, gains, x, pstate=None):
        """Gains (n, m, p), one per row of x (n, d): a_i = gains_i phi(x_i)."""
        return jnp.einsum("nmd,nd->nm", gains, self.features(x, pstate))

    def numpy_each(self, gains, x, pstate=None):
        return np.einsum("nmd,nd->nm", gains, linear_features(x, pstate, self.bias))

    def score_rows(self, K, x, v):
        """v_i phi(x_i)' for each row: (n, m, p)."""
        return v[:, :, None] * self.features(x)[:, None, :]

    def pullback_at(self, K, x, V):
        """V_k phi(x)' for each row V_k at the one state x (1, d): (N, m, p)."""
        return V[:, :, None] * self.features(x)[0][None, None, :]

    def action_dim(self, K) -> int:
        return K.shape[0]

    def filter_dim(self, K) -> int:
        return K.shape[-1] - int(self.bias)


STATE_POLICY = LinearPolicy()  # a = K x: the LQR gain


def vjp_rows(apply: Callable, theta, x, v):
    """Row i: J_i' v_i, J_i the Jacobian of ``apply(theta, x_i[None])[0]`` in theta."""
    def one(xi, vi):
        _, back = jax.vjp(lambda t: apply(t, xi[None])[0], theta)
        return back(vi)[0]

    return jax.vmap(one)(x, v)


def vjp_at(apply: Callable, theta, x, V):
    """J(x)' V_k for each row V_k, J the Jacobian of ``apply(theta, x)[0]`` at one state."""
    _, back = jax.vjp(lambda t: apply(t, x)[0], theta)
    return jax.vmap(lambda v: back(v)[0])(V)


def _normalise(x, pstate):
    return x if pstate is None else (x - pstate[0]) / pstate[1]


class _FlatPolicy:
    """A policy over a flat vector theta (d,): the products from ``jax.vjp``."""

    obs_dim: int
    act_dim: int

    def score_rows(self, theta, x, v):
        return vjp_rows(self.apply, theta, x, v)

    def pullback_at(self, theta, x, V):
        return vjp_at(self.apply, theta, x, V)

    def action_dim(self, theta) -> int:
        return self.act_dim

    def filter_dim(self, theta) -> int:
        return self.obs_dim


@dataclass(frozen=True)
class MLPPolicy(_FlatPolicy):
    """tanh hidden layers of ``widths``, a linear output (its bias when ``bias``); the
    input filtered by ``pstate``.  theta: the layers' arrays flattened (``policyspec``)."""

    widths: tuple[int, ...]
    obs_dim: int
    act_dim: int
    bias: bool = True

    @property
    def spec(self) -> PolicySpec:
        return PolicySpec("mlp", self.widths)

    @property
    def shapes(self):
        return mlp_shapes(self.widths, self.obs_dim, self.act_dim, self.bias)

    @property
    def dim(self) -> int:
        return sum(math.prod(s) for _, s in self.shapes)

    def arrays(self, theta) -> dict[str, np.ndarray]:
        """The layers of theta under their saved names."""
        shapes = self.shapes
        return dict(zip([n for n, _ in shapes], unflatten(np.asarray(theta), shapes),
                        strict=True))

    def _forward(self, theta, x, xp):
        shapes = self.shapes
        return mlp_forward(unflatten(theta, shapes), [n for n, _ in shapes], x, xp)

    def apply(self, theta, x, pstate=None):
        return self._forward(theta, _normalise(x, pstate), jnp)

    apply_each = apply  # thetas (n, d): each row's layers are (n, out, in)

    def numpy_each(self, thetas, x, pstate=None):
        return self._forward(np.asarray(thetas), _normalise(np.asarray(x), pstate), np)

    def init(self, key):
        """Hidden layers ~ U(+-1/sqrt(fan_in)), the output layer zero (the zero policy)."""
        parts = []
        last = len(self.widths)
        for i, (name, shape) in enumerate(self.shapes):
            layer = int(name[5:name.index("_")])
            fan_in = self.obs_dim if layer == 0 else self.widths[layer - 1]
            if layer == last:
                parts.append(jnp.zeros(math.prod(shape)))
            else:
                lim = 1.0 / math.sqrt(fan_in)
                parts.append(jax.random.uniform(jax.random.fold_in(key, i), (math.prod(shape),),
                                                minval=-lim, maxval=lim))
        return jnp.concatenate(parts)


_FILE_PAIRS: dict = {}  # (file, name, obs, act) -> (init, apply, unravel, d)


@dataclass(frozen=True)
class FilePolicy(_FlatPolicy):
    """Your own pair ``NAME() -> (init, apply)`` from ``file`` (``policyspec``): ``apply``
    acts on one observation; theta is ``ravel_pytree`` of ``init``'s params."""

    file: str
    name: str
    obs_dim: int
    act_dim: int
    bias: bool = True

    @property
    def spec(self) -> PolicySpec:
        return PolicySpec("file", file=self.file, name=self.name)

    def _pair(self):
        k = (self.file, self.name, self.obs_dim, self.act_dim)
        if k not in _FILE_PAIRS:
            _FILE_PAIRS[k] = _load_pair(self.spec, self.obs_dim, self.act_dim)
        return _FILE_PAIRS[k]

    @property
    def dim(self) -> int:
        return self._pair()[3]

    def arrays(self, theta) -> dict[str, np.ndarray]:
        return {"params": np.asarray(theta)}

    def apply(self, theta, x, pstate=None):
        _, act, unravel, _ = self._pair()
        p = unravel(theta)
        return jax.vmap(lambda xi: act(p, xi))(_normalise(x, pstate))

    def apply_each(self, thetas, x, pstate=None):
        _, act, unravel, _ = self._pair()
        return jax.vmap(lambda t, xi: act(unravel(t), xi))(thetas, _normalise(x, pstate))

    def numpy_each(self, thetas, x, pstate=None):
        return np.asarray(_jit_each(self)(thetas, x, pstate))

    def init(self, key):
        init = self._pair()[0]
        return ravel_pytree(init(key, self.obs_dim, self.act_dim))[0]


_EACH: dict = {}


def _jit_each(policy):
    if policy not in _EACH:
        _EACH[policy] = jax.jit(policy.apply_each)
    return _EACH[policy]


def _load_pair(spec: PolicySpec, obs_dim: int, act_dim: int):
    """(init, apply, unravel, d) of a file policy, checked on one observation."""
    made = load_object(f"{spec.file}:{spec.name}", "policy")
    try:
        pair = made() if callable(made) else made
        init, act = pair if isinstance(pair, tuple) else (pair.init, pair.apply)
        params = init(jax.random.key(0), obs_dim, act_dim)
        flat, unravel = ravel_pytree(params)
        a = act(params, jnp.zeros(obs_dim))
    except Exception as err:  # noqa: BLE001  (your code: any error gets the same answer)
        raise ConfigError("policy", spec.text, f"{spec.name}() must return (init, apply) "
                          f"with init(key, obs_dim, act_dim) -> params and apply(params, obs)"
                          f" -> action; calling them raised {type(err).__name__}: {err}") \
            from None
    if jnp.shape(a) != (act_dim,):
        raise ConfigError("policy", spec.text, f"apply returned an action of shape "
                          f"{tuple(jnp.shape(a))} for one observation of {obs_dim}; the "
                          f"environment's actions have shape ({act_dim},)")
    return init, act, unravel, int(flat.shape[0])


def make_policy(text: str | PolicySpec, obs_dim: int, act_dim: int, bias: bool) -> Any:
    """The policy named ``text`` for observations of ``obs_dim`` and actions of
    ``act_dim`` (a ``ConfigError`` naming it when it cannot be built)."""
    spec = text if isinstance(text, PolicySpec) else parse_policy(text)
    if spec.kind == "linear":
        return LinearPolicy(bias=bias)
    if spec.kind == "mlp":
        return MLPPolicy(spec.widths, int(obs_dim), int(act_dim), bias)
    pol = FilePolicy(spec.file, spec.name, int(obs_dim), int(act_dim), bias)
    pol._pair()  # refused now, before any work, if it does not fit
    return pol


class PerRowPolicy(NamedTuple):
    """a_i = theta_i acting on x_i, one parameter set per row: the policies ARS rolls
    out.  ``numpy`` is the same map in NumPy, for the host-side oracle, which calls it
    once per environment step (a compiled call costs more than this small matmul there)."""

    policy: Any

    def __call__(self, gains, x, pstate=None):
        return self.policy.apply_each(gains, x, pstate)

    def numpy(self, gains, x, pstate=None):
        return self.policy.numpy_each(gains, x, pstate)

    def filter_dim(self, K) -> int:
        return self.policy.filter_dim(K)

    def filter_inputs(self, x):
        return x

    def bind(self, pstate, t):
        """(the policy the oracle rolls out, the filter snapshot it applies)."""
        return self, pstate
