"""The simulations the report is made of: the paper's ramps run with a model's parameters
(:func:`run_ramps`, :class:`RampRun`) and a dataset's isokinetic trials run from their recorded
protocols (:func:`isokinetic_trials`, :func:`run_trials`, :class:`TrialRun`).

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from muscle_jax.datasets import Dataset, Trial, model_protocol, subject_muscle
from muscle_jax.errors import DatasetError
from muscle_jax.models import Params
from muscle_jax.protocols import Ramp, isometric_reference, stack
from muscle_jax.simulate import DEFAULT_DT, Trace
from muscle_jax.status import solver_status
from muscle_jax.sweep import SweepRow, isokinetic_sweep, sweep

#: The models in the order the report shows them, and their labels.
MODEL_ORDER = ("h", "mh", "ed")
LABEL = {"h": "H", "mh": "MH", "ed": "ED"}
#: The role of the dataset trials the models are scored on.
ISOKINETIC_ROLE = "isokinetic"


@dataclass(frozen=True)
class RampRun:
    """One simulated ramp: its summary row and the traces (unbatched, NumPy) of the ramp and of
    the isometric contraction at its final length."""

    ramp: Ramp
    row: SweepRow
    trace: Trace
    reference: Trace

    def index(self, t: float) -> int:
        """The sample index of time ``t`` (s)."""
        time = np.asarray(self.trace.time)
        return round((t - time[0]) / (time[1] - time[0]))

    @property
    def difference(self) -> np.ndarray:
        """Force minus the isometric reference force (N), per sample."""
        return np.asarray(self.trace.F) - np.asarray(self.reference.F)


@dataclass(frozen=True)
class TrialRun:
    """One dataset trial and each model's simulation of it (forces in N, one per sample).

    Attributes:
      F_o: the trial's subject's maximal isometric force (N).
      mid, after: sample indices of mid-ramp and of the end of stimulation.
      F, F_ref: per model, the simulated force of the trial and of the isometric contraction at its
        final length with the same stimulation.
    """

    trial: Trial
    ramp: Ramp
    F_o: float
    mid: int
    after: int
    F: dict[str, np.ndarray]
    F_ref: dict[str, np.ndarray]

    @property
    def force(self) -> np.ndarray:
        """The recorded force (N)."""
        return np.asarray(self.trial.force)


def _unbatch(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda a: np.asarray(a[i]), tree)


def run_ramps(
    model: str, params: Params, ramps: dict[str, Ramp], *, dt: float = DEFAULT_DT
) -> dict[str, RampRun]:
    """Simulate ``ramps`` (by name) and their isometric references in one compiled call
    (:func:`muscle_jax.isokinetic_sweep`, padded to the longest); SolverError where unsolved."""
    names = list(ramps)
    result = isokinetic_sweep(model, params, [ramps[n] for n in names], dt=dt)
    result.status.check()
    traces, references = jax.device_get((result.traces, result.references))
    return {
        name: RampRun(ramps[name], result.rows[i], _unbatch(traces, i), _unbatch(references, i))
        for i, name in enumerate(names)
    }


def trial_ramp(trial: Trial) -> Ramp:
    """The :class:`Ramp` a trial's manifest describes (keys ``velocity_mm_s``, ``duration_s``,
    ``start_s``, ``after_s``, ``stim_on_s``); raises :class:`DatasetError` naming the trial and the
    key that is missing or not a number."""
    info = trial.info
    values = {}
    for key in ("velocity_mm_s", "duration_s", "start_s", "after_s", "stim_on_s"):
        value = info.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DatasetError(
                f"trial {trial.id!r}: an {ISOKINETIC_ROLE} trial's protocol needs the number "
                f"{key!r}, got {value!r}"
            )
        values[key] = float(value)
    time = np.asarray(trial.protocol.time)
    stim_off = values["start_s"] + values["duration_s"] + values["after_s"]
    relaxation = float(time[-1]) - stim_off
    if relaxation < 0:
        raise DatasetError(
            f"trial {trial.id!r}: the recording ends at {time[-1]:g} s, before stimulation ends "
            f"({stim_off:g} s)"
        )
    try:
        return Ramp(
            values["velocity_mm_s"],
            values["duration_s"],
            values["start_s"],
            values["after_s"],
            values["stim_on_s"],
            relaxation,
        )
    except ValueError as exc:
        raise DatasetError(f"trial {trial.id!r}: {exc}") from None


def isokinetic_trials(dataset: Dataset) -> list[tuple[Trial, Ramp]]:
    """The dataset's trials with role ``isokinetic`` and the ramps they describe."""
    trials = [t for t in dataset.trials if t.info.get("role") == ISOKINETIC_ROLE]
    if not trials:
        where = dataset.root if dataset.root is not None else "the dataset"
        raise DatasetError(
            f"{where}: no trial has the role {ISOKINETIC_ROLE!r}; the report compares the models "
            "with isokinetic ramps"
        )
    return [(t, trial_ramp(t)) for t in trials]


def run_trials(
    model: str,
    params: Params,
    dataset: Dataset,
    trials: Sequence[tuple[Trial, Ramp]],
    *,
    dt: float = DEFAULT_DT,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per trial id, the simulated force (N) of the trial's recorded protocol and of the isometric
    contraction at its final length, with the subject's element constants in ``params``.

    Trials of one recording length run in one ``vmap``-ped call over protocols and parameters;
    :class:`~muscle_jax.errors.SolverError` where a simulation is not solved."""
    groups: dict[tuple[int, float], list[tuple[Trial, Ramp]]] = {}
    for trial, ramp in trials:
        key = (len(trial.protocol.time), trial.protocol.sample_dt)
        groups.setdefault(key, []).append((trial, ramp))
    out = {}
    for group in groups.values():
        protocols = [model_protocol(t) for t, _ in group]
        protocols += [isometric_reference(r, model_protocol(t)) for t, r in group]
        own = [params._replace(muscle=subject_muscle(dataset, t, params.muscle)) for t, _ in group]
        stacked = jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *(own + own))
        traces = sweep(model, stacked, stack(protocols), over="both", dt=dt)
        solver_status(traces, [f"{model} trial {t.id}" for t, _ in group] * 2).check()
        force = np.asarray(traces.F)
        for i, (trial, _) in enumerate(group):
            out[trial.id] = (force[i], force[len(group) + i])
    return out
