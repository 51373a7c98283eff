"""The ``muscle-jax`` command: simulate isokinetic contractions, fit model constants to measured
force traces, and regenerate the paper's figures (``reproduce``, :mod:`muscle_jax.report`).

A thin layer over the library, and the one place where the simulator and the fitting layer meet:
it parses the arguments, calls :func:`muscle_jax.isokinetic_sweep` or :func:`fitting.fit`, and
writes :mod:`muscle_jax.io` tables, JSON and :mod:`muscle_jax.plotting` figures. Outputs are
written to a temporary sibling of the output folder and moved into it only once all of them are
complete.

Exit status: 0 on success, 1 when files cannot be written, 2 for bad input (bad arguments,
parameter sets or protocols), 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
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
import numpy as np
from jax.sharding import Mesh

from fitting.loss import make_batches, predict
from fitting.optimize import FitResult, fit
from fitting.recipes import PAPER_RECIPES, run_recipe
from muscle_jax.compilation_cache import (
    CACHE_DIR_ENV,
    NO_CACHE_ENV,
    cache_disabled,
    enable_compilation_cache,
)
from muscle_jax.datasets import Dataset, load_dataset, select_trials
from muscle_jax.errors import MuscleJaxError
from muscle_jax.files import atomic_open, write_text_atomic
from muscle_jax.importing import (
    ImportReport,
    import_wide,
    mapping_document,
    parse_mapping,
    read_mapping_document,
    trial_option,
    write_import,
)
from muscle_jax.io import write_sweep_csv, write_trace_csv
from muscle_jax.models import MODELS, Params
from muscle_jax.params import DEFAULT_SETS, load_params, params_document
from muscle_jax.plotting import plot_fit, plot_sweep, plot_trace, save_figure
from muscle_jax.protocols import Ramp
from muscle_jax.report import FIGURES, build_report, error_table_text
from muscle_jax.sharding import (
    MIN_CONTRACTIONS_PER_DEVICE,
    batch_mesh,
    gather,
    split_mesh,
    use_cpu_cores,
)
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.sweep import SweepRow, isokinetic_sweep

PROG = "muscle-jax"
#: Ramp velocities of the paper's Fig. 3 (mm/s), the default of ``muscle-jax sweep``.
FIG3_VELOCITIES = (-60.0, -45.0, -27.0, -15.0, -8.0, 4.0, 8.0)
#: The files each command writes into its output folder.
RESULT_FILES = {
    "simulate": ("trace.csv", "trace.png"),
    "sweep": ("sweep.csv", "sweep.png"),
    "fit": ("fit.json", "params.json", "fit.png"),
    "predict": ("predict.json", "predict.png"),
    "reproduce": ("report.md", *FIGURES),
}
#: The constants ``muscle-jax fit`` frees when ``--free`` is not given.
DEFAULT_FREE = {
    "h": ("fv_k", "fv_vmax", "fv_c_ec", "fv_b_ec"),
    "mh": ("T_ec", "T_co"),
    "ed": ("A", "B", "C", "D", "xi_ec"),
}
#: The built-in reference dataset (synthetic rat GM traces), the default of ``muscle-jax fit``.
REFERENCE_DATA = Path(__file__).resolve().parents[1] / "data" / "rat_gm"
#: Options whose value may be a negative number that argparse would take for an option.
_VALUE_OPTIONS = ("--velocity", "--velocities", "--amplitude", "--duration", "--after", "--dt")


class UsageError(Exception):
    """An argument value the command cannot use; the message says which and why."""


def _version() -> str:
    try:
        return metadata.version("muscle-jax")
    except metadata.PackageNotFoundError:
        return "unknown"


def _add_model_and_params(parser: argparse.ArgumentParser, role: str) -> None:
    """``--model`` and ``--params``; ``role`` says what the parameter set is used for."""
    parser.add_argument("--model", required=True, choices=sorted(MODELS), help="history model")
    parser.add_argument(
        "--params",
        metavar="NAME|FILE",
        help=f"built-in parameter set or JSON parameter file: {role} (default: the model's own "
        "set: " + ", ".join(f"{m}: {s}" for m, s in sorted(DEFAULT_SETS.items())) + ")",
    )


def _add_cores(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--cores",
        type=int,
        metavar="N",
        help="CPU cores to split the batch across, one JAX device each (default: every core "
        "this process may use, for batches that give each at least "
        f"{MIN_CONTRACTIONS_PER_DEVICE} contractions; where XLA_FLAGS sets "
        "--xla_force_host_platform_device_count, its devices)",
    )


def _add_common(parser: argparse.ArgumentParser, command: str) -> None:
    _add_model_and_params(parser, "the constants simulated")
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
    _add_cores(sweep)

    fit_cmd = commands.add_parser(
        "fit",
        allow_abbrev=False,
        help="fit model constants to measured force traces: fit.json, params.json, fit.png",
        description="Fit the free constants of a model to the force traces of a dataset by "
        "backpropagating through whole contractions; write the fitted constants with standard "
        "errors (fit.json), a parameter file the simulator loads (params.json) and measured "
        "against fitted traces (fit.png).",
    )
    _add_model_and_params(fit_cmd, "the starting and fixed constants")
    fit_cmd.add_argument(
        "--data",
        type=Path,
        metavar="DIR",
        help="dataset folder (docs/datasets.md; default: the built-in synthetic rat GM set)",
    )
    fit_cmd.add_argument(
        "--trials",
        metavar="IDS",
        help="comma-separated trial ids or roles to fit (default: every trial of the dataset)",
    )
    fit_cmd.add_argument(
        "--free",
        metavar="NAMES",
        help="comma-separated constants to fit (default: "
        + "; ".join(f"{m}: {','.join(f)}" for m, f in sorted(DEFAULT_FREE.items()))
        + ")",
    )
    fit_cmd.add_argument(
        "--optimizer",
        choices=("lbfgs", "adam", "lm"),
        default="lbfgs",
        help="lbfgs (default; many free constants), adam, or lm: Levenberg-Marquardt on the "
        "force residuals, for a few free constants (docs/fitting.md)",
    )
    fit_cmd.add_argument(
        "--steps", type=int, default=100, help="most optimiser steps (%(default)s)"
    )
    fit_cmd.add_argument(
        "--starts", type=int, default=1, help="starts run together, best kept (%(default)s)"
    )
    fit_cmd.add_argument("--seed", type=int, default=0, help="seed of the extra starts")
    fit_cmd.add_argument(
        "--recipe",
        choices=("paper",),
        help="the paper's staged procedure instead of one fit (MH: T_co, then T_ec; ED: A-D, "
        "then xi_ec)",
    )
    fit_cmd.add_argument("--dt", type=float, default=DEFAULT_DT, metavar="S", help="time step (s)")
    fit_cmd.add_argument("--out", type=Path, metavar="DIR", help="output folder (out/fit-<model>)")
    fit_cmd.add_argument("--force", action="store_true", help="overwrite earlier results")
    fit_cmd.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted fit from its checkpoint (.<out>.checkpoint beside the "
        "output folder, written after every step) to the result it would have reached",
    )
    fit_cmd.add_argument("--json", action="store_true", help="print fit.json on stdout too")
    _add_cores(fit_cmd)

    predict_cmd = commands.add_parser(
        "predict",
        allow_abbrev=False,
        help="a dataset's force under given constants, without fitting: predict.json, predict.png",
        description="Simulate every trial of a dataset with the given constants (e.g. the "
        "params.json of a fit on other trials) and compare with the measured force: RMSE per "
        "trial (predict.json) and measured against predicted traces (predict.png).",
    )
    _add_model_and_params(predict_cmd, "the constants")
    predict_cmd.add_argument(
        "--data",
        type=Path,
        metavar="DIR",
        help="dataset folder (docs/datasets.md; default: the built-in synthetic rat GM set)",
    )
    predict_cmd.add_argument(
        "--trials",
        metavar="IDS",
        help="comma-separated trial ids or roles (default: every trial of the dataset)",
    )
    predict_cmd.add_argument(
        "--dt", type=float, default=DEFAULT_DT, metavar="S", help="time step (s)"
    )
    predict_cmd.add_argument(
        "--out", type=Path, metavar="DIR", help="output folder (out/predict-<model>)"
    )
    predict_cmd.add_argument("--force", action="store_true", help="overwrite earlier results")
    predict_cmd.add_argument("--json", action="store_true", help="print predict.json on stdout too")
    _add_cores(predict_cmd)

    reproduce = commands.add_parser(
        "reproduce",
        allow_abbrev=False,
        help="the paper's Figs 2-5, its seven findings and its Sect. 4.1 errors: report.md",
        description="Regenerate Ettema & Meijer's Figs 2-5 from the models (default parameter "
        "sets) and a dataset, check the paper's seven findings on them, and score each model "
        "against the dataset's isokinetic trials at mid-ramp and in the after-period "
        "(report.md and the figures' PNGs beside it).",
    )
    reproduce.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="output folder (must not exist)"
    )
    reproduce.add_argument("--force", action="store_true", help="write into an existing --out")
    reproduce.add_argument(
        "--dt",
        type=float,
        default=DEFAULT_DT,
        metavar="S",
        help="integration step (s; must divide the 1 ms sample interval; default %(default)s)",
    )
    reproduce.add_argument(
        "--data",
        type=Path,
        metavar="DIR",
        help="dataset folder to compare with (default: the built-in synthetic rat GM set)",
    )
    reproduce.add_argument(
        "--json", action="store_true", help="print the error table and findings as JSON"
    )

    imp = commands.add_parser(
        "import",
        allow_abbrev=False,
        help="import a wide lab export (time, then force/length per trial) as a dataset",
        description="Import a wide lab export (one time column, then a force and a length column "
        "per trial) as a dataset folder: manifest.json, one CSV per trial, overview.png. What each "
        "trial is comes from a mapping file (docs/importing.md) or the options below, which "
        "override it. Warnings and notes go to stderr.",
    )
    imp.add_argument("file", type=Path, metavar="FILE", help="the export (CSV)")
    imp.add_argument("--mapping", type=Path, metavar="MAP.json", help="mapping file")
    imp.add_argument("--muscle", metavar="NAME", help="what muscle")
    imp.add_argument("--temperature", type=float, metavar="C", help="temperature (degrees C)")
    imp.add_argument("--provenance", metavar="TEXT", help="where the data come from")
    imp.add_argument(
        "--length-offset", type=float, metavar="MM", help="MTC length at the file's 0 mm (mm)"
    )
    imp.add_argument(
        "--length-smoothing",
        type=float,
        metavar="S",
        help="centred moving average of the length columns over S seconds (sensor noise)",
    )
    imp.add_argument(
        "--trial",
        action="append",
        default=[],
        metavar="LABEL:ID[:ROLE[:KEY=VALUE,...]]",
        help="one trial, e.g. 43:hl43:isometric or 51:hl51:isometric:length_mm=0 (repeat; "
        "replaces the mapping's trial of that label)",
    )
    imp.add_argument(
        "--stim-on", type=float, metavar="S", help="stimulation onset (s; default: inferred)"
    )
    imp.add_argument(
        "--stim-off", type=float, metavar="S", help="stimulation end (s; default: inferred)"
    )
    imp.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset folder")
    imp.add_argument("--force", action="store_true", help="replace an existing output folder")
    imp.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    for command in commands.choices.values():
        command.add_argument(
            "--no-cache",
            action="store_true",
            help="compile afresh, without the persistent compilation cache (default folder "
            f"${CACHE_DIR_ENV} or ~/.cache/muscle-jax/jax; {NO_CACHE_ENV}=1 turns it off too)",
        )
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


def _mesh(args: argparse.Namespace, batch: int) -> Mesh | None:
    """The mesh a batch of ``batch`` contractions is split along, or None (one device).

    With ``--cores N`` the CPU runs as ``N`` devices (:func:`muscle_jax.use_cpu_cores`) and the
    batch is split across them. Without it the CPU gets one device per core, unless ``XLA_FLAGS``
    already sets the device count or JAX has already started in this process (``main`` called
    from Python), and the batch is split where it gives every device at least
    :data:`~muscle_jax.sharding.MIN_CONTRACTIONS_PER_DEVICE` contractions
    (:func:`~muscle_jax.sharding.split_mesh`).
    """
    if args.cores is not None:
        use_cpu_cores(args.cores)
        return batch_mesh() if len(jax.devices()) > 1 else None
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        with contextlib.suppress(MuscleJaxError):
            use_cpu_cores()
    return split_mesh(batch)


def _run_sweep(args: argparse.Namespace) -> int:
    params, params_name, out = _setup(args, "sweep")
    ramps = [_ramp(v, args) for v in parse_velocities(args.velocities)]
    _check_out(out, RESULT_FILES["sweep"], args.force)
    mesh = _mesh(args, 2 * len(ramps))
    result = isokinetic_sweep(args.model, params, ramps, dt=args.dt, mesh=mesh)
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


def _finite_tree(obj):
    """``obj`` with every non-finite float replaced by ``None`` (JSON has no inf or NaN)."""
    if isinstance(obj, dict):
        return {k: _finite_tree(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_tree(v) for v in obj]
    if isinstance(obj, float):
        return _finite(obj)
    return obj


def fit_document(result: FitResult, *, data: str, command: str, extra: dict) -> dict:
    """The contents of ``fit.json`` (units: the constants' own, forces in N)."""
    u = result.uncertainty
    return _finite_tree(
        {
            "model": result.model,
            "free": list(result.free),
            "parameters": result.values,
            "stderr": u.stderr,
            "correlation": u.correlation,
            "not_identifiable": u.unidentifiable,
            "condition_number": u.condition,
            "loss": result.loss,
            "rmse_N": result.rmse_N,
            "per_trial_rmse_N": result.per_trial_rmse_N,
            "n_samples": result.n_samples,
            "converged": result.converged,
            "message": result.message,
            "steps": result.steps,
            "seconds": result.seconds,
            "data": data,
            "command": command,
            **extra,
        }
    )


def _fitted_traces(
    model: str, result: FitResult, dataset: Dataset, dt: float, mesh: Mesh | None = None
):
    """Time, measured and fitted force of each trial the fit used."""
    used = [t for t in dataset.trials if t.id in result.per_trial_rmse_N]
    chosen = dataclasses.replace(dataset, trials=tuple(used))
    return _traces(model, result.params, chosen, dt, mesh)


def _traces(model: str, params: Params, data: Dataset, dt: float, mesh: Mesh | None = None):
    """Trial ids, and time (s), measured and simulated force (N) of each trial, by id."""
    used = list(data.trials)
    time, measured, fitted = {}, {}, {}
    for b in make_batches(data, params):
        force = gather(predict(model, params, b, {}, dt=dt, mesh=mesh))
        for i, trial_id in enumerate(b.ids):
            n = int(b.mask[i].sum())
            time[trial_id] = b.protocols.time[i][:n]
            measured[trial_id] = b.force[i][:n]
            fitted[trial_id] = force[i][:n]
    return [t.id for t in used], time, measured, fitted


def _data_and_params(args: argparse.Namespace):
    """The dataset folder, its trials chosen by ``--trials``, and the parameter set's name and
    constants, for ``fit`` and ``predict``."""
    data_dir = args.data if args.data is not None else REFERENCE_DATA
    dataset = load_dataset(data_dir)
    trials = [n.strip() for n in (args.trials or "").split(",") if n.strip()]
    if trials:
        dataset = select_trials(dataset, trials)
    params_name = args.params if args.params is not None else DEFAULT_SETS[args.model]
    return data_dir, dataset, params_name, load_params(args.params, model=args.model)


def _run_predict(args: argparse.Namespace) -> int:
    data_dir, dataset, params_name, params = _data_and_params(args)
    out = args.out if args.out is not None else Path("out") / f"predict-{args.model}"
    _check_out(out, RESULT_FILES["predict"], args.force)
    mesh = _mesh(args, len(dataset.trials))
    ids, time, measured, simulated = _traces(args.model, params, dataset, args.dt, mesh)
    per_trial = {i: float(np.sqrt(np.mean((simulated[i] - measured[i]) ** 2))) for i in ids}
    err = np.concatenate([simulated[i] - measured[i] for i in ids])
    rmse = float(np.sqrt(np.mean(err**2)))
    doc = _finite_tree(
        {
            "model": args.model,
            "params": str(params_name),
            "data": str(data_dir),
            "trials": ids,
            "rmse_N": rmse,
            "per_trial_rmse_N": per_trial,
            "n_samples": int(err.size),
            "dt_s": args.dt,
            "command": " ".join([PROG, *args.argv]),
        }
    )
    title = f"{args.model.upper()} prediction of {Path(data_dir).name}: RMSE {rmse:.4f} N"
    files = _write_outputs(
        out,
        {
            "predict.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
            "predict.png": lambda path: save_figure(
                plot_fit(ids, time, measured, simulated, title=title, label="predicted"), path
            ),
        },
    )
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} with {params_name} on {data_dir} ({err.size} samples):")
        for i in ids:
            print(f"  {i:>12}  RMSE {per_trial[i]:.4f} N")
        print(f"  all          RMSE {rmse:.4f} N")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _run_fit(args: argparse.Namespace) -> int:
    data_dir, dataset, params_name, params = _data_and_params(args)
    out = args.out if args.out is not None else Path("out") / f"fit-{args.model}"
    if args.recipe and args.free:
        raise UsageError("--free and --recipe exclude each other: the recipe names its constants")
    if args.recipe and args.model not in PAPER_RECIPES:
        raise UsageError(f"--recipe paper: the paper gives no procedure for model {args.model!r}")
    _check_out(out, RESULT_FILES["fit"], args.force)
    checkpoint = out.parent / f".{out.name}.checkpoint"
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh = _mesh(args, len(dataset.trials))
    options = {
        "optimizer": args.optimizer,
        "steps": args.steps,
        "starts": args.starts,
        "seed": args.seed,
        "progress": sys.stderr.isatty(),
        "resume": args.resume,
        "mesh": mesh,
    }
    if args.recipe:
        result, _ = run_recipe(
            args.model, params, dataset, dt=args.dt, checkpoint=checkpoint, **options
        )
    else:
        free = [n.strip() for n in (args.free or ",".join(DEFAULT_FREE[args.model])).split(",")]
        batches = make_batches(dataset, params)
        result = fit(
            args.model,
            params,
            batches,
            [n for n in free if n],
            dt=args.dt,
            checkpoint=checkpoint,
            **options,
        )
    command = " ".join([PROG, *args.argv])
    extra = {
        "params": str(params_name),
        "optimizer": args.optimizer,
        "starts": args.starts,
        "seed": args.seed,
        "recipe": args.recipe,
        "dt_s": args.dt,
        "trials": [t.id for t in dataset.trials],
    }
    doc = fit_document(result, data=str(data_dir), command=command, extra=extra)
    provenance = {
        "command": command,
        "data": str(data_dir),
        "synthetic_data": dataset.synthetic,
        "free": list(result.free),
        "loss": result.loss,
        "rmse_N": result.rmse_N,
        "stderr": doc["stderr"],
        "converged": result.converged,
    }
    params_text = params_document(
        result.params,
        name="params",
        model=args.model,
        description=f"Constants fitted by `{command}`.",
        provenance=provenance,
    )
    ids, time, measured, fitted = _fitted_traces(args.model, result, dataset, args.dt, mesh)
    title = f"{args.model.upper()} fit to {Path(data_dir).name}: RMSE {result.rmse_N:.4f} N"
    files = _write_outputs(
        out,
        {
            "fit.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
            "params.json": lambda path: write_text_atomic(path, params_text),
            "fit.png": lambda path: save_figure(
                plot_fit(ids, time, measured, fitted, title=title), path
            ),
        },
    )
    for stale in checkpoint.parent.glob(f"{checkpoint.name}*"):
        stale.unlink(missing_ok=True)
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{args.model.upper()} fit to {data_dir} ({result.n_samples} samples): {result.message}"
        )
        for name in result.free:
            se = result.uncertainty.stderr[name]
            print(f"  {name:>8} = {result.values[name]:12.6g}  +- {se:.3g}")
        for name, why in result.uncertainty.unidentifiable.items():
            print(f"  warning: {name} is not identifiable from these data: {why}")
        print(f"  RMSE {result.rmse_N:.4f} N in {result.steps} steps, {result.seconds:.1f} s")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _run_reproduce(args: argparse.Namespace) -> int:
    out = args.out
    if out.exists() and not args.force:
        raise UsageError(f"--out {out}: already exists; use --force to write into it")
    _check_out(out, RESULT_FILES["reproduce"], force=True)
    dataset = load_dataset(args.data if args.data is not None else REFERENCE_DATA)
    data = "data/rat_gm" if args.data is None else str(args.data)
    command = f"{PROG} reproduce --out DIR"
    if args.data is not None:
        command += f" --data {args.data}"
    if args.dt != DEFAULT_DT:
        command += f" --dt {args.dt:g}"
    report = build_report(
        dataset, data=data, command=command, dt=args.dt, progress=sys.stderr.isatty()
    )

    def write_markdown(path: Path) -> None:
        with atomic_open(path, binary=True) as fh:
            fh.write(report.markdown.encode("utf-8"))

    def write_figure(name: str) -> Callable[[Path], Any]:
        return lambda path: save_figure(report.figures[name], path)

    writers = {"report.md": write_markdown} | {name: write_figure(name) for name in FIGURES}
    files = _write_outputs(out, writers)
    if args.json:
        print(json.dumps(_finite_tree(report.document() | {"files": [str(f) for f in files]})))
    else:
        trials = report.table[0].trials
        print(f"|F_model - F_data| over the {trials} isokinetic trials of {data}, dt {args.dt:g} s")
        print(error_table_text(report.table))
        print(report.note)
        held = sum(f.holds for f in report.findings)
        print(f"findings: {held} of {len(report.findings)} hold")
        for f in report.findings:
            print(f"  {f.number}. {'holds' if f.holds else 'DOES NOT HOLD'}: {f.claim}")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def import_summary(report: ImportReport, dataset: Dataset, out: Path) -> dict[str, Any]:
    """The JSON summary ``muscle-jax import --json`` prints."""
    return {
        "file": str(report.source),
        "out": str(out),
        "muscle": dataset.muscle,
        "stimulation_source": report.stimulation_source,
        "trials": [
            {
                "id": t.id,
                "role": t.info.get("role"),
                "samples": len(t.protocol.time),
                "sample_dt_s": t.protocol.sample_dt,
                "stim_on_s": t.info.get("stim_on_s"),
                "stim_off_s": t.info.get("stim_off_s"),
            }
            for t in dataset.trials
        ],
        "messages": [{"level": m.level, "text": m.text, "trial": m.trial} for m in report.messages],
    }


def _run_import(args: argparse.Namespace) -> int:
    out = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise UsageError(f"--out {out}: exists and is not empty; use --force to replace it")
    base = read_mapping_document(args.mapping) if args.mapping is not None else None
    where = str(args.mapping) if args.mapping is not None else "the command line"
    given = (
        args.muscle,
        args.temperature,
        args.provenance,
        args.length_offset,
        args.length_smoothing,
    )
    if args.mapping is not None and (
        args.trial or any(v is not None for v in (*given, args.stim_on, args.stim_off))
    ):
        where += " with the command line's options"
    doc = mapping_document(
        base,
        muscle=args.muscle,
        temperature_C=args.temperature,
        provenance=args.provenance,
        length_offset_mm=args.length_offset,
        length_smoothing_s=args.length_smoothing,
        trials=[trial_option(text) for text in args.trial],
        stim_on_s=args.stim_on,
        stim_off_s=args.stim_off,
        where=str(args.mapping),
    )
    dataset, report = import_wide(args.file, parse_mapping(doc, where))
    for line in report.lines():
        text = f"{PROG}: {line}"
        print(text.encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)
    write_import(dataset, report, out, overwrite=args.force)
    if args.json:
        print(json.dumps(import_summary(report, dataset, out)))
        return 0
    lengths = sorted({len(t.protocol.time) for t in dataset.trials})
    dt = dataset.trials[0].protocol.sample_dt
    print(
        f"imported {args.file}: {len(dataset.trials)} trials of "
        + "/".join(str(n) for n in lengths)
        + f" samples at {dt:g} s"
    )
    for t in dataset.trials:
        stim = (
            f"stimulation {t.info['stim_on_s']:g}-{t.info['stim_off_s']:g} s"
            if t.info.get("stimulated")
            else "no stimulation"
        )
        print(
            f"  {t.id:>8}  {t.info.get('role')!s:<10}  l_m {t.protocol.l_m[0]:7.2f} to "
            f"{t.protocol.l_m[-1]:7.2f} mm  {stim}"
        )
    print(f"stimulation {report.stimulation_source}")
    print(f"{len(report.messages)} message(s), {len(report.warnings)} warning(s), on stderr")
    print(f"wrote {out} (manifest.json, {len(dataset.trials)} trial CSVs, overview.png)")
    return 0


def _error(message: str) -> None:
    """One line on stderr; characters the terminal cannot encode (a lone surrogate in a file
    name, say) are written as backslash escapes rather than failing."""
    line = f"{PROG}: error: {' '.join(str(message).split())}"
    print(line.encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``muscle-jax`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        args = parser.parse_args(_attach_negative_values(argv))
    except SystemExit as exc:
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    args.argv = argv
    if not (args.no_cache or cache_disabled()):
        try:
            enable_compilation_cache()
        except OSError as exc:
            print(f"{PROG}: warning: no compilation cache: {exc}", file=sys.stderr)
    run = {
        "simulate": _run_simulate,
        "sweep": _run_sweep,
        "fit": _run_fit,
        "predict": _run_predict,
        "reproduce": _run_reproduce,
        "import": _run_import,
    }[args.command]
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
