"""Work-loop analysis (Josephson 1985): cycles of a sinusoidal length change, the net work and
net power of each cycle, and the instantaneous power, on measured or simulated traces alike
(NumPy arrays: time s, length mm, force N). ``docs/analysis.md`` gives the definitions.

**Cycles** are found as workloopR's ``select_cycles`` finds them (Baliga & Senthivasan 2019):
the length is smoothed by a 2nd-order Butterworth low-pass filter at 0.05 of the Nyquist
frequency, run forward and then backward (:func:`smooth`); a *peak* is a run of at least ``q``
rising samples followed at once by a run of at least ``q`` falling samples,
``q = floor(fs / (4 f)) - 1`` for sample frequency ``fs`` and cycle frequency ``f``; the peak
is the largest smoothed sample of the two runs, its *start* the first sample of the rise (the
trough before it) and its *end* the last sample of the fall. Two safeguards that workloopR
lacks and that change nothing on its recordings: the length is smoothed relative to its first
sample, so that the filter's start from rest does not depend on where length is measured from
(an absolute MTC length of 46 mm, filtered from 0, loses its first and last peaks to the
transient; a lever position near its zero does not); and a step smaller than ``1e-9`` of the
smoothed length's range counts as the step before it, so that the flat step between two equal
samples at a peak midway between them (a sampled sine with its peak there) does not end the rise
and lose the peak. With peaks ``1..n``, the cycle boundaries are

- ``"lo"`` (L0 to L0): the start of peak 1, then for peaks ``2..n-1`` the sample midway
  between the start and the peak (the L0 of the rising edge), then peak ``n``: ``n - 1``
  cycles. Where the midpoint falls between two samples it is the earlier one; workloopR rounds
  it half to even (R's ``round``), which takes the earlier and the later sample by turns from
  one cycle to the next, so that a periodic trace would get cycles one sample short and one
  sample long by turns (on ``workloop.ddf`` every midpoint is a whole sample and the two
  agree);
- ``"p2p"`` (peak to peak): the peaks: ``n - 1`` cycles;
- ``"t2t"`` (trough to trough): the starts of the peaks, then the end of peak ``n``:
  ``n`` cycles.

Cycle ``k`` (1-based, counted in the whole recording) runs from boundary ``k - 1`` to
boundary ``k``.

**Work** done by the muscle over cycle ``k`` is minus the loop's signed area in the
force-length plane, by the trapezoidal rule over the samples ``i`` of the cycle,

    W_k = - sum_i (F_i + F_(i+1)) / 2 * (L_(i+1) - L_i)        (J, with L in m and F in N)

so that work is positive when force is high during shortening and low during lengthening
(a loop run anticlockwise with length on the x axis), workloopR's and Josephson's sign. Two
conventions say which samples a cycle has:

- ``"closed"`` (the default): both its boundary samples, so that the path is the closed loop
  from one L0 (peak, trough) to the next and the works of consecutive cycles add up to the
  work over their span; net power ``P_k = W_k * f`` (W), Josephson's definition;
- ``"workloopr"``: workloopR's ``analyze_workloop``, where each sample belongs to one cycle, so
  a cycle starts one sample after its opening boundary and the segment between two cycles is
  in neither; net power is the mean over the cycle of force times a velocity ``-dL/dt`` taken
  by backward differences within the cycle and smoothed by :func:`smooth` within the cycle.
  It reproduces workloopR's numbers; on ``workloop.ddf`` (cycles 4-6, L0 to L0) its work is
  1.3-1.5 % above the closed loop's and its net power -1.4 % to +9.5 % off
  (``docs/analysis.md``).

**Instantaneous power** is ``P(t) = F(t) * v(t)`` (W) with the shortening velocity
``v = -dL/dt`` (m/s) by central differences (:func:`numpy.gradient`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from muscle_jax.analysis import _checks
from muscle_jax.errors import AnalysisError

#: The cycle definitions, as workloopR names them.
CYCLE_DEFINITIONS = ("lo", "p2p", "t2t")
#: The conventions for which samples a cycle's work and net power are taken over.
CONVENTIONS = ("closed", "workloopr")
#: Cut-off of the smoothing filter, as a fraction of the Nyquist frequency (workloopR's
#: ``bworth_freq`` and ``vel_bf`` defaults).
CUTOFF = 0.05
#: Steps of the smoothed length smaller than this fraction of its range are rounding, not a
#: rise or a fall (:func:`find_peaks`' ``flat``).
FLAT_STEP = 1e-9
#: Fewest samples a cycle may have for peaks to be found (``q = floor(fs / (4 f)) - 1 >= 1``).
MIN_SAMPLES_PER_CYCLE = 8

_MM_PER_M = 1000.0


@dataclass(frozen=True)
class Cycle:
    """One work-loop cycle: its 1-based ``index`` in the whole recording, the sample indices
    of its opening and closing boundaries (``start``, ``stop``, 0-based, both in the cycle
    under the closed convention), its net work (J) and its net power (W)."""

    index: int
    start: int
    stop: int
    work_J: float
    net_power_W: float


@dataclass(frozen=True, eq=False)
class WorkLoop:
    """A work-loop analysis by :func:`analyze_workloop`: the cycle ``boundaries`` (0-based
    sample indices; cycle ``k`` runs from ``boundaries[k - 1]`` to ``boundaries[k]``), the
    selected ``cycles``, and per sample the traces, the shortening velocity (m/s) and the
    instantaneous power (W)."""

    definition: str
    convention: str
    cycle_frequency_Hz: float
    sample_frequency_Hz: float
    boundaries: np.ndarray
    cycles: tuple[Cycle, ...]
    time_s: np.ndarray
    length_mm: np.ndarray
    force_N: np.ndarray
    shortening_velocity_m_per_s: np.ndarray
    instantaneous_power_W: np.ndarray

    @property
    def total_cycles(self) -> int:
        """The number of complete cycles in the recording by this definition."""
        return int(self.boundaries.size - 1)


def butterworth(cutoff: float = CUTOFF) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients ``(b, a)`` of the 2nd-order Butterworth low-pass filter with cut-off
    ``cutoff`` (fraction of the Nyquist frequency), by the bilinear transform with pre-warping:
    with ``K = tan(pi cutoff / 2)`` and ``D = 1 + sqrt(2) K + K^2``,
    ``b = K^2 / D * (1, 2, 1)``, ``a = (1, 2 (K^2 - 1) / D, (1 - sqrt(2) K + K^2) / D)``."""
    k = math.tan(math.pi * cutoff / 2)
    d = 1 + math.sqrt(2) * k + k * k
    b = np.array([1.0, 2.0, 1.0]) * (k * k / d)
    a = np.array([1.0, 2 * (k * k - 1) / d, (1 - math.sqrt(2) * k + k * k) / d])
    return b, a


def _filter(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``y_n = b0 x_n + b1 x_(n-1) + b2 x_(n-2) - a1 y_(n-1) - a2 y_(n-2)``, from rest."""
    fir = np.convolve(x, b)[: x.size]
    y = np.empty_like(fir)
    y1 = y2 = 0.0
    a1, a2 = float(a[1]), float(a[2])
    for n, value in enumerate(fir.tolist()):
        y0 = value - a1 * y1 - a2 * y2
        y[n] = y0
        y2, y1 = y1, y0
    return y


def smooth(x: np.ndarray, cutoff: float = CUTOFF) -> np.ndarray:
    """``x`` low-pass filtered forward and backward by :func:`butterworth` (zero phase), both
    passes from rest, with 6 zeros appended before the backward pass so that it starts on the
    forward pass's decay: the ``filtfilt`` of R's signal package, which workloopR uses, so that
    the same cycles are found. The first and last few samples carry the start-up transient."""
    b, a = butterworth(cutoff)
    x = np.asarray(x, dtype=float)
    forward = _filter(b, a, np.concatenate([x, np.zeros(2 * max(a.size, b.size))]))
    return _filter(b, a, forward[::-1])[::-1][: x.size]


class Peaks(NamedTuple):
    """Peaks of a smoothed length trace (0-based sample indices): the peak, the start of its
    rise and the end of its fall."""

    peak: np.ndarray
    start: np.ndarray
    end: np.ndarray


def find_peaks(smoothed: np.ndarray, min_run: int, *, flat: float = 0.0) -> Peaks:
    """The peaks of ``smoothed``: each run of at least ``min_run`` rising steps followed at
    once by a run of at least ``min_run`` falling steps (a step that neither rises nor falls
    ends a run); the peak is the first largest sample of the two runs. A step smaller than
    ``flat`` in size counts as the step before it (a first step as neither), so that a flat
    step at an extremum midway between two samples does not split its runs."""
    difference = np.diff(smoothed)
    step = np.sign(difference)
    small = np.abs(difference) < flat
    if small.any():
        before = np.maximum.accumulate(np.where(small, 0, np.arange(step.size)))
        step = np.where(small[before], 0.0, step[before])
    change = np.flatnonzero(np.diff(step) != 0) + 1
    run_start = np.concatenate([[0], change])
    run_length = np.diff(np.concatenate([run_start, [step.size]]))
    run_sign = step[run_start]
    peak, start, end = [], [], []
    for r in range(run_start.size - 1):
        if (
            run_sign[r] > 0
            and run_sign[r + 1] < 0
            and run_length[r] >= min_run
            and run_length[r + 1] >= min_run
        ):
            first = int(run_start[r])
            last = first + int(run_length[r] + run_length[r + 1])
            start.append(first)
            end.append(last)
            peak.append(first + int(np.argmax(smoothed[first : last + 1])))
    return Peaks(np.array(peak, dtype=int), np.array(start, dtype=int), np.array(end, dtype=int))


def cycle_boundaries(
    length_mm: np.ndarray,
    *,
    sample_frequency_Hz: float,
    cycle_frequency_Hz: float,
    definition: str = "lo",
) -> np.ndarray:
    """The cycle boundaries (0-based sample indices, increasing) of a length trace by
    ``definition`` (``"lo"``, ``"p2p"`` or ``"t2t"``; see the module's docstring): the peaks
    (:func:`find_peaks`, steps under :data:`FLAT_STEP` of the range flat) of the length
    smoothed (:func:`smooth`) relative to its first sample. Refused with
    :class:`~muscle_jax.errors.AnalysisError` where there is not one complete cycle."""
    if definition not in CYCLE_DEFINITIONS:
        raise AnalysisError(
            f"cycle definition {definition!r} is not one of "
            + ", ".join(repr(d) for d in CYCLE_DEFINITIONS)
        )
    length_mm = _checks.traces({"length_mm": length_mm})["length_mm"]
    fs = _checks.positive(sample_frequency_Hz, "sample_frequency_Hz", "Hz")
    f = _checks.positive(cycle_frequency_Hz, "cycle_frequency_Hz", "Hz")
    per_cycle = fs / f
    if per_cycle < MIN_SAMPLES_PER_CYCLE:
        raise AnalysisError(
            f"a cycle of {f:g} Hz at {fs:g} Hz sampling has {per_cycle:.3g} samples; at least "
            f"{MIN_SAMPLES_PER_CYCLE} are needed to find its peak and trough"
        )
    min_run = math.floor(0.25 * per_cycle) - 1
    smoothed = length_mm[0] + smooth(length_mm - length_mm[0])
    flat = FLAT_STEP * float(np.ptp(smoothed))
    peaks = find_peaks(smoothed, min_run, flat=flat)
    n = peaks.peak.size
    needed = 1 if definition == "t2t" else 2
    if n < needed:
        raise AnalysisError(
            f"too few cycles: the length has {n} peak(s) of at least {min_run} rising and "
            f"{min_run} falling samples, and one {definition!r} cycle needs {needed}"
        )
    if definition == "lo":
        middle = (peaks.start[1:-1] + peaks.peak[1:-1]) // 2
        return np.concatenate([[peaks.start[0]], middle, [peaks.peak[-1]]])
    if definition == "p2p":
        return peaks.peak
    return np.concatenate([peaks.start, [peaks.end[-1]]])


def loop_work_J(length_mm: np.ndarray, force_N: np.ndarray) -> float:
    """Net work (J) done by the muscle along the path of samples given: ``-sum (F_i + F_(i+1))
    / 2 * (L_(i+1) - L_i)`` with ``L`` in m; minus the loop's signed area for a closed path."""
    length_m = np.asarray(length_mm, dtype=float) / _MM_PER_M
    force = np.asarray(force_N, dtype=float)
    return float(-0.5 * np.sum((force[1:] + force[:-1]) * np.diff(length_m)))


def cycle_work_J(
    length_mm: np.ndarray,
    force_N: np.ndarray,
    boundaries: Sequence[int] | np.ndarray,
    *,
    convention: str = "closed",
) -> np.ndarray:
    """Net work (J) of each cycle between consecutive ``boundaries`` (sample indices), under
    ``convention`` (``"closed"``: from one boundary sample to the next, both included;
    ``"workloopr"``: from the sample after the opening boundary)."""
    _convention(convention)
    arrays = _checks.traces({"length_mm": length_mm, "force_N": force_N})
    length_mm, force_N = arrays["length_mm"], arrays["force_N"]
    skip = 1 if convention == "workloopr" else 0
    b = np.asarray(boundaries)
    if (
        b.ndim != 1
        or b.size < 2
        or not np.issubdtype(b.dtype, np.integer)
        or np.any(np.diff(b) < 1 + skip)
        or b[0] < 0
        or b[-1] >= length_mm.size
    ):
        raise AnalysisError(
            f"boundaries must be at least 2 increasing sample indices from 0 to "
            f"{length_mm.size - 1}, {1 + skip} or more apart, got {b.tolist()}"
        )
    return np.array(
        [
            loop_work_J(length_mm[b0 + skip : b1 + 1], force_N[b0 + skip : b1 + 1])
            for b0, b1 in zip(b[:-1].tolist(), b[1:].tolist(), strict=True)
        ]
    )


def shortening_velocity_m_per_s(time_s: np.ndarray, length_mm: np.ndarray) -> np.ndarray:
    """``v = -dL/dt`` (m/s, shortening positive) by central differences (one-sided at the
    ends)."""
    return -np.gradient(np.asarray(length_mm, dtype=float) / _MM_PER_M, time_s)


def instantaneous_power_W(
    time_s: np.ndarray, length_mm: np.ndarray, force_N: np.ndarray
) -> np.ndarray:
    """``P = F v`` (W) with ``v`` the shortening velocity (:func:`shortening_velocity_m_per_s`):
    positive while the muscle shortens under force."""
    return np.asarray(force_N, dtype=float) * shortening_velocity_m_per_s(time_s, length_mm)


def _workloopr_net_power_W(
    length_mm: np.ndarray, force_N: np.ndarray, b0: int, b1: int, fs: float
) -> float:
    """workloopR's net power of the cycle of samples ``b0 + 1 .. b1``: the mean over its
    samples but the first of ``F_i * v_i``, ``v_i = -(L_i - L_(i-1)) fs`` smoothed within the
    cycle."""
    length_m = length_mm[b0 + 1 : b1 + 1] / _MM_PER_M
    velocity = smooth(-np.diff(length_m) * fs)
    return float(np.mean(force_N[b0 + 2 : b1 + 1] * velocity))


def analyze_workloop(
    time_s: np.ndarray,
    length_mm: np.ndarray,
    force_N: np.ndarray,
    *,
    cycle_frequency_Hz: float,
    cycles: Iterable[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
) -> WorkLoop:
    """Work-loop analysis of a recording or simulated trace: the cycles by ``definition``, and
    for the 1-based ``cycles`` asked for (all when ``None``) their net work and net power under
    ``convention``, as the module's docstring defines them.

    ``time_s`` must be uniformly sampled; ``cycle_frequency_Hz`` is the frequency of the length
    cycle (the protocol's). Raises :class:`~muscle_jax.errors.AnalysisError` for mismatched or
    non-finite arrays, too few cycles, or ``cycles`` out of range.
    """
    arrays = _checks.traces({"time_s": time_s, "length_mm": length_mm, "force_N": force_N})
    time, length, force = arrays["time_s"], arrays["length_mm"], arrays["force_N"]
    _convention(convention)
    fs = _checks.sample_frequency(time, MIN_SAMPLES_PER_CYCLE)
    f = _checks.positive(cycle_frequency_Hz, "cycle_frequency_Hz", "Hz")
    boundaries = cycle_boundaries(
        length, sample_frequency_Hz=fs, cycle_frequency_Hz=f, definition=definition
    )
    total = boundaries.size - 1
    chosen = _chosen(cycles, total, definition)
    work = cycle_work_J(length, force, boundaries, convention=convention)
    selected = []
    for k in chosen:
        b0, b1 = int(boundaries[k - 1]), int(boundaries[k])
        if convention == "closed":
            power = float(work[k - 1]) * f
        else:
            power = _workloopr_net_power_W(length, force, b0, b1, fs)
        selected.append(Cycle(k, b0, b1, float(work[k - 1]), power))
    velocity = shortening_velocity_m_per_s(time, length)
    return WorkLoop(
        definition=definition,
        convention=convention,
        cycle_frequency_Hz=f,
        sample_frequency_Hz=fs,
        boundaries=boundaries,
        cycles=tuple(selected),
        time_s=time,
        length_mm=length,
        force_N=force,
        shortening_velocity_m_per_s=velocity,
        instantaneous_power_W=force * velocity,
    )


def _convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise AnalysisError(
            f"convention {convention!r} is not one of " + ", ".join(repr(c) for c in CONVENTIONS)
        )


def _chosen(cycles: Iterable[int] | None, total: int, definition: str) -> list[int]:
    """The 1-based cycle indices asked for, in increasing order, each in ``1..total``."""
    if cycles is None:
        return list(range(1, total + 1))
    chosen = list(cycles)
    if not chosen:
        raise AnalysisError("no cycles asked for: give at least one 1-based cycle index")
    for k in chosen:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise AnalysisError(f"cycle index {k!r} is not a whole number")
    bad = [int(k) for k in chosen if not 1 <= k <= total]
    if bad:
        raise AnalysisError(
            f"cycles {bad} are out of range: the recording has cycles 1 to {total} by the "
            f"{definition!r} definition"
        )
    return sorted({int(k) for k in chosen})
