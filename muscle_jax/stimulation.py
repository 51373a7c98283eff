"""Stimulation inferred from force: the onset and end of an electrically stimulated contraction,
read from the force trace of a recording that carries no stimulation signal.

With force ``F_k`` (N) sampled every ``dt`` seconds, the slope over interval ``k`` (from ``t_k`` to
``t_{k+1}``) and its centred moving average over ``w = 2h + 1`` intervals are::

    d_k = (F_{k+1} - F_k) / dt                                   N/s
    S_k = (d_{k-h} + ... + d_{k+h}) / w = (F_{k+h+1} - F_{k-h}) / (w dt)

with ``h = max(1, floor(window_s / (2 dt)))`` (``window_s`` = :data:`WINDOW_S`, 50 ms: ``h = 2``
at 100 Hz, 25 at 1 kHz). A segment's baseline slope ``b`` and noise ``sigma`` are the median of
``S`` over it and its robust spread, ``1.4826 median|S - median S|``; the threshold is
``theta = max(n sigma, f P)`` with ``P = max|S|``, ``n`` = :data:`NOISE_FACTOR`, ``f`` =
:data:`PEAK_FRACTION`.

- Rise: ``k_r = argmax S``; it must exceed :data:`MIN_PEAK_TO_NOISE` times the noise of the rest
  before it. Walking back from ``k_r`` while ``S_{k-1} - b > theta`` (``b``, ``theta`` of the
  rest ``S_h .. S_{k_r - 1}``) ends at ``r``, the first interval whose smoothed slope stands out
  of the rest. ``S_r`` averages ``d_{r-h} .. d_{r+h}``, and for a sharp rise it is the first to
  hold the rise's first interval, ``d_{r+h}``: the onset interval is ``k_on = min(r + h, k_r)``.
- Fall: ``k_f = argmin S`` after ``k_r``; the same walk back with the signs turned, against the
  plateau ``S_{k_r} .. S_{k_f - 1}``, gives ``k_off``, the first interval over which the force
  falls below its plateau.

The stimulation is 1 on the samples ``k_on <= k < k_off`` (:func:`stimulation_gate`): a sample's
stimulation holds over the interval after it (:class:`muscle_jax.Protocol`), so a simulated active
state starts to rise (and to fall) over the same interval as the measured force. The inferred
times are therefore those of the *force* response, not of the stimulus: they lag it by the
electromechanical delay (a few ms, not resolved at 100 Hz), are quantised to the sample interval,
and lag further where a rise or fall starts so slowly that its first intervals stay within the
noise (``docs/importing.md`` gives the sizes measured on simulated traces).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from muscle_jax.errors import DataImportError

#: Width of the moving average of the force slope (s); at least three samples.
WINDOW_S = 0.05
#: The walk back stops where the smoothed slope is within this many robust standard deviations
#: of its baseline ...
NOISE_FACTOR = 2.0
#: ... or within this fraction of the largest smoothed slope, whichever is larger.
PEAK_FRACTION = 0.01
#: The steepest rise must exceed this many robust standard deviations of the smoothed slope at
#: rest before it.
MIN_PEAK_TO_NOISE = 10.0
#: Per-trial times further than this many samples from the combined time draw a warning: each
#: trial's time is quantised to a sample and found where a slope crosses a noise threshold, so two
#: trials that agree can still differ by a sample or two.
AGREEMENT_SAMPLES = 3
#: Factor from the median absolute deviation to the standard deviation of normal noise.
_MAD_TO_SD = 1.4826
#: Fewest intervals of rest (or plateau) to take the noise from; shorter ones use the whole trace.
_MIN_SEGMENT = 10


@dataclass(frozen=True)
class StimulationTimes:
    """Onset and end of stimulation inferred from one force trace.

    Attributes:
      on_s: time of the first sample with stimulation 1 (s): the force rises over the interval
        that follows it.
      off_s: time of the first sample with stimulation 0 again (s): the force falls over the
        interval that follows it.
      on_index, off_index: the indices of those samples.
      peak_rise_N_s: the largest smoothed force slope (N/s), at the rise.
      peak_fall_N_s: the most negative smoothed force slope after the rise (N/s), at the fall.
      noise_N_s: the robust standard deviation of the smoothed slope over the rest before the
        rise (N/s).
    """

    on_s: float
    off_s: float
    on_index: int
    off_index: int
    peak_rise_N_s: float
    peak_fall_N_s: float
    noise_N_s: float


def _robust_sd(x: np.ndarray) -> float:
    """``1.4826 median|x - median x|``: the standard deviation of normal noise, unmoved by the
    few samples of a rise or a fall."""
    return float(_MAD_TO_SD * np.median(np.abs(x - np.median(x))))


def half_width(sample_dt: float, window_s: float = WINDOW_S) -> int:
    """``h = max(1, floor(window_s / (2 sample_dt)))``: the smoothed slope averages ``2h + 1``
    intervals."""
    return max(1, int(window_s / (2.0 * sample_dt) + 1e-9))


def smoothed_slope(force: np.ndarray, sample_dt: float, h: int) -> np.ndarray:
    """``S_k = (F_{k+h+1} - F_{k-h}) / ((2h + 1) dt)`` (N/s) for each interval ``k``; NaN where
    the window runs off the trace (``k < h`` or ``k > n - 2 - h``). Length ``n - 1``."""
    f = np.asarray(force, dtype=float)
    n = len(f)
    s = np.full(max(n - 1, 0), np.nan)
    k = np.arange(h, n - 1 - h)
    with np.errstate(over="ignore", invalid="ignore"):
        s[k] = (f[k + h + 1] - f[k - h]) / ((2 * h + 1) * sample_dt)
    return s


def _baseline(segment: np.ndarray, whole: np.ndarray, peak: float) -> tuple[float, float, float]:
    """Baseline slope ``b``, threshold ``theta`` and noise ``sigma`` (N/s) of one segment of the
    smoothed slope (the rest before the rise, or the plateau before the fall; the whole trace if
    the segment holds fewer than :data:`_MIN_SEGMENT` intervals)."""
    if len(segment) < _MIN_SEGMENT:
        segment = whole
    noise = _robust_sd(segment)
    return float(np.median(segment)), max(NOISE_FACTOR * noise, PEAK_FRACTION * peak), noise


def _edge(s: np.ndarray, k_peak: int, sign: float, base: float, theta: float, h: int, lo: int):
    """The first interval of the rise (``sign`` = 1) or fall (-1) whose steepest smoothed slope is
    at ``k_peak``: walk back while ``sign (S_{k-1} - base) > theta`` (not below ``lo``), then
    shift by the smoothing half-width ``h`` (no further than ``k_peak``)."""
    r = k_peak
    while r - 1 >= lo and sign * (s[r - 1] - base) > theta:
        r -= 1
    return min(r + h, k_peak)


def infer_stimulation(
    time: np.ndarray,
    force: np.ndarray,
    *,
    window_s: float = WINDOW_S,
    where: str = "force",
) -> StimulationTimes:
    """Onset and end of stimulation from one force trace on a uniform grid (s, N), as the module
    docstring defines them. ``where`` names the trace in error messages.

    Raises :class:`~muscle_jax.errors.DataImportError` when the trace is too short, no rise stands
    out of the noise, the force already rises at the first samples, or it does not fall again.
    """
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.shape != f.shape or t.ndim != 1 or not np.all(np.isfinite(f)):
        raise DataImportError(f"{where}: time and force must be finite vectors of one length")
    if len(t) < 2:
        raise DataImportError(f"{where}: needs at least two samples to infer the stimulation")
    dt = float(np.median(np.diff(t)))
    h = half_width(dt, window_s)
    if len(t) < 8 * h + 4:
        raise DataImportError(
            f"{where}: {len(t)} samples are too few to infer the stimulation (at least "
            f"{8 * h + 4} at this sample interval)"
        )
    s = smoothed_slope(f, dt, h)
    end = len(s) - h
    valid = s[h:end]
    if not np.all(np.isfinite(valid)):
        raise DataImportError(
            f"{where}: the force's slope overflows (force up to {np.max(np.abs(f)):.3g} N)"
        )
    peak = float(np.max(np.abs(valid)))
    k_r = h + int(np.argmax(valid))
    base, theta, noise_rest = _baseline(s[h:k_r], valid, peak)
    if not s[k_r] - base > MIN_PEAK_TO_NOISE * noise_rest:
        raise DataImportError(
            f"{where}: no rise of force stands out of the noise (steepest slope {s[k_r]:.3g} N/s, "
            f"noise {noise_rest:.3g} N/s); give the stimulation times instead"
        )
    k_on = _edge(s, k_r, 1.0, base, theta, h, h)
    if k_on <= 2 * h:
        raise DataImportError(
            f"{where}: the force already rises at the start of the recording ({t[0]:g} s): no "
            "rest before the onset to infer it from"
        )
    after = s[k_r + 1 : end]
    k_f = k_r + 1 + int(np.argmin(after)) if after.size else k_r
    base, theta, _ = _baseline(s[k_r:k_f], valid, peak)
    if not -(s[k_f] - base) > theta:
        raise DataImportError(
            f"{where}: the force does not fall after its rise at {t[k_on]:g} s: the end of "
            "stimulation is not in the recording"
        )
    k_off = max(_edge(s, k_f, -1.0, base, theta, h, k_r + 1), k_on + 1)
    return StimulationTimes(
        on_s=float(t[k_on]),
        off_s=float(t[k_off]),
        on_index=k_on,
        off_index=k_off,
        peak_rise_N_s=float(s[k_r]),
        peak_fall_N_s=float(s[k_f]),
        noise_N_s=noise_rest,
    )


def combine(times: Sequence[StimulationTimes]) -> tuple[int, int]:
    """The onset and end sample indices of several trials on one time grid: the median of each,
    the lower of the two middle values for an even count (so that it is a sample)."""
    if not times:
        raise DataImportError("no trials to infer the stimulation from")
    on = sorted(x.on_index for x in times)
    off = sorted(x.off_index for x in times)
    middle = (len(times) - 1) // 2
    return on[middle], off[middle]


def stimulation_gate(time: np.ndarray, on_s: float, off_s: float) -> np.ndarray:
    """``1`` on the samples with ``on_s <= t < off_s``, else ``0`` (dimensionless)."""
    t = np.asarray(time, dtype=float)
    return ((t >= on_s) & (t < off_s)).astype(float)
