"""Shared fixtures: small shapes, one compiled function reused across tests."""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_cache = Path(__file__).resolve().parent.parent / ".cache" / "jax"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_cache))
# Most of the suite's time is XLA compiling small programs (about 55% of it, measured with
# a jax.monitoring listener, BENCHMARKS.md), so the suite compiles at LLVM optimization
# level 0: 25% less time on the compile-heavy files, and every check holds (the tests
# compare results of one build with each other, and with NumPy to a tolerance).  The
# examples' subprocesses run at the default level, as a user runs them
# (tests/test_examples.py).  Every compile is cached, so a program compiled by one pytest
# worker, a pool worker or a CLI subprocess is loaded by the others.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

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
