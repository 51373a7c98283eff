"""Protocols: the MTC length and stimulation traces a contraction is driven by.

A :class:`Protocol` holds both traces sampled on a uniform grid (s, mm, stimulation in ``[0, 1]``).
The simulator integrates on a finer step ``dt`` inside each sample interval: length is
interpolated linearly, stimulation held from the left sample, and the outputs come back at the
protocol's sample times, like a recording.

Defaults are the paper's (Sect. 3–4): stimulation from 0.05 s, isokinetic ramps of 0.1 s starting
at 0.1 s and centred on the optimum MTC length (CE near optimum at mid-ramp), an isometric
after-period of 0.05 s (stimulation ends at 0.25 s for a default ramp, as in Fig. 2), then 0.1 s of
relaxation: a 0.35 s contraction.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import numpy as np

from muscle_jax.activation import excitation_gate
from muscle_jax.elements import Muscle, optimum_mtc_length
from muscle_jax.errors import ProtocolError

#: Sample interval of the built-in protocols (s): 1 kHz, the rate of the reference recordings.
SAMPLE_DT = 1e-3
#: The range of sample intervals a protocol may have (s): 1 us to 1 s.
MIN_SAMPLE_DT = 1e-6
MAX_SAMPLE_DT = 1.0
#: Stimulation onset (s) and the pulse train of the experiments: 100 Hz, 0.5 ms pulses.
STIM_ON = 0.05
PULSE_RATE_HZ = 100.0
PULSE_WIDTH = 0.5e-3


@dataclass(frozen=True)
class Protocol:
    """MTC length and stimulation on a uniform grid.

    Attributes:
      time: sample times (s), ``time[k] = time[0] + k sample_dt``.
      l_m: MTC length at each sample (mm).
      stimulation: stimulation gate in ``[0, 1]`` over the interval starting at each sample.
      sample_dt: the sample interval (s); static, so protocols of one batch share it.
    """

    time: np.ndarray
    l_m: np.ndarray
    stimulation: np.ndarray
    sample_dt: float = SAMPLE_DT


jax.tree_util.register_dataclass(
    Protocol, data_fields=["time", "l_m", "stimulation"], meta_fields=["sample_dt"]
)


def check_protocol(protocol: Protocol, where: str = "protocol") -> None:
    """Raise :class:`~muscle_jax.errors.ProtocolError` unless ``protocol`` (one, or a batch with a
    leading axis) has traces of one shape with at least two samples, finite values, positive MTC
    lengths and stimulation in ``[0, 1]``. Traced values cannot be inspected and are let through.
    """
    if not isinstance(protocol, Protocol):
        raise ProtocolError(
            f"{where}: expected a muscle_jax Protocol, got {type(protocol).__name__}"
        )
    if not (isinstance(protocol.sample_dt, int | float) and protocol.sample_dt > 0):
        raise ProtocolError(f"{where}: sample_dt must be a positive number of seconds")
    shapes = {name: np.shape(getattr(protocol, name)) for name in ("time", "l_m", "stimulation")}
    if len(set(shapes.values())) != 1:
        raise ProtocolError(f"{where}: traces differ in shape: {shapes}")
    if not shapes["time"] or shapes["time"][-1] < 2:
        raise ProtocolError(f"{where}: needs at least two samples, got shape {shapes['time']}")
    for name in ("time", "l_m", "stimulation"):
        value = getattr(protocol, name)
        if isinstance(value, jax.core.Tracer):
            continue
        a = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(a)):
            raise ProtocolError(f"{where}: {name} holds NaN or inf")
        if name == "l_m" and np.any(a <= 0):
            raise ProtocolError(f"{where}: non-positive MTC length")
        if name == "stimulation" and np.any((a < 0) | (a > 1)):
            raise ProtocolError(f"{where}: stimulation outside [0, 1]")


def make_protocol(time, l_m, stimulation) -> Protocol:
    """A validated :class:`Protocol` from sampled traces (any uniform sample rate).

    Raises :class:`~muscle_jax.errors.ProtocolError` naming the problem: mismatched lengths, fewer
    than two samples, NaN or inf, non-increasing or non-uniform time, stimulation outside
    ``[0, 1]``, non-positive lengths.
    """
    arrays = {}
    for name, values in (("time", time), ("l_m", l_m), ("stimulation", stimulation)):
        try:
            a = np.asarray(values, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ProtocolError(
                f"protocol {name}: not numeric, or beyond the float range"
            ) from None
        if a.ndim != 1:
            raise ProtocolError(f"protocol {name}: must be one-dimensional, got shape {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ProtocolError(f"protocol {name}: NaN or inf at sample {bad[0]}")
        arrays[name] = a
    n = {k: len(v) for k, v in arrays.items()}
    if len(set(n.values())) != 1:
        raise ProtocolError(f"protocol traces differ in length: {n}")
    t = arrays["time"]
    if len(t) < 2:
        raise ProtocolError("protocol needs at least two samples")
    with np.errstate(over="ignore", invalid="ignore"):
        steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ProtocolError(f"protocol time: not increasing at sample {k} (t = {t[k]} s)")
    sample_dt = float(np.median(steps))
    if not (MIN_SAMPLE_DT <= sample_dt <= MAX_SAMPLE_DT):
        raise ProtocolError(
            f"protocol time: sample interval {sample_dt:g} s is outside "
            f"[{MIN_SAMPLE_DT:g}, {MAX_SAMPLE_DT:g}] s"
        )
    off = np.abs(steps - sample_dt) > 1e-6 * sample_dt
    if np.any(off):
        k = int(np.flatnonzero(off)[0]) + 1
        raise ProtocolError(f"protocol time: not uniformly sampled at sample {k} (t = {t[k]} s)")
    s = arrays["stimulation"]
    if np.any((s < 0) | (s > 1)):
        k = int(np.flatnonzero((s < 0) | (s > 1))[0])
        raise ProtocolError(f"protocol stimulation: {s[k]} at sample {k} is outside [0, 1]")
    if np.any(arrays["l_m"] <= 0):
        k = int(np.flatnonzero(arrays["l_m"] <= 0)[0])
        raise ProtocolError(f"protocol l_m: non-positive MTC length at sample {k}")
    return Protocol(t, arrays["l_m"], s, round(sample_dt, 12))


def _grid(t_end: float, sample_dt: float) -> np.ndarray:
    if not (math.isfinite(t_end) and t_end > 0):
        raise ProtocolError(f"protocol end time must be positive, got {t_end}")
    n = round(t_end / sample_dt) + 1
    return np.arange(n) * sample_dt


def _stimulation(t, stim_on: float, stim_off: float, pulses: bool, sample_dt: float):
    """The stimulation trace: a 0/1 gate on ``[stim_on, stim_off)``, or its 100 Hz pulse train
    turned into its excitation gate (:func:`muscle_jax.activation.excitation_gate`, one
    inter-pulse interval per pulse).
    """
    eps = 1e-9
    if not pulses:
        return ((t >= stim_on - eps) & (t < stim_off - eps)).astype(float)
    if sample_dt > PULSE_WIDTH:
        raise ProtocolError(
            f"a 0.5 ms pulse train needs a sample interval of at most 0.5 ms, got {sample_dt} s"
        )
    period = 1.0 / PULSE_RATE_HZ
    phase = np.mod(t - stim_on + eps, period)
    train = ((t >= stim_on - eps) & (t < stim_off - period + eps) & (phase < PULSE_WIDTH)) * 1.0
    return excitation_gate(train, sample_dt, period)


def _check_window(stim_on: float, stim_off: float, t_end: float) -> None:
    if not (0 <= stim_on < stim_off <= t_end):
        raise ProtocolError(
            f"stimulation window [{stim_on}, {stim_off}) s must lie in [0, {t_end}] s"
        )


def isometric(
    l_m: float,
    *,
    stim_on: float = STIM_ON,
    stim_off: float = 0.25,
    t_end: float = 0.35,
    sample_dt: float = SAMPLE_DT,
    pulses: bool = False,
) -> Protocol:
    """An isometric contraction at MTC length ``l_m`` (mm), stimulated from ``stim_on`` to
    ``stim_off`` (s)."""
    _check_window(stim_on, stim_off, t_end)
    if not (math.isfinite(l_m) and l_m > 0):
        raise ProtocolError(f"MTC length must be positive, got {l_m} mm")
    t = _grid(t_end, sample_dt)
    return Protocol(
        t, np.full_like(t, l_m), _stimulation(t, stim_on, stim_off, pulses, sample_dt), sample_dt
    )


@dataclass(frozen=True)
class Ramp:
    """An isokinetic contraction: a constant-velocity MTC ramp with an isometric after-period.

    Attributes:
      velocity: MTC velocity during the ramp (mm/s; shortening negative).
      duration: ramp duration (s).
      start: ramp start (s).
      after: isometric after-period, from ramp end to the end of stimulation (s).
      stim_on: stimulation onset (s).
      relaxation: recording after stimulation ends (s).
    """

    velocity: float
    duration: float = 0.1
    start: float = 0.1
    after: float = 0.05
    stim_on: float = STIM_ON
    relaxation: float = 0.1

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ProtocolError(f"ramp {f.name} must be a finite number, got {value!r}")
        if self.duration <= 0:
            raise ProtocolError(f"ramp duration must be positive, got {self.duration} s")
        if self.after < 0 or self.relaxation < 0:
            raise ProtocolError("ramp after-period and relaxation must not be negative")
        if not 0 <= self.stim_on <= self.start:
            raise ProtocolError(
                f"stimulation onset ({self.stim_on} s) must lie between 0 and the ramp start "
                f"({self.start} s)"
            )

    @classmethod
    def of(
        cls,
        velocity: float,
        *,
        duration: float | None = None,
        amplitude: float | None = None,
        **options,
    ) -> Ramp:
        """A ramp from its velocity and either its duration (s) or its amplitude (mm).

        The amplitude is the distance covered, positive for either direction:
        ``duration = amplitude / |velocity|``.
        """
        if duration is not None and amplitude is not None:
            raise ProtocolError("give the ramp's duration or its amplitude, not both")
        if amplitude is not None:
            if not (math.isfinite(amplitude) and amplitude > 0):
                raise ProtocolError(f"ramp amplitude must be positive, got {amplitude} mm")
            if velocity == 0:
                raise ProtocolError("an amplitude needs a non-zero velocity")
            duration = amplitude / abs(velocity)
        return cls(velocity, 0.1 if duration is None else duration, **options)

    @property
    def amplitude(self) -> float:
        """Distance covered by the ramp (mm, positive)."""
        return abs(self.velocity) * self.duration

    @property
    def end(self) -> float:
        """Ramp end (s)."""
        return self.start + self.duration

    @property
    def mid(self) -> float:
        """Mid-ramp time (s)."""
        return self.start + 0.5 * self.duration

    @property
    def stim_off(self) -> float:
        """End of stimulation (s): ramp end plus the after-period."""
        return self.end + self.after

    @property
    def t_end(self) -> float:
        """End of the recording (s)."""
        return self.stim_off + self.relaxation


def _mid_length(l_m_mid: float | None, muscle: Muscle | None) -> float:
    if l_m_mid is not None:
        return float(l_m_mid)
    if muscle is None:
        from muscle_jax.params import load_params

        muscle = load_params("rat_gm", model="h").muscle
    return float(optimum_mtc_length(muscle))


def isokinetic(
    ramp: Ramp,
    *,
    l_m_mid: float | None = None,
    l_m_start: float | None = None,
    muscle: Muscle | None = None,
    t_end: float | None = None,
    sample_dt: float = SAMPLE_DT,
    pulses: bool = False,
) -> Protocol:
    """The protocol of an isokinetic :class:`Ramp`, centred at MTC length ``l_m_mid`` (mm), or
    starting from ``l_m_start`` (mm) if that is given instead.

    ``l_m_mid`` defaults to the optimum MTC length of ``muscle`` (the rat GM set if none is
    given), so the CE passes its optimum near mid-ramp, as in the paper. ``t_end`` (s) pads the
    recording, for batches of ramps of different durations. ``pulses`` drives the muscle with the
    experiments' 100 Hz train of 0.5 ms pulses (needs ``sample_dt <= 0.5 ms``).
    """
    t_end = ramp.t_end if t_end is None else t_end
    if t_end < ramp.t_end - 1e-12:
        raise ProtocolError(f"recording ends at {t_end} s, before the ramp's {ramp.t_end} s")
    if l_m_start is not None and l_m_mid is not None:
        raise ProtocolError("give the ramp's mid length or its start length, not both")
    if l_m_start is not None:
        start_length = float(l_m_start)
    else:
        start_length = _mid_length(l_m_mid, muscle) - 0.5 * ramp.velocity * ramp.duration
    if start_length <= 0 or start_length + ramp.velocity * ramp.duration <= 0:
        raise ProtocolError("the ramp would take the MTC to a non-positive length")
    t = _grid(t_end, sample_dt)
    l_m = start_length + ramp.velocity * np.clip(t - ramp.start, 0.0, ramp.duration)
    stim = _stimulation(t, ramp.stim_on, ramp.stim_off, pulses, sample_dt)
    return Protocol(t, l_m, stim, sample_dt)


def isometric_reference(ramp: Ramp, protocol: Protocol) -> Protocol:
    """The purely isometric contraction at the ramp's final MTC length, with the same stimulation
    and time grid: the reference for history effects in the after-period."""
    return Protocol(
        protocol.time,
        np.full_like(protocol.l_m, protocol.l_m[-1]),
        protocol.stimulation,
        protocol.sample_dt,
    )


def stretch_shortening(
    velocity: float,
    amplitude: float,
    *,
    hold: float = 0.0,
    start: float = 0.1,
    after: float = 0.05,
    stim_on: float = STIM_ON,
    relaxation: float = 0.1,
    l_m_start: float | None = None,
    muscle: Muscle | None = None,
    sample_dt: float = SAMPLE_DT,
) -> Protocol:
    """A stretch–shortening cycle: stretch by ``amplitude`` (mm) at ``|velocity|`` (mm/s), hold for
    ``hold`` s, shorten back at the same speed, then an isometric after-period.

    ``l_m_start`` defaults to the optimum MTC length minus half the amplitude.
    """
    if not (math.isfinite(velocity) and velocity != 0):
        raise ProtocolError(f"stretch-shortening velocity must be non-zero, got {velocity}")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ProtocolError(f"stretch-shortening amplitude must be positive, got {amplitude} mm")
    speed = abs(velocity)
    leg = amplitude / speed
    stim_off = start + 2 * leg + hold + after
    t = _grid(stim_off + relaxation, sample_dt)
    _check_window(stim_on, stim_off, t[-1])
    l0 = _mid_length(None, muscle) - 0.5 * amplitude if l_m_start is None else l_m_start
    up = np.clip(t - start, 0.0, leg)
    down = np.clip(t - start - leg - hold, 0.0, leg)
    l_m = l0 + speed * (up - down)
    return Protocol(t, l_m, _stimulation(t, stim_on, stim_off, False, sample_dt), sample_dt)


#: The paper's protocols by figure (Sect. 3–4), as ramps.
PAPER_RAMPS: dict[str, dict[str, Ramp]] = {
    "fig2": {"-27 mm/s": Ramp(-27.0), "+8 mm/s": Ramp(8.0)},
    "fig3": {f"{v:+g} mm/s": Ramp(v) for v in (-60.0, -45.0, -27.0, -15.0, -8.0, 4.0, 8.0)},
    "fig4": {
        "4 mm in 0.1 s": Ramp.of(-40.0, amplitude=4.0),
        "4 mm in 0.2 s": Ramp.of(-20.0, amplitude=4.0),
    },
    "fig5a": {"-35 mm/s, long after-period": Ramp(-35.0, after=1.0)},
    "fig5b": {
        "-35 mm/s, 600 ms after-period": Ramp(-35.0, after=0.6),
        "+8 mm/s, 600 ms after-period": Ramp(8.0, after=0.6),
    },
}


def paper_ramps(name: str) -> dict[str, Ramp]:
    """The ramps of one of the paper's figures: fig2, fig3, fig4, fig5a or fig5b."""
    if name not in PAPER_RAMPS:
        raise ProtocolError(f"unknown paper protocol {name!r}; choose one of {sorted(PAPER_RAMPS)}")
    return PAPER_RAMPS[name]


def stack(protocols: list[Protocol]) -> Protocol:
    """One batched :class:`Protocol` (leading axis) from protocols of equal length and rate."""
    if not protocols:
        raise ProtocolError("nothing to stack")
    rates = {p.sample_dt for p in protocols}
    lengths = {len(p.time) for p in protocols}
    if len(rates) != 1 or len(lengths) != 1:
        raise ProtocolError("protocols of one batch need the same sample rate and length")
    return Protocol(
        np.stack([p.time for p in protocols]),
        np.stack([p.l_m for p in protocols]),
        np.stack([p.stimulation for p in protocols]),
        protocols[0].sample_dt,
    )
