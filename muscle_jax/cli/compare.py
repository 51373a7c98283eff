"""``muscle-jax compare``: every model (H, MH, MH with the permanent component, ED) calibrated by
one pipeline on training trials and scored on held-out ones (docs/compare.md,
:mod:`fitting.compare`): report.md, compare.json, a CSV per table, the predicted traces as CSV,
each model's calibrated constants and figures."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tqdm import tqdm

from fitting.compare import (
    COMPARED,
    DEFAULT_WINDOW_S,
    LENGTH_TOLERANCE_MM,
    CompareError,
    Comparison,
    Fold,
    compare_models,
    default_pipeline,
    split,
    stages_run,
)
from fitting.pipeline import Pipeline, StageResult, base_model, load_pipeline, plan
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.options import (
    add_cores,
    check_request,
    command_line,
    finite_tree,
    mesh,
    path_arg,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, writing
from muscle_jax.datasets import Dataset, load_dataset
from muscle_jax.errors import SolverError
from muscle_jax.files import display_path, write_text_atomic
from muscle_jax.params import load_params, parameter_files, params_document, params_to_values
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
#: Columns of trials.csv and of traces.csv.
TRIAL_COLUMNS = (
    "fold",
    "trial",
    "kind",
    "model",
    "rmse_N",
    "rmse_stimulated_N",
    "n_samples",
    "reference",
    "history_measured_N",
    "history_predicted_N",
    "work_measured_J",
    "work_predicted_J",
)
TRACE_COLUMNS = ("fold", "trial", "model", "time_s", "stimulated", "measured_N", "predicted_N")
MODEL_COLUMNS = (
    "model",
    "n_free",
    "n_samples",
    "rmse_N",
    "rmse_stimulated_N",
    "history_error_N",
    "history_trials",
    "work_error_J",
    "rss_N2",
    "aic",
    "bic",
)
LABELS = {"h": "H", "mh": "MH", "mh_permanent": "MH + permanent", "ed": "ED"}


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
        "trials' manifest protocol",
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
        "default pipeline rat_gm)",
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
    if args.data is None or args.split is None:
        raise CompareError("give --train DIR --test DIR, or --data DIR --split FIELD[=VALUE]")
    dataset = load_dataset(args.data)
    folds = split(dataset, args.split)
    return folds, [dataset], f"{display_path(args.data)} split by {args.split}"


def _fold_pipelines(args: argparse.Namespace, folds: Sequence[Fold]) -> dict[str, Pipeline]:
    """The pipeline of each fold: the file's, or the default built from that fold's training
    trials (:func:`fitting.compare.default_pipeline`), starting from ``--params`` if given."""
    file = load_pipeline(args.pipeline) if args.pipeline is not None else None
    out = {}
    for fold in folds:
        pipeline = file if file is not None else default_pipeline(fold.train)
        if args.params is not None:
            pipeline = dataclasses.replace(pipeline, params=args.params)
        out[fold.name] = pipeline
    return out


def _csv(columns: Sequence[str], rows) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in row])
    return buffer.getvalue()


def _trial_row(s) -> list:
    return [
        s.fold,
        s.id,
        s.kind,
        s.model,
        s.rmse_N,
        s.rmse_stimulated_N,
        s.n_samples,
        s.reference,
        s.history_measured_N,
        s.history_predicted_N,
        s.work_measured_J,
        s.work_predicted_J,
    ]


def _history_keys(s) -> list:
    return [s.fold, s.id, s.kind, s.reference, s.model]


def traces_csv(comparison: Comparison) -> str:
    """traces.csv: every held-out sample of every model, measured and predicted force (N)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TRACE_COLUMNS)
    for (fold, model), tr in comparison.traces.items():
        for i in tr.predicted:
            for t, on, m, p in zip(
                tr.time[i], tr.stimulated[i], tr.measured[i], tr.predicted[i], strict=True
            ):
                writer.writerow(
                    [fold, i, model, repr(float(t)), int(on), repr(float(m)), repr(float(p))]
                )
    return buffer.getvalue()


def _synthetic_note(datasets: Sequence[Dataset]) -> str:
    """What the data are: measured, or made by a model (whose error is then the noise floor)."""
    made = [d for d in datasets if d.synthetic]
    if not made:
        return (
            "The data are recordings (no dataset is marked synthetic): every model's error "
            "includes what none of them describes."
        )
    generators = sorted({str((d.generator or {}).get("model", "an unnamed model")) for d in made})
    names = ", ".join(LABELS.get(g, g) for g in generators)
    if generators == ["mh"]:
        return (
            "**The data are synthetic, made by MH** (the manifest's generator): MH's error on "
            "them is the noise floor (what the calibration leaves of the generating constants, "
            "and the generator's noise), and ED's score measures how well ED imitates MH, not "
            "how well it describes a muscle."
        )
    return (
        f"**The data are synthetic, made by {names}** (the manifest's generator): that model's "
        "error on them is the noise floor, and every other model's score measures how well it "
        "imitates it."
    )


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if abs(value) < 1e5 else f"{value:.6g}"


def comparison_document(
    comparison: Comparison,
    pipelines: dict[str, Pipeline],
    datasets: Sequence[Dataset],
    *,
    what: str,
    command: str,
    seconds: float,
) -> dict:
    """compare.json: the contract's ``models`` and ``trials`` (docs/compare.md) and the run's
    provenance (units: N, J, s)."""
    first = next(iter(pipelines.values()))
    return finite_tree(
        {
            "models": {
                m: {
                    "rmse_N": s.rmse_N,
                    "rmse_stimulated_N": s.rmse_stimulated_N,
                    "aic": s.aic,
                    "bic": s.bic,
                    "n_free": s.n_free,
                    "history_error_N": s.history_error_N,
                    "history_trials": s.history_trials,
                    "work_error_J": s.work_error_J,
                    "n_samples": s.n_samples,
                    "rss_N2": s.rss_N2,
                }
                for m, s in comparison.models.items()
            },
            "trials": [
                {
                    "id": s.id,
                    "model": s.model,
                    "rmse_N": s.rmse_N,
                    "rmse_stimulated_N": s.rmse_stimulated_N,
                    "history_measured_N": s.history_measured_N,
                    "history_predicted_N": s.history_predicted_N,
                    "fold": s.fold,
                    "kind": s.kind,
                    "reference": s.reference,
                    "work_measured_J": s.work_measured_J,
                    "work_predicted_J": s.work_predicted_J,
                    "n_samples": s.n_samples,
                }
                for s in comparison.trials
            ],
            "tests": comparison.tests,
            "split": what,
            "folds": [
                {
                    "name": f.name,
                    "train": [t.id for t in f.train.trials],
                    "test": [t.id for t in f.test.trials],
                }
                for f in comparison.folds
            ],
            "pipeline": first.source,
            "params": first.params,
            "dt_s": first.dt_s,
            "window_s": comparison.window_s,
            "synthetic": any(d.synthetic for d in datasets),
            "constants": {
                f"{fold}/{model}": params_to_values(result.params)
                for (fold, model), result in comparison.calibrations.items()
            },
            "free": {
                f"{fold}/{model}": sorted({n for s in result.stages for n in s.free})
                for (fold, model), result in comparison.calibrations.items()
            },
            "command": command,
            "seconds": seconds,
        }
    )


def _pipeline_lines(pipelines: dict[str, Pipeline]) -> list[str]:
    """The pipeline of each fold as a list of its stages (each distinct pipeline once)."""
    lines = []
    seen = set()
    for fold, pipeline in pipelines.items():
        text = [
            f"- {shown(pipeline.source)}"
            + (f" ({fold})" if len(pipelines) > 1 else "")
            + f": starting from `{shown(pipeline.params)}`, dt {pipeline.dt_s:g} s:"
        ]
        for stage in pipeline.stages:
            free = (
                ", ".join(stage.free)
                if isinstance(stage.free, tuple)
                else "; ".join(f"{LABELS.get(m, m)}: {', '.join(v)}" for m, v in stage.free.items())
            )
            model = "H" if stage.model == "h" else "each model"
            text.append(
                f"  - `{stage.name}` ({model}, {stage.optimizer}, {stage.steps} steps) on "
                f"{', '.join(stage.trials)}: {free}"
            )
        key = "\n".join(text[1:]) + pipeline.params
        if key in seen:
            continue
        seen.add(key)
        lines += text
    return lines


def report_text(
    doc: dict, pipelines: dict[str, Pipeline], datasets: Sequence[Dataset], comparison: Comparison
) -> str:
    """report.md: what was compared on which trials, the tables and the figures."""
    models = list(doc["models"])
    header = " | ".join(LABELS[m] for m in models)
    rule = " | ".join("---" for _ in models)
    lines = [
        "# Models compared on held-out trials",
        "",
        f"`{shown(doc['command'])}`: {shown(doc['split'])}; {doc['seconds']:.0f} s.",
        "",
        _synthetic_note(datasets),
        "",
        "Pipeline (every model calibrated on the training trials only, then simulated on the "
        "held-out trials without refitting):",
        "",
        *_pipeline_lines(pipelines),
        "",
        "Held-out trials: "
        + "; ".join(f"{f['name']}: {', '.join(f['test'])}" for f in doc["folds"])
        + ". Trained on: "
        + "; ".join(f"{f['name']}: {', '.join(f['train'])}" for f in doc["folds"])
        + ".",
        "",
        "## Per model (held-out trials pooled)",
        "",
        "| model | free constants | RMSE (N) | RMSE stimulated (N) | history MAE (N) | AIC | BIC |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m, s in doc["models"].items():
        history = _fmt(s["history_error_N"])
        if s["history_error_N"] is not None:
            history += f" ({s['history_trials']} trials)"
        lines.append(
            f"| {LABELS[m]} | {s['n_free']} | {_fmt(s['rmse_N'])} | "
            f"{_fmt(s['rmse_stimulated_N'])} | {history} | {_fmt(s['aic'], 1)} | "
            f"{_fmt(s['bic'], 1)} |"
        )
    n = next(iter(doc["models"].values()))["n_samples"]
    lines += [
        "",
        f"RMSE pools every held-out sample (and every stimulated one); AIC = n ln(RSS/n) + 2k and "
        f"BIC = n ln(RSS/n) + k ln n use all n = {n} held-out samples (whole trials, not only "
        "the stimulated ones) and k = the constants fitted over all stages. The samples are "
        "autocorrelated (the force of one sample follows from the one before), so the "
        "effective n is far smaller and AIC and BIC overstate the evidence for the model with "
        "the smaller RSS; read their differences as a ranking, not as likelihood ratios.",
        "",
        "## RMSE per held-out trial (N)",
        "",
        f"| fold | trial | kind | {header} |",
        f"| --- | --- | --- | {rule} |",
    ]
    by = {(s["fold"], s["id"], s["model"]): s for s in doc["trials"]}
    rows = list(dict.fromkeys((s["fold"], s["id"], s["kind"]) for s in doc["trials"]))
    for fold, tid, kind in rows:
        cells = " | ".join(_fmt(by[(fold, tid, m)]["rmse_N"]) for m in models)
        lines.append(f"| {shown(fold)} | {shown(tid)} | {kind} | {cells} |")
    lines += [
        "",
        "While stimulated (the model protocol's gate on; none for a passive trial):",
        "",
        f"| fold | trial | kind | {header} |",
        f"| --- | --- | --- | {rule} |",
    ]
    for fold, tid, kind in rows:
        cells = " | ".join(_fmt(by[(fold, tid, m)]["rmse_stimulated_N"]) for m in models)
        lines.append(f"| {shown(fold)} | {shown(tid)} | {kind} | {cells} |")
    lines += [
        "",
        "## History measure (N)",
        "",
        f"Residual force enhancement (stretch) or depression (shortening, negative): mean force "
        f"over the last {doc['window_s']:g} s of stimulation minus that of the isometric trial "
        f"at the trial's final length (same subject, within {LENGTH_TOLERANCE_MM:g} mm), "
        "measured and as each model predicts it (simulating both trials).",
        "",
        f"| fold | trial | reference | measured | {header} |",
        f"| --- | --- | --- | --- | {rule} |",
    ]
    absent = []
    for fold, tid, kind in rows:
        first = by[(fold, tid, models[0])]
        if first["history_measured_N"] is None:
            if kind in ("stretch", "shortening"):
                absent.append(f"{tid} (no isometric trial at its final length)")
            continue
        cells = " | ".join(_fmt(by[(fold, tid, m)]["history_predicted_N"], 3) for m in models)
        lines.append(
            f"| {shown(fold)} | {shown(tid)} | {shown(first['reference'])} | "
            f"{_fmt(first['history_measured_N'], 3)} | {cells} |"
        )
    if absent:
        lines += ["", "Absent for " + ", ".join(absent) + "."]
    if not any(by[(f, t, models[0])]["history_measured_N"] is not None for f, t, _ in rows):
        lines += ["", "No held-out trial has a history measure."]
    loops = [r for r in rows if by[(r[0], r[1], models[0])]["work_measured_J"] is not None]
    if loops:
        lines += [
            "",
            "Work loops: mean net work per cycle (J), measured and predicted:",
            "",
            f"| fold | trial | measured | {header} |",
            f"| --- | --- | --- | {rule} |",
        ]
        for fold, tid, _ in loops:
            cells = " | ".join(_fmt(by[(fold, tid, m)]["work_predicted_J"], 6) for m in models)
            lines.append(
                f"| {shown(fold)} | {shown(tid)} | "
                f"{_fmt(by[(fold, tid, models[0])]['work_measured_J'], 6)} | {cells} |"
            )
    lines += ["", "## Paired tests (per-trial RMSE across the held-out trials)", ""]
    tests = doc["tests"]
    if not tests["available"]:
        lines.append(f"Not made: {tests['why']}.")
    else:
        lines.append(
            f"Over the {tests['n_trials']} held-out trials, each scored by every model. Tukey's "
            "HSD (`scipy.stats.tukey_hsd`) treats the models' RMSEs as independent groups; the "
            "Wilcoxon signed-rank test (`scipy.stats.wilcoxon`, two-sided) pairs them by trial."
        )
        lines += ["", "| models | Tukey mean difference (N) | Tukey p | Wilcoxon W | Wilcoxon p |"]
        lines.append("| --- | --- | --- | --- | --- |")
        tukey = {tuple(t["models"]): t for t in tests["tukey_hsd"]}
        wilcoxon = {tuple(t["models"]): t for t in tests["wilcoxon"]}
        for pair in dict.fromkeys([*tukey, *wilcoxon]):
            t, w = tukey.get(pair, {}), wilcoxon.get(pair, {})
            lines.append(
                f"| {LABELS[pair[0]]} - {LABELS[pair[1]]} | "
                f"{_fmt(t.get('mean_difference_N'))} | {_fmt(t.get('p'), 3)} | "
                f"{_fmt(w.get('statistic'), 1)} | {_fmt(w.get('p'), 3)} |"
            )
        for note in tests.get("notes", []):
            lines += ["", f"Not made: {note}."]
    lines += ["", "## Calibrated constants", ""]
    for key, names in doc["free"].items():
        values = doc["constants"][key]
        lines.append(f"- {shown(key)}: " + ", ".join(f"`{n}` = {values[n]:.6g}" for n in names))
    for (fold, model), result in comparison.calibrations.items():
        for stage in result.stages:
            if stage.result is None:
                lines.append(
                    f"- {shown(fold)}/{model}: stage `{stage.name}` skipped: {stage.skipped}"
                )
    lines += [
        "",
        "## Figures",
        "",
        "![measured and predicted force](traces.png)",
        "",
        "![residuals](residuals.png)",
        "",
        "![history measure](history.png)",
        "",
    ]
    return "\n".join(lines)


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_traces(comparison: Comparison, *, residual: bool) -> Figure:
    """Measured and each model's predicted force (N) of every held-out trial against time (s),
    one panel per trial; with ``residual``, predicted minus measured force instead."""
    keys = list(dict.fromkeys((s.fold, s.id) for s in comparison.trials))
    models = list(comparison.models)
    cols = min(3, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig = _figure(4.0 * cols, 2.8 * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, (fold, tid) in zip(axes, keys, strict=False):
        first = comparison.traces[(fold, models[0])]
        t = first.time[tid]
        if residual:
            ax.axhline(0.0, color="0.6", lw=0.6)
        else:
            ax.plot(t, first.measured[tid], color="0.55", lw=1.4, label="measured")
        for k, m in enumerate(models):
            tr = comparison.traces[(fold, m)]
            y = tr.predicted[tid] - tr.measured[tid] if residual else tr.predicted[tid]
            ax.plot(t, y, color=f"C{k}", lw=0.8, label=LABELS[m])
        ax.set_title(f"{shown(tid)} ({shown(fold)})", fontsize="small")
        ax.set_xlabel("time (s)", fontsize="small")
        ax.set_ylabel("predicted - measured (N)" if residual else "force (N)", fontsize="small")
        ax.tick_params(labelsize="x-small")
    for ax in axes[len(keys) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize="x-small")
    fig.suptitle(
        "held-out trials: residual force" if residual else "held-out trials: measured and predicted"
    )
    return fig


def plot_history(comparison: Comparison) -> Figure:
    """Predicted against measured history measure (N) of every held-out trial that has one,
    one marker per model, with the identity line."""
    fig = _figure(5.0, 4.2)
    ax = fig.subplots()
    have = [s for s in comparison.trials if s.history_measured_N is not None]
    if not have:
        ax.text(0.5, 0.5, "no held-out trial has a history measure", ha="center", va="center")
        ax.set_axis_off()
        return fig
    for k, m in enumerate(comparison.models):
        mine = [s for s in have if s.model == m]
        ax.plot(
            np.array([s.history_measured_N for s in mine], dtype=float),
            np.array([s.history_predicted_N for s in mine], dtype=float),
            "o",
            color=f"C{k}",
            label=LABELS[m],
        )
    values = np.array(
        [v for s in have for v in (s.history_measured_N, s.history_predicted_N)], dtype=float
    )
    lo, hi = float(values.min()), float(values.max())
    pad = 0.05 * (hi - lo or 1.0)
    ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.6", lw=0.8)
    ax.set_xlabel("measured history measure (N)")
    ax.set_ylabel("predicted history measure (N)")
    ax.set_title(f"residual force enhancement / depression, last {comparison.window_s:g} s")
    ax.legend(fontsize="small")
    return fig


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
            load_params(pipeline.params, model=base_model(model))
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
            _csv(
                MODEL_COLUMNS,
                [[m] + [doc["models"][m][c] for c in MODEL_COLUMNS[1:]] for m in doc["models"]],
            ),
        ),
        "trials.csv": lambda path: write_text_atomic(
            path, _csv(TRIAL_COLUMNS, [_trial_row(s) for s in comparison.trials])
        ),
        "history.csv": lambda path: write_text_atomic(
            path,
            _csv(
                ("fold", "trial", "kind", "reference", "model", "measured_N", "predicted_N"),
                [
                    [*_history_keys(s), s.history_measured_N, s.history_predicted_N]
                    for s in comparison.trials
                    if s.history_measured_N is not None
                ],
            ),
        ),
        "tests.csv": lambda path: write_text_atomic(path, _tests_csv(doc["tests"])),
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
                    "free": sorted({n for s in result.stages for n in s.free}),
                },
            )
            writers[_params_name(fold.name, model, len(folds), k)] = _text_writer(text)
    files = target.write(writers)
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"compared {', '.join(LABELS[m] for m in args.models)}: {what}")
        for m, s in doc["models"].items():
            print(
                f"  {LABELS[m]:>15}: RMSE {_fmt(s['rmse_N'])} N, stimulated "
                f"{_fmt(s['rmse_stimulated_N'])} N, history MAE {_fmt(s['history_error_N'])} N, "
                f"AIC {_fmt(s['aic'], 1)}, BIC {_fmt(s['bic'], 1)}"
            )
        if not doc["tests"]["available"]:
            print(f"  paired tests not made: {doc['tests']['why']}")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _tests_csv(tests: dict) -> str:
    rows = []
    if tests["available"]:
        for name in ("tukey_hsd", "wilcoxon"):
            for t in tests[name]:
                value = t.get("mean_difference_N", t.get("statistic"))
                rows.append([name, *t["models"], value, t["p"]])
    return _csv(("test", "model_a", "model_b", "statistic", "p"), rows)
