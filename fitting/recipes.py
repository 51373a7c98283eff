"""The paper's own fitting procedure (Ettema & Meijer, Sect. 2.4) as a named recipe.

Each stage fits a few constants to the trials that show them, starting from the constants the
previous stages found:

- MH: ``T_co`` from the creep of force over a long isometric contraction, then ``T_ec`` from a
  single stretch with an isometric after-phase, both on normalised traces (each trial divided by
  its peak force), as the paper fitted its time constants.
- ED: the kernel amplitudes ``A``-``D`` from a single shortening contraction with the decay rates
  fixed (the Fig. 5A ramp: shortening with a long after-period shows both the transient and the
  permanent terms), then ``xi_ec`` from a single eccentric contraction. The amplitudes are kept
  positive (``value = exp(z)``), so that the kernel of Eq 8,
  ``K(tau) = D + C exp(c tau) + B exp(b tau) + A exp(a tau)``, is positive and falling for every
  ``tau >= 0``: a length step's effect on force fades without changing sign. Unconstrained, the
  fit found ``B < 0`` with ``K < 0`` from about 5 to 28 ms (a shortening step briefly raised
  force), and ``B``, ``C`` correlated at -0.99 (docs/model.md, choice 15).

With a dataset of several muscles, a stage uses the matching trial of every muscle.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import MuscleJaxError
from muscle_jax.schemes import DEFAULT_SCHEME


@dataclass(frozen=True)
class Stage:
    """One stage of a recipe: which constants, fitted to which trials, normalised or not, and
    which of them are kept positive (``non_negative``, :func:`fitting.optimize.fit`)."""

    name: str
    free: tuple[str, ...]
    select: Callable[[Trial], bool]
    normalise: bool
    non_negative: tuple[str, ...] = ()


def _role(role: str) -> Callable[[Trial], bool]:
    return lambda t: t.info.get("role") == role


def _stretch_with_after_phase(t: Trial) -> bool:
    p = t.info
    return (
        p.get("kind") == "isokinetic"
        and p.get("velocity_mm_s", 0) > 0
        and p.get("after_s", 0) >= 0.3
    )


def _long_shortening(t: Trial) -> bool:
    p = t.info
    return (
        p.get("kind") == "isokinetic"
        and p.get("velocity_mm_s", 0) < 0
        and p.get("after_s", 0) >= 0.9
    )


PAPER_RECIPES: dict[str, tuple[Stage, ...]] = {
    "mh": (
        Stage("T_co from isometric creep", ("T_co",), _role("isometric_long"), True),
        Stage("T_ec from a stretch with after-phase", ("T_ec",), _stretch_with_after_phase, True),
    ),
    "ed": (
        Stage(
            "A-D from a shortening contraction",
            ("A", "B", "C", "D"),
            _long_shortening,
            False,
            non_negative=("A", "B", "C", "D"),
        ),
        Stage("xi_ec from an eccentric contraction", ("xi_ec",), _stretch_with_after_phase, False),
    ),
}


def paper_recipe(model: str) -> tuple[Stage, ...]:
    """The stages of the paper's procedure for ``model`` (``"mh"`` or ``"ed"``)."""
    if model not in PAPER_RECIPES:
        raise MuscleJaxError(
            f"the paper gives no fitting procedure for model {model!r}; "
            f"recipes exist for {sorted(PAPER_RECIPES)}"
        )
    return PAPER_RECIPES[model]


def stage_trials(dataset: Dataset, stage: Stage) -> Dataset:
    """The dataset restricted to the trials a stage fits."""
    trials = tuple(t for t in dataset.trials if stage.select(t))
    if not trials:
        raise MuscleJaxError(f"recipe stage '{stage.name}': no trial of the dataset fits it")
    return dataclasses.replace(dataset, trials=trials)


def stage_checkpoints(model: str, checkpoint: str | os.PathLike) -> list[Path]:
    """The checkpoint file of each stage of :func:`paper_recipe` (``<checkpoint>.stage<i>``),
    so that a caller can remove exactly the files a recipe run wrote."""
    return [Path(f"{checkpoint}.stage{i}") for i in range(len(paper_recipe(model)))]


def run_recipe(
    model: str,
    params,
    dataset: Dataset,
    *,
    dt,
    progress=False,
    checkpoint=None,
    resume: bool = False,
    scheme: str = DEFAULT_SCHEME,
    **fit_options,
):
    """Run the stages of :func:`paper_recipe` in order; returns the final :class:`FitResult`
    (constants of every stage; loss and RMSE over all trials the stages used, unnormalised;
    standard errors of all the recipe's constants jointly, at the final point) and the result
    of each stage. With ``checkpoint`` (a path), stage ``i`` checkpoints to ``<path>.stage<i>``
    (:func:`stage_checkpoints`; see :func:`fitting.optimize.fit`): each stage's fingerprint holds
    the constants the stages before it found, so a resumed recipe continues a stage only from the
    same starting point. ``scheme``: the integration scheme of every stage and of the final
    evaluation (:func:`fitting.optimize.fit`)."""
    from fitting.loss import make_batches
    from fitting.optimize import evaluate, fit

    stages = paper_recipe(model)
    checkpoints = (
        [None] * len(stages) if checkpoint is None else stage_checkpoints(model, checkpoint)
    )
    results = []
    used: dict[str, Trial] = {}
    for i, stage in enumerate(stages):
        data = stage_trials(dataset, stage)
        used.update({t.id: t for t in data.trials})
        batches = make_batches(data, params, normalise=stage.normalise)
        result = fit(
            model,
            params,
            batches,
            stage.free,
            dt=dt,
            progress=progress,
            checkpoint=checkpoints[i],
            resume=resume,
            non_negative=stage.non_negative,
            scheme=scheme,
            **fit_options,
        )
        results.append(result)
        params = result.params
    union = dataclasses.replace(dataset, trials=tuple(used.values()))
    free = tuple(name for stage in stages for name in stage.free)
    final = evaluate(
        model,
        params,
        make_batches(union, params),
        free,
        dt=dt,
        scheme=scheme,
        converged=all(r.converged for r in results),
        steps=sum(r.steps for r in results),
        seconds=sum(r.seconds for r in results),
        message="; ".join(f"{s.name}: {r.message}" for s, r in zip(stages, results, strict=True)),
    )
    return final, results
