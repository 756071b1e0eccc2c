"""Configuration as data: validated dataclasses, TOML presets and ``--set`` overrides.

Every setting a user can change is a field of a frozen dataclass.  A bad value is
rejected by :class:`ConfigError` *before any work starts*; the message names the
setting, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import tomllib
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

# PROTOCOL 0.2: the authors' ten evaluation seeds are floor(1e4 * u) for the first
# uniforms of numpy's legacy RNG seeded with 0; more seeds continue that stream.
PAPER_SEEDS = (5488, 7151, 6027, 5448, 4236, 6458, 4375, 8917, 9636, 3834)
TUNING_SEEDS = (283, 457, 623)
# PROTOCOL 0.2: LQR/LQG evaluation seeds = numpy RandomState(1000).randint(1, 1e8, n);
# tuning seeds = RandomState(100).randint(1, 1e8, 3).
LQR_SEEDS = (77402712, 91297864, 71438017, 54902012, 44058975, 57730397, 73237250,
             26795649, 58396206, 40628777)
LQR_TUNING_SEEDS = (52205065, 64019225, 24895336)

# The purposes of the keys a run derives from its seed, fold_in(seed key, purpose): one
# set for every runner (PROTOCOL Q27: separate streams).
KEY_INSTANCE = 0  # the problem instance: a bandit's w* and data, an LQR system
KEY_ENV = 1  # an episodic problem's environment: start states, process noise
KEY_INIT = 1  # a bandit's initial parameters (its contexts are drawn from the learner's key)
KEY_ALG = 2  # the learner: directions, action noise, a bandit's contexts
KEY_EVAL = 3  # the evaluation: test batches, evaluation episodes
KEY_POLICY = 4  # an episodic policy's initial parameters (an MLP's hidden layers)


class ConfigError(ValueError):
    """A setting has a value that is not allowed.  ``str(err)`` is one line."""

    def __init__(self, setting: str, value: Any, allowed: str):
        self.setting, self.value, self.allowed = setting, value, allowed
        super().__init__(f"{setting} = {value!r}: {allowed}")


class RunFault(RuntimeError):
    """A run stopped by something outside the method it runs: the user's environment (an
    exception in reset or step, a space it does not keep, an old-API return, a non-finite
    observation or reward), a replay that met other states, an optional package that is
    missing, memory that will not fit.  ``str(err)`` is one line naming what and where;
    the CLI prints it as ``actionspace: error: ...`` (exit 2; ``--debug`` shows the
    traceback), and the run leaves no checkpoint behind (it cannot resume past it)."""


# floor(1e4 u) takes 10,000 values, three of which are the tuning seeds
MAX_EVALUATION_SEEDS = 10_000 - len(TUNING_SEEDS)
MAX_SEED = 2**63 - 1  # a seed is an int64 (JAX's keys, the stores' JSON)
MAX_BUDGET = 10**15  # int64 sample counters, and grid points exact in float64


def evaluation_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` evaluation seeds: the paper's ten, then the same stream onward."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError("seeds", n, "must be a positive integer count of seeds")
    if n > MAX_EVALUATION_SEEDS:
        raise ConfigError("seeds", n, f"at most {MAX_EVALUATION_SEEDS} evaluation seeds exist "
                          "(floor(1e4 u) takes 10,000 values, less the 3 tuning seeds); "
                          "name others as a comma list")
    if n <= len(PAPER_SEEDS):
        return PAPER_SEEDS[:n]
    import numpy as np

    out: list[int] = []
    seen = set(TUNING_SEEDS)
    rng = np.random.RandomState(0)
    while len(out) < n:
        s = int(math.floor(1e4 * rng.rand()))
        if s not in seen:
            out.append(s)
            seen.add(s)
    return tuple(out)


def lqr_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` LQR evaluation seeds: the authors' ten, then the same stream onward."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError("seeds", n, "must be a positive integer count of seeds")
    if n > MAX_LQR_SEEDS:
        raise ConfigError("seeds", n, f"at most {MAX_LQR_SEEDS} LQR evaluation seeds; name "
                          "others as a comma list")
    if n <= len(LQR_SEEDS):
        return LQR_SEEDS[:n]
    import numpy as np

    drawn = np.random.RandomState(1000).randint(1, int(1e8), 4 * n)
    out: list[int] = []
    seen = set(LQR_TUNING_SEEDS)
    for s in drawn:
        if int(s) not in seen:
            out.append(int(s))
            seen.add(int(s))
        if len(out) == n:
            break
    return tuple(out)


MAX_LQR_SEEDS = 100_000  # 4 n draws from 1e8 values always hold n distinct ones
MAX_TUNING_SEEDS = 100


def _tuning_count(n) -> int:
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_TUNING_SEEDS:
        raise ConfigError("tuning_seeds", n, f"a count from 1 to {MAX_TUNING_SEEDS}, or a "
                          "comma list of seeds (one seed: write it with a comma, e.g. 17,)")
    return n


def tuning_seeds_paper(n: int) -> tuple[int, ...]:
    """The first ``n`` tuning seeds of the bandit experiments: the authors' three (283,
    457, 623), then 10,000, 10,001, ...: above every evaluation seed (floor(1e4 u) <
    10,000), so they never collide (Q30)."""
    n = _tuning_count(n)
    return tuple(TUNING_SEEDS[:n]) + tuple(10_000 + i for i in range(n - len(TUNING_SEEDS)))


def tuning_seeds_lqr(n: int) -> tuple[int, ...]:
    """The first ``n`` LQR tuning seeds: the authors' RandomState(100).randint(1, 1e8)
    stream (Table V used two), continued past its first three."""
    n = _tuning_count(n)
    out = list(LQR_TUNING_SEEDS[:n])
    import numpy as np

    drawn = np.random.RandomState(100).randint(1, int(1e8), 4 * n + 8)
    for s in drawn[len(LQR_TUNING_SEEDS):]:
        if len(out) >= n:
            break
        if int(s) not in out:
            out.append(int(s))
    return tuple(out)


def tuning_seeds_index(n: int) -> tuple[int, ...]:
    """10,000, 10,001, ...: the tuning seeds of an experiment whose evaluation seeds are
    0, 1, 2, ... (``run gym``)."""
    return tuple(10_000 + i for i in range(_tuning_count(n)))


def index_seeds(n: int) -> tuple[int, ...]:
    """0, 1, ..., n - 1: ``run gym``'s evaluation seeds by count."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError("seeds", n, "must be a positive integer count of seeds")
    return tuple(range(n))


def check_seeds(seeds) -> None:
    """Every seed an integer in 0 .. 2^63 - 1, and distinct."""
    for s in seeds:
        if not isinstance(s, int) or isinstance(s, bool) or not 0 <= s <= MAX_SEED:
            raise ConfigError("seeds", s, "each seed must be an integer in 0 .. 2^63 - 1")
    if len(set(seeds)) != len(seeds):
        raise ConfigError("seeds", list(seeds), "seeds must be distinct")


def check_budget(budget) -> None:
    _positive("budget", budget, integer=True)
    if budget > MAX_BUDGET:
        raise ConfigError("budget", budget, f"at most {MAX_BUDGET:.0e} samples (int64 sample "
                          "counters)")


def physical_memory() -> int:
    """Bytes of memory on this machine."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**40


def check_memory(per_seed: float, once: float, n_seeds: int, size_setting: str,
                 size: Any) -> None:
    """Refuse, before any work, a run whose arrays cannot fit in this machine's memory.

    ``per_seed`` bytes grow with the seeds (they are vmapped together), ``once`` do not;
    an estimate of the largest arrays, not a bound."""
    have = physical_memory()
    need = per_seed * n_seeds + once
    if need <= have:
        return
    gib = 2**30
    if per_seed + once > have:
        raise ConfigError(size_setting, size, f"needs about {need / gib:,.1f} GiB of memory "
                          f"even for one seed; this machine has {have / gib:,.1f} GiB")
    fit = int((have - once) // per_seed)
    raise ConfigError("seeds", n_seeds, f"{n_seeds} seeds need about {need / gib:,.1f} GiB of "
                      f"memory (they run together); this machine has {have / gib:,.1f} GiB: "
                      f"at most about {fit} seeds at this size")


# --------------------------------------------------------------------------------------
# Field helpers


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(name, value, "allowed: " + ", ".join(allowed))


def _positive(name: str, value: Any, integer: bool = False) -> None:
    kind = int if integer else (int, float)
    ok = isinstance(value, kind) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value <= 0:
        what = "a positive integer" if integer else "a positive finite number"
        raise ConfigError(name, value, f"must be {what}")


def _nonnegative(name: str, value: Any) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < 0:
        raise ConfigError(name, value, "must be a non-negative finite number")


# --------------------------------------------------------------------------------------
# Linear-regression protocol: one field per quirk of PROTOCOL section 9 (Q9 to Q19).


# --------------------------------------------------------------------------------------
# Method hyperparameters (the paper's Tables II to IV live in presets/linreg.toml).


def with_values(hp, values: dict[str, Any]):
    """``hp`` with some of its ``traced`` fields set to (possibly traced) array values;
    no validation (the values were validated before tracing)."""
    bad = [k for k in values if k not in hp.traced]
    if bad:
        raise ConfigError(bad[0], values[bad[0]], f"not a traced field of {type(hp).__name__}; "
                          "traced: " + ", ".join(hp.traced))
    return dataclasses.replace(hp, **values)


def validate_run_parts(methods: dict, seeds, protocol) -> None:
    """What every experiment's config checks: methods named and valid, seeds distinct,
    the protocol valid."""
    if not methods:
        raise ConfigError("methods", "", "name at least one method")
    check_seeds(seeds)
    protocol.validate()
    for name, hp in methods.items():
        validate_hp(hp, name)


def validate_hp(hp, name: str) -> None:
    """``hp.validate(name)``: a ConfigError for a bad value (a method of your own may
    have no ``validate``)."""
    if hasattr(hp, "validate"):
        hp.validate(name)


# --------------------------------------------------------------------------------------
# The whole run


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """The first 12 hex digits of a SHA-256 over every Python source of the installed
    package (relative path and bytes, in path order).

    Any edit to the package changes it, a docstring's included: it is there so that a
    stored run is never reused by code other than the code that made it."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def config_hash(cfg: dict[str, Any]) -> str:
    blob = json.dumps(cfg, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:10]


# --------------------------------------------------------------------------------------
# Presets and overrides


def load_preset(name: str, setting: str = "preset") -> dict[str, Any]:
    """Read a shipped preset (``presets/NAME.toml``) or a TOML file path.

    A file that is missing, a folder, unreadable or not TOML is a one-line ConfigError."""
    if name.endswith(".toml"):
        path = Path(name)
        if not path.exists():
            raise ConfigError(setting, name, "no such file")
        if path.is_dir():
            raise ConfigError(setting, name, "is a folder; name a .toml file")
        try:
            text = path.read_bytes().decode()
        except OSError as err:
            raise ConfigError(setting, name, f"cannot read it ({err.strerror})") from None
        except UnicodeDecodeError:
            raise ConfigError(setting, name, "not a text file (TOML is UTF-8)") from None
    else:
        res = resources.files("actionspace.presets").joinpath(f"{name}.toml")
        if not res.is_file():
            shipped = sorted(p.name[:-5] for p in resources.files("actionspace.presets")
                             .iterdir() if p.name.endswith(".toml"))
            raise ConfigError(setting, name, "no such shipped preset (allowed: "
                              + ", ".join(shipped) + ", or a FILE.toml)")
        text = res.read_text()
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(setting, name, f"not valid TOML ({err})") from None


def require_protocol(p: dict[str, Any], protocol: str, name: str) -> dict[str, Any]:
    """The preset's table for ``protocol``, or a one-line error."""
    tables = p.get("protocol", {})
    if protocol not in tables:
        raise ConfigError("protocol", protocol, f"preset {name} has no [protocol.{protocol}] "
                          "table; it has: " + (", ".join(tables) or "none"))
    return tables[protocol]


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (number, bool, string, array) or a bare string."""
    if text.lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except ValueError as err:  # e.g. an integer of more digits than Python converts
        raise ConfigError("--set", text[:40] + ("..." if len(text) > 40 else ""),
                          f"not a value this can read ({str(err).split(';')[0]})") from None


def parse_sets(items: list[str]) -> list[tuple[str, str, Any]]:
    """``["ars_v2t.step_size=0.02", ...]`` -> ``[("ars_v2t", "step_size", 0.02), ...]``."""
    out, seen = [], {}
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", item,
                              "expected SECTION.KEY=VALUE, e.g. ars_v2t.step_size=0.02")
        key, raw = item.split("=", 1)
        if "." not in key:
            raise ConfigError("--set", item, "expected SECTION.KEY=VALUE, e.g. protocol.loss=half")
        section, name = key.strip().split(".", 1)
        full = f"{section}.{name.strip()}"
        if full in seen:
            raise ConfigError("--set", full, f"given twice ({seen[full]!r}, then {raw.strip()!r}): "
                                             "give each setting once")
        seen[full] = raw.strip()
        out.append((section, name.strip(), parse_value(raw.strip())))
    return out


_TYPE_WORDS = {"int": "an integer", "float": "a number", "str": "a string",
               "bool": "true or false", "None": "none"}


def coerce(setting: str, ftype: str, value: Any) -> Any:
    """``value`` as a field of type ``ftype`` (its annotation: ``int``, ``float``, ``str``,
    ``bool``, unions with ``None``), or a ConfigError that names the setting.

    The one typed path of every setting (presets, ``--set``, the API): an int is a
    float (``lr=1``), a float with no fraction an int (``budget=1e5``); nothing else is
    converted: ``1.5`` is no integer, ``true`` no number, ``abc`` no integer."""
    kinds = [k.strip() for k in ftype.split("|")]
    if any(k not in _TYPE_WORDS for k in kinds):
        return value  # a structured field (dicts, tuples, Any): checked by its validate()
    if value is None:
        if "None" in kinds:
            return None
        if "str" in kinds:  # --set KEY=none for a choice whose name is "none"
            return "none"
    elif isinstance(value, bool):
        if "bool" in kinds:
            return value
    elif isinstance(value, int):
        if "int" in kinds:
            return value
        if "float" in kinds:
            return float(value)
    elif isinstance(value, float):
        if "float" in kinds:
            return value
        if "int" in kinds and math.isfinite(value) and value.is_integer():
            return int(value)
    elif isinstance(value, str) and "str" in kinds:
        return value
    want = " or ".join(_TYPE_WORDS[k] for k in kinds)
    raise ConfigError(setting, value, f"must be {want}")


def replace_fields(obj: Any, updates: dict[str, Any], section: str) -> Any:
    """``dataclasses.replace`` with unknown keys and mistyped values reported as a
    ConfigError."""
    known = {f.name: f for f in fields(obj)}
    clean = {}
    for key, value in updates.items():
        if key not in known:
            raise ConfigError(f"{section}.{key}", value,
                              "unknown key; allowed: " + ", ".join(sorted(known)))
        clean[key] = coerce(f"{section}.{key}", str(known[key].type), value)
    return dataclasses.replace(obj, **clean)


def coerce_top(cls: type, updates: dict[str, Any], section: str = "run") -> dict[str, Any]:
    """``run.KEY`` overrides typed by the fields of the config class ``cls``."""
    known = {f.name: f for f in fields(cls)}
    return {k: coerce(f"{section}.{k}", str(known[k].type), v) for k, v in updates.items()}
