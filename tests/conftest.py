"""Shared fixtures: small shapes, one compiled function reused across tests."""

import html
import json
import os
import re
import shutil
import subprocess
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


# A page seen in a real browser: headless Chromium loads a copy of it (moved away from
# its folder, so only what it embeds can load), reports its images and its width at a
# 1280-pixel window, and takes a screenshot.
_PROBE = """<script>addEventListener('load', () => {
  const de = document.documentElement, imgs = [...document.images];
  const pre = document.createElement('pre'); pre.id = 'actionspace-probe';
  pre.textContent = JSON.stringify({images: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
    scrollWidth: de.scrollWidth, clientWidth: de.clientWidth});
  document.body.appendChild(pre);
});</script>"""


@pytest.fixture(scope="session")
def browser(tmp_path_factory):
    """``browser(page) -> (probe, screenshot)``; the test is skipped where no Chromium is
    installed (``.ci/run`` installs Debian's ``chromium``)."""
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                if shutil.which(n)), None)
    if exe is None:
        pytest.skip("no Chromium on PATH (`apt-get install chromium`; .ci/run installs it)")
    root = tmp_path_factory.mktemp("browser")

    def run(page: Path) -> tuple[dict, Path]:
        where = root / page.parent.name
        where.mkdir(exist_ok=True)
        copy, shot = where / page.name, where / f"{page.stem}.png"
        copy.write_text(page.read_text().replace("</body>", _PROBE + "</body>"))
        base = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--hide-scrollbars", f"--user-data-dir={where / 'profile'}",
                "--window-size=1280,900", "--virtual-time-budget=10000"]
        dom = subprocess.run(base + ["--dump-dom", copy.as_uri()], capture_output=True,
                             text=True, timeout=120).stdout
        subprocess.run(base + [f"--screenshot={shot}", copy.as_uri()], capture_output=True,
                       timeout=120)
        found = re.search(r'<pre id="actionspace-probe">(.*?)</pre>', dom, re.S)
        assert found, f"Chromium rendered no probe for {page}: {dom[-500:]!r}"
        return json.loads(html.unescape(found.group(1))), shot

    return run
