"""The reproducibility promise (README, "Running an experiment"): the same command gives
the same numbers bit for bit (resumed or not); a seed computed in another batch of seeds
draws the same random numbers and gives the same curve to round-off, not always to the
last bit (XLA vectorises a batch of 1 and a batch of 3 differently)."""

import numpy as np

from actionspace.experiments.bandit import run_config
from actionspace.experiments.linreg import linreg_config

METHODS = ["sgd", "newton", "natural_reinforce", "ars_v2t"]
# Batching changes the last bits of float64 matmuls (XLA vectorises a batch of 1 and of 3
# differently), and a run's updates compound them (Adam's normalised steps, Newton's
# solves, ARS's top-b order): up to 1.3e-7 relative measured on an AMD EPYC, under 1e-9
# on the Intel machine of earlier measurements.  Different seeds differ by O(1).
ROUND_OFF = 1e-6


def curves(path, seeds, protocol="faithful"):
    cfg = linreg_config(6, METHODS, seeds, 4000, protocol, grid_points=12)
    df = run_config(cfg, path)
    return {(m, s): g.sort_values("samples")["value"].to_numpy()
            for (m, s), g in df.groupby(["method", "seed"])}


def test_rerun_is_bit_identical(tmp_path):
    a = curves(tmp_path / "a", [11, 12])
    b = curves(tmp_path / "b", [11, 12])
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_alone_equals_vmapped(tmp_path):
    alone = curves(tmp_path / "alone", [12])
    batch = curves(tmp_path / "batch", [11, 12, 13])
    for m in METHODS:
        np.testing.assert_allclose(alone[(m, 12)], batch[(m, 12)], rtol=ROUND_OFF)
    # and different seeds really differ
    assert not np.allclose(batch[("sgd", 11)], batch[("sgd", 12)])


def test_seeds_mapped_equal_seeds_vmapped(monkeypatch, tmp_path):
    """``seed_batching = "map"`` (seeds one after another, MNIST's default) draws the same
    random numbers as the vmapped program: the same curves to round-off; a mapped seed
    is the same program alone or in a batch, so there it is bit-identical."""
    import pytest

    from actionspace.problems.linreg import LinReg
    from actionspace.train import Runner

    vm = curves(tmp_path / "vmap", [11, 12])
    monkeypatch.setattr(LinReg, "seed_batching", "map")
    mapped = curves(tmp_path / "map", [11, 12])
    alone = curves(tmp_path / "map-alone", [12])
    for m in METHODS:
        for s in (11, 12):
            np.testing.assert_allclose(mapped[(m, s)], vm[(m, s)], rtol=ROUND_OFF)
        np.testing.assert_array_equal(alone[(m, 12)], mapped[(m, 12)])
    with pytest.raises(ValueError, match="seed_batching = 'pmap'"):
        Runner(LinReg.__new__(LinReg), None, None, 1.0,
               seed_batching="pmap")


def test_seed_streams_are_bit_identical(monkeypatch, tmp_path):
    """Mapped seeds split into streams run at once (threads) give the same bits as one
    stream: every seed runs the same per-seed program, whatever its group."""
    import pytest

    from actionspace import sweep
    from actionspace.problems.linreg import LinReg
    from actionspace.train import Runner

    monkeypatch.setattr(LinReg, "seed_batching", "map")
    monkeypatch.setattr(sweep, "default_workers", lambda: 1)
    one = curves(tmp_path / "one", [11, 12, 13])
    monkeypatch.setattr(sweep, "default_workers", lambda: 2)  # groups of 2 and 1, run at once
    two = curves(tmp_path / "two", [11, 12, 13])
    assert one.keys() == two.keys()
    for k in one:
        np.testing.assert_array_equal(one[k], two[k])
    with pytest.raises(ValueError, match="streams = 2: 1, or more with mapped seeds"):
        Runner(LinReg.__new__(LinReg), None, None, 1.0, seed_batching="vmap", streams=2)
