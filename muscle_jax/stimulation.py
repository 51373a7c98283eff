"""Stimulation inferred from force: the onset and end of an electrically stimulated contraction,
read from the force trace of a recording that carries no stimulation signal.

With force ``F_k`` (N) sampled every ``dt`` seconds, the slope over interval ``k`` (from ``t_k`` to
``t_{k+1}``) and its centred moving average over ``w = 2h + 1`` intervals are::

    d_k = (F_{k+1} - F_k) / dt                                   N/s
    S_k = (d_{k-h} + ... + d_{k+h}) / w = (F_{k+h+1} - F_{k-h}) / (w dt)

``h = max(1, floor(window_s / (2 dt)))`` (``window_s`` = 30 ms: ``h = 1`` at 100 Hz, 15 at 1 kHz).
The noise of each is its robust spread, ``sigma = 1.4826 median|x - median x|`` (a contraction's
plateaus and rests are most of a trace, so this is the noise of a flat stretch), and the
thresholds are ``theta_S = max(n sigma_S, f P)`` and ``theta_d = max(n sigma_d, f P)`` with
``P = max|S|``, ``n`` = :data:`NOISE_FACTOR` and ``f`` = :data:`PEAK_FRACTION`.

- Rise: ``k_r = argmax S`` (it must exceed :data:`MIN_PEAK_TO_NOISE` times ``sigma_S``). Walking
  back from ``k_r`` while ``S_k > theta_S`` ends at ``r``, the first interval of the rise as the
  smoothed slope sees it. ``S_r`` averages ``d_{r-h} .. d_{r+h}``, so the onset interval ``k_on``
  is the first of those whose own slope ``d_k`` exceeds ``theta_d`` (``r`` if none does).
- Fall: ``k_f = argmin S`` after ``k_r``; the same walk back with the signs turned gives
  ``k_off``, the first interval over which the force falls.

The stimulation is 1 on the samples ``k_on <= k < k_off`` (:func:`stimulation_gate`): a sample's
stimulation holds over the interval after it (:class:`muscle_jax.Protocol`), so a simulated active
state starts to rise over the same interval as the measured force, and starts to fall over the
same interval as the measured force does. The inferred times are therefore the start of the
*force* response, not the stimulus: they lag the stimulus by the electromechanical delay (a few
ms, not resolved at 100 Hz), are quantised to the sample interval, and lag further by the time a
slowly starting rise or fall takes to exceed the noise threshold (``docs/importing.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from muscle_jax.errors import DataImportError

#: Width of the moving average of the force slope (s); at least three samples.
WINDOW_S = 0.03
#: Noise thresholds are this many robust standard deviations of the slope.
NOISE_FACTOR = 3.0
#: ... or this fraction of the largest smoothed slope, whichever is larger.
PEAK_FRACTION = 0.02
#: The steepest rise must exceed this many robust standard deviations of the smoothed slope.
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
      noise_N_s: the robust standard deviation of the smoothed slope (N/s).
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
    s[k] = (f[k + h + 1] - f[k - h]) / ((2 * h + 1) * sample_dt)
    return s


def _thresholds(
    s_seg: np.ndarray, d_seg: np.ndarray, s_all: np.ndarray, d_all: np.ndarray, peak: float
) -> tuple[float, float, float]:
    """``theta_S``, ``theta_d`` and ``sigma_S`` from the noise of one segment of the trace (the
    rest before the rise, or the plateau before the fall; the whole trace if the segment holds
    fewer than :data:`_MIN_SEGMENT` intervals)."""
    if len(s_seg) < _MIN_SEGMENT:
        s_seg, d_seg = s_all, d_all
    noise_s, noise_d = _robust_sd(s_seg), _robust_sd(d_seg)
    theta_s = max(NOISE_FACTOR * noise_s, PEAK_FRACTION * peak)
    theta_d = max(NOISE_FACTOR * noise_d, PEAK_FRACTION * peak)
    return theta_s, theta_d, noise_s


def _edge(
    s: np.ndarray, d: np.ndarray, k_peak: int, sign: float, theta_s: float, theta_d: float, h: int
) -> int:
    """The first interval of the rise (``sign`` = 1) or fall (-1) whose steepest smoothed slope is
    at ``k_peak``: walk back while ``sign S_k > theta_s``, then the first interval inside the
    smoothing window of the run's start whose own slope ``sign d_k`` exceeds ``theta_d``."""
    r = k_peak
    while r - 1 >= h and sign * s[r - 1] > theta_s:
        r -= 1
    window = np.arange(max(r - h, 0), min(r + h, len(d) - 1) + 1)
    steep = window[sign * d[window] > theta_d]
    return int(steep[0]) if steep.size else r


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
    d = np.diff(f) / dt
    s = smoothed_slope(f, dt, h)
    end = len(s) - h
    valid = s[h:end]
    peak = float(np.max(np.abs(valid)))
    k_r = h + int(np.argmax(valid))
    theta_s, theta_d, noise_rest = _thresholds(s[h:k_r], d[:k_r], valid, d, peak)
    if not s[k_r] > MIN_PEAK_TO_NOISE * noise_rest:
        raise DataImportError(
            f"{where}: no rise of force stands out of the noise (steepest slope {s[k_r]:.3g} N/s, "
            f"noise {noise_rest:.3g} N/s); give the stimulation times instead"
        )
    k_on = _edge(s, d, k_r, 1.0, theta_s, theta_d, h)
    if k_on <= h:
        raise DataImportError(
            f"{where}: the force already rises at the start of the recording ({t[0]:g} s): no "
            "rest before the onset to infer it from"
        )
    after = s[k_r + 1 : end]
    k_f = k_r + 1 + int(np.argmin(after)) if after.size else k_r
    theta_s, theta_d, _ = _thresholds(s[k_r:k_f], d[k_r:k_f], valid, d, peak)
    if not s[k_f] < -theta_s:
        raise DataImportError(
            f"{where}: the force does not fall after its rise at {t[k_on]:g} s: the end of "
            "stimulation is not in the recording"
        )
    k_off = max(_edge(s, d, k_f, -1.0, theta_s, theta_d, h), k_on + 1)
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
