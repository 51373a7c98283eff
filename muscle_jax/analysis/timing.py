"""Twitch and tetanus timing, as workloopR's ``isometric_timing`` reports it (Baliga &
Senthivasan 2019, after Ahn & Full 2002): the time and force at the stimulation, at the force
peak, and where the force passes chosen percentages of its rise from the stimulation to the
peak and of its relaxation after the peak. ``docs/analysis.md`` gives the definitions.

With ``s`` the first sample where the stimulation is on, ``p`` the first sample of the largest
force from ``s`` on, and for a percentage ``x`` the level ``F_x = F_s + x / 100 (F_p - F_s)``:

- rising ``x``: the first sample from ``s`` to ``p`` where ``F > F_x``;
- relaxing ``x``: the last sample from ``p`` on where ``F > F_x``.

workloopR takes ``p`` and the crossings over the whole recording; the two agree unless the
force before the stimulation exceeds a level it later reaches (a trace that starts stretched,
say). The percentages are ``(10, 90)`` rising and ``(90, 50)`` relaxing by default, as
workloopR's; for a tetanus workloopR reports no relaxing points
(:func:`muscle_jax.analysis.recording.analyze_recording` does the same).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from muscle_jax.analysis import _checks
from muscle_jax.errors import AnalysisError

#: workloopR's default set points (percent).
DEFAULT_RISING = (10.0, 90.0)
DEFAULT_RELAXING = (90.0, 50.0)


@dataclass(frozen=True)
class SetPoint:
    """Where the force passes ``percent`` of its rise (or relaxation): its sample index
    (0-based), time (s) and force (N)."""

    percent: float
    sample: int
    time_s: float
    force_N: float


@dataclass(frozen=True)
class IsometricTiming:
    """Timing of one twitch or tetanus (:func:`isometric_timing`); samples are 0-based."""

    stim_sample: int
    time_stim_s: float
    force_stim_N: float
    peak_sample: int
    time_peak_s: float
    force_peak_N: float
    rising: tuple[SetPoint, ...]
    relaxing: tuple[SetPoint, ...]

    def as_dict(self) -> dict[str, float]:
        """The times and forces by name: ``time_stim_s``, ``force_stim_N``, ``time_peak_s``,
        ``force_peak_N``, then ``time_rising_10_s``, ``force_rising_10_N`` and so on for each
        set point (the percentage as ``%g`` writes it)."""
        out = {
            "time_stim_s": self.time_stim_s,
            "force_stim_N": self.force_stim_N,
            "time_peak_s": self.time_peak_s,
            "force_peak_N": self.force_peak_N,
        }
        for phase, points in (("rising", self.rising), ("relaxing", self.relaxing)):
            for point in points:
                out[f"time_{phase}_{point.percent:g}_s"] = point.time_s
                out[f"force_{phase}_{point.percent:g}_N"] = point.force_N
        return out


def isometric_timing(
    time_s: np.ndarray,
    force_N: np.ndarray,
    stim: np.ndarray,
    *,
    rising: Sequence[float] = DEFAULT_RISING,
    relaxing: Sequence[float] = DEFAULT_RELAXING,
) -> IsometricTiming:
    """Timing of an isometric twitch or tetanus: ``time_s`` (s), ``force_N`` (N) and ``stim``
    (on where > 0) per sample; ``rising`` and ``relaxing`` are percentages strictly between 0
    and 100. Raises :class:`~muscle_jax.errors.AnalysisError` for mismatched or non-finite
    arrays, no stimulation, a force that does not rise after it, or bad set points."""
    arrays = _checks.traces({"time_s": time_s, "force_N": force_N, "stim": stim})
    time, force, on = arrays["time_s"], arrays["force_N"], arrays["stim"] > 0
    rises = _percentages(rising, "rising")
    relaxes = _percentages(relaxing, "relaxing")
    if not on.any():
        raise AnalysisError(
            "no stimulation: stim is 0 at every sample, so there is no onset to time from"
        )
    s = int(np.argmax(on))
    p = s + int(np.argmax(force[s:]))
    if not force[p] > force[s]:
        raise AnalysisError(
            f"the force does not rise after the stimulation at sample {s} "
            f"(t = {time[s]:g} s): nothing to time"
        )

    def level(percent: float) -> float:
        return float(force[s] + percent / 100 * (force[p] - force[s]))

    def point(percent: float, sample: int) -> SetPoint:
        return SetPoint(percent, sample, float(time[sample]), float(force[sample]))

    rising_points = tuple(point(x, s + int(np.argmax(force[s : p + 1] > level(x)))) for x in rises)
    relaxing_points = tuple(
        point(x, p + int(np.flatnonzero(force[p:] > level(x))[-1])) for x in relaxes
    )
    return IsometricTiming(
        stim_sample=s,
        time_stim_s=float(time[s]),
        force_stim_N=float(force[s]),
        peak_sample=p,
        time_peak_s=float(time[p]),
        force_peak_N=float(force[p]),
        rising=rising_points,
        relaxing=relaxing_points,
    )


def _percentages(values: Sequence[float], phase: str) -> tuple[float, ...]:
    out: list[float] = []
    for value in values:
        if (
            isinstance(value, bool)
            or not isinstance(value, numbers.Real)
            or not math.isfinite(value)
            or not 0 < value < 100
        ):
            raise AnalysisError(
                f"{phase} set point {value!r} is not a percentage strictly between 0 and 100"
            )
        if float(value) in out:
            raise AnalysisError(f"{phase} set point {value!r} is given twice")
        out.append(float(value))
    return tuple(out)
