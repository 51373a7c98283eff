"""The ``muscle-jax`` command: simulate isokinetic contractions, fit model constants to measured
force traces, and regenerate the paper's figures.

A thin layer over the library, and the one place where the simulator and the fitting layer meet.
Each command is a module of its own with ``add_parser(commands)`` and ``run(args)``:
:mod:`~muscle_jax.cli.simulate`, :mod:`~muscle_jax.cli.sweep`, :mod:`~muscle_jax.cli.fit`,
:mod:`~muscle_jax.cli.calibrate`, :mod:`~muscle_jax.cli.compare`, :mod:`~muscle_jax.cli.design`,
:mod:`~muscle_jax.cli.predict`, :mod:`~muscle_jax.cli.reproduce`, :mod:`~muscle_jax.cli.analyze` and
:mod:`~muscle_jax.cli.import_`; the options they share are in :mod:`muscle_jax.cli.options`, the
writing of their results in :mod:`muscle_jax.cli.output`. This module holds the parser and
:func:`main`.

Exit status: 0 on success, 1 when an output cannot be written (``cli.output.WriteError``;
nothing reached the output folder), 2 for bad input (bad arguments, parameter sets,
protocols, inputs that cannot be read, requests past the resource limits) and for anything else
that stops a command, 130 when interrupted (docs/errors.md).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from collections.abc import Sequence

from muscle_jax.cli import (
    analyze,
    calibrate,
    compare,
    design,
    fit,
    import_,
    predict,
    reproduce,
    simulate,
    sweep,
)
from muscle_jax.cli.options import (
    PROG,
    REFERENCE_DATA,
    UsageError,
    add_limits,
    attach_negative_values,
    shown,
    version,
)
from muscle_jax.cli.output import WriteError
from muscle_jax.compilation_cache import (
    CACHE_DIR_ENV,
    NO_CACHE_ENV,
    cache_disabled,
    enable_compilation_cache,
)
from muscle_jax.errors import MuscleJaxError

__all__ = ["PROG", "REFERENCE_DATA", "build_parser", "main"]

#: The commands, in the order ``--help`` lists them.
COMMANDS = {
    "simulate": simulate,
    "sweep": sweep,
    "fit": fit,
    "calibrate": calibrate,
    "compare": compare,
    "design": design,
    "predict": predict,
    "reproduce": reproduce,
    "import": import_,
    "analyze": analyze,
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``muscle-jax`` and its commands."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        allow_abbrev=False,
        description="Simulate isokinetic muscle-tendon contractions with the H, MH or ED model.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS.values():
        module.add_parser(commands)
    for name, command in commands.choices.items():
        if name not in ("import", "analyze"):
            add_limits(command)
        command.add_argument(
            "--no-cache",
            action="store_true",
            help="compile afresh, without the persistent compilation cache (default folder "
            f"${CACHE_DIR_ENV} or ~/.cache/muscle-jax/jax; {NO_CACHE_ENV}=1 turns it off too)",
        )
    return parser


def _error(message: str) -> None:
    """One line on stderr; characters the terminal cannot encode (a lone surrogate in a file
    name, say) are written as backslash escapes rather than failing."""
    print(shown(f"{PROG}: error: {' '.join(str(message).split())}"), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``muscle-jax`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        args = parser.parse_args(attach_negative_values(argv))
    except SystemExit as exc:
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    args.argv = argv
    for stream in (sys.stdout, sys.stderr):
        # A file name whose bytes are not UTF-8 is printed with backslash escapes.
        if isinstance(stream, io.TextIOWrapper):
            stream.reconfigure(errors="backslashreplace")
    if not (args.no_cache or cache_disabled()):
        try:
            enable_compilation_cache()
        except OSError as exc:
            print(f"{PROG}: warning: no compilation cache: {exc}", file=sys.stderr)
    try:
        with contextlib.ExitStack() as args.resources:
            return COMMANDS[args.command].run(args)
    except (MuscleJaxError, UsageError) as exc:
        _error(str(exc))
        return 2
    except WriteError as exc:
        _error(str(exc))
        return 1
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        _error(f"cannot read input: {where}{exc.strerror or exc}")
        return 2
    except MemoryError:
        _error(
            "out of memory: the request is larger than this machine can hold although it is "
            "within --max-memory; lower --max-memory or the request"
        )
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the last resort: one line, never a traceback
        _error(f"unexpected {type(exc).__name__}: {exc}")
        return 2
