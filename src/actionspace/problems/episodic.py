"""Episodic problems and their oracles by rollouts.

An episodic problem is pure functions of an *instance* pytree (gymnax's split of
parameters and state; a bandit is the case H = 1):

* ``reset(inst, key, n) -> x``: n start states (the policy's inputs), shape (n, d);
* ``noise(inst, key, t, n) -> xi``: the environment's randomness for step t, a pure
  function of (key, t), so a replay with the same key meets the same noise (common
  random numbers);
* ``step(inst, x, a, xi) -> (x', r)``: one transition of n rows and its rewards.

The oracles below are the only place samples are counted (one sample = one
environment step, PROTOCOL 0.1).  An estimator gets one oracle and calls it at its own
information level:

============  ===================================================  ==========================
level         the estimator gets                                    method
============  ===================================================  ==========================
parameter     the return of each policy it proposes                 :meth:`returns`
action        its own stochastic actions' trajectories, streamed    :meth:`rollouts`
replay        a base rollout and perturbed replays of its actions   :meth:`replays`
============  ===================================================  ==========================

:class:`JaxOracle` runs them inside the compiled loop for a JAX problem (the LQR
system); :class:`actionspace.problems.gym.GymOracle` runs the same calls on a gymnasium
vector environment, so every episodic estimator runs on both unchanged.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax


class Episodic:
    """The interface of a JAX episodic problem (see the module docstring)."""

    name = "episodic"

    def reset(self, inst, key, n: int):
        raise NotImplementedError

    def noise(self, inst, key, t, n: int):
        raise NotImplementedError

    def step(self, inst, x, a, xi):
        raise NotImplementedError

    def initial_gain(self, inst):
        raise NotImplementedError

    def oracle(self, inst) -> JaxOracle:
        return JaxOracle(self, inst)


class Returns(NamedTuple):
    """Parameter level: one return per proposed policy, the states the rollouts visited
    (``None`` where the oracle was not asked for them) and the steps they took."""

    returns: jax.Array
    visited: Any
    samples: Any


class Replays(NamedTuple):
    """Replay level: the base rollout's return ``r0``, each replay's return ``rr`` and
    the estimator's accumulator over the base's steps, and the steps taken."""

    r0: jax.Array
    rr: jax.Array
    acc: Any
    samples: Any


def apply_linear(gains, x):
    """a_i = gains_i x_i for a batch: gains (n, m, d), x (n, d) -> (n, m)."""
    return jnp.einsum("nmd,nd->nm", gains, x)


class JaxOracle:
    """The oracles of a JAX episodic problem, traced into the compiled loop.

    ``key`` is the environment's stream for one update: it draws the start states and
    the process noise, never the learner's randomness (Q27)."""

    def __init__(self, problem: Episodic, inst):
        self.problem, self.inst = problem, inst

    def returns(self, policy, thetas, pstate, key, horizon, visited: bool = False) -> Returns:
        """One rollout of each deterministic policy ``policy(thetas, x, pstate)`` (own
        start state and noise each): returns of shape (n,), n H samples."""
        p, inst = self.problem, self.inst
        n = jax.tree_util.tree_leaves(thetas)[0].shape[0]
        k_x1, k_xi = jax.random.split(key)
        x = p.reset(inst, k_x1, n)
        if visited:
            raise ValueError("the compiled oracle returns no visited states: ARS V2 / V2-t "
                             "(the running state filter) run on gymnasium environments")

        def body(t, carry):
            x, ret = carry
            a = policy(thetas, x, pstate)
            x, r = p.step(inst, x, a, p.noise(inst, k_xi, t, n))
            return x, ret + r

        _, ret = lax.fori_loop(0, horizon, body, (x, jnp.zeros((n,), x.dtype)))
        return Returns(ret, None, n * horizon)

    def rollouts(self, draw, act, observe, acc, params, key_act, key, n: int, horizon):
        """n trajectories of the learner's own stochastic policy, streamed.

        At step t: the learner's noise ``eps = draw(params, key_act, t, n)``, its action
        ``a = act(params, x, eps)``, the environment steps, and
        ``acc = observe(params, acc, t, x, eps, r, alive)`` (``alive`` is None: no JAX
        episode ends early).  Returns the accumulator and the n H samples taken."""
        p, inst = self.problem, self.inst
        k_x1, k_xi = jax.random.split(key)
        x = p.reset(inst, k_x1, n)

        def body(t, c):
            x, acc = c
            eps = draw(params, key_act, t, n)
            a = act(params, x, eps)
            x_next, r = p.step(inst, x, a, p.noise(inst, k_xi, t, n))
            return x_next, observe(params, acc, t, x, eps, r, None)

        _, acc = lax.fori_loop(0, horizon, body, (x, acc))
        return acc, n * horizon

    def replays(self, base, draw, perturb, observe, acc, params, nrep: int, key, horizon,
                common: bool) -> Replays:
        """A base rollout of ``base(params, x) -> a`` and ``nrep`` replays from its start.

        At step t the learner draws ``delta = draw(params, t)``, the replays act
        ``perturb(params, delta, x, a, y)`` (x, a: the base's state and action; y: the
        replays' states), with the base's process noise (``common``) or their own, and
        ``observe(params, acc, delta, x)`` accumulates over the base's steps.
        (nrep + 1) H samples."""
        p, inst = self.problem, self.inst
        k_x1, k_xi, k_rep = jax.random.split(key, 3)
        x = p.reset(inst, k_x1, 1)  # (1, d)
        y = jnp.broadcast_to(x, (nrep,) + x.shape[1:])  # the replays start where it did

        def body(t, c):
            x, y, r0, rr, acc = c
            a = base(params, x)
            delta = draw(params, t)
            a_rep = perturb(params, delta, x, a, y)
            xi = p.noise(inst, k_xi, t, 1)
            xi_rep = xi if common else p.noise(inst, k_rep, t, nrep)
            x_next, r = p.step(inst, x, a, xi)
            y, r_rep = p.step(inst, y, a_rep, xi_rep)
            return x_next, y, r0 + r[0], rr + r_rep, observe(params, acc, delta, x)

        init = (x, y, jnp.zeros((), x.dtype), jnp.zeros((nrep,), x.dtype), acc)
        _, _, r0, rr, acc = lax.fori_loop(0, horizon, body, init)
        return Replays(r0, rr, acc, (nrep + 1) * horizon)
