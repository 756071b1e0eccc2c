"""The sample counter of every method matches PROTOCOL 0.1 exactly."""

import jax
import numpy as np
import pytest

from actionspace.experiments.bandit import make_problem, run_config
from actionspace.experiments.linreg import linreg_config
from actionspace.methods import get_method
from actionspace.train import sample_grid, samples_per_update

# PROTOCOL 0.1: samples per update for the paper's linear-regression settings
EXPECTED = {
    10: {"sgd": 64, "newton": 64, "reinforce": 512, "natural_reinforce": 512, "ars_v2t": 20,
         "ars_v1": 20, "ars_v1t": 20, "ars_v2": 20},
    100: {"ars_v2t": 20},
    1000: {"ars_v2t": 400, "sgd": 64, "reinforce": 512},
}


@pytest.mark.parametrize("dim", sorted(EXPECTED))
def test_samples_per_update_match_the_protocol(dim, inst):
    cfg = linreg_config(dim, list(EXPECTED[dim]), 1, 1000, "faithful")
    # the count depends on the hyperparameters, not on d: count on the small instance
    problem = make_problem(linreg_config(6, ["sgd"], 1, 1000, "corrected"))
    for method, expect in EXPECTED[dim].items():
        est, _ = get_method(method).build(problem, cfg.methods[method], cfg.protocol)
        w = problem.init_params(jax.random.key(0), inst)
        assert samples_per_update(problem, est, inst, w) == expect, method


def test_run_counts_every_update_once(tmp_path):
    cfg = linreg_config(6, ["reinforce", "ars_v2t"], 1, 5000, "faithful", grid="linear",
                        grid_points=10)
    df = run_config(cfg, tmp_path)
    grid = sample_grid(5000, 10, "linear")
    for method, per in [("reinforce", 512), ("ars_v2t", 20)]:
        g = df[df.method == method].sort_values("samples")
        np.testing.assert_array_equal(g["samples"].to_numpy(), grid)
        # the counter after all updates that fit in each grid budget, from the oracle
        np.testing.assert_array_equal(g["samples_used"].to_numpy(), (grid // per) * per)
