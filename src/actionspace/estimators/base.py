"""What the stateless estimators share."""

from __future__ import annotations

from typing import NamedTuple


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
