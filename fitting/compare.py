"""Models compared on held-out trials (``muscle-jax compare``, docs/compare.md): every model
calibrated by one pipeline (:func:`fitting.pipeline.calibrate`) on training trials, then scored
on trials it was not fitted to.

Scores, per held-out trial and model (forces in N, time in s):

- RMSE over the whole trial and over its stimulated samples (the model protocol's gate > 0),
  ``RMSE = sqrt(mean_k (F_pred,k - F_meas,k)**2)``;
- the history measure: residual force enhancement (a stretch) or depression (a shortening),
  ``RFE = mean(F over the last window_s of stimulation) - the same mean of the isometric trial
  at the trial's final length`` (N; negative for a depression), measured and predicted; a work
  loop's mean net work per cycle (J, :mod:`muscle_jax.analysis`) measured and predicted;

and per model, pooled over the held-out trials: RMSE, the mean absolute error of the history
measure, and the information criteria from the residual sum of squares ``RSS`` over all
``n`` held-out samples with ``k`` free constants (over all stages)::

    AIC = n ln(RSS / n) + 2 k,        BIC = n ln(RSS / n) + k ln n

Paired tests between models across the held-out trials (:func:`paired_tests`) use SciPy where it
is installed (``pip install muscle-jax[stats]``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from jax.sharding import Mesh

from fitting.kinds import LENGTH_TOLERANCE_MM, stimulated, trial_kind
from fitting.loss import make_batches, predict
from fitting.pipeline import (
    CalibrationResult,
    Pipeline,
    PipelineError,
    PipelineStage,
    StageResult,
    base_model,
    calibrate,
    plan,
)
from fitting.start import Start, starting_constants
from muscle_jax.analysis.trials import analyze_trial
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Params
from muscle_jax.schemes import DEFAULT_SCHEME
from muscle_jax.sharding import gather
from muscle_jax.status import SolverStatus, first_failure, solver_status

#: The models compared, in the order every table lists them: H, MH, MH with the permanent
#: component (:data:`fitting.pipeline.VARIANTS`) and ED.
COMPARED = ("h", "mh", "mh_permanent", "ed")
#: Default window of the history measure: the last second of stimulation (s), as the residual
#: force enhancement of the cat soleus recordings is measured (docs/validation.md).
DEFAULT_WINDOW_S = 1.0
#: Fields :func:`field_value` computes from a trial's manifest protocol besides its own keys.
SPLIT_FIELDS = ("speed", "amplitude", "protocol", "subject", "role")
#: The fields :func:`default_split` tries, in order: a contraction history model is judged by
#: whether constants fitted at some speeds and amplitudes predict others (the paper's ramps
#: differ in both), then by whether they carry over to another animal.
DEFAULT_SPLIT_FIELDS = ("speed", "amplitude", "subject", "protocol")
#: The trial kinds that show contraction history (a training set needs one).
HISTORY_KINDS = ("stretch", "shortening", "workloop", "other")
#: Fewest paired held-out trials for the Wilcoxon signed-rank test: its smallest two-sided p is
#: 2 / 2**n, below 0.05 only from n = 6.
MIN_WILCOXON = 6
#: Fewest held-out trials per model for Tukey's HSD (each group needs a variance).
MIN_TUKEY = 2
#: Time step (s) of :func:`default_pipeline`.
DEFAULT_DT_S = 1e-3
#: The free constants of :func:`default_pipeline`'s stages.
ELEMENTS = ("F_o", "l_osee", "tau_rise", "tau_decay")
PASSIVE = ("pee_p", "pee_r")
ECCENTRIC = {
    "h": ("fv_c_ec",),
    "mh": ("h_ec", "f_ec", "T_ec"),
    "mh_permanent": ("h_ec", "T_ec", "p_ec"),
}
CONCENTRIC = {"mh": ("h_co", "f_co", "T_co"), "mh_permanent": ("h_co", "T_co", "p_co")}
ED_FREE = ("A", "B", "C", "D")


class CompareError(MuscleJaxError):
    """A comparison that cannot be made as asked; the message says why."""


# --- trials ------------------------------------------------------------------------------------


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def field_value(trial: Trial, field: str) -> Any:
    """The value of split field ``field`` for ``trial`` (``None`` where it has none):
    ``subject``, ``role``, ``protocol`` (the manifest protocol's ``kind``), ``speed`` (mm/s: its
    ``speed_mm_s``, or the magnitude of its ``velocity_mm_s``), ``amplitude`` (mm: its
    ``amplitude_mm``, or ``|to_mm - from_mm|``), or any other key of its manifest protocol."""
    info = trial.info
    if field == "subject":
        return trial.subject
    if field == "role":
        return info.get("role")
    if field == "protocol":
        return info.get("kind")
    if field == "speed":
        speed = _number(info.get("speed_mm_s"))
        velocity = _number(info.get("velocity_mm_s"))
        return speed if speed is not None else None if velocity is None else abs(velocity)
    if field == "amplitude":
        amplitude = _number(info.get("amplitude_mm"))
        ends = _number(info.get("from_mm")), _number(info.get("to_mm"))
        if amplitude is None and None not in ends:
            return abs(ends[1] - ends[0])  # type: ignore[operator]
        return None if amplitude is None else abs(amplitude)
    value = info.get(field)
    return value if isinstance(value, str | int | float) and not isinstance(value, bool) else None


def _same(value: Any, text: str) -> bool:
    """Whether a field's value is the one given on the command line as ``text``."""
    number = _number(value)
    if number is not None:
        try:
            return number == float(text)
        except ValueError:
            return False
    return str(value) == text


@dataclass(frozen=True)
class Fold:
    """One calibration and its held-out trials: ``name`` (the held-out group), ``train`` and
    ``test`` (datasets; every scored trial is in ``test``, none of them in ``train``)."""

    name: str
    train: Dataset
    test: Dataset


def split(dataset: Dataset, spec: str) -> list[Fold]:
    """The folds of ``--split FIELD`` (leave one group out: one fold per value of ``FIELD``) or
    ``--split FIELD=VALUE`` (one fold holding out the trials whose ``FIELD`` is ``VALUE``).
    Trials without the field (the isometric trials of a split by speed, say) are in every
    training set and are never scored. Raises :class:`CompareError` for a field no trial has,
    one with fewer than two values, or a value no trial has."""
    field, _, value = spec.partition("=")
    field = field.strip()
    if not field:
        raise CompareError(f"--split {spec!r}: name a field, e.g. speed or speed=9")
    values = {t.id: field_value(t, field) for t in dataset.trials}
    groups = sorted({v for v in values.values() if v is not None}, key=str)
    if not groups:
        raise CompareError(
            f"--split {field}: no trial has that field; use one of {list(SPLIT_FIELDS)} or a key "
            "of the trials' manifest protocol"
        )
    if len(groups) < 2:
        raise CompareError(
            f"--split {field}: every trial that has it has the value {groups[0]!r}; nothing "
            "to hold out"
        )
    if "=" in spec:
        chosen = [g for g in groups if _same(g, value.strip())]
        if not chosen:
            raise CompareError(
                f"--split {spec}: no trial has {field} = {value.strip()}; its values are "
                f"{[str(g) for g in groups]}"
            )
        groups = chosen[:1]
    folds = []
    for group in groups:
        test = tuple(t for t in dataset.trials if values[t.id] == group)
        train = tuple(t for t in dataset.trials if values[t.id] != group)
        folds.append(
            Fold(
                f"{field}={group:g}" if isinstance(group, float) else f"{field}={group}",
                dataclasses.replace(dataset, trials=train),
                dataclasses.replace(dataset, trials=test),
            )
        )
    return folds


def default_split(dataset: Dataset) -> str:
    """The split of ``compare --data DIR`` without ``--split``: leave one group out by the first
    field of :data:`DEFAULT_SPLIT_FIELDS` with at least two values whose every fold keeps a
    trial that shows history (:data:`HISTORY_KINDS`) among its training trials and holds one
    out. Raises :class:`CompareError` where no field does."""
    for field in DEFAULT_SPLIT_FIELDS:
        values = {field_value(t, field) for t in dataset.trials} - {None}
        if len(values) < 2:
            continue
        folds = split(dataset, field)
        if all(
            any(trial_kind(t) in HISTORY_KINDS for t in fold.train.trials)
            and any(trial_kind(t) in HISTORY_KINDS for t in fold.test.trials)
            for fold in folds
        ):
            return field
    shown = sum(trial_kind(t) in HISTORY_KINDS for t in dataset.trials)
    raise CompareError(
        f"no field of {list(DEFAULT_SPLIT_FIELDS)} splits the trials so that every fold trains "
        f"on a stretch, shortening or work loop and holds one out ({shown} of the "
        f"{len(dataset.trials)} trial(s) is one); give --split FIELD[=VALUE], or --train DIR "
        "--test DIR"
    )


# --- the default pipeline ----------------------------------------------------------------------


def _ids(trials: Sequence[Trial]) -> tuple[str, ...]:
    return tuple(t.id for t in trials)


def default_pipeline(
    dataset: Dataset, *, params: str | None = None, steps: int = 100, history_steps: int = 300
) -> Pipeline:
    """A pipeline for any dataset, built from its trials' kinds (:func:`trial_kind`):

    1. ``elements`` (H) on the isometric and passive trials: ``F_o``, ``l_osee``, ``tau_rise``,
       ``tau_decay`` (with isometric trials), ``pee_p``, ``pee_r`` (with a passive trial), less
       any constant a subject of those trials sets in the manifest;
    2. ``history`` (each model) on the isometric trials and every stretch, shortening, work loop
       and other stimulated trial: MH's eccentric constants (``h_ec``, ``f_ec``, ``T_ec``;
       ``mh_permanent``: ``h_ec``, ``T_ec``, ``p_ec``) where there are stretches or work loops,
       its concentric ones likewise for shortenings, ED's amplitudes ``A``-``D``, and for H the
       asymptote ``fv_c_ec`` of its eccentric force-velocity branch where there are stretches or
       work loops (H is skipped there otherwise: it has no history constants; its slope
       ``fv_b_ec`` stays fixed, since freeing it lets the branch become a step that the
       simulation of a stretch does not solve, docs/compare.md).

    The element stage runs at most ``steps`` L-BFGS steps, the history stage ``history_steps``
    (ED's four amplitudes took more than 100 on two of the three folds of the cat soleus 3 mm/s
    file split by amplitude; a fit that converges sooner stops there). The fit starts from
    ``params`` (a built-in name or a file) where given, else from the
    constants :func:`fitting.start.starting_constants` finds for the dataset (the set its muscle
    names, or the rat medial gastrocnemius scaled to the recordings). The time step is
    :data:`DEFAULT_DT_S`, or the shortest sample interval where that is shorter. Raises
    :class:`~fitting.pipeline.PipelineError` where no trial shows history."""
    kinds = {t.id: trial_kind(t) for t in dataset.trials}

    def of(*wanted: str) -> list[Trial]:
        return [t for t in dataset.trials if kinds[t.id] in wanted]

    overridden = {
        name
        for t in of("isometric", "passive")
        if t.subject is not None
        for name in dataset.subjects.get(t.subject, {})
    }
    free = [*(ELEMENTS if of("isometric") else ()), *(PASSIVE if of("passive") else ())]
    free = [name for name in free if name not in overridden]
    stages = []
    if free:
        stages.append(
            PipelineStage(
                "elements", _ids(of("isometric", "passive")), tuple(free), model="h", steps=steps
            )
        )
    eccentric = bool(of("stretch", "workloop"))
    concentric = bool(of("shortening", "workloop"))
    if not (eccentric or concentric or of("other")):
        raise PipelineError(
            "default pipeline: no training trial is a stretch, a shortening or a work loop, so "
            "none shows the history constants; give --pipeline"
        )
    history: dict[str, tuple[str, ...]] = {"ed": ED_FREE}
    for model in ("mh", "mh_permanent"):
        history[model] = (
            *(ECCENTRIC[model] if eccentric or not concentric else ()),
            *(CONCENTRIC[model] if concentric else ()),
        )
    if eccentric:
        history["h"] = ECCENTRIC["h"]
    active = of("isometric", "stretch", "shortening", "workloop", "other")
    stages.append(PipelineStage("history", _ids(active), history, steps=history_steps))
    # the sample interval of each trial (s); 1 ms unless a trial is sampled faster (a time
    # column's rounding leaves 1 ms as 0.000999..., which is not shorter)
    intervals = [float(np.median(np.diff(t.protocol.time))) for t in dataset.trials]
    shortest = min(intervals, default=DEFAULT_DT_S)
    dt = DEFAULT_DT_S if shortest > DEFAULT_DT_S * (1 - 1e-6) else shortest
    start = Start(params, summary=f"the parameter set {params!r}") if params else None
    start = start or starting_constants(dataset)
    return Pipeline(
        model="mh",
        params=start.params,
        stages=tuple(stages),
        dt_s=dt,
        description="the default pipeline of muscle-jax compare, built from the training "
        "trials' kinds (docs/compare.md)",
        source="the default pipeline",
        start=start.values,
        start_sources=start.sources,
        start_summary=start.summary,
    )


# --- simulating and scoring --------------------------------------------------------------------


@dataclass(frozen=True)
class Traces:
    """Each trial's time (s), measured and predicted force (N) and stimulated samples, by id,
    and the solver status of its simulation."""

    time: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    predicted: dict[str, np.ndarray]
    stimulated: dict[str, np.ndarray]
    status: SolverStatus


def predict_trials(
    model: str,
    params: Params,
    data: Dataset,
    dt: float,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> Traces:
    """Every trial of ``data`` simulated with ``model`` and ``params`` at time step ``dt`` (s)
    by the integration scheme ``scheme`` (:func:`muscle_jax.simulate`), with the solver status
    of all of them (:func:`muscle_jax.status.first_failure`)."""
    time, measured, predicted, stimulated = {}, {}, {}, {}
    statuses = []
    for b in make_batches(data, params):
        force, record = predict(
            model, params, b, {}, dt=dt, mesh=mesh, with_status=True, scheme=scheme
        )
        statuses.append(solver_status(record, [f"trial {i}" for i in b.ids]))
        force = gather(force)
        for i, trial_id in enumerate(b.ids):
            n = int(b.mask[i].sum())
            time[trial_id] = np.asarray(b.protocols.time[i][:n])
            measured[trial_id] = np.asarray(b.force[i][:n])
            predicted[trial_id] = np.asarray(force[i][:n])
            stimulated[trial_id] = np.asarray(b.protocols.stimulation[i][:n]) > 0
    return Traces(time, measured, predicted, stimulated, first_failure(statuses))


def rmse(predicted: np.ndarray, measured: np.ndarray) -> float | None:
    """``sqrt(mean((predicted - measured)**2))`` (N); ``None`` for no samples."""
    if predicted.size == 0:
        return None
    return float(np.sqrt(np.mean((predicted - measured) ** 2)))


def window(time: np.ndarray, stimulated: np.ndarray, window_s: float) -> np.ndarray:
    """The samples of the last ``window_s`` seconds of stimulation (``t > t_off - window_s``,
    ``t_off`` the last stimulated sample's time)."""
    t_off = time[stimulated][-1]
    return stimulated & (time > t_off - window_s)


def reference_trial(trial: Trial, pool: Sequence[Trial]) -> Trial | None:
    """The isometric trial of ``pool`` (same subject) whose length while stimulated is nearest
    ``trial``'s length at the end of its stimulation, within :data:`LENGTH_TOLERANCE_MM`; ``None``
    where there is none (or ``trial`` is not a stretch or a shortening)."""
    if trial_kind(trial) not in ("stretch", "shortening"):
        return None
    end = float(np.asarray(trial.protocol.l_m)[stimulated(trial)][-1])
    best, distance = None, LENGTH_TOLERANCE_MM
    for other in pool:
        if other.subject != trial.subject or trial_kind(other) != "isometric":
            continue
        d = abs(float(np.mean(np.asarray(other.protocol.l_m)[stimulated(other)])) - end)
        if d <= distance:
            best, distance = other, d
    return best


def history_level(force: np.ndarray, time: np.ndarray, stimulated: np.ndarray, window_s: float):
    """Mean force (N) over the last ``window_s`` of stimulation."""
    return float(np.mean(force[window(time, stimulated, window_s)]))


def mean_net_work_J(trial: Trial, force: np.ndarray) -> float | None:
    """A work loop's mean net work per cycle (J) with force ``force`` (:mod:`muscle_jax.analysis`,
    every cycle, L0 to L0); ``None`` for any other trial."""
    if trial.info.get("kind") != "workloop":
        return None
    analysis = analyze_trial(dataclasses.replace(trial, force=force))
    if analysis.workloop is None or not analysis.workloop.cycles:
        return None
    return float(np.mean([c.work_J for c in analysis.workloop.cycles]))


@dataclass(frozen=True)
class TrialScore:
    """One held-out trial under one model: RMSE (N) over the whole trial and while stimulated
    (``None`` for a passive trial), the residual sum of squares (N²) and sample counts, and the
    history measure (N; ``None`` where absent, with ``reference`` the isometric trial used) or
    a work loop's mean net work per cycle (J)."""

    id: str
    model: str
    fold: str
    kind: str
    rmse_N: float
    rmse_stimulated_N: float | None
    rss_N2: float
    n_samples: int
    reference: str | None
    history_measured_N: float | None
    history_predicted_N: float | None
    work_measured_J: float | None
    work_predicted_J: float | None


@dataclass(frozen=True)
class ModelScore:
    """A model pooled over the held-out trials (see the module's docstring): RMSE (N) over all
    their samples and over their stimulated ones, AIC and BIC from ``rss_N2`` over
    ``n_samples`` with ``n_free`` constants, the mean absolute error of the history measure (N)
    and of a work loop's net work (J) over the trials that have one (``None`` where none has)."""

    model: str
    rmse_N: float
    rmse_stimulated_N: float | None
    aic: float
    bic: float
    n_free: int
    n_samples: int
    rss_N2: float
    history_error_N: float | None
    history_trials: int
    work_error_J: float | None


def information_criteria(rss: float, n: int, k: int) -> tuple[float, float]:
    """``(AIC, BIC)`` = ``(n ln(RSS/n) + 2k, n ln(RSS/n) + k ln n)`` for a Gaussian residual of
    variance ``RSS / n`` (N²) over ``n`` samples with ``k`` free constants."""
    fit = n * math.log(rss / n)
    return fit + 2 * k, fit + k * math.log(n)


def score_trials(
    model: str,
    fold: str,
    test: Dataset,
    traces: Traces,
    references: dict[str, Trial | None],
    reference_traces: Traces,
    window_s: float,
) -> list[TrialScore]:
    """The scores of every trial of ``test`` (simulated in ``traces``), its history measure
    against its isometric reference trial (simulated in ``reference_traces``)."""
    scores = []
    for trial in test.trials:
        i = trial.id
        f_m, f_p, on = traces.measured[i], traces.predicted[i], traces.stimulated[i]
        ref = references.get(i)
        measured = predicted = None
        if ref is not None:
            r, t = reference_traces, traces.time[i]
            base_m = history_level(
                r.measured[ref.id], r.time[ref.id], r.stimulated[ref.id], window_s
            )
            base_p = history_level(
                r.predicted[ref.id], r.time[ref.id], r.stimulated[ref.id], window_s
            )
            measured = history_level(f_m, t, on, window_s) - base_m
            predicted = history_level(f_p, t, on, window_s) - base_p
        scores.append(
            TrialScore(
                id=i,
                model=model,
                fold=fold,
                kind=trial_kind(trial),
                rmse_N=rmse(f_p, f_m),  # type: ignore[arg-type]
                rmse_stimulated_N=rmse(f_p[on], f_m[on]),
                rss_N2=float(np.sum((f_p - f_m) ** 2)),
                n_samples=int(f_m.size),
                reference=None if ref is None else ref.id,
                history_measured_N=measured,
                history_predicted_N=predicted,
                work_measured_J=mean_net_work_J(trial, f_m),
                work_predicted_J=mean_net_work_J(trial, f_p),
            )
        )
    return scores


def model_score(model: str, scores: Sequence[TrialScore], traces: Sequence[Traces], k: int):
    """:class:`ModelScore` of ``model`` from its held-out trials' scores and traces."""
    mine = [s for s in scores if s.model == model]
    ids = {s.id for s in mine}
    err = np.concatenate(
        [tr.predicted[i] - tr.measured[i] for tr in traces for i in tr.predicted if i in ids]
    )
    err_on = np.concatenate(
        [
            (tr.predicted[i] - tr.measured[i])[tr.stimulated[i]]
            for tr in traces
            for i in tr.predicted
            if i in ids
        ]
    )
    rss = float(np.sum(err**2))
    aic, bic = information_criteria(rss, int(err.size), k)
    history = [
        abs(s.history_predicted_N - s.history_measured_N)
        for s in mine
        if s.history_measured_N is not None and s.history_predicted_N is not None
    ]
    work = [
        abs(s.work_predicted_J - s.work_measured_J)
        for s in mine
        if s.work_measured_J is not None and s.work_predicted_J is not None
    ]
    return ModelScore(
        model=model,
        rmse_N=float(np.sqrt(np.mean(err**2))),
        rmse_stimulated_N=None if err_on.size == 0 else float(np.sqrt(np.mean(err_on**2))),
        aic=aic,
        bic=bic,
        n_free=k,
        n_samples=int(err.size),
        rss_N2=rss,
        history_error_N=float(np.mean(history)) if history else None,
        history_trials=len(history),
        work_error_J=float(np.mean(work)) if work else None,
    )


def n_free(result: CalibrationResult) -> int:
    """The constants a calibration fitted, over all stages that ran (each counted once)."""
    return len({name for stage in result.stages for name in stage.free})


# --- paired tests ------------------------------------------------------------------------------


def paired_tests(rmse_by_model: Mapping[str, Sequence[float]]) -> dict:
    """Tests between models on their per-trial RMSE (N) over the same held-out trials (in the
    same order for every model): :func:`scipy.stats.tukey_hsd` across all models and
    :func:`scipy.stats.wilcoxon` (paired, two-sided) for each pair. Returns ``{"available":
    False, "why": ...}`` without SciPy or with too few trials (:data:`MIN_TUKEY`,
    :data:`MIN_WILCOXON`), else ``{"available": True, "n_trials", "tukey_hsd": [...],
    "wilcoxon": [...]}``, each entry a pair of models with its statistic and p-value."""
    models = list(rmse_by_model)
    n = min((len(v) for v in rmse_by_model.values()), default=0)
    try:
        from scipy import stats
    except ImportError:
        return {
            "available": False,
            "why": "the paired tests need SciPy: pip install muscle-jax[stats]",
        }
    if len(models) < 2:
        return {"available": False, "why": "one model only: nothing to compare"}
    out: dict[str, Any] = {"available": True, "n_trials": n, "tukey_hsd": [], "wilcoxon": []}
    notes = []
    if n >= MIN_TUKEY:
        tukey = stats.tukey_hsd(*(np.asarray(rmse_by_model[m]) for m in models))
        for (a, i), (b, j) in itertools.combinations(enumerate(models), 2):
            out["tukey_hsd"].append(
                {
                    "models": [i, j],
                    "mean_difference_N": float(tukey.statistic[a, b]),
                    "p": float(tukey.pvalue[a, b]),
                }
            )
    else:
        notes.append(f"Tukey's HSD needs at least {MIN_TUKEY} held-out trials, there are {n}")
    if n >= MIN_WILCOXON:
        for i, j in itertools.combinations(models, 2):
            x, y = np.asarray(rmse_by_model[i]), np.asarray(rmse_by_model[j])
            if np.all(x == y):
                out["wilcoxon"].append({"models": [i, j], "statistic": None, "p": 1.0})
                continue
            test = stats.wilcoxon(x, y)
            out["wilcoxon"].append(
                {"models": [i, j], "statistic": float(test.statistic), "p": float(test.pvalue)}
            )
    else:
        notes.append(
            f"the Wilcoxon signed-rank test needs at least {MIN_WILCOXON} paired held-out "
            f"trials (its smallest two-sided p is 2/2^n), there are {n}"
        )
    out["notes"] = notes
    return out


# --- the comparison ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """What :func:`compare_models` returns: per model its pooled score, the scores of every
    held-out trial, each fold's calibration and traces by ``(fold, model)``, the paired tests
    and the solver status of every calibration stage and prediction (``(what, status)``)."""

    models: dict[str, ModelScore]
    trials: list[TrialScore]
    calibrations: dict[tuple[str, str], CalibrationResult]
    traces: dict[tuple[str, str], Traces]
    tests: dict
    statuses: list[tuple[str, SolverStatus]]
    folds: list[Fold]
    window_s: float

    def unsolved(self) -> tuple[str, SolverStatus] | None:
        """The first calibration stage or prediction whose simulation did not solve."""
        return next(((w, s) for w, s in self.statuses if not s.converged), None)


def _prefixed(say: Callable[[str], Any], prefix: str) -> Callable[[str], Any]:
    return lambda line: say(prefix + line)


def stages_run(pipeline: Pipeline, dataset: Dataset, models: Sequence[str]) -> int:
    """How many stages the calibrations of ``models`` on ``dataset`` run (skipped ones too)."""
    return sum(len(plan(pipeline, dataset, m)) for m in models)


def compare_models(
    pipeline: Pipeline | Mapping[str, Pipeline],
    folds: Sequence[Fold],
    models: Sequence[str] = COMPARED,
    *,
    window_s: float = DEFAULT_WINDOW_S,
    progress: Callable[[str], Any] | None = None,
    stage_done: Callable[[str, StageResult], Any] | None = None,
    fit_progress: bool = False,
    mesh: Mesh | None = None,
) -> Comparison:
    """Calibrate each of ``models`` by ``pipeline`` (one for all folds, or one per fold name) on
    each fold's training trials
    (:func:`fitting.pipeline.calibrate`; a stage fitted alike for several models runs once) and
    score the fold's held-out trials (see the module's docstring).

    Each held-out stretch or shortening's history measure is taken against the isometric trial
    at its final length (:func:`reference_trial`), looked for among the fold's held-out trials
    first, then its training trials. ``progress`` gets one line per stage, prefixed by the model
    (and the fold where there are several); ``stage_done`` gets that prefix (without the colon)
    and each :class:`StageResult` as the stage ends.
    """
    if window_s <= 0 or not math.isfinite(window_s):
        raise CompareError(f"the history window must be a time > 0 s, got {window_s}")
    pipelines = (
        dict(pipeline) if isinstance(pipeline, Mapping) else {f.name: pipeline for f in folds}
    )
    for fold in folds:
        for model in models:
            plan(pipelines[fold.name], fold.train, model)  # every one checked before a fit
    say = progress or (lambda _line: None)
    reuse: dict = {}
    calibrations, all_traces, statuses = {}, {}, []
    scores: list[TrialScore] = []
    free: dict[str, int] = {}
    for fold in folds:
        references = {
            t.id: reference_trial(t, fold.test.trials) or reference_trial(t, fold.train.trials)
            for t in fold.test.trials
        }
        outside = {
            r.id: r for r in references.values() if r is not None and r not in fold.test.trials
        }
        prefix = f"{fold.name}: " if len(folds) > 1 else ""
        pipeline = pipelines[fold.name]
        for model in models:
            result = calibrate(
                pipeline,
                fold.train,
                model=model,
                progress=_prefixed(say, f"{prefix}{model}: "),
                fit_progress=fit_progress,
                mesh=mesh,
                reuse=reuse,
                stage_done=None if stage_done is None else partial(stage_done, prefix + model),
            )
            calibrations[(fold.name, model)] = result
            for stage in result.stages:
                if stage.result is not None:
                    statuses.append((f"{prefix}{model}: stage {stage.name!r}", stage.result.solver))
            simulated = base_model(model)
            traces = predict_trials(
                simulated, result.params, fold.test, pipeline.dt_s, mesh, pipeline.scheme
            )
            statuses.append((f"{prefix}{model}: prediction of the held-out trials", traces.status))
            ref_traces = traces
            if outside:
                extra = dataclasses.replace(fold.train, trials=tuple(outside.values()))
                more = predict_trials(
                    simulated, result.params, extra, pipeline.dt_s, mesh, pipeline.scheme
                )
                statuses.append(
                    (f"{prefix}{model}: prediction of the reference trials", more.status)
                )
                ref_traces = Traces(
                    {**traces.time, **more.time},
                    {**traces.measured, **more.measured},
                    {**traces.predicted, **more.predicted},
                    {**traces.stimulated, **more.stimulated},
                    traces.status,
                )
            all_traces[(fold.name, model)] = traces
            scores += score_trials(
                model, fold.name, fold.test, traces, references, ref_traces, window_s
            )
            free.setdefault(model, n_free(result))
    per_model = {
        m: model_score(m, scores, [all_traces[(f.name, m)] for f in folds], free[m]) for m in models
    }
    by_model = {m: [s.rmse_N for s in scores if s.model == m] for m in models}
    return Comparison(
        models=per_model,
        trials=scores,
        calibrations=calibrations,
        traces=all_traces,
        tests=paired_tests(by_model),
        statuses=statuses,
        folds=list(folds),
        window_s=window_s,
    )
