"""Measured beside predicted: a dataset trial analysed by its kind
(:func:`muscle_jax.analysis.trials.analyze_trial`) on its recorded force and on a simulated one
(``muscle-jax predict``, ``docs/analysis.md``).

Both analyses take the trial's recorded time, length and stimulation column, so a work loop's
cycles (found on the length) are the same cycles in both, and a twitch's or tetanus's
stimulation time is the same; only the force differs. A cycle's row holds its net work and net
power measured and predicted; a timing point's row its time and force measured and predicted.
The root-mean-square difference of the predicted from the measured work over a trial's selected
cycles is

    RMSE_W = sqrt(mean_k (W_k,predicted - W_k,measured)**2)        (J)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from muscle_jax.analysis.recording import RecordingAnalysis
from muscle_jax.analysis.trials import analyze_trial
from muscle_jax.datasets import Trial
from muscle_jax.errors import AnalysisError

#: The columns of the side-by-side table: a cycle's row fills ``cycle`` to
#: ``net_power_W_predicted``, a timing point's row ``point`` to ``force_N_predicted``.
CSV_COLUMNS = (
    "trial",
    "kind",
    "cycle",
    "work_J_measured",
    "work_J_predicted",
    "net_power_W_measured",
    "net_power_W_predicted",
    "point",
    "time_s_measured",
    "time_s_predicted",
    "force_N_measured",
    "force_N_predicted",
)


@dataclass(frozen=True, eq=False)
class Comparison:
    """A trial's analysis on its measured force and on its predicted force (N, one value per
    sample of the trial)."""

    trial: Trial
    measured: RecordingAnalysis
    predicted: RecordingAnalysis


def is_analysed(analysis: RecordingAnalysis) -> bool:
    """Whether the trial's kind gave an analysis: a work loop's cycles or a twitch's or
    tetanus's timing."""
    return analysis.workloop is not None or analysis.timing is not None


def measured_analyses(
    trials: Iterable[Trial],
    *,
    cycles: Sequence[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
) -> dict[str, RecordingAnalysis]:
    """By trial id, the analysis of each trial of ``trials`` whose kind has one, on its
    recorded force (``cycles`` for work loops only)."""
    out = {}
    for trial in trials:
        analysis = _analyze(trial, trial.force, cycles, definition, convention)
        if is_analysed(analysis):
            out[trial.id] = analysis
    return out


def compare(
    trial: Trial,
    measured: RecordingAnalysis,
    predicted_force_N: np.ndarray,
    *,
    cycles: Sequence[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
) -> Comparison:
    """The trial's ``measured`` analysis beside the same analysis of ``predicted_force_N``.
    Raises :class:`~muscle_jax.errors.AnalysisError` naming the trial where the predicted force
    cannot be analysed."""
    force = np.asarray(predicted_force_N, dtype=float)
    try:
        predicted = _analyze(trial, force, cycles, definition, convention)
    except AnalysisError as error:
        raise AnalysisError(f"the predicted force of {error}") from None
    return Comparison(trial, measured, predicted)


def _analyze(
    trial: Trial,
    force: np.ndarray,
    cycles: Sequence[int] | None,
    definition: str,
    convention: str,
) -> RecordingAnalysis:
    return analyze_trial(
        dataclasses.replace(trial, force=force),
        cycles=cycles if trial.info.get("kind") == "workloop" else None,
        definition=definition,
        convention=convention,
    )


def _side(analysis: RecordingAnalysis) -> dict[str, Any]:
    """One side of a comparison as ``analyze``'s JSON gives a trial: ``cycles`` (index, work,
    net power) and ``timing`` (``None`` but for a twitch or tetanus)."""
    loop, timing = analysis.workloop, analysis.timing
    return {
        "cycles": [
            {"index": c.index, "work_J": c.work_J, "net_power_W": c.net_power_W}
            for c in (loop.cycles if loop is not None else ())
        ],
        "timing": timing.as_dict() if timing is not None else None,
    }


def work_rmse_J(comparison: Comparison) -> float | None:
    """``RMSE_W`` (module docstring) over the trial's selected cycles, ``None`` but for a work
    loop."""
    measured, predicted = comparison.measured.workloop, comparison.predicted.workloop
    if measured is None or predicted is None or not measured.cycles:
        return None
    diff = [p.work_J - m.work_J for m, p in zip(measured.cycles, predicted.cycles, strict=True)]
    return math.sqrt(sum(d * d for d in diff) / len(diff))


def comparison_document(comparison: Comparison) -> dict[str, Any]:
    """A trial's entry of ``analysis.json``: ``id``, ``kind``, ``measured`` and ``predicted``
    (each as ``analyze`` gives a trial) and ``work_rmse_J`` (``None`` but for a work loop)."""
    return {
        "id": comparison.trial.id,
        "kind": comparison.measured.kind,
        "measured": _side(comparison.measured),
        "predicted": _side(comparison.predicted),
        "work_rmse_J": work_rmse_J(comparison),
    }


def comparison_rows(comparison: Comparison) -> list[list[Any]]:
    """The trial's rows of ``analysis.csv`` (:data:`CSV_COLUMNS`): one per selected cycle of a
    work loop, one per timing point of a twitch or tetanus, measured beside predicted."""
    doc = comparison_document(comparison)
    head = [doc["id"], doc["kind"]]
    rows = []
    measured, predicted = doc["measured"], doc["predicted"]
    for m, p in zip(measured["cycles"], predicted["cycles"], strict=True):
        if m["index"] != p["index"]:
            raise AnalysisError(
                f"trial {doc['id']!r}: cycle {m['index']} measured but {p['index']} predicted"
            )
        row = [m["index"], m["work_J"], p["work_J"], m["net_power_W"], p["net_power_W"]]
        rows.append(head + row + [""] * 5)
    timing_m, timing_p = measured["timing"] or {}, predicted["timing"] or {}
    for key in timing_m:
        if key.startswith("time_"):
            point = key.removeprefix("time_").removesuffix("_s")
            force = f"force_{point}_N"
            row = [point, timing_m[key], timing_p[key], timing_m[force], timing_p[force]]
            rows.append(head + [""] * 5 + row)
    return rows
