"""A staged calibration: a pipeline file of stages, each a fit of a few constants to the trials
that show them, run in order, each stage starting from the constants the stages before it found.

The file (JSON, docs/calibrate.md) names the target model, the starting parameter set, the time
step and the stages. A stage fits with the H model (``"model": "h"``, for the element and
activation constants, which H shares with MH and ED) or with the target model (the default, for
the history constants). Constants a stage's model does not have are kept aside and restored: an H
stage changes the element constants and leaves the target model's history constants as they were.

The rule: a constant that an earlier stage fitted is fixed for the rest of the pipeline; a later
stage may free it again only where it names it in its ``"refit"`` list. A stage's ``"free"`` is a
list, or an object of lists by model (``{"mh": [...], "ed": [...]}``) so that one file serves every
model; a stage whose object has no entry for H is skipped when the target is H (H has no history),
and that is said in the result.

Besides the three models, a target may be a variant of one (:data:`VARIANTS`): ``"mh_permanent"``
is MH fitted with the constants of the stage's ``"mh_permanent"`` entry (the permanent component
``p_ec`` among them, docs/calibrate.md), so that a file can calibrate MH with and without it.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fitting.loss import make_batches
from fitting.optimize import OPTIMIZERS, FitResult, fit
from muscle_jax.datasets import Dataset, select_trials
from muscle_jax.elements import Muscle
from muscle_jax.errors import MuscleJaxError
from muscle_jax.files import display_path, read_input_bytes
from muscle_jax.models import MODELS, Params
from muscle_jax.params import (
    builtin_names,
    load_params,
    params_from_values,
    params_to_values,
    with_values,
)
from muscle_jax.schemes import DEFAULT_SCHEME, SCHEMES
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.status import SolverStatus

#: Largest pipeline file read (bytes).
MAX_PIPELINE_BYTES = 100_000
#: The keys of a pipeline file and of one of its stages (``None``: required).
PIPELINE_KEYS: dict[str, Any] = {
    "model": None,
    "params": None,
    "stages": None,
    "description": "",
    "dt_s": DEFAULT_DT,
    "scheme": DEFAULT_SCHEME,
}
STAGE_KEYS: dict[str, Any] = {
    "name": None,
    "trials": None,
    "free": None,
    "model": "target",
    "refit": [],
    "optimizer": "lbfgs",
    "steps": 100,
}
#: A stage's ``"model"``: H (elements and activation) or the pipeline's target model.
STAGE_MODELS = ("h", "target")
#: Targets that are a model fitted with constants of their own: name -> the model it runs.
VARIANTS = {"mh_permanent": "mh"}
#: Every target a pipeline can calibrate: the models and their variants.
TARGETS = (*MODELS, *VARIANTS)


def base_model(target: str) -> str:
    """The model that target ``target`` (a model or a :data:`VARIANTS` name) simulates."""
    return VARIANTS.get(target, target)


class PipelineError(MuscleJaxError):
    """A pipeline file that cannot be run as written; the message says which key and why."""


@dataclass(frozen=True)
class PipelineStage:
    """One stage: the constants ``free`` (a tuple, or a tuple per model) fitted with ``model``
    (``"h"`` or ``"target"``) to the trials ``trials`` (ids or roles, as ``fit --trials``)."""

    name: str
    trials: tuple[str, ...]
    free: tuple[str, ...] | dict[str, tuple[str, ...]]
    model: str = "target"
    refit: tuple[str, ...] = ()
    optimizer: str = "lbfgs"
    steps: int = 100

    def free_for(self, model: str, where: str = "") -> tuple[str, ...] | None:
        """The constants this stage frees when the pipeline's target is ``model``; ``None`` where
        the stage is skipped for it (a per-model ``free`` with no entry for H). ``where`` starts
        the error message (the file and the stage)."""
        if isinstance(self.free, tuple):
            return self.free
        if model in self.free:
            return self.free[model]
        if model == "h":
            return None
        raise PipelineError(
            f"{where or f'stage {self.name!r}'}: 'free' gives no constants for model {model!r}; "
            f'add "{model}": [...] to it'
        )

    def model_for(self, model: str) -> str:
        """The model this stage fits with when the pipeline's target is ``model`` (a variant's
        model for a :data:`VARIANTS` target)."""
        return "h" if self.model == "h" else base_model(model)


@dataclass(frozen=True)
class Pipeline:
    """A calibration pipeline (:func:`load_pipeline`): the target ``model``, the starting
    parameter set ``params`` (built-in name or file path), the time step ``dt_s`` (s), the
    integration scheme ``scheme`` of every stage's simulations
    (:data:`muscle_jax.schemes.SCHEMES`) and the stages in order. ``start`` replaces constants of
    ``params`` before the first stage (for the default pipeline of ``compare``, values estimated
    from the recordings, :func:`fitting.start.starting_constants`), each with how it was found in
    ``start_sources``; ``start_summary`` says in one line where the start comes from."""

    model: str
    params: str
    stages: tuple[PipelineStage, ...]
    dt_s: float = DEFAULT_DT
    scheme: str = DEFAULT_SCHEME
    description: str = ""
    source: str = "pipeline"
    start: dict[str, float] = field(default_factory=dict)
    start_sources: dict[str, str] = field(default_factory=dict)
    start_summary: str = ""


def start_params(pipeline: Pipeline, model: str) -> Params:
    """The constants ``pipeline`` starts from for target ``model``: its ``params`` loaded for the
    model's base (:func:`base_model`) with ``start`` in place, checked as any parameter set."""
    params = load_params(pipeline.params, model=base_model(model))
    if not pipeline.start:
        return params
    started = with_values(params, pipeline.start)
    values = params_to_values(started)
    return params_from_values(MODELS[base_model(model)], values, f"{pipeline.source}: start")


@dataclass(frozen=True)
class StageResult:
    """What one stage did: its model and free constants, the trials it fitted, the constants it
    started from (``start``: every constant of the stage's model) and its :class:`FitResult`;
    ``result`` is ``None`` and ``skipped`` says why where the stage did not run."""

    name: str
    model: str
    free: tuple[str, ...]
    trials: tuple[str, ...]
    start: dict[str, float]
    result: FitResult | None
    skipped: str = ""


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate` returns: the target ``model``, each stage's result in order, the
    final constants ``params`` (of the target model), the solver status of the last stage that
    ran (:attr:`FitResult.solver`: that stage's model with its fitted constants on its trials)
    and the time it all took (s)."""

    model: str
    stages: tuple[StageResult, ...]
    params: Params
    solver: SolverStatus
    seconds: float

    @property
    def final(self) -> StageResult:
        """The last stage that ran."""
        return next(s for s in reversed(self.stages) if s.result is not None)


def _where(source: str, stage: int | None = None, name: str | None = None) -> str:
    if stage is None:
        return source
    return f"{source}: stage {stage + 1}" + (f" ({name!r})" if name else "")


def _check_keys(obj: Any, keys: dict[str, Any], where: str) -> dict[str, Any]:
    """``obj`` as a dict with every key of ``keys`` (defaults filled in), or a one-line error."""
    if not isinstance(obj, dict):
        raise PipelineError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    unknown = sorted(set(obj) - set(keys))
    if unknown:
        raise PipelineError(f"{where}: unknown key(s) {unknown}; known are {sorted(keys)}")
    missing = [k for k, v in keys.items() if v is None and k not in obj]
    if missing:
        raise PipelineError(f"{where}: missing key(s) {missing}")
    return {k: obj.get(k, v) for k, v in keys.items()}


def _names(value: Any, key: str, where: str) -> tuple[str, ...]:
    """A non-empty list of distinct non-empty strings."""
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise PipelineError(f"{where}: {key!r} must be a list of constant names, got {value!r}")
    if not value:
        raise PipelineError(f"{where}: {key!r} is empty; name at least one constant")
    if len(set(value)) != len(value):
        raise PipelineError(f"{where}: {key!r} names a constant twice: {value}")
    return tuple(value)


def _trials(value: Any, where: str) -> tuple[str, ...]:
    """``"trials"``: comma-separated ids or roles, as ``muscle-jax fit --trials``."""
    if not isinstance(value, str):
        raise PipelineError(f"{where}: 'trials' must be a string such as \"isometric,passive\"")
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    if not names:
        raise PipelineError(f"{where}: 'trials' is empty; name trial ids or roles")
    return names


def _constants(model: str) -> frozenset[str]:
    return frozenset((*Muscle._fields, *MODELS[model].constants._fields))


def _stage(obj: Any, i: int, source: str) -> PipelineStage:
    name = obj.get("name") if isinstance(obj, dict) else None
    where = _where(source, i, name if isinstance(name, str) else None)
    doc = _check_keys(obj, STAGE_KEYS, where)
    if not isinstance(doc["name"], str) or not doc["name"]:
        raise PipelineError(f"{where}: 'name' must be a non-empty string")
    if doc["model"] not in STAGE_MODELS:
        raise PipelineError(
            f'{where}: \'model\' must be "h" (element stages) or "target" (the pipeline\'s '
            f"model), got {doc['model']!r}"
        )
    free: tuple[str, ...] | dict[str, tuple[str, ...]]
    if isinstance(doc["free"], dict):
        if doc["model"] == "h":
            raise PipelineError(f"{where}: an H stage's 'free' is one list, not one per model")
        unknown = sorted(set(doc["free"]) - set(TARGETS))
        if unknown:
            raise PipelineError(f"{where}: 'free' names unknown model(s) {unknown}")
        if not doc["free"]:
            raise PipelineError(f"{where}: 'free' is empty; give constants per model")
        free = {m: _names(v, f"free.{m}", where) for m, v in doc["free"].items()}
    else:
        free = _names(doc["free"], "free", where)
    refit = () if doc["refit"] == [] else _names(doc["refit"], "refit", where)
    if doc["optimizer"] not in OPTIMIZERS:
        raise PipelineError(f"{where}: 'optimizer' must be one of {list(OPTIMIZERS)}")
    steps = doc["steps"]
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise PipelineError(f"{where}: 'steps' must be a whole number of at least 1")
    return PipelineStage(
        name=doc["name"],
        trials=_trials(doc["trials"], where),
        free=free,
        model=doc["model"],
        refit=refit,
        optimizer=doc["optimizer"],
        steps=steps,
    )


def parse_pipeline(doc: Any, *, source: str = "pipeline", folder: Path | None = None) -> Pipeline:
    """A :class:`Pipeline` from its JSON document, checked (:func:`check_pipeline` for the
    document's own model and every model its stages name). ``folder``: where a relative
    ``"params"`` file is looked up (the pipeline file's folder)."""
    top = _check_keys(doc, PIPELINE_KEYS, source)
    if top["model"] not in TARGETS:
        raise PipelineError(f"{source}: 'model' must be one of {sorted(TARGETS)}")
    params = top["params"]
    if not isinstance(params, str) or not params:
        raise PipelineError(f"{source}: 'params' must name a parameter set or a parameter file")
    if folder is not None and params not in builtin_names():
        params = str(folder / params)
    dt = top["dt_s"]
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not 0 < dt < 1:
        raise PipelineError(f"{source}: 'dt_s' must be a time step in s, 0 < dt_s < 1")
    if top["scheme"] not in SCHEMES:
        raise PipelineError(
            f"{source}: 'scheme' must be one of {list(SCHEMES)}, got {top['scheme']!r}"
        )
    if not isinstance(top["description"], str):
        raise PipelineError(f"{source}: 'description' must be a string")
    if not isinstance(top["stages"], list) or not top["stages"]:
        raise PipelineError(f"{source}: 'stages' must be a non-empty list of stages")
    stages = tuple(_stage(s, i, source) for i, s in enumerate(top["stages"]))
    names = [s.name for s in stages]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise PipelineError(f"{source}: stage name(s) {twice} used twice")
    pipeline = Pipeline(
        model=top["model"],
        params=params,
        stages=stages,
        dt_s=float(dt),
        scheme=top["scheme"],
        description=top["description"],
        source=source,
    )
    named = {m for s in stages if isinstance(s.free, dict) for m in s.free}
    for model in sorted({pipeline.model} | named):
        check_pipeline(pipeline, model)
    return pipeline


def load_pipeline(path: str | os.PathLike) -> Pipeline:
    """Read and check a pipeline file (docs/calibrate.md); raises :class:`PipelineError` with a
    one-line message naming the file and the key."""
    path = Path(path)
    where = display_path(path)
    raw = read_input_bytes(
        path, what="pipeline file", limit=MAX_PIPELINE_BYTES, error=PipelineError
    )
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise PipelineError(f"{where}: not a text file (not UTF-8)") from None
    except ValueError as exc:
        raise PipelineError(f"{where}: not valid JSON ({exc})") from None
    return parse_pipeline(doc, source=where, folder=path.parent)


def check_pipeline(pipeline: Pipeline, model: str) -> None:
    """Raise :class:`PipelineError` unless ``pipeline`` can run with target ``model``: every
    freed constant is one of its stage's model, no stage frees a constant an earlier stage
    fitted unless it names it in ``"refit"`` (and ``"refit"`` names only such constants), and at
    least one stage runs."""
    if model not in TARGETS:
        raise PipelineError(f"unknown model {model!r}; choose one of {sorted(TARGETS)}")
    fitted: dict[str, str] = {}
    ran = 0
    for i, stage in enumerate(pipeline.stages):
        where = _where(pipeline.source, i, stage.name)
        free = stage.free_for(model, where)
        if free is None:
            continue
        ran += 1
        stage_model = stage.model_for(model)
        unknown = [n for n in free if n not in _constants(stage_model)]
        if unknown:
            raise PipelineError(f"{where}: unknown constant(s) {unknown} for model {stage_model!r}")
        for name in free:
            if name in fitted and name not in stage.refit:
                raise PipelineError(
                    f"{where}: frees {name}, which stage {fitted[name]!r} fitted; a fitted "
                    f'constant stays fixed unless the stage lists it in "refit"'
                )
        for name in stage.refit:
            if name not in free or name not in fitted:
                raise PipelineError(
                    f"{where}: 'refit' names {name}, which this stage does not free again "
                    "after an earlier stage fitted it"
                )
        fitted.update({n: stage.name for n in free})
    if not ran:
        raise PipelineError(f"{pipeline.source}: no stage runs for model {model!r}")


def stage_dataset(
    dataset: Dataset, stage: PipelineStage, free: Sequence[str], where: str = ""
) -> Dataset:
    """The trials a stage fits (:func:`~muscle_jax.datasets.select_trials`), refused where a
    subject of them overrides one of the stage's free element constants; ``where`` starts the
    error message (default: the stage's name)."""
    where = where or f"stage {stage.name!r}"
    try:
        data = select_trials(dataset, stage.trials)
    except MuscleJaxError as exc:
        raise PipelineError(f"{where}: {exc}") from None
    for t in data.trials:
        sets = dataset.subjects.get(t.subject, {}) if t.subject is not None else {}
        overridden = sorted(set(sets) & set(free))
        if overridden:
            raise PipelineError(
                f"{where}: cannot fit {overridden[0]}: subject {t.subject!r} of trial {t.id!r} "
                "sets it in the manifest"
            )
    return data


def _as_model(params: Params, model: str) -> Params:
    """``params`` (the target model's) as the constants of a stage's ``model``: for H, the
    element constants only (the history constants stay in ``params``, restored after the
    stage)."""
    return Params(params.muscle, MODELS["h"].constants()) if model == "h" else params


@dataclass(frozen=True)
class PlannedStage:
    """A stage as it will run with a target model: the model it fits with, its free constants
    and its trials (``free`` and ``data`` are ``None`` for a skipped stage)."""

    stage: PipelineStage
    model: str
    free: tuple[str, ...] | None
    data: Dataset | None


def plan(pipeline: Pipeline, dataset: Dataset, model: str) -> list[PlannedStage]:
    """The stages of ``pipeline`` as they run on ``dataset`` with target ``model``, every one
    checked (:func:`check_pipeline`, the trials it selects, the subjects' overrides) before any
    fit; raises :class:`PipelineError` naming the stage."""
    check_pipeline(pipeline, model)
    planned = []
    for i, stage in enumerate(pipeline.stages):
        where = _where(pipeline.source, i, stage.name)
        free = stage.free_for(model, where)
        data = None if free is None else stage_dataset(dataset, stage, free, where)
        planned.append(PlannedStage(stage, stage.model_for(model), free, data))
    return planned


def calibrate(
    pipeline: Pipeline,
    dataset: Dataset,
    *,
    model: str | None = None,
    progress: Callable[[str], Any] | None = None,
    fit_progress: bool | Callable[[int, float], Any] = False,
    mesh=None,
    reuse: dict | None = None,
    stage_done: Callable[[StageResult], Any] | None = None,
) -> CalibrationResult:
    """Run the stages of ``pipeline`` in order on ``dataset``.

    Args:
      pipeline: from :func:`load_pipeline` or :func:`parse_pipeline`.
      dataset: the trials the stages select from.
      model: the target model (default: the pipeline's own) or a :data:`VARIANTS` name; the
        history stages use its entry of a per-model ``free``; for H they are skipped where that
        has no ``"h"`` entry.
      progress: called with one line of text as each stage starts and ends.
      fit_progress: passed to :func:`fitting.optimize.fit` (a progress bar or a callable).
      mesh: passed to :func:`fitting.optimize.fit`.
      reuse: a dict shared by several calls (one per target model): a stage whose model, free
        constants, trials, starting constants, optimiser, steps, time step and scheme equal those
        of a stage an earlier call fitted takes that stage's :class:`FitResult` instead of fitting
        again (the same fit gives the same result), and says so. An H stage of the elements
        is the same for every target that starts from the same constants.
      stage_done: called with each stage's :class:`StageResult` (a skipped one too) as it ends.

    Each stage starts from the constants the stages before it found (the first from
    :func:`start_params`); an H stage's result replaces the element
    constants only. Everything is checked (:func:`check_pipeline`, the trial selections and the
    subjects' overrides) before the first fit.
    """
    model = pipeline.model if model is None else model
    stages = plan(pipeline, dataset, model)
    say = progress or (lambda _line: None)
    params = start_params(pipeline, model)
    t0 = time.perf_counter()
    results = []
    solver: SolverStatus | None = None
    n = len(stages)
    for i, planned in enumerate(stages, start=1):
        stage, stage_model, free, data = planned.stage, planned.model, planned.free, planned.data
        if free is None or data is None:
            why = f"model {model!r} has no constants for it ('free' has no \"{model}\" entry)"
            say(f"stage {i}/{n} {stage.name}: skipped: {why}")
            results.append(StageResult(stage.name, model, (), (), {}, None, why))
            if stage_done is not None:
                stage_done(results[-1])
            continue
        start = _as_model(params, stage_model)
        trials = tuple(t.id for t in data.trials)
        say(
            f"stage {i}/{n} {stage.name}: {stage_model.upper()}, {', '.join(free)} on "
            f"{len(trials)} trial(s)"
        )
        key = (
            stage_model,
            free,
            trials,
            tuple(sorted(params_to_values(start).items())),
            stage.optimizer,
            stage.steps,
            pipeline.dt_s,
            pipeline.scheme,
        )
        if reuse is not None and key in reuse:
            result, again = reuse[key], ", the result of the same fit made for an earlier model"
        else:
            result = fit(
                stage_model,
                start,
                make_batches(data, start),
                free,
                optimizer=stage.optimizer,
                steps=stage.steps,
                dt=pipeline.dt_s,
                progress=fit_progress,
                mesh=mesh,
                scheme=pipeline.scheme,
            )
            again = ""
            if reuse is not None:
                reuse[key] = result
        say(
            f"stage {i}/{n} {stage.name}: RMSE {result.rmse_N:.4f} N, {result.steps} steps, "
            f"{result.message}, {result.seconds:.1f} s{again}"
        )
        results.append(
            StageResult(
                stage.name, stage_model, free, trials, params_to_values(start), result, skipped=""
            )
        )
        if stage_done is not None:
            stage_done(results[-1])
        kept = params.history if stage_model == "h" else result.params.history
        params, solver = Params(result.params.muscle, kept), result.solver
    assert solver is not None  # plan() refuses a pipeline in which no stage runs
    return CalibrationResult(
        model=model,
        stages=tuple(results),
        params=params,
        solver=solver,
        seconds=time.perf_counter() - t0,
    )
