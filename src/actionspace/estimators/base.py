"""What the stateless estimators share."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax

from .. import rng


class Empty(NamedTuple):
    pass


class Stateless:
    """An estimator with no state of its own and no observation filter.

    Its test batch (the code's test-set size, PROTOCOL Q9) is its training batch.
    """

    hp: object

    @property
    def test_batch(self) -> int:
        return self.hp.batch_size

    def init(self, params):
        return Empty()

    def obs_norm(self, state):
        return None


def host_jit(method):
    """``method`` compiled, once per estimator, when called with concrete arrays (the
    host-side gymnasium path: one compiled call instead of dozens of op-by-op ones,
    which cost more than the environment steps at short horizons); as written when
    called inside a trace (the compiled loops, whose programs stay the same).  One
    compiled function per random generator (``rng.use``), which is read when tracing."""

    @functools.wraps(method)
    def wrapper(self, *args):
        if any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(args)):
            return method(self, *args)
        name = f"_jit_{method.__name__}_{rng.current()}"
        f = self.__dict__.get(name)
        if f is None:
            f = self.__dict__[name] = jax.jit(functools.partial(method, self))
        return f(*args)

    return wrapper
