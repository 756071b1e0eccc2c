"""A bandit problem of your own in one file: iris as a contextual bandit.

The learner sees a flower's four measurements, picks one of the three species and is
told only +1 (right) or -1 (wrong), as MNIST's bandit is; the policy is linear-softmax,
logits = x W + b (15 parameters).  Supervised SGD sees the labels, REINFORCE its own
action's reward, ARS only the reward of the parameters it proposes: the paper's three
information levels on a problem it never ran.

    actionspace run examples/iris_bandit.py:Iris --seeds 3 --budget 20000
    actionspace tune examples/iris_bandit.py:Iris --grid examples/iris_grid.toml

The data come with mlxtend (a dependency of actionspace: it ships iris beside its MNIST
subset), split 80/20 stratified, features standardised on the training part.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mlxtend.data import iris_data

from actionspace.problems import Problem

CLASSES, FEATURES = 3, 4


class Iris(Problem):
    name = "iris"
    metric = "accuracy"
    higher_is_better = True
    discrete_actions = True  # REINFORCE samples from softmax(logits)
    obs_dim = FEATURES  # what ARS V2's observation filter normalises
    unsupported = ("newton", "natural_reinforce")  # Gaussian-policy methods

    def __init__(self):
        x, y = iris_data()
        rng = np.random.default_rng(0)
        test = np.zeros(len(y), bool)
        for c in range(CLASSES):  # 20% of each species to test
            idx = rng.permutation(np.flatnonzero(y == c))
            test[idx[: len(idx) // 5]] = True
        mean, std = x[~test].mean(0), x[~test].std(0)
        x = (x - mean) / std
        self.data = tuple(jnp.asarray(a) for a in (x[~test], y[~test], x[test], y[test]))
        self.dtype = jnp.float64

    def make_instance(self, key):
        return self.data  # one data set for every seed

    def init_params(self, key, inst):
        return jnp.zeros(FEATURES * CLASSES + CLASSES)

    def draw(self, inst, key, n: int):
        """n training flowers, uniformly with replacement, and their species."""
        idx = jax.random.randint(key, (n,), 0, inst[1].shape[0])
        return inst[0][idx], inst[1][idx]

    def apply(self, params, x):
        w = params[: FEATURES * CLASSES].reshape(FEATURES, CLASSES)
        return x @ w + params[FEATURES * CLASSES:]

    def loss(self, logits, y):  # SGD's cross-entropy
        return -jnp.take_along_axis(jax.nn.log_softmax(logits), y[:, None], axis=1)[:, 0]

    def reward(self, action, y):
        return jnp.where(action == y, 1.0, -1.0)

    def param_policy(self, params, x, key, t):  # how ARS's perturbed parameters act
        return jax.random.categorical(key, self.apply(params, x), axis=-1)

    def evaluate(self, inst, key, params, obs_norm, test_batch: int):
        x = inst[2] if obs_norm is None else (inst[2] - obs_norm[0]) / obs_norm[1]
        return jnp.mean(jnp.argmax(self.apply(params, x), axis=-1) == inst[3])


if __name__ == "__main__":  # the same through the Python API
    import actionspace

    df = actionspace.run("examples/iris_bandit.py:Iris", seeds=2, budget=20_000,
                         out="results/iris")
    print(df[df.samples == df.samples.max()].groupby("method").value.mean())
