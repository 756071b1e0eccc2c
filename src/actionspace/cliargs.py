"""The command-line pieces every experiment shares: value parsers, the flags most of them
take, the log and the progress display.

An experiment declares its own flags with these (``experiments/*.py``: its ``flags``
function), so ``actionspace run EXPERIMENT --help`` lists exactly the flags it reads, and
argparse refuses any other; ``cli.py`` builds one subcommand per registered experiment.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from contextlib import contextmanager

from .config import ConfigError

EXECUTORS = ("inline", "processes", "ray")


class Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a default only where there is one: not ``None``, not a flag's ``False``, and
    not where the help text already says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, [], argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def integer(text: str) -> int:
    """An integer, written as one or as a float with no fraction (``1e5``), in ASCII
    digits (Python would read other scripts' digits too)."""
    if not text.isascii():
        raise argparse.ArgumentTypeError(f"expected an integer in ASCII digits, got {text!r}")
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not v.is_integer():
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
    return int(v)


def seeds(text: str):
    """``10`` = the first 10 evaluation seeds; ``5488,7151`` = exactly these seeds."""
    if "," in text:
        if not text.isascii():
            raise argparse.ArgumentTypeError(f"expected seeds in ASCII digits, got {text!r}")
        try:
            return [int(s) for s in text.split(",") if s.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a count or a comma list, got {text!r}") \
                from None
    return integer(text)


def int_list(flag: str, text: str | None):
    """A comma list of integers (``1e3,3e3`` allowed), or None."""
    if text is None:
        return None
    if not text.isascii():
        raise ConfigError(flag, text, "expected a comma list of integers in ASCII digits")
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(flag, text, "expected a comma list of integers") from None
    if not all(v.is_integer() for v in vals):
        raise ConfigError(flag, text, "expected a comma list of integers")
    return tuple(int(v) for v in vals)


def executor_flags(parser, default: str = "processes") -> None:
    parser.add_argument("--executor", choices=list(EXECUTORS), default=default,
                        help="where the jobs run: inline (this process), processes (a local "
                             "pool over all cores), ray (a Ray cluster; pip install "
                             "'actionspace[ray]')")
    parser.add_argument("--workers", type=integer, default=None,
                        help="processes / local Ray: number of workers (default: all cores)")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                        help="ray: join this cluster (e.g. one started by `ray start "
                             "--head`); default: start a local one for the sweep")


def plugin_flag(parser) -> None:
    parser.add_argument("--plugin", dest="plugins", action="append", default=[],
                        metavar="FILE.py|module",
                        help="import your own code first: a file or module that registers "
                             "methods with actionspace.methods.register (then name them in "
                             "--methods); repeatable")


def policy_flags(parser, policy_help: str, policies_help: str) -> None:
    """``--policy`` or ``--policies`` (one of them), as run gym, tune gym and compare take
    them."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--policy", default=None, metavar="linear|mlp:W1,W2,...|FILE.py:NAME",
                   help=policy_help)
    g.add_argument("--policies", default=None, metavar="linear,mlp:8,mlp:32x32,...",
                   help=policies_help)


def set_flag(parser, keys: str) -> None:
    parser.add_argument("--set", dest="sets", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override one setting, repeatable: METHOD.KEY (e.g. "
                             "ars_v2t.step_size=0.02), protocol.FIELD, run.KEY (" + keys + ")")


def common_flags(parser, *, methods: str, seeds_help: str, budget: str | None,
                 out: str, protocol: bool = True, preset: bool = True,
                 executor: str | None = "inline", plugins: bool = True) -> None:
    """The flags most experiments take: --methods, --seeds, --budget, --protocol, --out,
    --preset, the executor's, --plugin and --quiet (each where it applies)."""
    parser.add_argument("--methods", default=None,
                        help=f"comma list of methods (default: {methods}); see "
                             "`actionspace methods`")
    parser.add_argument("--seeds", type=seeds, default=None, help=seeds_help)
    if budget is not None:
        parser.add_argument("--budget", type=integer, default=None, help=budget)
    if protocol:
        parser.add_argument("--protocol", default=None, choices=["faithful", "corrected"],
                            help="faithful = what the authors' code did; corrected = the "
                                 "paper's text with the defects fixed (default: the one a tuned "
                                 "--preset was tuned under, else faithful)")
    parser.add_argument("--out", default=None, help=f"output directory (default {out})")
    if preset:
        parser.add_argument("--preset", default=None, metavar="FILE.toml",
                            help="hyperparameters from this preset file, e.g. the tuned.toml "
                                 "that `actionspace tune` writes (default: the shipped preset)")
    if executor is not None:
        executor_flags(parser, default=executor)
    if plugins:
        plugin_flag(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress display or log lines")


def log(quiet: bool):
    """Log lines to stderr, or None when ``quiet``."""
    if quiet:
        return None
    return lambda msg: print(msg, file=sys.stderr, flush=True)


def command_line() -> str:
    """This process's command line, as a user could paste it again."""
    return "actionspace " + " ".join(shlex.quote(a) for a in sys.argv[1:])


@contextmanager
def progress_display(enabled: bool):
    """A rich progress bar per job (samples done of the budget, rate, time left)."""
    if not enabled or not sys.stderr.isatty():
        yield None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("samples"), TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
                  TimeRemainingColumn(), transient=False) as bar:
        def factory(method: str, n_seeds: int, budget: int):
            task = bar.add_task(f"{method} x{n_seeds}", total=budget, rate="")
            t0 = time.time()

            def on_chunk(done: int, total: int):
                s = budget * done / total
                rate = n_seeds * s / max(time.time() - t0, 1e-9)
                bar.update(task, completed=int(s), rate=f"{rate:,.0f}/s")

            return on_chunk

        yield factory
