"""A design checked by simulation (:mod:`fitting.design`): simulate its trials at the best guess,
add white Gaussian force noise ``repeats`` times, fit the free constants to each noisy copy, and
compare the SD of the estimates (the realised standard errors) with the predicted ones,
``SE_i = sqrt((I^-1)_ii)``. With ``K`` Gaussian estimates the SD is within 30 % of the true one
with probability 0.997 for ``K = 50`` (chi-squared, ``K - 1`` degrees of freedom).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from fitting.design import DEFAULT_NOISE_N, design_dataset, simulated_forces
from fitting.loss import make_batches
from fitting.optimize import fit
from muscle_jax.budget import Budget, estimate
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Params
from muscle_jax.protocols import SAMPLE_DT, Protocol
from muscle_jax.simulate import DEFAULT_DT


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
