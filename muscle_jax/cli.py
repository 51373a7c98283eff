"""The ``muscle-jax`` command: simulate isokinetic contractions and write their CSV and PNG files.

A thin layer over the library: it parses the arguments, calls
:func:`muscle_jax.isokinetic_sweep`, and writes :mod:`muscle_jax.io` tables and
:mod:`muscle_jax.plotting` figures. Outputs are written to a temporary sibling of the output
folder and moved into it only once all of them are complete.

Exit status: 0 on success, 1 when files cannot be written, 2 for bad input (bad arguments,
parameter sets or protocols), 130 when interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import jax

from muscle_jax.errors import MuscleJaxError
from muscle_jax.io import write_sweep_csv, write_trace_csv
from muscle_jax.models import MODELS
from muscle_jax.params import DEFAULT_SETS, load_params
from muscle_jax.plotting import plot_sweep, plot_trace, save_figure
from muscle_jax.protocols import Ramp
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.sweep import SweepRow, isokinetic_sweep

PROG = "muscle-jax"
#: Ramp velocities of the paper's Fig. 3 (mm/s), the default of ``muscle-jax sweep``.
FIG3_VELOCITIES = (-60.0, -45.0, -27.0, -15.0, -8.0, 4.0, 8.0)
#: The files each command writes into its output folder.
RESULT_FILES = {"simulate": ("trace.csv", "trace.png"), "sweep": ("sweep.csv", "sweep.png")}
#: Options whose value may be a negative number that argparse would take for an option.
_VALUE_OPTIONS = ("--velocity", "--velocities", "--amplitude", "--duration", "--after", "--dt")


class UsageError(Exception):
    """An argument value the command cannot use; the message says which and why."""


def _version() -> str:
    try:
        return metadata.version("muscle-jax")
    except metadata.PackageNotFoundError:
        return "unknown"


def _add_common(parser: argparse.ArgumentParser, command: str) -> None:
    parser.add_argument("--model", required=True, choices=sorted(MODELS), help="history model")
    parser.add_argument(
        "--params",
        metavar="NAME|FILE",
        help="built-in parameter set or JSON parameter file (default: the model's own set: "
        + ", ".join(f"{m}: {s}" for m, s in sorted(DEFAULT_SETS.items()))
        + ")",
    )
    parser.add_argument(
        "--amplitude", type=float, metavar="MM", help="ramp amplitude (mm); sets the duration"
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="ramp duration (s; default 0.1)"
    )
    parser.add_argument(
        "--after",
        type=float,
        default=0.05,
        metavar="S",
        help="isometric after-period, ramp end to end of stimulation (s; default %(default)s)",
    )
    parser.add_argument(
        "--dt",
        type=float,
        default=DEFAULT_DT,
        metavar="S",
        help="integration step (s; must divide the 1 ms sample interval; default %(default)s)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help=f"output folder (default: out/{command}-<model>)",
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite result files already in the output folder"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout instead of a summary"
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``muscle-jax`` and its ``simulate`` and ``sweep`` commands."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        allow_abbrev=False,
        description="Simulate isokinetic muscle-tendon contractions with the H, MH or ED model.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    simulate = commands.add_parser(
        "simulate",
        allow_abbrev=False,
        help="one isokinetic ramp: trace.csv and trace.png",
        description="Simulate one isokinetic ramp and its isometric reference; write the ramp's "
        "trace (trace.csv, trace.png).",
    )
    simulate.add_argument(
        "--velocity",
        type=float,
        default=-27.0,
        metavar="MM_S",
        help="MTC ramp velocity (mm/s, shortening negative; default %(default)s)",
    )
    _add_common(simulate, "simulate")

    sweep = commands.add_parser(
        "sweep",
        allow_abbrev=False,
        help="isokinetic ramps at several velocities: sweep.csv and sweep.png",
        description="Simulate isokinetic ramps at several velocities and their isometric "
        "references; write the forces as in the paper's Fig. 3 (sweep.csv, sweep.png).",
    )
    sweep.add_argument(
        "--velocities",
        default=",".join(f"{v:g}" for v in FIG3_VELOCITIES),
        metavar="V1,V2,...",
        help="comma-separated MTC ramp velocities (mm/s; default %(default)s, the paper's Fig. 3)",
    )
    _add_common(sweep, "sweep")
    return parser


def _attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``--option -27,8`` as ``--option=-27,8``: argparse takes a value like ``-27,8`` or
    ``-2e1`` for an unknown option."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        token = args[i]
        nxt = args[i + 1] if i + 1 < len(args) else ""
        if token in _VALUE_OPTIONS and len(nxt) > 1 and nxt[0] == "-" and nxt[1] in "0123456789.":
            out.append(f"{token}={nxt}")
            i += 2
        else:
            out.append(token)
            i += 1
    return out


def parse_velocities(text: str) -> list[float]:
    """Velocities (mm/s) from a comma-separated list such as ``"-27,8"``."""
    items = [item.strip() for item in text.split(",")]
    if not any(items):
        raise UsageError("--velocities: give at least one velocity (mm/s)")
    velocities = []
    for item in items:
        try:
            velocities.append(float(item))
        except ValueError:
            raise UsageError(
                f"--velocities: {item!r} is not a number (expected e.g. -27,8 in mm/s)"
            ) from None
    return velocities


def _ramp(velocity: float, args: argparse.Namespace) -> Ramp:
    return Ramp.of(velocity, duration=args.duration, amplitude=args.amplitude, after=args.after)


def _check_out(out: Path, names: Sequence[str], force: bool) -> None:
    """Refuse an output folder that is a file, or holds this command's results (unless forced)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    present = [name for name in names if (out / name).exists()]
    if present and not force:
        raise UsageError(
            f"--out {out}: already holds {', '.join(present)}; use --force to overwrite"
        )


def _write_outputs(out: Path, writers: dict[str, Callable[[Path], Any]]) -> list[Path]:
    """Run each ``writer(path)`` into a temporary sibling folder of ``out``, then move the files
    into ``out``; on any failure nothing reaches ``out`` and the temporary folder is removed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        for name, write in writers.items():
            write(staging / name)
        out.mkdir(exist_ok=True)
        for name in writers:
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / name for name in writers]


def _finite(value: float) -> float | None:
    """A float for JSON: non-finite values (a diverged simulation) become ``null``."""
    return value if math.isfinite(value) else None


def _row_json(row: SweepRow) -> dict[str, float | None]:
    return {k: _finite(float(v)) for k, v in row._asdict().items()}


def _setup(args: argparse.Namespace, command: str):
    """The parameter set, the name it is reported by, and the output folder."""
    params_name = args.params if args.params is not None else DEFAULT_SETS[args.model]
    params = load_params(args.params, model=args.model)
    out = args.out if args.out is not None else Path("out") / f"{command}-{args.model}"
    return params, params_name, out


def _run_simulate(args: argparse.Namespace) -> int:
    params, params_name, out = _setup(args, "simulate")
    ramp = _ramp(args.velocity, args)
    _check_out(out, RESULT_FILES["simulate"], args.force)
    result = isokinetic_sweep(args.model, params, [ramp], dt=args.dt)
    trace = jax.tree_util.tree_map(lambda a: a[0], result.traces)
    (row,) = result.rows
    title = (
        f"{args.model.upper()} model ({params_name}): {row.velocity_mm_s:+g} mm/s ramp over "
        f"{row.amplitude_mm:g} mm"
    )
    csv_name, png_name = RESULT_FILES["simulate"]
    files = _write_outputs(
        out,
        {
            csv_name: lambda path: write_trace_csv(trace, path),
            png_name: lambda path: save_figure(plot_trace(trace, title=title), path),
        },
    )
    if args.json:
        doc = {"model": args.model, "params": str(params_name), "dt_s": args.dt}
        doc |= _row_json(row)
        doc["files"] = [str(f) for f in files]
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
        print(f"ramp: {row.velocity_mm_s:+g} mm/s over {row.amplitude_mm:g} mm")
        print(f"force at mid-ramp:              {row.force_mid_ramp_N:10.4f} N")
        print(f"force at end of after-period:   {row.force_after_N:10.4f} N")
        print(f"isometric reference force:      {row.force_isometric_after_N:10.4f} N")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _run_sweep(args: argparse.Namespace) -> int:
    params, params_name, out = _setup(args, "sweep")
    ramps = [_ramp(v, args) for v in parse_velocities(args.velocities)]
    _check_out(out, RESULT_FILES["sweep"], args.force)
    result = isokinetic_sweep(args.model, params, ramps, dt=args.dt)
    rows = result.rows
    csv_name, png_name = RESULT_FILES["sweep"]
    files = _write_outputs(
        out,
        {
            csv_name: lambda path: write_sweep_csv(rows, path),
            png_name: lambda path: save_figure(plot_sweep(rows, model=args.model), path),
        },
    )
    if args.json:
        doc = {
            "model": args.model,
            "params": str(params_name),
            "dt_s": args.dt,
            "rows": [_row_json(r) for r in rows],
            "files": [str(f) for f in files],
        }
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
        header = (
            "velocity (mm/s)",
            "amplitude (mm)",
            "F mid-ramp (N)",
            "F after (N)",
            "F isometric (N)",
        )
        print("  ".join(f"{h:>15}" for h in header))
        for r in rows:
            print("  ".join(f"{float(v):15.4f}" for v in r))
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _error(message: str) -> None:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``muscle-jax`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(_attach_negative_values(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    run = {"simulate": _run_simulate, "sweep": _run_sweep}[args.command]
    try:
        return run(args)
    except (MuscleJaxError, UsageError) as exc:
        _error(str(exc))
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        _error(f"cannot write output: {where}{exc.strerror or exc}")
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
