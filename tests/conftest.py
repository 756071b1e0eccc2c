"""Shared fixtures: small shapes, one compiled function reused across tests."""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_cache = Path(__file__).resolve().parent.parent / ".cache" / "jax"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_cache))

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import pytest  # noqa: E402

import actionspace  # noqa: E402,F401  (enables float64)
from actionspace.problems.linreg import LinReg, LinRegProtocol  # noqa: E402

DIM = 6


@pytest.fixture(scope="session")
def problem():
    return LinReg(DIM, LinRegProtocol())


@pytest.fixture(scope="session")
def inst(problem):
    return problem.make_instance(jax.random.key(123))
