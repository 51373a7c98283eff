"""A ``.ddf`` recording analysed by its kind: a work loop's cycles, a twitch's or a tetanus's
timing. The kind is the protocol's first stimulus command, as workloopR's ``read_ddf`` reads
it: ``Stimulus-Train`` a work loop, ``Stimulus-Twitch`` a twitch, ``Stimulus-Tetanus`` a
tetanus."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from muscle_jax.analysis.timing import DEFAULT_RELAXING, DEFAULT_RISING, IsometricTiming
from muscle_jax.analysis.timing import isometric_timing as _isometric_timing
from muscle_jax.analysis.workloop import WorkLoop, analyze_workloop
from muscle_jax.errors import AnalysisError
from muscle_jax.importers.ddf import DdfRecording

#: The recording kind of each stimulus command.
KIND_OF_COMMAND: Mapping[str, str] = {
    "Stimulus-Train": "workloop",
    "Stimulus-Twitch": "twitch",
    "Stimulus-Tetanus": "tetanus",
}


@dataclass(frozen=True, eq=False)
class RecordingAnalysis:
    """A recording's ``kind`` and its analysis: ``workloop`` for a work loop, ``timing`` for a
    twitch or a tetanus (the other is ``None``)."""

    kind: str
    workloop: WorkLoop | None
    timing: IsometricTiming | None


def recording_kind(recording: DdfRecording) -> str:
    """``"workloop"``, ``"twitch"`` or ``"tetanus"``, by the protocol's first stimulus
    command."""
    for command in recording.protocol:
        if command.command.startswith("Stimulus"):
            if command.command in KIND_OF_COMMAND:
                return KIND_OF_COMMAND[command.command]
            break
    raise AnalysisError(
        f"{recording.path}: the protocol has no Stimulus-Train, Stimulus-Twitch or "
        "Stimulus-Tetanus command first among its stimulus commands, so it is not a work loop, "
        "twitch or tetanus"
    )


def sine_frequency_Hz(recording: DdfRecording) -> float:
    """The frequency of the protocol's ``Sine Wave`` command (the work loop's cycle)."""
    for command in recording.protocol:
        if command.command == "Sine Wave":
            return float(command.settings["frequency_Hz"])
    raise AnalysisError(
        f"{recording.path}: the protocol has no Sine Wave command to take the cycle frequency from"
    )


def analyze_recording(
    recording: DdfRecording,
    *,
    cycles: Iterable[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
    rising: Sequence[float] = DEFAULT_RISING,
    relaxing: Sequence[float] | None = None,
) -> RecordingAnalysis:
    """A work loop's cycles (:func:`~muscle_jax.analysis.workloop.analyze_workloop` at the
    protocol's sine frequency, with ``cycles``, ``definition`` and ``convention``), or a
    twitch's or tetanus's timing (:func:`~muscle_jax.analysis.timing.isometric_timing` with
    ``rising`` and ``relaxing``; ``relaxing=None`` is workloopR's default: ``(90, 50)`` for a
    twitch, none for a tetanus)."""
    kind = recording_kind(recording)
    try:
        return analyze_kind(
            kind,
            recording.time_s,
            recording.length_mm,
            recording.force_N,
            recording.stim,
            frequency_Hz=sine_frequency_Hz(recording) if kind == "workloop" else None,
            cycles=cycles,
            definition=definition,
            convention=convention,
            rising=rising,
            relaxing=relaxing,
        )
    except AnalysisError as error:
        raise AnalysisError(f"{recording.path}: {error}") from None


def analyze_kind(
    kind: str,
    time_s,
    length_mm,
    force_N,
    stim,
    *,
    frequency_Hz: float | None,
    cycles: Iterable[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
    rising: Sequence[float] = DEFAULT_RISING,
    relaxing: Sequence[float] | None = None,
) -> RecordingAnalysis:
    """Traces (s, mm, N, stimulation) analysed by their ``kind``: ``"workloop"`` by
    :func:`~muscle_jax.analysis.workloop.analyze_workloop` at the length cycle's
    ``frequency_Hz``, ``"twitch"`` and ``"tetanus"`` by
    :func:`~muscle_jax.analysis.timing.isometric_timing` (``relaxing=None``: workloopR's default,
    ``(90, 50)`` for a twitch, none for a tetanus); any other kind gets neither."""
    if kind == "workloop":
        if frequency_Hz is None:
            raise AnalysisError("a work loop needs the frequency of its length cycle (Hz)")
        loop = analyze_workloop(
            time_s,
            length_mm,
            force_N,
            cycle_frequency_Hz=frequency_Hz,
            cycles=cycles,
            definition=definition,
            convention=convention,
        )
        return RecordingAnalysis(kind, loop, None)
    if kind not in ("twitch", "tetanus"):
        return RecordingAnalysis(kind, None, None)
    if relaxing is None:
        relaxing = DEFAULT_RELAXING if kind == "twitch" else ()
    timing = _isometric_timing(time_s, force_N, stim, rising=rising, relaxing=relaxing)
    return RecordingAnalysis(kind, None, timing)
