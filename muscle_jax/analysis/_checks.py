"""Checks shared by the analyses: traces as 1-D float arrays of one length, finite, on a uniform
time grid; each failure is one :class:`~muscle_jax.errors.AnalysisError` line naming the array
and the sample."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping

import numpy as np

from muscle_jax.errors import AnalysisError

#: Relative spread allowed in the sampling interval before a time grid counts as not uniform.
UNIFORM_STEP_RTOL = 1e-6


def traces(arrays: Mapping[str, object]) -> dict[str, np.ndarray]:
    """The named arrays as 1-D float arrays, refused unless all have the length of the first
    and every value is a finite number."""
    out: dict[str, np.ndarray] = {}
    first_name = next(iter(arrays))
    for name, value in arrays.items():
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as error:
            raise AnalysisError(f"{name} is not an array of numbers ({error})") from None
        if array.ndim != 1:
            raise AnalysisError(
                f"{name} must be 1-D (one value per sample), got shape {array.shape}"
            )
        if name != first_name and array.size != out[first_name].size:
            raise AnalysisError(
                f"{name} has {array.size} samples but {first_name} has "
                f"{out[first_name].size}; they must have one value per sample each"
            )
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise AnalysisError(
                f"{name}[{bad[0]}] is {array[bad[0]]}; every value must be a finite number"
            )
        out[name] = array
    return out


def sample_frequency(time_s: np.ndarray, minimum_samples: int) -> float:
    """The sample frequency (Hz) of a uniform, increasing time grid of at least
    ``minimum_samples`` samples."""
    if time_s.size < minimum_samples:
        raise AnalysisError(
            f"time_s has {time_s.size} samples; at least {minimum_samples} are needed"
        )
    steps = np.diff(time_s)
    step = steps[0]
    if not step > 0:
        raise AnalysisError(f"time_s must increase: time_s[1] - time_s[0] = {step:.6g} s")
    off = np.flatnonzero(np.abs(steps - step) > UNIFORM_STEP_RTOL * step)
    if off.size:
        i = off[0]
        raise AnalysisError(
            f"time_s must be uniformly sampled: time_s[{i + 1}] - time_s[{i}] = "
            f"{steps[i]:.6g} s, the first step is {step:.6g} s"
        )
    return float((time_s.size - 1) / (time_s[-1] - time_s[0]))


def positive(value: object, name: str, unit: str) -> float:
    """``value`` as a float, refused unless it is a finite real number > 0."""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise AnalysisError(f"{name} must be a finite number > 0 {unit}, got {value!r}")
    return float(value)
