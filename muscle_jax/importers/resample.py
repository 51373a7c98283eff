"""Irregularly sampled traces onto a uniform grid, only when asked (``--resample DT``).

A dataset trial is uniformly sampled (:func:`muscle_jax.protocols.make_protocol`). A trace whose
time steps are not uniform (a digitised curve, a logger that drops samples) is refused with its
first non-uniform step (:func:`first_irregular_step`) unless a step ``DT`` is given; then every
curve of the trial is resampled by :func:`resample` onto

    t_k = t_start + k DT,  k = 0, 1, ..., floor((t_end - t_start) / DT)

over the span the curves share, ``t_start`` the latest first sample and ``t_end`` the earliest
last sample, by linear interpolation between the two samples around each ``t_k``
(:func:`numpy.interp`): never extrapolated. The method, the step and each curve's source sample
count go into the trial's manifest (:func:`resampling_record`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from muscle_jax.errors import DataImportError

#: Relative step tolerance of a uniform time column (as the wide reader and the dataset loader).
UNIFORM_RTOL = 1e-6
#: The interpolation method, as the manifest records it.
METHOD = "linear"


def first_irregular_step(t: np.ndarray, rtol: float = UNIFORM_RTOL) -> int | None:
    """The index ``i`` of the first step ``t[i+1] - t[i]`` off the first step by more than
    ``rtol`` of it, or ``None`` where all steps are equal (to ``rtol``)."""
    if len(t) < 3:
        return None
    steps = np.diff(t)
    off = np.flatnonzero(np.abs(steps - steps[0]) > rtol * abs(steps[0]))
    return int(off[0]) if off.size else None


def check_increasing(t: np.ndarray, rows: np.ndarray, where: str, column: str) -> None:
    """Refuse time that repeats or runs backwards (a resampled curve must be a function of t)."""
    steps = np.diff(t)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        k = int(bad[0]) + 1
        raise DataImportError(
            f"{where}: row {rows[k]}, column {column}: time {t[k]:.10g} s "
            f"{'repeats' if t[k] == t[k - 1] else 'is before'} {t[k - 1]:.10g} s (row "
            f"{rows[k - 1]}); the samples must be in increasing time"
        )


def resample(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]], dt: float, where: str
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Each curve ``name: (t, y)`` (t increasing, s) at the uniform grid of step ``dt`` (s) over
    the span all curves share, by linear interpolation (module docstring). Returns the grid and
    the resampled values by name. A span shorter than one step raises."""
    if not (math.isfinite(dt) and dt > 0):
        raise DataImportError(f"{where}: the resampling step must be a positive number, got {dt!r}")
    start = max(float(t[0]) for t, _ in curves.values())
    end = min(float(t[-1]) for t, _ in curves.values())
    # A span that is a whole number of steps up to rounding keeps its last sample.
    n = math.floor((end - start) / dt * (1 + 1e-9)) + 1 if end > start else 0
    if n < 2:
        raise DataImportError(
            f"{where}: the curves share {max(end - start, 0.0):.6g} s ({start:.6g} to {end:.6g} "
            f"s), less than the resampling step {dt:g} s"
        )
    grid = start + dt * np.arange(n)
    grid[-1] = min(grid[-1], end)
    return grid, {name: np.interp(grid, t, y) for name, (t, y) in curves.items()}


def resampling_record(dt: float, counts: Mapping[str, int], grid: np.ndarray) -> dict:
    """The manifest's ``resampling`` object: method, step (s), span (s) and the source sample
    count of each curve."""
    return {
        "method": METHOD,
        "step_s": dt,
        "span_s": [float(grid[0]), float(grid[-1])],
        "source_samples": dict(counts),
    }
