"""Your own policy class: a linear layer squashed by tanh into the action's range.

    actionspace run gym --env Pendulum-v1 --policy examples/squashed_policy.py:make \
        --methods ars_v1t,reinforce --seeds 2 --budget 20000

``make()`` returns the pair every estimator acts with: ``init(key, obs_dim, act_dim)``,
the starting parameters (any pytree of arrays; a JAX key for any randomness), and
``apply(params, obs)``, the action for ONE normalised observation, written with
``jax.numpy`` so that REINFORCE and ExAct can differentiate it.  d is the number of
numbers in the params; ARS perturbs them all, ExAct pulls its action-space step back
through ``apply``'s vector-Jacobian product.  A run saves the flat params; ``actionspace
eval`` rebuilds the policy from this file to act.
"""

from __future__ import annotations

import jax.numpy as jnp

SCALE = 2.0  # Pendulum's torque limit


def make():
    def init(key, obs_dim, act_dim):
        # zero: the first policy is the zero action, as for the built-in classes
        return {"w": jnp.zeros((act_dim, obs_dim)), "b": jnp.zeros(act_dim)}

    def apply(params, obs):
        return SCALE * jnp.tanh(params["w"] @ obs + params["b"])

    return init, apply
