"""A design simulated (:mod:`fitting.design`): the force of its trials at the best guess, with or
without white Gaussian noise, as a dataset (:func:`fill`); and its check by simulation
(:func:`check`): add the noise ``repeats`` times, fit the free constants to each noisy copy, and
compare the SD of the estimates (the realised standard errors) with the predicted ones,
``SE_i = sqrt((I^-1)_ii)``. With ``K`` Gaussian estimates the SD is within 30 % of the true one
with probability 0.997 for ``K = 50`` (chi-squared, ``K - 1`` degrees of freedom).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from fitting.design import DEFAULT_NOISE_N, _batch, _buckets, protocol_of, trial_ids
from fitting.loss import make_batches, predict
from fitting.optimize import fit
from muscle_jax.budget import Budget, estimate
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.elements import Muscle
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Params
from muscle_jax.protocols import SAMPLE_DT, Protocol
from muscle_jax.sharding import gather
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.status import SOLVED


def simulated_forces(
    model: str,
    params: Params,
    protocols: Sequence[Protocol],
    *,
    dt: float = DEFAULT_DT,
    muscles: Sequence[Muscle] | None = None,
) -> list[np.ndarray]:
    """The noise-free force of each protocol (N, at its sample times)."""
    muscles = [params.muscle] * len(protocols) if muscles is None else list(muscles)
    out: list[np.ndarray] = [np.zeros(0)] * len(protocols)
    for longest, group in _buckets([len(p.time) for p in protocols]).items():
        batch = _batch([protocols[i] for i in group], [muscles[i] for i in group], longest)
        F, record = predict(model, params, batch, {}, dt=dt, with_status=True)
        F, status = gather(F), gather(record.status)
        for row, i in enumerate(group):
            if np.any(status[row] != SOLVED):
                raise MuscleJaxError(f"protocol {i} of the design: the force balance is not solved")
            out[i] = F[row, : len(protocols[i].time)]
    return out


def design_dataset(
    specs: Sequence[Mapping[str, Any]],
    forces: Sequence[np.ndarray],
    *,
    muscle: str,
    provenance: str,
    ids: Sequence[str] | None = None,
    protocols: Sequence[Protocol] | None = None,
) -> Dataset:
    """A :class:`~muscle_jax.datasets.Dataset` (no subjects) of the protocols and forces given."""
    ids = trial_ids(specs) if ids is None else list(ids)
    protocols = [protocol_of(s) for s in specs] if protocols is None else list(protocols)
    trials = tuple(
        Trial(i, None, p, np.asarray(f, float), {**dict(s), "role": "design"})
        for i, s, p, f in zip(ids, specs, protocols, forces, strict=True)
    )
    return Dataset(muscle, None, provenance, True, {}, trials)


def fill(
    model: str,
    params: Params,
    specs: Sequence[Mapping[str, Any]],
    *,
    noise_N: float = 0.0,
    seed: int = 0,
    dt: float = DEFAULT_DT,
    muscle: str = "simulated muscle",
) -> Dataset:
    """A design's trials with the force ``model`` predicts at ``params`` plus white Gaussian
    noise of SD ``noise_N`` (N), as a dataset (``muscle_jax.write_dataset`` writes it)."""
    protocols = [protocol_of(s) for s in specs]
    rng = np.random.default_rng(seed)
    forces = [
        F + rng.normal(0.0, noise_N, F.shape) if noise_N > 0 else F
        for F in simulated_forces(model, params, protocols, dt=dt)
    ]
    return design_dataset(
        specs,
        forces,
        muscle=muscle,
        provenance=f"SIMULATED by the {model.upper()} model of muscle_jax, noise SD {noise_N} N",
        protocols=protocols,
    )


def check_budget(
    repeats: int, designs: Sequence[tuple[int, int]], free: int, *, dt: float = DEFAULT_DT
) -> Budget:
    """The :class:`~muscle_jax.budget.Budget` of :func:`check` of ``designs``, each as ``(trials,
    samples)`` (at :data:`~muscle_jax.protocols.SAMPLE_DT`; for a design not chosen yet, bounds
    such as :func:`fitting.design_space.most_design_samples`): one pass of the ``repeats`` fits of
    every design together, as ``fit`` counts its starts (each fit repeats the pass once per trial
    point, at most ``steps + 1`` times), with a fit's fields and gradient memory
    (:func:`muscle_jax.budget.dataset_budget`)."""
    return estimate(
        f"design --check {repeats:,}: {repeats:,} fits of each of {len(designs)} designs",
        contractions=repeats * sum(t for t, _ in designs),
        samples=repeats * sum(n for _, n in designs),
        sample_dt=SAMPLE_DT,
        dt=dt,
        gradient=True,
        fields=1 + free,
    )


class Check(NamedTuple):
    """Realised against predicted standard errors: the SD over repeated fits to noisy simulated
    data of each constant (its units), the fitted values ``(repeats, p)``, how many fits
    converged, and each fit's trial points, the message it stopped with
    (:attr:`fitting.FitResult.message`), whether it converged and its wall time (s)."""

    stderr: dict[str, float]
    estimates: np.ndarray
    converged: int
    steps: list[int]
    messages: list[str]
    each_converged: list[bool]
    seconds: list[float]


def check(
    model: str,
    params: Params,
    protocols: Sequence[Protocol],
    free: Sequence[str],
    *,
    repeats: int,
    noise_N: float = DEFAULT_NOISE_N,
    seed: int = 0,
    dt: float = DEFAULT_DT,
    steps: int = 30,
) -> Check:
    """Simulate ``protocols`` at ``params``, add noise of SD ``noise_N`` (N) ``repeats`` times
    (seeded), fit ``free`` to each from ``params`` (Levenberg-Marquardt, :func:`fitting.fit`, at
    most ``steps`` trial points) and return the SD of the estimates (``ddof = 1``): the realised
    standard errors that the predicted ones claim. Every fit after the first reuses the first's
    compiled programs (the data are arguments of them)."""
    if repeats < 2:
        raise MuscleJaxError(f"a check needs at least 2 repeats, got {repeats}")
    free = tuple(free)
    clean = simulated_forces(model, params, protocols, dt=dt)
    rng = np.random.default_rng(seed)
    specs = [{"kind": "recorded"}] * len(protocols)
    ids = [f"t{i:03d}" for i in range(len(protocols))]
    estimates, results, seconds = [], [], []
    for _ in range(repeats):
        started = time.perf_counter()
        noisy = [F + rng.normal(0.0, noise_N, F.shape) for F in clean]
        data = design_dataset(
            specs, noisy, muscle="check", provenance="check", ids=ids, protocols=protocols
        )
        result = fit(
            model, params, make_batches(data, params), free, optimizer="lm", steps=steps, dt=dt
        )
        estimates.append([result.values[n] for n in free])
        results.append(result)
        seconds.append(time.perf_counter() - started)
    E = np.asarray(estimates)
    sd = np.std(E, axis=0, ddof=1)
    return Check(
        {n: float(s) for n, s in zip(free, sd, strict=True)},
        E,
        sum(bool(r.converged) for r in results),
        [r.steps for r in results],
        [r.message for r in results],
        [bool(r.converged) for r in results],
        seconds,
    )
