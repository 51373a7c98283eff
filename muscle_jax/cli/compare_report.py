"""The results of ``muscle-jax compare`` as documents: compare.json's object, report.md, the CSV
tables (models, trials, history, paired tests, traces) and the figures (measured against
predicted force per trial, residuals, history measure measured against predicted)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fitting.compare import (
    LENGTH_TOLERANCE_MM,
    Comparison,
)
from fitting.pipeline import Pipeline
from fitting.start import UNITS
from muscle_jax.cli.options import (
    finite_tree,
    shown,
)
from muscle_jax.datasets import Dataset
from muscle_jax.params import params_to_values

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


def csv_text(columns: Sequence[str], rows) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in row])
    return buffer.getvalue()


def trial_row(s) -> list:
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


def history_keys(s) -> list:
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


def fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if abs(value) < 1e5 else f"{value:.6g}"


def calibration_rows(comparison: Comparison) -> list[dict]:
    """Every calibration stage of every fold and model, in order: its model, free constants,
    trial points or steps, whether the fit converged and why it stopped, its RMSE on its
    training trials (N) and its time (s); a skipped stage with why (``skipped``)."""
    rows = []
    for (fold, model), result in comparison.calibrations.items():
        for stage in result.stages:
            row: dict[str, Any] = {"fold": fold, "model": model, "stage": stage.name}
            if stage.result is None:
                rows.append({**row, "skipped": stage.skipped})
                continue
            fit = stage.result
            rows.append(
                {
                    **row,
                    "fitted_with": stage.model,
                    "free": list(stage.free),
                    "steps": fit.steps,
                    "converged": fit.converged,
                    "message": fit.message,
                    "rmse_N": fit.rmse_N,
                    "seconds": fit.seconds,
                }
            )
    return rows


def unconverged(rows: Sequence[dict]) -> list[str]:
    """``fold: model stage`` of each calibration stage that ran and did not converge."""
    return [
        f"{r['fold']}: {r['model']} {r['stage']!r}"
        for r in rows
        if "skipped" not in r and not r["converged"]
    ]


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
            "start": {
                fold: {"summary": p.start_summary, "values": p.start, "sources": p.start_sources}
                for fold, p in pipelines.items()
                if p.start_summary
            },
            "calibration": calibration_rows(comparison),
            "dt_s": first.dt_s,
            "scheme": first.scheme,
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
        start = shown(pipeline.start_summary) if pipeline.start_summary else None
        text = [
            f"- {shown(pipeline.source)}"
            + (f" ({fold})" if len(pipelines) > 1 else "")
            + f": starting from {start or f'`{shown(pipeline.params)}`'}, dt {pipeline.dt_s:g} s, "
            f"scheme {pipeline.scheme}:"
        ]
        for name, value in pipeline.start.items():
            how = pipeline.start_sources.get(name, "")
            unit = f" {UNITS[name]}" if name in UNITS else ""
            text.append(f"  - start `{name}` = {value:.6g}{unit}{f': {shown(how)}' if how else ''}")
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


def _fold_trials(fold: dict, part: str, folds: int) -> str:
    """The trial ids of a fold's ``part`` ("train" or "test"), named by the fold where there are
    several."""
    ids = ", ".join(fold[part])
    return ids if folds == 1 else f"{fold['name']}: {ids}"


def _calibration_lines(rows: Sequence[dict]) -> list[str]:
    """The calibration stages as a table, with a warning first where a fit did not converge."""
    lines = []
    missed = unconverged(rows)
    if missed:
        lines += [
            f"**Not converged:** {'; '.join(shown(m) for m in missed)}. These fits stopped short "
            "of their minimum (at the steps the pipeline allows), so the scores of their models "
            "are of constants that a longer fit would improve on the training trials; give a "
            "pipeline with more steps (--pipeline) before reading them as the model's best.",
            "",
        ]
    lines += [
        "| fold | model | stage | fitted with | steps | converged | RMSE on training (N) | s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        head = f"| {shown(r['fold'])} | {LABELS.get(r['model'], r['model'])} | {shown(r['stage'])}"
        if "skipped" in r:
            lines.append(f"{head} | skipped: {shown(r['skipped'])} | | | | |")
            continue
        converged = "yes" if r["converged"] else f"no: {shown(r['message'])}"
        lines.append(
            f"{head} | {r['fitted_with'].upper()} | {r['steps']} | {converged} | "
            f"{fmt(r['rmse_N'])} | {r['seconds']:.1f} |"
        )
    return [*lines, ""]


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
        *_calibration_lines(doc["calibration"]),
        "Held-out trials: "
        + "; ".join(_fold_trials(f, "test", len(doc["folds"])) for f in doc["folds"])
        + ". Trained on: "
        + "; ".join(_fold_trials(f, "train", len(doc["folds"])) for f in doc["folds"])
        + ".",
        "",
        "## Per model (held-out trials pooled)",
        "",
        "| model | free constants | RMSE (N) | RMSE stimulated (N) | history MAE (N) | AIC | BIC |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m, s in doc["models"].items():
        history = fmt(s["history_error_N"])
        if s["history_error_N"] is not None:
            history += f" ({s['history_trials']} trials)"
        lines.append(
            f"| {LABELS[m]} | {s['n_free']} | {fmt(s['rmse_N'])} | "
            f"{fmt(s['rmse_stimulated_N'])} | {history} | {fmt(s['aic'], 1)} | "
            f"{fmt(s['bic'], 1)} |"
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
        cells = " | ".join(fmt(by[(fold, tid, m)]["rmse_N"]) for m in models)
        lines.append(f"| {shown(fold)} | {shown(tid)} | {kind} | {cells} |")
    lines += [
        "",
        "While stimulated (the model protocol's gate on; none for a passive trial):",
        "",
        f"| fold | trial | kind | {header} |",
        f"| --- | --- | --- | {rule} |",
    ]
    for fold, tid, kind in rows:
        cells = " | ".join(fmt(by[(fold, tid, m)]["rmse_stimulated_N"]) for m in models)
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
        cells = " | ".join(fmt(by[(fold, tid, m)]["history_predicted_N"], 3) for m in models)
        lines.append(
            f"| {shown(fold)} | {shown(tid)} | {shown(first['reference'])} | "
            f"{fmt(first['history_measured_N'], 3)} | {cells} |"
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
            cells = " | ".join(fmt(by[(fold, tid, m)]["work_predicted_J"], 6) for m in models)
            lines.append(
                f"| {shown(fold)} | {shown(tid)} | "
                f"{fmt(by[(fold, tid, models[0])]['work_measured_J'], 6)} | {cells} |"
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
                f"{fmt(t.get('mean_difference_N'))} | {fmt(t.get('p'), 3)} | "
                f"{fmt(w.get('statistic'), 1)} | {fmt(w.get('p'), 3)} |"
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


def tests_csv(tests: dict) -> str:
    rows = []
    if tests["available"]:
        for name in ("tukey_hsd", "wilcoxon"):
            for t in tests[name]:
                value = t.get("mean_difference_N", t.get("statistic"))
                rows.append([name, *t["models"], value, t["p"]])
    return csv_text(("test", "model_a", "model_b", "statistic", "p"), rows)
