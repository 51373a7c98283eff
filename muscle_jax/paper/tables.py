"""The Sect. 4.1 comparison: per model, the absolute force errors ``|F_model - F_data|`` (N, and
% of each trial's ``F_o``) over a dataset's isokinetic trials where the recorded CE reached
``l_oce`` during the ramp (:attr:`TrialRun.t_opt`, interpolated) and just before stimulation
ends (:func:`error_table`, :class:`ErrorRow`), per ramp velocity (:func:`velocity_table`), and
the table as Markdown (:func:`error_table_text`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from muscle_jax.paper.runs import LABEL, MODEL_ORDER, TrialRun


class ErrorRow(NamedTuple):
    """The Sect. 4.1 comparison of one model: absolute force errors over the isokinetic trials,
    with the CE at ``l_oce`` during the ramp (``mid_*``) and just before stimulation ends
    (``after_*``), in N and in % of each trial's ``F_o``."""

    model: str
    params: str
    trials: int
    mid_mean_N: float
    mid_max_N: float
    mid_mean_pct: float
    mid_max_pct: float
    after_mean_N: float
    after_max_N: float
    after_mean_pct: float
    after_max_pct: float


def error_table(runs: Sequence[TrialRun], params_names: dict[str, str]) -> list[ErrorRow]:
    """Mean and largest ``|F_model - F_data|`` over the trials, with the CE at ``l_oce`` during the
    ramp and just before stimulation ends, in N and in % of each trial's ``F_o``."""
    rows = []
    for model in MODEL_ORDER:
        mid = np.array([_optimum_error(r, model) for r in runs])
        after = np.array([abs(r.F[model][r.after] - r.force[r.after]) for r in runs])
        F_o = np.array([r.F_o for r in runs])
        rows.append(
            ErrorRow(
                model=model,
                params=params_names[model],
                trials=len(runs),
                mid_mean_N=float(mid.mean()),
                mid_max_N=float(mid.max()),
                mid_mean_pct=float(np.mean(100 * mid / F_o)),
                mid_max_pct=float(np.max(100 * mid / F_o)),
                after_mean_N=float(after.mean()),
                after_max_N=float(after.max()),
                after_mean_pct=float(np.mean(100 * after / F_o)),
                after_max_pct=float(np.max(100 * after / F_o)),
            )
        )
    return rows


def _optimum_error(run: TrialRun, model: str) -> float:
    """``|F_model - F_data|`` (N) when the recorded CE reached ``l_oce`` during the ramp."""
    return abs(run.at_optimum(run.F[model]) - run.at_optimum(run.force))


def _by_velocity(runs: Sequence[TrialRun]) -> dict[float, list[TrialRun]]:
    groups: dict[float, list[TrialRun]] = {}
    for r in sorted(runs, key=lambda r: r.ramp.velocity):
        groups.setdefault(r.ramp.velocity, []).append(r)
    return groups


def velocity_table(runs: Sequence[TrialRun]) -> list[dict[str, float]]:
    """Per ramp velocity, the mean ``|F_model - F_data|`` (N) of each model with the CE at
    ``l_oce`` during the ramp and just before stimulation ends."""
    rows = []
    for velocity, group in _by_velocity(runs).items():
        row = {"velocity_mm_s": velocity, "trials": float(len(group))}
        for model in MODEL_ORDER:
            row[f"{model}_mid_N"] = float(np.mean([_optimum_error(r, model) for r in group]))
            row[f"{model}_after_N"] = float(
                np.mean([abs(r.F[model][r.after] - r.force[r.after]) for r in group])
            )
        rows.append(row)
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _error_rows(table: Sequence[ErrorRow]) -> list[list[str]]:
    return [
        [
            LABEL[r.model],
            f"`{r.params}`",
            str(r.trials),
            f"{r.mid_mean_N:.3f}",
            f"{r.mid_max_N:.3f}",
            f"{r.mid_mean_pct:.2f}",
            f"{r.mid_max_pct:.2f}",
            f"{r.after_mean_N:.3f}",
            f"{r.after_max_N:.3f}",
            f"{r.after_mean_pct:.2f}",
            f"{r.after_max_pct:.2f}",
        ]
        for r in table
    ]


ERROR_HEADER = (
    "model",
    "parameter set",
    "trials",
    "at l_oce mean (N)",
    "at l_oce max (N)",
    "at l_oce mean (% F_o)",
    "at l_oce max (% F_o)",
    "after-period mean (N)",
    "after-period max (N)",
    "after-period mean (% F_o)",
    "after-period max (% F_o)",
)


def error_table_text(table: Sequence[ErrorRow]) -> str:
    """The Sect. 4.1 table as Markdown (the rows ``muscle-jax reproduce`` prints)."""
    return _table(ERROR_HEADER, _error_rows(table))
