"""The simulations the report is made of: the paper's ramps run with a model's parameters
(:func:`run_ramps`, :class:`RampRun`) and a dataset's isokinetic trials run from their recorded
protocols (:func:`isokinetic_trials`, :func:`run_trials`, :class:`TrialRun`); and when in a ramp
the CE passes its optimum length, where the paper reads the isokinetic force
(:func:`optimum_crossing`, :func:`ce_length_from_force`).

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from muscle_jax.datasets import Dataset, Trial, model_protocol, subject_muscle
from muscle_jax.elements import Muscle, pee_force, see_length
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


def optimum_crossing(time, l_ce, l_oce: float, start: float, end: float) -> float:
    """The first time (s) in the isokinetic period ``[start, end]`` at which the CE length
    ``l_ce`` (mm, one value per ``time`` sample) reaches ``l_oce`` (mm), linearly interpolated
    between the two samples that bracket it: the point at which the paper reads the isokinetic
    force ("the point where the muscle reached optimum length during the isokinetic period").

    Raises ``ValueError`` where ``l_ce`` does not reach ``l_oce`` in that period.
    """
    time, l_ce = np.asarray(time, float), np.asarray(l_ce, float)
    inside = np.nonzero((time >= start - 1e-12) & (time <= end + 1e-12))[0]
    offset = l_ce[inside] - l_oce
    for k in range(len(inside)):
        if offset[k] == 0.0:
            return float(time[inside[k]])
        if k + 1 < len(inside) and offset[k] * offset[k + 1] < 0.0:
            i = inside[k]
            return float(
                time[i] + (time[i + 1] - time[i]) * offset[k] / (offset[k] - offset[k + 1])
            )
    raise ValueError(
        f"the CE length does not reach l_oce = {l_oce:g} mm between {start:g} and {end:g} s"
    )


def at_time(time, values, t: float) -> float:
    """``values`` (one per ``time`` sample) at time ``t`` (s), linearly interpolated."""
    return float(np.interp(t, np.asarray(time, float), np.asarray(values, float)))


def ce_length_from_force(muscle: Muscle, l_m, force) -> np.ndarray:
    """The CE length (mm) that a recorded MTC force implies: ``l_ce = l_m - l_see(F - F_pee(l_m))``
    with ``l_see`` the inverse of Eq 1 (:func:`muscle_jax.elements.see_length`) and ``F_pee`` Eq 2;
    for a model's own trace it is the model's CE length. Where the SEE carries no force its slack
    length is taken."""
    l_m, force = np.asarray(l_m, float), np.asarray(force, float)
    return l_m - np.asarray(see_length(muscle, force - np.asarray(pee_force(muscle, l_m))))


@dataclass(frozen=True)
class RampRun:
    """One simulated ramp: its summary row, the traces (unbatched, NumPy) of the ramp and of
    the isometric contraction at its final length, and the CE optimum length ``l_oce`` (mm) of
    the parameters it ran with."""

    ramp: Ramp
    row: SweepRow
    trace: Trace
    reference: Trace
    l_oce: float

    def index(self, t: float) -> int:
        """The sample index of time ``t`` (s)."""
        time = np.asarray(self.trace.time)
        return round((t - time[0]) / (time[1] - time[0]))

    @property
    def difference(self) -> np.ndarray:
        """Force minus the isometric reference force (N), per sample."""
        return np.asarray(self.trace.F) - np.asarray(self.reference.F)

    @property
    def optimum_time(self) -> float:
        """When the CE reaches ``l_oce`` during the ramp (s; :func:`optimum_crossing`)."""
        r = self.ramp
        return optimum_crossing(self.trace.time, self.trace.l_ce, self.l_oce, r.start, r.end)

    @property
    def force_at_optimum(self) -> float:
        """MTC force (N) when the CE reaches ``l_oce`` during the ramp, interpolated: the paper's
        isokinetic force."""
        return at_time(self.trace.time, self.trace.F, self.optimum_time)


@dataclass(frozen=True)
class TrialRun:
    """One dataset trial and each model's simulation of it (forces in N, one per sample).

    Attributes:
      F_o: the trial's subject's maximal isometric force (N).
      t_opt: when the recorded muscle's CE reached its ``l_oce`` during the ramp (s): from the
        recorded force through the subject's SEE and PEE (:func:`ce_length_from_force`,
        :func:`optimum_crossing`); every model is read at this same time.
      after: the sample index of the end of stimulation.
      F, F_ref: per model, the simulated force of the trial and of the isometric contraction at its
        final length with the same stimulation.
    """

    trial: Trial
    ramp: Ramp
    F_o: float
    t_opt: float
    after: int
    F: dict[str, np.ndarray]
    F_ref: dict[str, np.ndarray]

    @property
    def force(self) -> np.ndarray:
        """The recorded force (N)."""
        return np.asarray(self.trial.force)

    def at_optimum(self, force) -> float:
        """``force`` (N, one value per sample) at :attr:`t_opt`, linearly interpolated."""
        return at_time(self.trial.protocol.time, force, self.t_opt)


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
    l_oce = float(params.muscle.l_oce)
    return {
        name: RampRun(
            ramps[name], result.rows[i], _unbatch(traces, i), _unbatch(references, i), l_oce
        )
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
