"""Pulse-driven protocols: work loops (Josephson 1985), twitches and tetani.

Each builder returns a :class:`~muscle_jax.protocols.Protocol` whose stimulation is the
excitation gate of its pulses (:func:`muscle_jax.activation.excitation_gate`: each pulse opens
the gate for ``T_e`` = 10 ms). The pulses themselves are a :class:`PulseTrain` of exact onset
times (s) and one width; on the protocol's grid a pulse starts at the first sample at or after
its onset and covers ``max(1, round(width / sample_dt))`` samples, so that a pulse narrower than
the sample interval (DMC's 0.2 ms at 1 kHz) still counts, as one sample.

**Work loop** (:class:`WorkLoop`): after ``rest_before_s`` at the mean MTC length ``L_mean``,
``cycles`` length cycles of frequency ``f`` and amplitude ``A`` (zero to peak: half the
peak-to-peak excursion, as the ``amplitude`` of DMC's ``Sine Wave`` command, docs/ddf.md), then
``rest_after_s`` at ``L_mean``. With the cycle phase ``theta = f (t - rest_before_s)`` (its
fractional part), zero at ``L_mean`` going into lengthening, as DMC's sine starts:

- ``"sine"``: ``L = L_mean + A sin(2 pi theta)``: lengthening on ``[0, 1/4)`` and ``[3/4, 1)``,
  shortening on ``(1/4, 3/4)``;
- ``"sawtooth"`` with lengthening fraction ``r``: ``L`` rises linearly from ``L_mean`` to
  ``L_mean + A`` over ``theta`` in ``[0, r/2]``, falls linearly to ``L_mean - A`` until
  ``1 - r/2`` (shortening for the fraction ``1 - r`` of the cycle) and rises back to ``L_mean``
  at ``1``; ``r = 1/2`` is a triangle wave.

In each cycle ``c`` (0-based) ``pulses_per_cycle`` pulses of ``pulse_width_ms`` start at
``rest_before_s + (c + phase) / f + i / pulse_rate_Hz``, ``i = 0 ..``, so that ``phase`` is
the first pulse's onset after the cycle's start as a fraction of the cycle: the
``stim_phase_cycle`` that the ``.ddf`` importer reads from a recording (docs/ddf.md).

**Twitch**: one pulse at ``stim_on`` at a constant MTC length. **Tetanus**: pulses at
``stim_on + i / rate``, ``i = 0 .. floor(rate x duration) - 1`` (the count DMC and workloopR
give a ``Stimulus-Tetanus``), at a constant MTC length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from muscle_jax.activation import excitation_gate
from muscle_jax.analysis import workloop as workloop_analysis
from muscle_jax.elements import Muscle
from muscle_jax.errors import ProtocolError
from muscle_jax.models import Model, Params
from muscle_jax.protocols import SAMPLE_DT, STIM_ON, Protocol, _grid, _mid_length, stack
from muscle_jax.schemes import DEFAULT_SCHEME
from muscle_jax.sharding import gather
from muscle_jax.simulate import DEFAULT_DT, Trace
from muscle_jax.status import SolverStatus, solver_status
from muscle_jax.sweep import sweep

#: The waveforms of a work loop's length cycle.
WAVEFORMS = ("sine", "sawtooth")
#: Fewest samples per length cycle (the work-loop analysis needs them to find a cycle's peaks).
MIN_SAMPLES_PER_CYCLE = workloop_analysis.MIN_SAMPLES_PER_CYCLE
#: Defaults of a twitch or tetanus: the paper's 0.5 ms pulses and a 0.2 s relaxation.
PULSE_WIDTH_MS = 0.5
RELAXATION_S = 0.2
#: Slack on comparisons of times (s): a time this close to a sample is on it.
_EPS = 1e-9


def _number(value: Any, what: str, unit: str, *, low: float, strict: bool = True) -> float:
    """``value`` as a float if it is a finite number above ``low`` (or at least ``low`` when not
    ``strict``); otherwise a one-line :class:`ProtocolError` naming ``what``."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ProtocolError(f"{what} must be a finite number {bound}{unit}, got {value!r}")
    return float(value)


def _whole(value: Any, what: str, *, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ProtocolError(f"{what} must be a whole number >= {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class PulseTrain:
    """Stimulation pulses: exact onset times (s, increasing) and one width (ms)."""

    onsets_s: tuple[float, ...]
    width_ms: float

    def __post_init__(self):
        _number(self.width_ms, "pulse width_ms", " ms", low=0.0)
        onsets = np.asarray(self.onsets_s, dtype=float)
        if onsets.ndim != 1 or not np.all(np.isfinite(onsets)) or np.any(onsets < 0):
            raise ProtocolError("pulse onsets_s must be finite times >= 0 s")
        if np.any(np.diff(onsets) <= 0):
            raise ProtocolError("pulse onsets_s must be increasing")

    def samples(self, n: int, sample_dt: float) -> np.ndarray:
        """The train on a grid of ``n`` samples every ``sample_dt`` s: 1.0 on a pulse's samples,
        from the first sample at or after its onset, ``max(1, round(width / sample_dt))`` of
        them (cut at the end of the grid), 0.0 elsewhere."""
        first = np.ceil(np.asarray(self.onsets_s, dtype=float) / sample_dt - _EPS).astype(int)
        width = max(1, round(self.width_ms * 1e-3 / sample_dt))
        train = np.zeros(n)
        for k in first[first < n].tolist():
            train[k : k + width] = 1.0
        return train

    def gate(self, n: int, sample_dt: float) -> np.ndarray:
        """The excitation gate of :meth:`samples`
        (:func:`~muscle_jax.activation.excitation_gate`)."""
        return excitation_gate(self.samples(n, sample_dt), sample_dt)


def pulse_times(start_s: float, count: int, rate_Hz: float) -> tuple[float, ...]:
    """Onsets of ``count`` pulses at ``rate_Hz`` from ``start_s``: ``start_s + i / rate_Hz``."""
    return tuple(float(start_s + i / rate_Hz) for i in range(count))


@dataclass(frozen=True)
class WorkLoop:
    """A work loop: length cycles with phased pulse trains (the module's docstring defines them).

    Attributes:
      frequency_Hz: cycle frequency ``f`` (Hz).
      amplitude_mm: amplitude ``A`` (mm), zero to peak: half the peak-to-peak excursion, as
        DMC's ``Sine Wave`` amplitude.
      cycles: number of length cycles.
      waveform: ``"sine"`` or ``"sawtooth"``.
      lengthening_fraction: the fraction ``r`` of a sawtooth cycle spent lengthening, in
        ``(0, 1)`` (ignored for a sine, whose half is).
      phase: the first pulse's onset after each cycle's start, as a fraction of the cycle, in
        ``[0, 1)``; the cycle starts at ``L_mean`` going into lengthening.
      pulses_per_cycle: pulses in each cycle's train (0: a passive loop).
      pulse_rate_Hz: pulse rate within a train (Hz).
      pulse_width_ms: width of each pulse (ms).
      rest_before_s, rest_after_s: time at ``L_mean`` before the first and after the last cycle
        (s).
      l_m_mean: mean MTC length ``L_mean`` (mm); None: the muscle's optimum MTC length
        (:func:`muscle_jax.elements.optimum_mtc_length`), as the ramps of
        :mod:`muscle_jax.protocols`.
    """

    frequency_Hz: float = 4.0
    amplitude_mm: float = 1.0
    cycles: int = 4
    waveform: str = "sine"
    lengthening_fraction: float = 0.5
    phase: float = 0.2
    pulses_per_cycle: int = 4
    pulse_rate_Hz: float = 300.0
    pulse_width_ms: float = 0.2
    rest_before_s: float = 0.1
    rest_after_s: float = 0.1
    l_m_mean: float | None = None

    def __post_init__(self):
        _number(self.frequency_Hz, "work loop frequency_Hz", " Hz", low=0.0)
        _number(self.amplitude_mm, "work loop amplitude_mm", " mm", low=0.0)
        _whole(self.cycles, "work loop cycles", low=1)
        if self.waveform not in WAVEFORMS:
            raise ProtocolError(
                f"work loop waveform must be one of {', '.join(WAVEFORMS)}, got {self.waveform!r}"
            )
        fraction = _number(self.lengthening_fraction, "work loop lengthening_fraction", "", low=0)
        if fraction >= 1:
            raise ProtocolError(f"work loop lengthening_fraction must be < 1, got {fraction!r}")
        phase = _number(
            self.phase, "work loop phase", " (fraction of a cycle)", low=0, strict=False
        )
        if phase >= 1:
            raise ProtocolError(f"work loop phase must be < 1 (fraction of a cycle), got {phase!r}")
        pulses = _whole(self.pulses_per_cycle, "work loop pulses_per_cycle", low=0)
        rate = _number(self.pulse_rate_Hz, "work loop pulse_rate_Hz", " Hz", low=0.0)
        width = _number(self.pulse_width_ms, "work loop pulse_width_ms", " ms", low=0.0)
        for name in ("rest_before_s", "rest_after_s"):
            _number(getattr(self, name), f"work loop {name}", " s", low=0.0, strict=False)
        if self.l_m_mean is not None:
            _number(self.l_m_mean, "work loop l_m_mean", " mm", low=0.0)
        if pulses > 1 and width * 1e-3 >= 1 / rate:
            raise ProtocolError(
                f"work loop pulse_width_ms {width:g} ms is not shorter than the interval "
                f"{1e3 / rate:.4g} ms between pulses at pulse_rate_Hz {rate:g}"
            )
        train = (pulses - 1) / rate + width * 1e-3 if pulses else 0.0
        if train > 1 / self.frequency_Hz:
            raise ProtocolError(
                f"work loop pulses_per_cycle {pulses} at {rate:g} Hz last {train * 1e3:.4g} ms, "
                f"longer than one cycle of {1e3 / self.frequency_Hz:.4g} ms"
            )

    @property
    def period_s(self) -> float:
        """One cycle, ``1 / f`` (s)."""
        return 1.0 / self.frequency_Hz

    @property
    def t_end(self) -> float:
        """End of the recording (s): rests and cycles."""
        return self.rest_before_s + self.cycles * self.period_s + self.rest_after_s

    def cycle_starts_s(self) -> np.ndarray:
        """The ``cycles + 1`` cycle boundaries (s): ``rest_before_s + k / f``."""
        return self.rest_before_s + np.arange(self.cycles + 1) * self.period_s

    def pulses(self) -> PulseTrain:
        """Every cycle's train: onsets ``rest_before_s + (c + phase) / f + i / pulse_rate_Hz``."""
        onsets: list[float] = []
        for c in range(self.cycles):
            start = self.rest_before_s + (c + self.phase) * self.period_s
            onsets += pulse_times(start, self.pulses_per_cycle, self.pulse_rate_Hz)
        return PulseTrain(tuple(onsets), self.pulse_width_ms)

    def excursion(self, theta: np.ndarray) -> np.ndarray:
        """``(L - L_mean) / A`` at cycle phase ``theta`` (cycles from the first start; 0 outside
        ``[0, cycles]``), by the waveform (module's docstring)."""
        theta = np.asarray(theta, dtype=float)
        within = (theta >= 0) & (theta <= self.cycles)
        x = np.mod(theta, 1.0)
        if self.waveform == "sine":
            shape = np.sin(2 * np.pi * x)
        else:
            half = 0.5 * self.lengthening_fraction
            shape = np.where(
                x < half,
                x / half,
                np.where(x < 1 - half, 1 - 2 * (x - half) / (1 - 2 * half), (x - 1) / half),
            )
        return np.where(within, shape, 0.0)


def work_loop(
    loop: WorkLoop, *, muscle: Muscle | None = None, sample_dt: float = SAMPLE_DT
) -> Protocol:
    """The :class:`~muscle_jax.protocols.Protocol` of a :class:`WorkLoop`: its length
    ``L_mean + A`` :meth:`WorkLoop.excursion` and the excitation gate of its
    :meth:`WorkLoop.pulses`, on a grid of ``sample_dt`` (s) from 0 to ``loop.t_end``.

    ``L_mean`` defaults to the optimum MTC length of ``muscle`` (the rat GM set if none). A cycle
    must span at least :data:`MIN_SAMPLES_PER_CYCLE` samples, and ``L_mean - A`` must be
    positive (:class:`~muscle_jax.errors.ProtocolError` otherwise).
    """
    per_cycle = loop.period_s / sample_dt
    if per_cycle < MIN_SAMPLES_PER_CYCLE:
        raise ProtocolError(
            f"work loop frequency_Hz {loop.frequency_Hz:g}: a cycle spans {per_cycle:.3g} "
            f"samples of {sample_dt:g} s; at least {MIN_SAMPLES_PER_CYCLE} are needed"
        )
    mean = _mid_length(loop.l_m_mean, muscle)
    if mean - loop.amplitude_mm <= 0:
        raise ProtocolError(
            f"work loop amplitude_mm {loop.amplitude_mm:g} takes the MTC from its mean length "
            f"{mean:g} mm to a non-positive length"
        )
    t = _grid(loop.t_end, sample_dt)
    theta = loop.frequency_Hz * (t - loop.rest_before_s)
    l_m = mean + loop.amplitude_mm * loop.excursion(theta)
    return Protocol(t, l_m, loop.pulses().gate(len(t), sample_dt), sample_dt)


def _constant_length(l_m: float | None, muscle: Muscle | None) -> float:
    if l_m is None:
        return _mid_length(None, muscle)
    return _number(l_m, "MTC length", " mm", low=0.0)


def twitch(
    l_m: float | None = None,
    *,
    stim_on: float = STIM_ON,
    pulse_width_ms: float = PULSE_WIDTH_MS,
    relaxation_s: float = RELAXATION_S,
    muscle: Muscle | None = None,
    sample_dt: float = SAMPLE_DT,
) -> Protocol:
    """An isometric twitch at MTC length ``l_m`` (mm; None: the optimum MTC length of
    ``muscle``): one pulse of ``pulse_width_ms`` at ``stim_on`` (s), then ``relaxation_s``.

    The gate is open for ``T_e`` (10 ms): ``q`` peaks at ``1 - exp(-T_e / tau_rise)``
    (:mod:`muscle_jax.activation`)."""
    length = _constant_length(l_m, muscle)
    _number(stim_on, "twitch stim_on", " s", low=0.0, strict=False)
    _number(relaxation_s, "twitch relaxation_s", " s", low=0.0)
    train = PulseTrain((float(stim_on),), pulse_width_ms)
    t = _grid(stim_on + relaxation_s, sample_dt)
    return Protocol(t, np.full_like(t, length), train.gate(len(t), sample_dt), sample_dt)


def tetanus_pulses(rate_Hz: float, duration_s: float, stim_on: float = STIM_ON) -> int:
    """Pulses of a tetanus: ``floor(rate x duration)`` (DMC's and workloopR's count), at least
    one."""
    rate = _number(rate_Hz, "tetanus rate_Hz", " Hz", low=0.0)
    duration = _number(duration_s, "tetanus duration_s", " s", low=0.0)
    _number(stim_on, "tetanus stim_on", " s", low=0.0, strict=False)
    count = math.floor(rate * duration + _EPS)
    if count < 1:
        raise ProtocolError(
            f"a tetanus of {duration:g} s at {rate:g} Hz holds no pulse (rate_Hz x duration_s "
            "must be at least 1)"
        )
    return count


def tetanus(
    l_m: float | None,
    rate_Hz: float,
    duration_s: float,
    *,
    stim_on: float = STIM_ON,
    pulse_width_ms: float = PULSE_WIDTH_MS,
    relaxation_s: float = RELAXATION_S,
    muscle: Muscle | None = None,
    sample_dt: float = SAMPLE_DT,
) -> Protocol:
    """An isometric tetanus at MTC length ``l_m`` (mm; None: the optimum MTC length of
    ``muscle``): :func:`tetanus_pulses` pulses at ``rate_Hz`` from ``stim_on`` (s), then
    ``relaxation_s`` after the train's ``duration_s``.

    A rate above ``1 / T_e`` (100 Hz) leaves the gate unbroken (a fused tetanus); a slower one
    closes it for ``1 / rate - T_e`` between pulses (unfused)."""
    length = _constant_length(l_m, muscle)
    count = tetanus_pulses(rate_Hz, duration_s, stim_on)
    _number(relaxation_s, "tetanus relaxation_s", " s", low=0.0)
    train = PulseTrain(pulse_times(stim_on, count, rate_Hz), pulse_width_ms)
    t = _grid(stim_on + duration_s + relaxation_s, sample_dt)
    return Protocol(t, np.full_like(t, length), train.gate(len(t), sample_dt), sample_dt)


def pad_with_rest(protocol: Protocol, samples: int) -> Protocol:
    """``protocol`` lengthened to ``samples`` samples by rest: the last MTC length held, no
    stimulation. A simulation is causal, so the samples it had are unchanged."""
    n = len(protocol.time)
    if samples < n:
        raise ProtocolError(f"cannot pad a protocol of {n} samples to {samples}")
    extra = samples - n
    time = np.concatenate(
        [protocol.time, protocol.time[-1] + protocol.sample_dt * np.arange(1, extra + 1)]
    )
    return Protocol(
        time,
        np.concatenate([protocol.l_m, np.full(extra, protocol.l_m[-1])]),
        np.concatenate([protocol.stimulation, np.zeros(extra)]),
        protocol.sample_dt,
    )


def cycle_boundaries(loop: WorkLoop, sample_dt: float) -> np.ndarray:
    """Sample indices of the cycle boundaries of ``loop`` on a grid of ``sample_dt`` (s): the
    samples nearest :meth:`WorkLoop.cycle_starts_s`. Where a cycle is a whole number of samples
    each boundary is at ``L_mean`` and the loop closes; otherwise within half a sample."""
    return np.round(loop.cycle_starts_s() / sample_dt).astype(int)


def analyze_simulated(
    loop: WorkLoop, protocol: Protocol, force_N: np.ndarray
) -> workloop_analysis.WorkLoop:
    """The work-loop analysis of a simulation of ``work_loop(loop)``: its cycles are the
    protocol's own (:func:`cycle_boundaries`, L0 to L0), not found from the length, and each
    one's net work ``W_k`` (J) and net power ``W_k f`` (W) are those of
    :mod:`muscle_jax.analysis.workloop` (the closed loop's trapezoidal sum)."""
    time = np.asarray(protocol.time, dtype=float)
    length = np.asarray(protocol.l_m, dtype=float)
    force = np.asarray(force_N, dtype=float)
    boundaries = cycle_boundaries(loop, protocol.sample_dt)
    work = workloop_analysis.cycle_work_J(length, force, boundaries)
    cycles = tuple(
        workloop_analysis.Cycle(k + 1, int(b0), int(b1), float(w), float(w) * loop.frequency_Hz)
        for k, (b0, b1, w) in enumerate(zip(boundaries[:-1], boundaries[1:], work, strict=True))
    )
    velocity = workloop_analysis.shortening_velocity_m_per_s(time, length)
    return workloop_analysis.WorkLoop(
        definition="lo",
        convention="closed",
        cycle_frequency_Hz=loop.frequency_Hz,
        sample_frequency_Hz=1.0 / protocol.sample_dt,
        boundaries=boundaries,
        cycles=cycles,
        time_s=time,
        length_mm=length,
        force_N=force,
        shortening_velocity_m_per_s=velocity,
        instantaneous_power_W=force * velocity,
    )


class WorkLoopSweep(NamedTuple):
    """Work loops simulated together (:func:`workloop_sweep`): each loop's protocol (unpadded),
    its analysis (:func:`analyze_simulated`), the batched traces (padded to the longest) and the
    solver status of them all (a contraction named ``"work loop 1"`` and so on)."""

    protocols: list[Protocol]
    analyses: list[workloop_analysis.WorkLoop]
    traces: Trace
    status: SolverStatus


def workloop_sweep(
    model: str | Model,
    params: Params,
    loops: list[WorkLoop],
    *,
    dt: float = DEFAULT_DT,
    sample_dt: float = SAMPLE_DT,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> WorkLoopSweep:
    """Work loops simulated in one vmapped call (:func:`muscle_jax.sweep`), like the velocities
    of :func:`muscle_jax.isokinetic_sweep`.

    Loops of different lengths (frequencies, cycles, rests) are padded with rest to the longest
    (:func:`pad_with_rest`); the simulation being causal, the padding changes nothing before it,
    so each loop's cycles are analysed on its own samples. ``scheme``: the integration scheme
    (:func:`muscle_jax.simulate`).
    """
    if not loops:
        raise ProtocolError("no work loops to simulate")
    protocols = [work_loop(loop, muscle=params.muscle, sample_dt=sample_dt) for loop in loops]
    longest = max(len(p.time) for p in protocols)
    batch = stack([pad_with_rest(p, longest) for p in protocols])
    traces = sweep(model, params, batch, dt=dt, dtype=jnp.float64, mesh=mesh, scheme=scheme)
    force = gather(traces.F)
    analyses = [
        analyze_simulated(loop, p, force[i, : len(p.time)])
        for i, (loop, p) in enumerate(zip(loops, protocols, strict=True))
    ]
    status = solver_status(traces, [f"work loop {i + 1}" for i in range(len(loops))])
    return WorkLoopSweep(protocols, analyses, traces, status)


__all__ = [
    "PulseTrain",
    "WorkLoop",
    "WorkLoopSweep",
    "analyze_simulated",
    "cycle_boundaries",
    "pad_with_rest",
    "pulse_times",
    "tetanus",
    "tetanus_pulses",
    "twitch",
    "work_loop",
    "workloop_sweep",
]
