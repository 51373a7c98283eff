"""``muscle-jax calibrate``: run a staged calibration pipeline (docs/calibrate.md) on a dataset
and write its final constants (params.json), every stage's result (calibration.json), a short
report (report.md) and measured against fitted force of the final stage's trials
(calibration.png)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from fitting.pipeline import (
    TARGETS,
    CalibrationResult,
    Pipeline,
    StageResult,
    base_model,
    calibrate,
    load_pipeline,
    plan,
)
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.options import (
    REFERENCE_DATA,
    add_cores,
    add_scheme,
    check_request,
    command_line,
    finite_tree,
    mesh,
    path_arg,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, writing
from muscle_jax.cli.predict import dataset_traces
from muscle_jax.datasets import load_dataset
from muscle_jax.errors import SolverError
from muscle_jax.files import write_text_atomic
from muscle_jax.params import load_params, parameter_files, params_document, params_to_values
from muscle_jax.plotting import plot_fit, save_figure

#: The files the command writes into its output folder.
RESULT_FILES = ("params.json", "calibration.json", "report.md", "calibration.png")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "calibrate",
        allow_abbrev=False,
        help="run a staged calibration pipeline: params.json, calibration.json, report.md",
        description="Fit a model stage by stage as a pipeline file says (docs/calibrate.md), "
        "each stage starting from the constants the stages before it found; write the final "
        "constants (params.json), every stage's constants with standard errors, RMSE and solver "
        "status (calibration.json), a short report (report.md) and measured against fitted force "
        "of the final stage's trials (calibration.png).",
    )
    parser.add_argument("pipeline", type=path_arg, metavar="PIPELINE", help="pipeline file (JSON)")
    parser.add_argument(
        "--data",
        type=path_arg,
        metavar="DIR",
        help="dataset folder (docs/datasets.md; default: the built-in synthetic rat GM set)",
    )
    parser.add_argument(
        "--model",
        choices=sorted(TARGETS),
        help="target model (default: the pipeline's); its history stages use the model's own "
        "entry of a per-model 'free' (mh_permanent: MH with that entry's constants), and are "
        "skipped for H where that has no 'h' entry",
    )
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (out/calibrate-<model>)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument("--json", action="store_true", help="print calibration.json on stdout too")
    add_scheme(parser, unset='the pipeline\'s "scheme"')
    add_cores(parser)


def stage_document(stage: StageResult) -> dict:
    """One stage of ``calibration.json`` (units: the constants' own, forces in N, time in s)."""
    r = stage.result
    if r is None:
        return {"name": stage.name, "skipped": stage.skipped}
    return {
        "name": stage.name,
        "model": stage.model,
        "trials": list(stage.trials),
        "free": list(stage.free),
        "start": {n: stage.start[n] for n in stage.free},
        "values": r.values,
        "stderr": r.uncertainty.stderr,
        "not_identifiable": r.uncertainty.unidentifiable,
        "rmse_N": r.rmse_N,
        "per_trial_rmse_N": r.per_trial_rmse_N,
        "steps": r.steps,
        "converged": r.converged,
        "message": r.message,
        "solver": {"converged": r.solver.converged, "message": r.solver.message()},
        "seconds": r.seconds,
    }


def calibration_document(
    result: CalibrationResult, pipeline: Pipeline, *, data: str, command: str
) -> dict:
    """The contents of ``calibration.json``."""
    final = [s.result for s in result.stages if s.result is not None][-1]
    return finite_tree(
        {
            "model": result.model,
            "pipeline": pipeline.source,
            "data": data,
            "command": command,
            "dt_s": pipeline.dt_s,
            "scheme": pipeline.scheme,
            "base_params": pipeline.params,
            "stages": [stage_document(s) for s in result.stages],
            "parameters": params_to_values(result.params),
            "rmse_N": final.rmse_N,
            "converged": all(s.result.converged for s in result.stages if s.result is not None),
            "solver": {"converged": result.solver.converged, "message": result.solver.message()},
            "seconds": result.seconds,
        }
    )


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.6g}"


def report_text(doc: dict) -> str:
    """``report.md``: one table per stage (start, fitted value and standard error of each free
    constant), with its RMSE, steps and status."""
    lines = [
        f"# Calibration of {doc['model'].upper()}",
        "",
        f"`{doc['command']}`: pipeline `{shown(doc['pipeline'])}`, data `{shown(doc['data'])}`, "
        f"dt {doc['dt_s']:g} s, scheme {doc['scheme']}, starting from "
        f"`{shown(doc['base_params'])}`.",
    ]
    for i, stage in enumerate(doc["stages"], start=1):
        lines += ["", f"## Stage {i}: {stage['name']}", ""]
        if "skipped" in stage:
            lines.append(f"Skipped: {stage['skipped']}.")
            continue
        lines += [
            f"{stage['model'].upper()} on {', '.join(stage['trials'])}.",
            "",
            "| constant | start | fitted | SE |",
            "| --- | --- | --- | --- |",
        ]
        for name in stage["free"]:
            lines.append(
                f"| `{name}` | {_number(stage['start'][name])} | "
                f"{_number(stage['values'][name])} | {_number(stage['stderr'][name])} |"
            )
        lines += [
            "",
            f"RMSE {_number(stage['rmse_N'])} N, {stage['steps']} steps, {stage['message']}, "
            f"{stage['seconds']:.1f} s.",
        ]
    lines += ["", f"Final RMSE {_number(doc['rmse_N'])} N, {doc['seconds']:.1f} s in all.", ""]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    pipeline = load_pipeline(args.pipeline)
    if args.scheme is not None:
        pipeline = dataclasses.replace(pipeline, scheme=args.scheme)
    model = args.model or pipeline.model
    data_dir = args.data if args.data is not None else REFERENCE_DATA
    dataset = load_dataset(data_dir)
    stages = plan(pipeline, dataset, model)
    load_params(
        pipeline.params, model=base_model(model)
    )  # refused here, before the output folder is held
    for planned in stages:
        if planned.free is None or planned.data is None:
            continue
        what = f"calibration stage {planned.stage.name!r} on {len(planned.data.trials)} trial(s)"
        check_request(
            args,
            dataset_budget(
                planned.data, dt=pipeline.dt_s, what=what, gradient=True, free=len(planned.free)
            ),
        )
    out = args.out if args.out is not None else Path("out") / f"calibrate-{model}"
    inputs = [
        ("the pipeline", args.pipeline),
        *(("the pipeline's params", p) for p in parameter_files(pipeline.params)),
        *command_inputs(args, dataset),
    ]
    target = claim_out(args, out, RESULT_FILES, inputs)
    with writing():
        out.parent.mkdir(parents=True, exist_ok=True)
    device_mesh = mesh(args, len(dataset.trials))
    result = calibrate(
        pipeline,
        dataset,
        model=model,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
        fit_progress=sys.stderr.isatty(),
        mesh=device_mesh,
    )
    for stage in result.stages:
        if stage.result is not None and not stage.result.solver.converged:
            raise SolverError(
                f"nothing written: stage {stage.name!r}: {stage.result.solver.message()}"
            )
    command = command_line(args)
    doc = calibration_document(result, pipeline, data=str(data_dir), command=command)
    final = result.final
    params_text = params_document(
        result.params,
        name="params",
        model=base_model(model),
        description=f"Constants calibrated by `{command}`.",
        provenance={
            "command": command,
            "pipeline": pipeline.source,
            "data": str(data_dir),
            "synthetic_data": dataset.synthetic,
            "trials": list(final.trials),
            "dt_s": pipeline.dt_s,
            "scheme": pipeline.scheme,
            "free": sorted({n for s in result.stages for n in s.free}),
            "rmse_N": doc["rmse_N"],
            "converged": doc["converged"],
        },
    )
    used = tuple(t for t in dataset.trials if t.id in final.trials)
    ids, time, measured, fitted = dataset_traces(
        base_model(model),
        result.params,
        dataclasses.replace(dataset, trials=used),
        pipeline.dt_s,
        device_mesh,
        pipeline.scheme,
    )
    title = (
        f"{model.upper()} calibrated on {shown(Path(data_dir).name)}, stage {final.name!r}: "
        f"RMSE {doc['rmse_N']:.4f} N"
    )
    files = target.write(
        {
            "params.json": lambda path: write_text_atomic(path, params_text),
            "calibration.json": lambda path: write_text_atomic(
                path, json.dumps(doc, indent=2) + "\n"
            ),
            "report.md": lambda path: write_text_atomic(path, report_text(doc)),
            "calibration.png": lambda path: save_figure(
                plot_fit(ids, time, measured, fitted, title=title), path
            ),
        }
    )
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{model.upper()} calibrated on {data_dir} by {pipeline.source}:")
        for stage in doc["stages"]:
            if "skipped" in stage:
                print(f"  {stage['name']}: skipped ({stage['skipped']})")
                continue
            print(f"  {stage['name']} ({stage['model'].upper()}): RMSE {stage['rmse_N']:.4f} N")
            for name in stage["free"]:
                se = _number(stage["stderr"][name])
                print(f"    {name:>9} = {stage['values'][name]:12.6g}  +- {se}")
            for name, why in stage["not_identifiable"].items():
                print(f"    warning: {name} is not identifiable from these data: {why}")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0
