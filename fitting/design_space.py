"""The candidate space of an experiment design (:mod:`fitting.design`): protocol objects in lab
units (s, mm, mm/s, Hz), as a design's manifest describes its trials, the traces they make
(:func:`protocol_of`), the regular grid of candidates around a muscle's optimum length
(:func:`candidate_grid`) and random draws from the same ranges (:func:`random_candidates`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from muscle_jax.elements import Muscle, optimum_mtc_length
from muscle_jax.errors import MuscleJaxError
from muscle_jax.protocols import SAMPLE_DT, Protocol
from muscle_jax.pulse_protocols import WorkLoop, work_loop

#: Recording after stimulation ends (s), as the paper's protocols.
RELAXATION_S = 0.1


# --- protocols from their manifest objects ---------------------------------------------------


def _gate(t, on: float, off: float) -> np.ndarray:
    eps = 1e-9
    return ((t >= on - eps) & (t < off - eps)).astype(float)


def _grid(t_end: float, sample_dt: float) -> np.ndarray:
    return np.arange(round(t_end / sample_dt) + 1) * sample_dt


def protocol_of(spec: Mapping[str, Any], *, sample_dt: float = SAMPLE_DT) -> Protocol:
    """The :class:`~muscle_jax.protocols.Protocol` a manifest protocol object describes (lab
    units: s, mm, mm/s, Hz), sampled every ``sample_dt`` s from 0 to its ``t_end_s``.

    Kinds: ``"isometric"`` (``l_m_mm``); ``"isokinetic"`` (one ramp: ``l_m_start_mm``,
    ``start_s``, ``velocity_mm_s``, ``duration_s``); ``"ramp_sequence"`` (``l_m_start_mm`` and
    ``ramps``, a list of ``{start_s, velocity_mm_s, duration_s}``); ``"sinusoid"``
    (``l_m_mm + amplitude_mm sin(2 pi frequency_Hz (t - start_s))`` for ``cycles`` whole
    cycles); all with the stimulation gate on ``[stim_on_s, stim_off_s)``. ``"work_loop"``: the
    fields of :class:`muscle_jax.pulse_protocols.WorkLoop` and ``l_m_mean_mm``.
    """
    kind = spec.get("kind")
    if kind == "work_loop":
        fields = {f.name for f in dataclasses.fields(WorkLoop)} - {"l_m_mean"}
        loop = WorkLoop(
            **{k: v for k, v in spec.items() if k in fields}, l_m_mean=spec["l_m_mean_mm"]
        )
        return work_loop(loop, sample_dt=sample_dt)
    t_end = spec.get("t_end_s", spec.get("stim_off_s", 0.0) + RELAXATION_S)
    t = _grid(t_end, sample_dt)
    if kind == "isometric":
        l_m = np.full_like(t, spec["l_m_mm"])
    elif kind in ("isokinetic", "ramp_sequence"):
        ramps = spec["ramps"] if kind == "ramp_sequence" else [spec]
        l_m = np.full_like(t, spec["l_m_start_mm"])
        for r in ramps:
            l_m += r["velocity_mm_s"] * np.clip(t - r["start_s"], 0.0, r["duration_s"])
    elif kind == "sinusoid":
        f, start = spec["frequency_Hz"], spec["start_s"]
        phase = np.clip(f * (t - start), 0.0, spec["cycles"])
        l_m = spec["l_m_mm"] + spec["amplitude_mm"] * np.sin(2 * np.pi * phase)
    else:
        raise MuscleJaxError(f"unknown protocol kind {kind!r} in a design")
    return Protocol(t, l_m, _gate(t, spec["stim_on_s"], spec["stim_off_s"]), sample_dt)


def _isokinetic(l0, velocity, amplitude, *, start, after, stim_on) -> dict[str, Any]:
    duration = amplitude / abs(velocity)
    off = start + duration + after
    return {
        "kind": "isokinetic",
        "velocity_mm_s": float(velocity),
        "duration_s": float(duration),
        "amplitude_mm": float(amplitude),
        "start_s": float(start),
        "after_s": float(after),
        "stim_on_s": float(stim_on),
        "stim_off_s": float(off),
        "l_m_start_mm": float(l0 - 0.5 * velocity * duration),
        "t_end_s": float(off + RELAXATION_S),
    }


def _sequence(l0, first, second, amplitude, hold, after) -> dict[str, Any]:
    """Two ramps of ``amplitude`` mm (velocities ``first``, ``second`` mm/s, opposite signs)
    with ``hold`` s between them, centred on ``l0``."""
    start, d1, d2 = 0.1, amplitude / abs(first), amplitude / abs(second)
    ramps = [
        {"start_s": start, "velocity_mm_s": float(first), "duration_s": float(d1)},
        {"start_s": start + d1 + hold, "velocity_mm_s": float(second), "duration_s": float(d2)},
    ]
    off = start + d1 + hold + d2 + after
    return {
        "kind": "ramp_sequence",
        "l_m_start_mm": float(l0 - 0.5 * math.copysign(amplitude, first)),
        "ramps": ramps,
        "hold_s": float(hold),
        "after_s": float(after),
        "stim_on_s": 0.05,
        "stim_off_s": float(off),
        "t_end_s": float(off + RELAXATION_S),
    }


def _sinusoid(l0, frequency, amplitude, duration) -> dict[str, Any]:
    cycles = max(1, round(frequency * duration))
    start = 0.15
    off = start + cycles / frequency + 0.05
    return {
        "kind": "sinusoid",
        "l_m_mm": float(l0),
        "frequency_Hz": float(frequency),
        "amplitude_mm": float(amplitude),
        "cycles": int(cycles),
        "start_s": start,
        "stim_on_s": 0.05,
        "stim_off_s": float(off),
        "t_end_s": float(off + RELAXATION_S),
    }


def _work_loop(l0, frequency, amplitude, phase, pulses) -> dict[str, Any]:
    return {
        "kind": "work_loop",
        "frequency_Hz": float(frequency),
        "amplitude_mm": float(amplitude),
        "cycles": 2,
        "phase": float(phase),
        "pulses_per_cycle": int(pulses),
        "pulse_rate_Hz": 300.0,
        "pulse_width_ms": 0.5,
        "rest_before_s": 0.1,
        "rest_after_s": 0.1,
        "l_m_mean_mm": float(l0),
    }


def _isometric(l_m, duration) -> dict[str, Any]:
    off = 0.05 + duration
    return {
        "kind": "isometric",
        "l_m_mm": float(l_m),
        "stim_on_s": 0.05,
        "stim_off_s": float(off),
        "t_end_s": float(off + RELAXATION_S),
    }


#: The candidate space (lab units), each axis the values of the regular grid and the range
#: that random candidates are drawn from (log-uniform for the positive axes marked so).
SPEEDS_MM_S = (4.0, 8.0, 15.0, 27.0, 40.0, 60.0, 100.0, 150.0, 250.0, 400.0)
AMPLITUDES_MM = (0.5, 1.0, 2.0, 4.0, 6.0)
CENTRE_OFFSETS_MM = (-2.0, 0.0, 2.0)
AFTER_S = (0.05, 0.2, 0.6)
LEADS_S = (0.05, 0.15)
SINE_HZ = (1.0, 2.0, 5.0, 10.0, 20.0, 35.0, 50.0, 75.0, 100.0, 150.0, 200.0)
SINE_MM = (0.05, 0.1, 0.25, 0.5)
LOOP_HZ = (2.0, 4.0, 6.0, 8.0, 12.0)
#: Ramps shorter than this (s) are not offered: a few samples of the 1 kHz recording.
MIN_RAMP_S = 0.002
#: The longest recording (s) of a candidate of the space: a ramp sequence of two 4 mm ramps at
#: 8 mm/s (0.5 s each) after 0.1 s, a 0.2 s hold, a 0.3 s after-period and :data:`RELAXATION_S`.
LONGEST_S = 1.7
#: The shortest (s): a 2 ms ramp 0.1 s in, a 0.05 s after-period and :data:`RELAXATION_S`.
SHORTEST_S = 0.25


def candidate_grid(muscle: Muscle) -> list[dict[str, Any]]:
    """The regular grid of candidate protocols around the optimum MTC length of ``muscle``
    (:func:`protocol_of` describes each kind):

    - single ramps (shortening and stretch) at :data:`SPEEDS_MM_S` over :data:`AMPLITUDES_MM`
      (steps down to :data:`MIN_RAMP_S`), centred :data:`CENTRE_OFFSETS_MM` from the optimum,
      after-periods :data:`AFTER_S`, stimulation from :data:`LEADS_S` before the ramp;
    - stretch-shortening and shortening-stretch sequences, holds 0, 50 and 200 ms;
    - small sinusoids at :data:`SINE_HZ` (1-200 Hz) of :data:`SINE_MM` during a tetanus;
    - work loops at :data:`LOOP_HZ`, phases 0-0.875, 2-8 pulses a cycle;
    - isometric contractions at nine lengths, stimulated 0.2, 0.6 or 1.1 s.
    """
    l_opt = float(optimum_mtc_length(muscle))
    out: list[dict[str, Any]] = []
    for speed, sign, amp, off, after, lead in itertools.product(
        SPEEDS_MM_S, (-1.0, 1.0), AMPLITUDES_MM, CENTRE_OFFSETS_MM, AFTER_S, LEADS_S
    ):
        if MIN_RAMP_S <= amp / speed <= 0.5:
            spec = _isokinetic(
                l_opt + off, sign * speed, amp, start=0.05 + lead, after=after, stim_on=0.05
            )
            out.append(spec)
    for v1, v2, amp, hold, after in itertools.product(
        (8.0, 27.0, 60.0, 150.0),
        (8.0, 27.0, 60.0, 150.0),
        (1.0, 2.0, 4.0),
        (0.0, 0.05, 0.2),
        (0.05, 0.3),
    ):
        out.append(_sequence(l_opt, v1, -v2, amp, hold, after))
        out.append(_sequence(l_opt, -v1, v2, amp, hold, after))
    for f, amp, off, duration in itertools.product(SINE_HZ, SINE_MM, CENTRE_OFFSETS_MM, (0.2, 0.6)):
        out.append(_sinusoid(l_opt + off, f, amp, duration))
    for f, amp, phase, pulses in itertools.product(
        LOOP_HZ, (0.5, 1.0, 2.0), np.arange(8) / 8, (2, 4, 8)
    ):
        out.append(_work_loop(l_opt, f, amp, phase, pulses))
    for off, duration in itertools.product(np.linspace(-4.0, 4.0, 9), (0.2, 0.6, 1.1)):
        out.append(_isometric(l_opt + off, duration))
    return out


def random_candidates(muscle: Muscle, n: int, *, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` candidates drawn from the ranges of :func:`candidate_grid` (speeds, amplitudes,
    frequencies log-uniform; the rest uniform): 60 % single ramps, 15 % sequences, 15 %
    sinusoids, 10 % work loops."""
    rng = np.random.default_rng(seed)
    l_opt = float(optimum_mtc_length(muscle))

    def log_uniform(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    out: list[dict[str, Any]] = []
    while len(out) < n:
        u = rng.uniform()
        if u < 0.6:
            speed = log_uniform(SPEEDS_MM_S[0], SPEEDS_MM_S[-1])
            amp = log_uniform(AMPLITUDES_MM[0], AMPLITUDES_MM[-1])
            if not MIN_RAMP_S <= amp / speed <= 0.5:
                continue
            out.append(
                _isokinetic(
                    l_opt + rng.uniform(-2.0, 2.0),
                    rng.choice((-1.0, 1.0)) * speed,
                    amp,
                    start=0.05 + rng.uniform(*LEADS_S),
                    after=rng.uniform(AFTER_S[0], AFTER_S[-1]),
                    stim_on=0.05,
                )
            )
        elif u < 0.75:
            sign = rng.choice((-1.0, 1.0))
            out.append(
                _sequence(
                    l_opt,
                    sign * log_uniform(8.0, 150.0),
                    -sign * log_uniform(8.0, 150.0),
                    rng.uniform(1.0, 4.0),
                    rng.uniform(0.0, 0.2),
                    rng.uniform(0.05, 0.3),
                )
            )
        elif u < 0.9:
            out.append(
                _sinusoid(
                    l_opt + rng.uniform(-2.0, 2.0),
                    log_uniform(SINE_HZ[0], SINE_HZ[-1]),
                    log_uniform(SINE_MM[0], SINE_MM[-1]),
                    rng.uniform(0.2, 0.6),
                )
            )
        else:
            out.append(
                _work_loop(
                    l_opt,
                    rng.uniform(LOOP_HZ[0], LOOP_HZ[-1]),
                    rng.uniform(0.5, 2.0),
                    rng.uniform(0.0, 0.95),
                    int(rng.integers(2, 9)),
                )
            )
    return out


def most_design_trials(
    candidates: int, *, trials: int | None = None, seconds: float | None = None
) -> int:
    """The most trials a design chosen from ``candidates`` of this space can hold: ``trials``,
    or as many recordings of the shortest (:data:`SHORTEST_S`) as fit in ``seconds``; at most
    ``candidates`` (each candidate is chosen at most once)."""
    if trials is not None:
        return min(trials, candidates)
    if seconds is None:
        raise MuscleJaxError("give the number of trials or the recording-time budget")
    return min(candidates, math.floor(seconds / SHORTEST_S))


def most_design_samples(
    candidates: int, *, trials: int | None = None, seconds: float | None = None
) -> int:
    """The most samples (at :data:`~muscle_jax.protocols.SAMPLE_DT`) a design chosen from
    ``candidates`` of this space can hold: :func:`most_design_trials` of the longest recording
    (:data:`LONGEST_S`), and with a recording-time budget of ``seconds``, at most that time's
    samples plus one per trial."""
    n = most_design_trials(candidates, trials=trials, seconds=seconds)
    longest = round(LONGEST_S / SAMPLE_DT) + 1
    if seconds is None:
        return n * longest
    return min(n * longest, round(seconds / SAMPLE_DT) + n)


def duration_s(spec: Mapping[str, Any]) -> float:
    """The recording time of a protocol object (s)."""
    if spec.get("kind") == "work_loop":
        return spec["rest_before_s"] + spec["cycles"] / spec["frequency_Hz"] + spec["rest_after_s"]
    return float(spec["t_end_s"])
