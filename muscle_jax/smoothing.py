"""Smoothing of imported length columns: a centred moving average over a window given in
seconds (an import mapping's ``length_smoothing_s``, :mod:`muscle_jax.importers.wide`)."""

from __future__ import annotations

import numpy as np

from muscle_jax.errors import DataImportError


def smooth_length(length: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average of ``width`` samples (odd), the ends held at their first and last
    value: zero phase, so a ramp keeps its timing and slope, and constant stretches are returned
    unchanged. For length columns whose sensor noise the model would otherwise take for motion
    (each sample's jitter becomes a CE velocity, and through the force-velocity curve a force)."""
    if width < 1 or width % 2 == 0:
        raise ValueError(f"smoothing width must be an odd number of samples, got {width}")
    padded = np.pad(np.asarray(length, dtype=float), width // 2, mode="edge")
    return np.convolve(padded, np.full(width, 1.0 / width), mode="valid")


def smoothing_width(seconds: float, t: np.ndarray, where: str) -> int:
    """The odd number of samples nearest to ``seconds`` at the sample interval of the times ``t``
    (at least 1); a window longer than the recording is refused (DataImportError)."""
    if seconds > t[-1] - t[0]:
        raise DataImportError(
            f"{where}: 'length_smoothing_s' is {seconds:g} s, longer than the recording "
            f"({t[-1] - t[0]:g} s)"
        )
    n = max(1, round(seconds / float(np.median(np.diff(t)))))
    return n if n % 2 else n + 1
