"""What the commands share: the common options, argument parsing helpers and the loaders of a
command's parameter set, dataset and device mesh."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import jax
from jax.sharding import Mesh

from muscle_jax import budget
from muscle_jax.datasets import load_dataset, select_trials
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import MODELS
from muscle_jax.params import DEFAULT_SETS, load_params
from muscle_jax.protocols import Ramp
from muscle_jax.schemes import DEFAULT_SCHEME, SCHEMES
from muscle_jax.sharding import (
    MIN_CONTRACTIONS_PER_DEVICE,
    available_cores,
    batch_mesh,
    split_mesh,
    use_cpu_cores,
)
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.sweep import SweepRow

PROG = "muscle-jax"
#: The built-in reference dataset (synthetic rat GM traces), the default of ``fit`` and others.
REFERENCE_DATA = Path(__file__).resolve().parents[2] / "data" / "rat_gm"
#: Most CPU devices ``--cores`` may ask for (or the cores this process may use, if more): a
#: process with 256 devices started and ran in 15 s (imports included, 2 loaded cores), a sweep
#: with ``--cores 100000`` had not finished after 2 minutes; devices beyond the cores only share
#: them.
MAX_CORES = 64
#: Options whose value may be a negative number that argparse would take for an option.
VALUE_OPTIONS = ("--velocity", "--velocities", "--amplitude", "--duration", "--after", "--dt")


class UsageError(Exception):
    """An argument value the command cannot use; the message says which and why."""


def shown(text: object) -> str:
    """``text`` as it can be printed, drawn in a figure or written as UTF-8: a lone surrogate
    (from a file name whose bytes are not UTF-8) becomes a backslash escape such as ``\\udcff``."""
    return str(text).encode("utf-8", "backslashreplace").decode("utf-8")


def path_arg(text: str) -> Path:
    """An argument that names a file or folder: any text but the empty string (which
    ``Path`` would take for the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path names no file or folder")
    return Path(text)


def nonempty(text: str) -> str:
    """An argument that must not be the empty string (a parameter set's name or file)."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def seed_arg(text: str) -> int:
    """A random seed: a whole number of at least 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value}")
    return value


def version() -> str:
    """The installed package's version, or ``"unknown"``."""
    try:
        return metadata.version("muscle-jax")
    except metadata.PackageNotFoundError:
        return "unknown"


def add_model_and_params(parser: argparse.ArgumentParser, role: str) -> None:
    """``--model`` and ``--params``; ``role`` says what the parameter set is used for."""
    parser.add_argument("--model", required=True, choices=sorted(MODELS), help="history model")
    parser.add_argument(
        "--params",
        type=nonempty,
        metavar="NAME|FILE",
        help=f"built-in parameter set or JSON parameter file: {role} (default: the model's own "
        "set: " + ", ".join(f"{m}: {s}" for m, s in sorted(DEFAULT_SETS.items())) + ")",
    )


def add_cores(parser: argparse.ArgumentParser) -> None:
    """``--cores``: how many CPU devices a batch is split across."""
    parser.add_argument(
        "--cores",
        type=int,
        metavar="N",
        help="CPU cores to split the batch across, one JAX device each (default: every core "
        "this process may use, for batches that give each at least "
        f"{MIN_CONTRACTIONS_PER_DEVICE} contractions; where XLA_FLAGS sets "
        "--xla_force_host_platform_device_count, its devices)",
    )


def add_limits(parser: argparse.ArgumentParser) -> None:
    """``--max-steps`` and ``--max-memory``: the limits a request is checked against before it
    is simulated (:mod:`muscle_jax.budget`)."""
    parser.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help="most CE steps (contractions x samples x steps per sample) one simulated pass may "
        f"take (default {budget.DEFAULT_MAX_STEPS:,}, a few minutes; docs/errors.md)",
    )
    parser.add_argument(
        "--max-memory",
        type=float,
        metavar="GB",
        help="most memory (GB) the traces and gradients of a request may take (default "
        f"{budget.MEMORY_FRACTION:g} of the physical memory)",
    )


def limits(args: argparse.Namespace) -> budget.Limits:
    """The limits of ``--max-steps`` and ``--max-memory``, or the defaults
    (:func:`muscle_jax.budget.default_limits`)."""
    default = budget.default_limits()
    steps = default.max_steps if args.max_steps is None else args.max_steps
    if steps < 1:
        raise UsageError(f"--max-steps: must be a positive number of CE steps, got {steps}")
    memory = default.max_memory_bytes
    if args.max_memory is not None:
        if not (math.isfinite(args.max_memory) and args.max_memory > 0):
            raise UsageError(
                f"--max-memory: must be a positive number of GB, got {args.max_memory}"
            )
        memory = int(args.max_memory * budget.GB)
    return budget.Limits(steps, memory, "--max-steps N", "--max-memory GB")


def check_request(args: argparse.Namespace, request: budget.Budget) -> None:
    """Refuse ``request`` (:class:`~muscle_jax.errors.ResourceError`) if it is past the
    command's :func:`limits`; called before anything of its size is built."""
    budget.check_budget(request, limits(args))


def add_scheme(parser: argparse.ArgumentParser, unset: str | None = None) -> None:
    """``--scheme``: the integration scheme of the CE step (:data:`muscle_jax.schemes.SCHEMES`),
    :data:`~muscle_jax.schemes.DEFAULT_SCHEME` when not given; or, with ``unset`` (where the
    command takes the scheme from a file when it is not given, such as "the pipeline's"), ``None``
    when not given, the help saying ``unset``."""
    parser.add_argument(
        "--scheme",
        choices=SCHEMES,
        default=DEFAULT_SCHEME if unset is None else None,
        help="integration scheme of the CE step (docs/numerics.md; default "
        + ("%(default)s" if unset is None else unset)
        + "; sdirk2 is within 0.15 %% F_o of a converged simulation at --dt 0.001 on the "
        "paper's ramps, 10 times fewer steps than backward_euler's default)",
    )


def add_ramp_options(parser: argparse.ArgumentParser, command: str) -> None:
    """The model, parameter set, ramp and output options of ``simulate`` and ``sweep``."""
    add_model_and_params(parser, "the constants simulated")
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
    add_scheme(parser)
    parser.add_argument(
        "--out",
        type=path_arg,
        metavar="DIR",
        help=f"output folder (default: out/{command}-<model>)",
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite result files already in the output folder"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout instead of a summary"
    )


def add_dataset_options(parser: argparse.ArgumentParser, trials_help: str) -> None:
    """``--data`` and ``--trials`` of the commands that read a dataset."""
    parser.add_argument(
        "--data",
        type=path_arg,
        metavar="DIR",
        help="dataset folder (docs/datasets.md; default: the built-in synthetic rat GM set)",
    )
    parser.add_argument("--trials", metavar="IDS", help=trials_help)


def attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``--option -27,8`` as ``--option=-27,8``: argparse takes a value like ``-27,8`` or
    ``-2e1`` for an unknown option."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        token = args[i]
        nxt = args[i + 1] if i + 1 < len(args) else ""
        if token in VALUE_OPTIONS and len(nxt) > 1 and nxt[0] == "-" and nxt[1] in "0123456789.":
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


def ramp(velocity: float, args: argparse.Namespace) -> Ramp:
    """The ramp of ``velocity`` (mm/s) with the command's duration, amplitude and after-period."""
    return Ramp.of(velocity, duration=args.duration, amplitude=args.amplitude, after=args.after)


def command_line(args: argparse.Namespace) -> str:
    """The command as the user typed it, for provenance."""
    return " ".join([PROG, *args.argv])


def setup(args: argparse.Namespace, command: str):
    """The parameter set, the name it is reported by, and the output folder."""
    params_name = args.params if args.params is not None else DEFAULT_SETS[args.model]
    params = load_params(args.params, model=args.model)
    out = args.out if args.out is not None else Path("out") / f"{command}-{args.model}"
    return params, params_name, out


def data_and_params(args: argparse.Namespace):
    """The dataset folder, its trials chosen by ``--trials``, and the parameter set's name and
    constants, for ``fit`` and ``predict``."""
    data_dir = args.data if args.data is not None else REFERENCE_DATA
    dataset = load_dataset(data_dir)
    trials = [n.strip() for n in (args.trials or "").split(",") if n.strip()]
    if trials:
        dataset = select_trials(dataset, trials)
    params_name = args.params if args.params is not None else DEFAULT_SETS[args.model]
    return data_dir, dataset, params_name, load_params(args.params, model=args.model)


def mesh(args: argparse.Namespace, batch: int) -> Mesh | None:
    """The mesh a batch of ``batch`` contractions is split along, or None (one device).

    With ``--cores N`` (at most :data:`MAX_CORES`, or the cores this process may use if more)
    the CPU runs as ``N`` devices (:func:`muscle_jax.use_cpu_cores`) and the batch is split
    across them. Without it the CPU gets one device per core, unless ``XLA_FLAGS`` already sets
    the device count or JAX has already started in this process (``main`` called from Python),
    and the batch is split where it gives every device at least
    :data:`~muscle_jax.sharding.MIN_CONTRACTIONS_PER_DEVICE` contractions
    (:func:`~muscle_jax.sharding.split_mesh`).
    """
    if args.cores is not None:
        most = max(MAX_CORES, available_cores())
        if args.cores > most:
            raise UsageError(f"--cores {args.cores}: at most {most} CPU devices")
        use_cpu_cores(args.cores)
        return batch_mesh() if len(jax.devices()) > 1 else None
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        with contextlib.suppress(MuscleJaxError):
            use_cpu_cores()
    return split_mesh(batch)


def finite(value: float) -> float | None:
    """A float for JSON: non-finite values (a diverged simulation) become ``null``."""
    return value if math.isfinite(value) else None


def finite_tree(obj):
    """``obj`` with every non-finite float replaced by ``None`` (JSON has no inf or NaN)."""
    if isinstance(obj, dict):
        return {k: finite_tree(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_tree(v) for v in obj]
    if isinstance(obj, float):
        return finite(obj)
    return obj


def row_json(row: SweepRow) -> dict[str, float | None]:
    """A sweep row as a JSON object (N, mm, mm/s)."""
    return {k: finite(float(v)) for k, v in row._asdict().items()}
