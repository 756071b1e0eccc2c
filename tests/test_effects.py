"""The protocol-effect table reuses a method's faithful run for a field it never reads:
check that such a run really is the same, bit for bit, and that the table is sane."""

import numpy as np

from actionspace import effects
from actionspace.experiments.bandit import run_config
from actionspace.experiments.linreg import linreg_config
from actionspace.experiments.lqr import summary_table
from actionspace.lqr import lqr_config, run_lqr
from actionspace.store import Store


def test_read_only_fields_are_quirks_of_their_experiment():
    for exp, table in effects.READ_ONLY_BY.items():
        fields = {f for f, _, _ in effects.quirks(exp)}
        assert set(table) <= fields, exp
        assert set(table.values()) <= set(effects.HEADLINE_METHODS[exp])
        for f in table:
            assert effects.flipped_methods(exp, f) == [table[f]]
        assert effects.flipped_methods(exp, None) == list(effects.HEADLINE_METHODS[exp])


def test_linreg_ars_ignores_reinforce_score(tmp_path):
    curves = []
    for i, sets in enumerate(([], ["protocol.reinforce_score=exact"])):
        cfg = linreg_config(6, ["ars_v2t"], 2, 3000, "faithful", sets)
        curves.append(run_config(cfg, tmp_path / str(i)).sort_values(["seed", "samples"]))
    a, b = curves
    assert len(a) > 2
    np.testing.assert_array_equal(a.metric.to_numpy(), b.metric.to_numpy())
    np.testing.assert_array_equal(a.samples.to_numpy(), b.samples.to_numpy())


def test_lqr_ars_ignores_the_reinforce_fields(tmp_path):
    tables = []
    flips = [f"protocol.{f}={c}" for f, _, c in effects.quirks("lqr")
             if effects.READ_ONLY_BY["lqr"].get(f) == "reinforce"]
    assert len(flips) == 2
    for i, sets in enumerate(([], flips)):
        cfg = lqr_config([3], 5, None, ["ars_v1t"], 2, 3000, "faithful", sets)
        run_lqr(cfg, tmp_path / str(i))
        tables.append(summary_table(Store(tmp_path / str(i))))
    a, b = tables
    for col in ("samples_to_threshold", "samples_used", "final_cost", "updates"):
        np.testing.assert_array_equal(a[col].to_numpy(), b[col].to_numpy())


def test_hyperparameter_quirks_are_flipped_through_set():
    from actionspace.experiments.mnist import mnist_config

    q = effects.quirks("mnist")
    assert ("reinforce.batch_size", 256, 512) in q  # Q7
    assert effects.flipped_methods("mnist", "reinforce.batch_size") == ["reinforce"]
    cfg = mnist_config(["reinforce"], 1, 1000, "faithful",
                       [effects.setting("reinforce.batch_size", 512)])
    assert cfg.methods["reinforce"].batch_size == 512
    assert mnist_config(["reinforce"], 1, 1000, "faithful").methods["reinforce"].batch_size \
        == 256
    # linear regression's are per dimension: SGD's lr of Q17 at d = 1000 only
    assert ("sgd.lr", 0.1, 0.01) in effects.quirks("linreg", 1000)
    assert not any(f.startswith("sgd.") for f, _, _ in effects.quirks("linreg", 100))
    assert effects.setting("loss", "full") == "protocol.loss=full"
    # a hyperparameter of a method outside the headline is listed, not run
    assert effects.unused("linreg", effects.quirks("linreg", 1000))["sgd.lr"] == "sgd"
    assert "reinforce.batch_size" not in effects.unused("mnist", effects.quirks("mnist"))
