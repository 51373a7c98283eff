"""``muscle-jax predict``: a dataset's force under given constants, without fitting
(predict.json, predict.png); for its work loops, twitches and tetani also the analysis of the
measured and of the predicted force side by side (analysis.csv, analysis.json, and a loop plot
``workloop-<trial>.png`` overlaying both loops of each work loop;
:mod:`muscle_jax.analysis.predicted`). predict.json also holds each trial's RMSE while
stimulated and each stretch's or shortening's history measure (residual force enhancement or
depression against the isometric trial at its final length, :mod:`fitting.compare`);
``--traces`` writes every sample's measured and predicted force (traces.csv)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
from jax.sharding import Mesh

from fitting.compare import (
    DEFAULT_WINDOW_S,
    Traces,
    history_level,
    predict_trials,
    reference_trial,
    trial_kind,
)
from muscle_jax.analysis.plots import plot_workloop_overlay
from muscle_jax.analysis.predicted import (
    CSV_COLUMNS,
    Comparison,
    compare,
    comparison_document,
    comparison_rows,
    measured_analyses,
)
from muscle_jax.analysis.workloop import CONVENTIONS, CYCLE_DEFINITIONS
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.analyze import DEFAULT_CONVENTION, TABLE_CSV, TABLE_JSON, parse_cycles
from muscle_jax.cli.options import (
    PROG,
    UsageError,
    add_cores,
    add_dataset_options,
    add_model_and_params,
    add_scheme,
    check_request,
    command_line,
    data_and_params,
    finite_tree,
    mesh,
    path_arg,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, require_solved
from muscle_jax.datasets import Dataset
from muscle_jax.errors import AnalysisError
from muscle_jax.files import display_path, write_text_atomic
from muscle_jax.models import Params
from muscle_jax.params import params_provenance
from muscle_jax.plotting import plot_fit, save_figure
from muscle_jax.schemes import DEFAULT_SCHEME, SCHEMES
from muscle_jax.simulate import DEFAULT_DT

#: The files the command writes into its output folder for every dataset (for work loops,
#: twitches and tetani also analysis.csv, analysis.json and a loop plot per work loop; with
#: ``--traces`` also traces.csv).
RESULT_FILES = ("predict.json", "predict.png")
#: The columns of traces.csv.
TRACE_COLUMNS = ("trial", "time_s", "stimulated", "measured_N", "predicted_N")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "predict",
        allow_abbrev=False,
        help="a dataset's force under given constants, without fitting: predict.json, predict.png",
        description="Simulate every trial of a dataset with the given constants (e.g. the "
        "params.json of a fit on other trials) and compare with the measured force: RMSE per "
        "trial (predict.json) and measured against predicted traces (predict.png). For work "
        "loops, twitches and tetani also the analysis of both forces side by side, as analyze "
        f"makes it ({TABLE_CSV}, {TABLE_JSON}, workloop-<trial>.png; docs/analysis.md).",
    )
    add_model_and_params(parser, "the constants")
    add_dataset_options(
        parser, "comma-separated trial ids or roles (default: every trial of the dataset)"
    )
    parser.add_argument(
        "--dt",
        type=float,
        metavar="S",
        help="time step (s; default: the dt_s a fit recorded in its params.json, given as "
        f"--params, else {DEFAULT_DT:g})",
    )
    add_scheme(
        parser,
        unset=f"the scheme a fit recorded in its params.json, given as --params, else "
        f"{DEFAULT_SCHEME}",
    )
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (out/predict-<model>)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument("--json", action="store_true", help="print predict.json on stdout too")
    parser.add_argument(
        "--traces",
        action="store_true",
        help="also write traces.csv: every sample's time, measured and predicted force",
    )
    parser.add_argument(
        "--window",
        type=float,
        default=DEFAULT_WINDOW_S,
        metavar="S",
        help="history measure of each stretch and shortening: mean force over the last S "
        "seconds of stimulation, against the isometric trial at its final length (default "
        "%(default)s)",
    )
    parser.add_argument(
        "--cycles",
        metavar="K-M|K,L,...",
        help=f"work-loop cycles of {TABLE_CSV}, 1-based in the whole recording, e.g. 4-6 "
        "(default: all)",
    )
    parser.add_argument(
        "--cycle-def",
        choices=CYCLE_DEFINITIONS,
        default="lo",
        help="cycle definition: L0 to L0, peak to peak, trough to trough (default %(default)s)",
    )
    parser.add_argument(
        "--convention",
        choices=CONVENTIONS,
        default=DEFAULT_CONVENTION,
        help="which samples a cycle has, as for analyze: 'workloopr' or 'closed' (default "
        "%(default)s)",
    )
    add_cores(parser)


def dataset_traces(
    model: str,
    params: Params,
    data: Dataset,
    dt: float,
    device_mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
):
    """Trial ids, and time (s), measured and simulated force (N) of each trial, by id, simulated
    by ``scheme``; raises :class:`~muscle_jax.errors.SolverError` where a trial's simulation is
    not solved."""
    traces = predict_trials(model, params, data, dt, device_mesh, scheme)
    require_solved(traces.status)
    return [t.id for t in data.trials], traces.time, traces.measured, traces.predicted


def history_measures(data: Dataset, traces: Traces, window_s: float) -> dict[str, dict]:
    """By trial id, each stretch's or shortening's history measure (N): mean force over the
    last ``window_s`` of stimulation minus that of the isometric trial of ``data`` at its final
    length (:func:`fitting.compare.reference_trial`), measured and predicted; ``None`` values
    where there is no such trial. Other trials get their kind only."""
    out: dict[str, dict] = {}
    for trial in data.trials:
        ref = reference_trial(trial, data.trials)
        entry: dict = {"kind": trial_kind(trial), "reference": None if ref is None else ref.id}
        if trial_kind(trial) in ("stretch", "shortening"):
            entry["measured_N"] = entry["predicted_N"] = None
        if ref is not None:
            for key, force in (("measured_N", traces.measured), ("predicted_N", traces.predicted)):
                entry[key] = history_level(
                    force[trial.id], traces.time[trial.id], traces.stimulated[trial.id], window_s
                ) - history_level(
                    force[ref.id], traces.time[ref.id], traces.stimulated[ref.id], window_s
                )
        out[trial.id] = entry
    return out


def traces_csv(ids: list[str], traces: Traces) -> str:
    """traces.csv: every sample of every trial, its time (s), whether stimulated, measured and
    predicted force (N)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TRACE_COLUMNS)
    for i in ids:
        for t, on, m, f in zip(
            traces.time[i],
            traces.stimulated[i],
            traces.measured[i],
            traces.predicted[i],
            strict=True,
        ):
            writer.writerow([i, repr(float(t)), int(on), repr(float(m)), repr(float(f))])
    return buffer.getvalue()


def time_step(args: argparse.Namespace) -> float:
    """``--dt``, or else the ``dt_s`` that the ``--params`` file's provenance records (the step a
    fit was made at, so that predict reproduces its RMSE), or else :data:`DEFAULT_DT`. A ``--dt``
    other than the recorded one is warned about on stderr."""
    recorded = None if args.params is None else params_provenance(args.params).get("dt_s")
    if isinstance(recorded, bool) or not (isinstance(recorded, int | float) and recorded > 0):
        recorded = None
    return _given_or_recorded(args, "at", "dt", args.dt, recorded, DEFAULT_DT, lambda v: f"{v:g} s")


def scheme_of(args: argparse.Namespace) -> str:
    """``--scheme``, or else the ``scheme`` that the ``--params`` file's provenance records (the
    scheme a fit was made with, as :func:`time_step` takes its ``dt_s``), or else
    :data:`~muscle_jax.schemes.DEFAULT_SCHEME`. A ``--scheme`` other than the recorded one is
    warned about on stderr; a recorded one that is no scheme is refused in one line."""
    recorded = None if args.params is None else params_provenance(args.params).get("scheme")
    if recorded is not None and recorded not in SCHEMES:
        raise UsageError(
            f"--params {args.params}: its provenance records the scheme {recorded!r}, which is "
            f"none of {list(SCHEMES)}; give --scheme"
        )
    return _given_or_recorded(args, "with", "scheme", args.scheme, recorded, DEFAULT_SCHEME, str)


def _given_or_recorded(args, prep: str, name: str, given, recorded, default, show):
    """Option ``--name``'s value ``given``, or else ``recorded`` (the ``--params`` file's), or
    else ``default``; where both are given and differ, a warning on stderr that the RMSE is then
    not the fit's (``prep``: "at" or "with", ``show``: how a value is written)."""
    if given is None:
        return default if recorded is None else recorded
    if recorded is not None and given != recorded:
        print(
            f"{PROG}: warning: --params {args.params} was fitted {prep} {name} {show(recorded)}; "
            f"{prep} --{name} {show(given)} the RMSE is not the fit's",
            file=sys.stderr,
        )
    return given


def _analysis_options(args: argparse.Namespace) -> dict:
    return {
        "cycles": parse_cycles(args.cycles),
        "definition": args.cycle_def,
        "convention": args.convention,
    }


def _table_csv(comparisons: list[Comparison]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for comparison in comparisons:
        for row in comparison_rows(comparison):
            writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return buffer.getvalue()


def analysis_writers(
    args: argparse.Namespace, data_dir: Path, comparisons: list[Comparison]
) -> dict:
    """The writers of analysis.csv, analysis.json and each work loop's overlaid loop plot."""
    table = finite_tree(
        {
            "model": args.model,
            "dataset": display_path(data_dir),
            "cycle_def": args.cycle_def,
            "convention": args.convention,
            "cycles": _analysis_options(args)["cycles"],
            "trials": [comparison_document(c) for c in comparisons],
        }
    )
    writers: dict = {
        TABLE_CSV: lambda path: write_text_atomic(path, _table_csv(comparisons)),
        TABLE_JSON: lambda path: write_text_atomic(path, json.dumps(table, indent=2) + "\n"),
    }
    for c in comparisons:
        if c.measured.workloop is None or c.predicted.workloop is None:
            continue
        title = f"{shown(c.trial.id)}: measured and {args.model.upper()} predicted"

        def write(path, m=c.measured.workloop, p=c.predicted.workloop, title=title):
            save_figure(plot_workloop_overlay(m, p, title=title), path)

        writers[f"workloop-{c.trial.id}.png"] = write
    return writers


def run(args: argparse.Namespace) -> int:
    data_dir, dataset, params_name, params = data_and_params(args)
    dt = time_step(args)
    scheme = scheme_of(args)
    out = args.out if args.out is not None else Path("out") / f"predict-{args.model}"
    what = f"predict of {len(dataset.trials)} trial(s)"
    check_request(args, dataset_budget(dataset, dt=dt, what=what))
    options = _analysis_options(args)
    try:
        analysed = measured_analyses(dataset.trials, **options)
    except AnalysisError as error:
        raise AnalysisError(f"{display_path(data_dir)}: {error}") from None
    if not (math.isfinite(args.window) and args.window > 0):
        raise UsageError(f"--window: must be a time > 0 s, got {args.window}")
    names = [*RESULT_FILES]
    if args.traces:
        names.append("traces.csv")
    if analysed:
        names += [TABLE_CSV, TABLE_JSON]
        names += [f"workloop-{i}.png" for i, a in analysed.items() if a.workloop is not None]
    target = claim_out(args, out, names, command_inputs(args, dataset))
    device_mesh = mesh(args, len(dataset.trials))
    traces = predict_trials(args.model, params, dataset, dt, device_mesh, scheme)
    require_solved(traces.status)
    ids, time, measured, simulated = (
        [t.id for t in dataset.trials],
        traces.time,
        traces.measured,
        traces.predicted,
    )
    try:
        comparisons = [
            compare(t, analysed[t.id], simulated[t.id], **options)
            for t in dataset.trials
            if t.id in analysed
        ]
    except AnalysisError as error:
        raise AnalysisError(f"{display_path(data_dir)}: {error}") from None
    per_trial = {i: float(np.sqrt(np.mean((simulated[i] - measured[i]) ** 2))) for i in ids}
    stimulated = {
        i: float(np.sqrt(np.mean((simulated[i] - measured[i])[traces.stimulated[i]] ** 2)))
        for i in ids
        if traces.stimulated[i].any()
    }
    history = history_measures(dataset, traces, args.window)
    err = np.concatenate([simulated[i] - measured[i] for i in ids])
    rmse = float(np.sqrt(np.mean(err**2)))
    doc = finite_tree(
        {
            "model": args.model,
            "params": str(params_name),
            "data": str(data_dir),
            "trials": ids,
            "rmse_N": rmse,
            "per_trial_rmse_N": per_trial,
            "per_trial_rmse_stimulated_N": stimulated,
            "history": history,
            "window_s": args.window,
            "n_samples": int(err.size),
            "dt_s": dt,
            "scheme": scheme,
            "command": command_line(args),
        }
    )
    title = f"{args.model.upper()} prediction of {shown(Path(data_dir).name)}: RMSE {rmse:.4f} N"
    writers = {
        "predict.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
        "predict.png": lambda path: save_figure(
            plot_fit(ids, time, measured, simulated, title=title, label="predicted"), path
        ),
    }
    if args.traces:
        writers["traces.csv"] = lambda path: write_text_atomic(path, traces_csv(ids, traces))
    if comparisons:
        writers.update(analysis_writers(args, Path(data_dir), comparisons))
    files = target.write(writers)
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} with {params_name} on {data_dir} ({err.size} samples):")
        for i in ids:
            print(f"  {i:>12}  RMSE {per_trial[i]:.4f} N")
        print(f"  all          RMSE {rmse:.4f} N")
        for i, h in history.items():
            if "measured_N" not in h:
                continue
            if h["measured_N"] is None:
                print(f"  {i:>12}  {h['kind']}: no isometric trial at its final length")
                continue
            what = "enhancement" if h["kind"] == "stretch" else "depression"
            print(
                f"  {i:>12}  residual force {what} (against {h['reference']}, last "
                f"{args.window:g} s): {h['measured_N']:.4f} N measured, {h['predicted_N']:.4f} N "
                "predicted"
            )
        for c in comparisons:
            for row in comparison_rows(c):
                print("  " + _summary_line(row))
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _summary_line(row: list) -> str:
    """One row of analysis.csv as the summary prints it."""
    trial, kind, cycle, w_m, w_p, p_m, p_p, point, t_m, t_p, f_m, f_p = row
    if cycle != "":
        return (
            f"{trial:>12}  cycle {cycle}: work {w_m:.6g} J measured, {w_p:.6g} J predicted; net "
            f"power {p_m:.6g} W, {p_p:.6g} W"
        )
    return (
        f"{trial:>12}  {kind} {point}: {t_m:.6g} s, {f_m:.6g} N measured; {t_p:.6g} s, "
        f"{f_p:.6g} N predicted"
    )
