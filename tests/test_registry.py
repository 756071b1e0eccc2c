"""The one method registry: each method once, each world's view built from it."""

import pytest

from actionspace.config import ConfigError
from actionspace.methods import METHODS, get_method, methods_in, online_learners
from actionspace.theory.online import LEARNERS


def test_every_method_once_with_its_worlds():
    bandit, episodic = methods_in("bandit"), methods_in("episodic")
    compiled = methods_in("episodic", compiled=True)
    assert set(bandit) | set(episodic) | set(online_learners()) == set(METHODS)
    assert set(compiled) == set(episodic) - {"ars_v2", "ars_v2t"}  # the filter needs states
    # a method in two worlds is one row: the same level and preset table in both
    for name in set(bandit) & set(episodic):
        assert bandit[name].level == episodic[name].level == METHODS[name].level
        assert bandit[name].preset_key == episodic[name].preset_key
    assert {"sgd", "newton", "natural_reinforce", "ars_v2t"} <= set(bandit)
    assert {"reinforce", "ars_v1t", "exact", "exact_coord_zero"} <= set(compiled)
    assert tuple(online_learners()) == LEARNERS == ("ogd", "bgd", "rsas")
    for name, m in METHODS.items():
        assert m.worlds, name
    assert METHODS["bgd"].space == METHODS["ars_v2t"].space == "parameter"
    assert METHODS["exact"].space == METHODS["rsas"].space == "action"
    assert METHODS["sgd"].space == "none"
    for name, m in METHODS.items():
        for w in ("bandit", "episodic"):
            if getattr(m, w) is not None:
                getattr(m, w).params_cls().validate(name)  # the defaults are valid


def test_a_method_asked_of_a_world_it_does_not_run_in_says_where_it_runs():
    with pytest.raises(ConfigError, match="runs on lqr, gym only"):
        get_method("exact")  # the bandit world
    with pytest.raises(ConfigError, match="unknown method; allowed: sgd, newton"):
        get_method("nope")
    with pytest.raises(ConfigError, match="runs on linreg only"):
        get_method("natural_reinforce", "episodic")


def test_an_episodic_estimator_is_built_once_per_configuration():
    import dataclasses

    import jax

    from actionspace import rng
    from actionspace.estimators.parameter import ARSParams
    from actionspace.methods import build_episodic
    from actionspace.problems.protocols import EpisodicProtocol

    hp, proto = ARSParams(num_directions=2, num_top_directions=1), EpisodicProtocol()
    a = build_episodic("ars_v1t", hp, proto, compiled=False)
    # equal arguments: the same estimator, so its compiled functions serve every run
    assert build_episodic("ars_v1t", ARSParams(num_directions=2, num_top_directions=1),
                          EpisodicProtocol(), compiled=False) is a
    assert build_episodic("ars_v1t", dataclasses.replace(hp, step_size=0.5), proto,
                          compiled=False) is not a
    with rng.use("threefry"):  # the generator is read when tracing: its own estimator
        assert build_episodic("ars_v1t", hp, proto, compiled=False) is not a

    def traced(step):  # traced hyperparameters (a tuning grid): built fresh, never kept
        est = build_episodic("ars_v1t", dataclasses.replace(hp, step_size=step), proto)
        assert est is not a
        return step

    jax.jit(traced)(0.1)


def test_one_set_path_for_every_experiment():
    """Bandit, LQR and gym settings go through one resolver: a --set for a method that is
    not selected says so, and ARS V1's b follows N unless --set names it (then its own
    validation refuses b != N, in every world)."""
    import pytest

    from actionspace.config import ConfigError
    from actionspace.experiments.gym import gym_config
    from actionspace.experiments.linreg import linreg_config
    from actionspace.lqr import lqr_config

    makers = [lambda sets, m: linreg_config(6, [m], 1, 1000, sets=sets),
              lambda sets, m: lqr_config([5], 3, methods=[m], seeds=1, budget=2000, sets=sets),
              lambda sets, m: gym_config("actionspace/LQR-v0", {"dim": 3, "horizon": 4},
                                         methods=[m], seeds=1, budget=2000, sets=sets)]
    for make in makers:
        with pytest.raises(ConfigError, match="method ars_v1t is not in --methods"):
            make(["ars_v1t.step_size=0.1"], "ars_v1")
        cfg = make(["ars_v1.num_directions=4"], "ars_v1")
        hp = cfg.methods["ars_v1"]
        assert hp.num_directions == hp.num_top_directions == 4
        with pytest.raises(ConfigError, match="uses every direction"):
            make(["ars_v1.num_directions=4", "ars_v1.num_top_directions=2"], "ars_v1")
