"""``muscle-jax compare``: every model (H, MH, MH with the permanent component, ED) calibrated by
one pipeline on training trials and scored on held-out ones (docs/compare.md,
:mod:`fitting.compare`): report.md, compare.json, a CSV per table, the predicted traces as CSV,
each model's calibrated constants and figures."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from tqdm import tqdm

from fitting.compare import (
    COMPARED,
    DEFAULT_WINDOW_S,
    CompareError,
    Fold,
    compare_models,
    default_pipeline,
    default_split,
    split,
    stages_run,
)
from fitting.pipeline import Pipeline, StageResult, base_model, load_pipeline, plan, start_params
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.compare_report import (
    LABELS,
    MODEL_COLUMNS,
    TRIAL_COLUMNS,
    comparison_document,
    csv_text,
    fmt,
    history_keys,
    plot_history,
    plot_traces,
    report_text,
    tests_csv,
    traces_csv,
    trial_row,
    unconverged,
)
from muscle_jax.cli.options import (
    add_cores,
    add_scheme,
    check_request,
    command_line,
    mesh,
    path_arg,
)
from muscle_jax.cli.output import claim_out, command_inputs, writing
from muscle_jax.datasets import Dataset, load_dataset
from muscle_jax.errors import SolverError
from muscle_jax.files import display_path, write_text_atomic
from muscle_jax.params import parameter_files, params_document
from muscle_jax.plotting import save_figure

#: The files written for every comparison (besides one params-<model>.json per model and fold).
RESULT_FILES = (
    "report.md",
    "compare.json",
    "models.csv",
    "trials.csv",
    "history.csv",
    "tests.csv",
    "traces.csv",
    "traces.png",
    "residuals.png",
    "history.png",
)


def _models(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in COMPARED]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(COMPARED)}, got {text!r}"
        )
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a model named twice: {text!r}")
    return [m for m in COMPARED if m in names]


def _window(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a time in s") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a time > 0 s, got {text!r}")
    return value


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "compare",
        allow_abbrev=False,
        help="every model calibrated on training trials and scored on held-out ones: report.md",
        description="Calibrate H, MH, MH with the permanent component and ED by one pipeline "
        "on training trials and score each on held-out trials: RMSE over each trial and while "
        "stimulated, the residual force enhancement or depression against the isometric trial at "
        "the same length (work per cycle for work loops), AIC and BIC, and paired tests between "
        "the models (docs/compare.md). Writes report.md, compare.json, a CSV per table, the "
        "predicted traces (traces.csv), each model's constants and figures.",
    )
    parser.add_argument(
        "--data", type=path_arg, metavar="DIR", help="dataset folder to split (with --split)"
    )
    parser.add_argument(
        "--split",
        metavar="FIELD[=VALUE]",
        help="hold out the trials of each value of FIELD in turn (leave one group out), or only "
        "those whose FIELD is VALUE: speed, amplitude, protocol, subject, role or a key of the "
        "trials' manifest protocol (default with --data: the first of speed, amplitude, subject, "
        "protocol by which every fold trains on and holds out a trial that shows history)",
    )
    parser.add_argument("--train", type=path_arg, metavar="DIR", help="training dataset folder")
    parser.add_argument("--test", type=path_arg, metavar="DIR", help="held-out dataset folder")
    parser.add_argument(
        "--pipeline",
        type=path_arg,
        metavar="FILE",
        help="calibration pipeline (docs/calibrate.md; default: one built from the training "
        "trials' kinds, docs/compare.md)",
    )
    parser.add_argument(
        "--params",
        metavar="NAME|FILE",
        help="starting constants of the calibration (default: the pipeline's 'params'; for the "
        "default pipeline, the built-in set the dataset's muscle names, else rat_gm scaled to "
        "the recordings, docs/compare.md)",
    )
    parser.add_argument(
        "--models",
        type=_models,
        default=list(COMPARED),
        metavar="LIST",
        help=f"models compared (default: {','.join(COMPARED)})",
    )
    parser.add_argument(
        "--window",
        type=_window,
        default=DEFAULT_WINDOW_S,
        metavar="S",
        help="history measure: mean force over the last S seconds of stimulation (default "
        "%(default)s)",
    )
    parser.add_argument("--out", type=path_arg, metavar="DIR", help="output folder (out/compare)")
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    add_scheme(parser, unset='the pipeline\'s "scheme"; backward_euler for the default pipeline')
    add_cores(parser)


def _folds(args: argparse.Namespace) -> tuple[list[Fold], list[Dataset], str]:
    """The folds, the datasets read and a description of the split."""
    pair = args.train is not None or args.test is not None
    if pair and (args.data is not None or args.split is not None):
        raise CompareError("give either --train and --test, or --data and --split, not both")
    if pair:
        if args.train is None or args.test is None:
            raise CompareError("--train and --test go together: give both")
        train, test = load_dataset(args.train), load_dataset(args.test)
        shared = {p.resolve() for p in train.files if p.name != "manifest.json"} & {
            p.resolve() for p in test.files if p.name != "manifest.json"
        }
        if shared:
            raise CompareError(
                f"--test {display_path(args.test)}: holds trial file(s) that --train holds too "
                f"({sorted(p.name for p in shared)[0]}, ...); held-out trials must not be fitted"
            )
        twice = sorted({t.id for t in train.trials} & {t.id for t in test.trials})
        if twice:
            raise CompareError(
                f"--test {display_path(args.test)}: trial id {twice[0]!r} is a training trial "
                "too; held-out trials must not be fitted"
            )
        what = f"trained on {display_path(args.train)}, tested on {display_path(args.test)}"
        return [Fold("test", train, test)], [train, test], what
    if args.data is None:
        raise CompareError("give --train DIR --test DIR, or --data DIR [--split FIELD[=VALUE]]")
    dataset = load_dataset(args.data)
    if args.split is not None:
        field, how = args.split, ""
    else:
        field, how = default_split(dataset), " (the default, docs/compare.md)"
    return split(dataset, field), [dataset], f"{display_path(args.data)} split by {field}{how}"


def _fold_pipelines(args: argparse.Namespace, folds: Sequence[Fold]) -> dict[str, Pipeline]:
    """The pipeline of each fold: the file's, or the default built from that fold's training
    trials (:func:`fitting.compare.default_pipeline`), starting from ``--params`` and with the
    scheme ``--scheme`` where they are given."""
    file = load_pipeline(args.pipeline) if args.pipeline is not None else None
    out = {}
    for fold in folds:
        if file is None:
            pipeline = default_pipeline(fold.train, params=args.params)
        elif args.params is not None:
            pipeline = dataclasses.replace(file, params=args.params)
        else:
            pipeline = file
        if args.scheme is not None:
            pipeline = dataclasses.replace(pipeline, scheme=args.scheme)
        out[fold.name] = pipeline
    return out


def _stage_done(model: str, stage: StageResult, bar: tqdm | None) -> None:
    """Advance the progress bar; stop at once (nothing will be written) where the stage's
    simulation with its fitted constants does not solve the force balance."""
    if bar is not None:
        bar.update()
    if stage.result is not None and not stage.result.solver.converged:
        raise SolverError(
            f"nothing written: {model}: stage {stage.name!r}: {stage.result.solver.message()}"
        )


def _text_writer(text: str) -> Callable[[Path], None]:
    """A writer of ``text`` for :meth:`~muscle_jax.cli.output.OutputFolder.write`."""
    return lambda path: write_text_atomic(path, text)


def _params_name(fold: str, model: str, folds: int, index: int) -> str:
    return f"params-{model}.json" if folds == 1 else f"params-{model}-fold{index}.json"


def run(args: argparse.Namespace) -> int:
    folds, datasets, what = _folds(args)
    pipelines = _fold_pipelines(args, folds)
    for fold in folds:
        pipeline = pipelines[fold.name]
        for model in args.models:
            start_params(pipeline, model)
            for planned in plan(pipeline, fold.train, model):
                if planned.free is None or planned.data is None:
                    continue
                check_request(
                    args,
                    dataset_budget(
                        planned.data,
                        dt=pipeline.dt_s,
                        what=f"{model}: stage {planned.stage.name!r} on "
                        f"{len(planned.data.trials)} trial(s)",
                        gradient=True,
                        free=len(planned.free),
                    ),
                )
        check_request(
            args,
            dataset_budget(
                fold.test,
                dt=pipelines[fold.name].dt_s,
                what=f"prediction of {len(fold.test.trials)} held-out trial(s)",
            ),
        )
    out = args.out if args.out is not None else Path("out") / "compare"
    names = [*RESULT_FILES]
    names += [
        _params_name(f.name, m, len(folds), k) for k, f in enumerate(folds, 1) for m in args.models
    ]
    first = next(iter(pipelines.values()))
    inputs = [*(("the starting params", p) for p in parameter_files(first.params))]
    if args.pipeline is not None:
        inputs.append(("the pipeline", args.pipeline))
    for dataset in datasets:
        inputs += command_inputs(args, dataset)
    target = claim_out(args, out, names, inputs)
    with writing():
        out.parent.mkdir(parents=True, exist_ok=True)
    device_mesh = mesh(args, max(len(f.train.trials) for f in folds))
    total = sum(stages_run(pipelines[f.name], f.train, args.models) for f in folds)
    bar = tqdm(total=total, unit="stage", file=sys.stderr) if sys.stderr.isatty() else None

    def say(line: str) -> None:
        if bar is not None:
            bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        comparison = compare_models(
            pipelines,
            folds,
            args.models,
            window_s=args.window,
            progress=say,
            stage_done=lambda model, stage: _stage_done(model, stage, bar),
            mesh=device_mesh,
        )
    finally:
        if bar is not None:
            bar.close()
    unsolved = comparison.unsolved()
    if unsolved is not None:
        where, status = unsolved
        raise SolverError(f"nothing written: {where}: {status.message()}")
    command = command_line(args)
    doc = comparison_document(
        comparison,
        pipelines,
        datasets,
        what=what,
        command=command,
        seconds=time.perf_counter() - t0,
    )
    writers = {
        "report.md": lambda path: write_text_atomic(
            path, report_text(doc, pipelines, datasets, comparison)
        ),
        "compare.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
        "models.csv": lambda path: write_text_atomic(
            path,
            csv_text(
                MODEL_COLUMNS,
                [[m] + [doc["models"][m][c] for c in MODEL_COLUMNS[1:]] for m in doc["models"]],
            ),
        ),
        "trials.csv": lambda path: write_text_atomic(
            path, csv_text(TRIAL_COLUMNS, [trial_row(s) for s in comparison.trials])
        ),
        "history.csv": lambda path: write_text_atomic(
            path,
            csv_text(
                ("fold", "trial", "kind", "reference", "model", "measured_N", "predicted_N"),
                [
                    [*history_keys(s), s.history_measured_N, s.history_predicted_N]
                    for s in comparison.trials
                    if s.history_measured_N is not None
                ],
            ),
        ),
        "tests.csv": lambda path: write_text_atomic(path, tests_csv(doc["tests"])),
        "traces.csv": lambda path: write_text_atomic(path, traces_csv(comparison)),
        "traces.png": lambda path: save_figure(plot_traces(comparison, residual=False), path),
        "residuals.png": lambda path: save_figure(plot_traces(comparison, residual=True), path),
        "history.png": lambda path: save_figure(plot_history(comparison), path),
    }
    for k, fold in enumerate(folds, 1):
        for model in args.models:
            result = comparison.calibrations[(fold.name, model)]
            text = params_document(
                result.params,
                name=f"{model}",
                model=base_model(model),
                description=f"{LABELS[model]} calibrated by `{command}` ({fold.name}).",
                provenance={
                    "command": command,
                    "pipeline": pipelines[fold.name].source,
                    "target": model,
                    "trials": [t.id for t in fold.train.trials],
                    "dt_s": pipelines[fold.name].dt_s,
                    "scheme": pipelines[fold.name].scheme,
                    "free": sorted({n for s in result.stages for n in s.free}),
                },
            )
            writers[_params_name(fold.name, model, len(folds), k)] = _text_writer(text)
    files = target.write(writers)
    missed = unconverged(doc["calibration"])
    if missed:
        print(
            f"muscle-jax: warning: {len(missed)} calibration stage(s) stopped without converging "
            f"({'; '.join(missed)}): those models are scored with constants short of their "
            "fit's minimum (report.md, 'Not converged'); more steps need a --pipeline",
            file=sys.stderr,
        )
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"compared {', '.join(LABELS[m] for m in args.models)}: {what}")
        for m, s in doc["models"].items():
            print(
                f"  {LABELS[m]:>15}: RMSE {fmt(s['rmse_N'])} N, stimulated "
                f"{fmt(s['rmse_stimulated_N'])} N, history MAE {fmt(s['history_error_N'])} N, "
                f"AIC {fmt(s['aic'], 1)}, BIC {fmt(s['bic'], 1)}"
            )
        if not doc["tests"]["available"]:
            print(f"  paired tests not made: {doc['tests']['why']}")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0
