"""Your own code, loaded by name: a method in a file of yours, or an environment class.

``--plugin SPEC`` (``SPEC``: ``path/to/file.py`` or an importable module) imports your
file, whose import registers its methods with :func:`actionspace.methods.register`; then
``--methods NAME`` runs them beside the built-in ones.  ``--env path/to/file.py:Class``
loads an environment class the same way.  A file is imported once per process, under a
module name made from its path, so a class it defines can be pickled to the sweep's
worker processes: they import the same plugins before their first job
(:mod:`actionspace.sweep`).

Runs are reused only by the code that made them: a run's config carries the digest
(:func:`source_digest`) of the file that defines a method of yours or an environment
class of yours, beside the package's own fingerprint, so editing your file reruns its
runs.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType

from .config import ConfigError

PLUGINS: list[str] = []  # the plugins loaded in this process, as given, in load order
PACKAGE = Path(__file__).resolve().parent


def load_file(path: str | Path, setting: str, spec: str) -> ModuleType:
    """The module of the Python file ``path``, imported once (``setting`` and ``spec``
    name it in the error when there is no such file)."""
    file = Path(path).resolve()
    if not file.is_file():
        raise ConfigError(setting, spec, f"no file {path}")
    name = "actionspace_user_" + re.sub(r"\W", "_", str(file))
    if name not in sys.modules:
        loader = importlib.util.spec_from_file_location(name, file)
        module = importlib.util.module_from_spec(loader)
        sys.modules[name] = module
        try:
            loader.loader.exec_module(module)
        except Exception as err:
            del sys.modules[name]
            raise ConfigError(setting, spec, f"importing it raised {_where(err, file)}") \
                from None
    return sys.modules[name]


def load_object(spec: str, setting: str):
    """What ``module:Name`` or ``path/to/file.py:Name`` names (the module imported, the
    file loaded once), or a one-line error naming ``setting``."""
    mod, _, name = spec.rpartition(":")
    if not mod or not name.isidentifier():
        raise ConfigError(setting, spec, "name a class: module:Class or file.py:Class")
    if mod.endswith(".py"):
        module = load_file(mod, setting, spec)
    else:
        try:
            module = importlib.import_module(mod)
        except ImportError as e:
            raise ConfigError(setting, spec, f"cannot import {mod}: {e}") from None
    obj = getattr(module, name, None)
    if obj is None:
        raise ConfigError(setting, spec, f"{mod} has no {name}")
    return obj


def _where(err: Exception, file: Path) -> str:
    """``Type: message (file.py, line N)``: the error and the last line of ``file`` it
    passed through (a syntax error's own line)."""
    import traceback

    line = getattr(err, "lineno", None) if isinstance(err, SyntaxError) else None
    if line is None:
        frames = [f for f in traceback.extract_tb(err.__traceback__)
                  if Path(f.filename).resolve() == file]
        line = frames[-1].lineno if frames else None
    text = err.msg if isinstance(err, SyntaxError) else str(err)
    msg = text.splitlines()[0] if text else ""
    return f"{type(err).__name__}: {msg}" + (f" ({file.name}, line {line})" if line else "")


def load_plugin(spec: str) -> ModuleType:
    """Import the plugin ``spec`` (a ``.py`` file or a module) and remember it, so that
    worker processes import it too.  Loading one twice does nothing more."""
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError("plugin", spec, "name a .py file or an importable module")
    if spec.endswith(".py"):
        module = load_file(spec, "plugin", spec)
        spec = str(Path(spec).resolve())  # workers may start elsewhere
    else:
        try:
            module = importlib.import_module(spec)
        except ImportError as e:
            raise ConfigError("plugin", spec, f"cannot import it: {e}") from None
        except Exception as err:
            raise ConfigError("plugin", spec, f"importing it raised {type(err).__name__}: "
                                              f"{err}") from None
    if spec not in PLUGINS:
        PLUGINS.append(spec)
    return module


def load_plugins(specs) -> None:
    for spec in specs or ():
        load_plugin(spec)


def source_digest(obj) -> str | None:
    """The first 12 hex digits of the SHA-256 of the source file that defines ``obj``
    (a class or function), or None when it is part of actionspace itself (covered by
    the package's code fingerprint) or has no file."""
    import inspect

    try:
        path = inspect.getsourcefile(obj)
    except TypeError:
        return None
    if path is None:
        return None
    file = Path(path).resolve()
    if file.is_relative_to(PACKAGE):
        return None
    return file_digest(file)


def file_digest(path: str | Path) -> str | None:
    """The digest of the file at ``path`` (as :func:`source_digest`), None if absent."""
    file = Path(path).resolve()
    if not file.is_file():
        return None
    st = file.stat()
    return _file_digest(file, st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _file_digest(file: Path, size: int, mtime_ns: int) -> str:
    """The file's digest, read once per (size, modification time): every run's config
    asks for it, and an edit changes the key."""
    return hashlib.sha256(file.read_bytes()).hexdigest()[:12]
