"""``.ddf`` recordings as a dataset (``docs/datasets.md``): one trial per file, each with its own
stimulation from the recorded ``Stim`` channel (:func:`ddf_dataset`).

A trial's CSV columns are the recording's samples: ``time_s = Sample / fs``, ``stimulation`` the
``Stim`` channel (0 or 1 per sample), ``force_N`` the force channel after the gear ratio, and

    l_m_mm = length_offset_mm + position_mm / R

the lever's position after the gear ratio ``R`` (relative to the lever's zero, not a muscle
length) plus the MTC length at that zero. The offset is, in this order: the one given; the
header's ``Reference Length`` where DMC records one (it writes ``NaN`` where the user set none);
the rest length ``l_oce + l_osee`` of the built-in muscle that ``muscle`` names
(:data:`muscle_jax.plausibility.MUSCLES`); else :data:`NOMINAL_LENGTH_OFFSET_MM`, which only keeps
the column positive. Work, power and timing do not depend on it (work sums ``F dL``, cycles are
found on the length relative to its first sample); a fit of element lengths does. Where the offset
comes from is the trial's ``length_offset_source``.

The trial's manifest ``protocol`` keeps what the file says about its protocol: ``kind``
(``"workloop"``, ``"twitch"`` or ``"tetanus"`` by the first stimulus command, as workloopR reads
it; ``"other"`` without one), the protocol array as read, the pulse onsets and widths of ``Stim``
(s), and for a work loop its frequency, amplitude at the muscle, cycles, stimulation phase,
pulses per cycle, pulse rate and width. It says ``"stimulation": "pulses"`` with the excitation
time ``excitation_s`` (``T_e``, s; :data:`muscle_jax.activation.EXCITATION_S` unless given), so
that the model is driven by the excitation gate of the pulses
(:func:`muscle_jax.datasets.model_protocol`) while the column keeps the ``Stim`` channel.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from muscle_jax.activation import EXCITATION_S
from muscle_jax.datasets import MAX_EXCITATION_S, Dataset, Trial
from muscle_jax.errors import DataImportError, ProtocolError
from muscle_jax.files import display_path
from muscle_jax.importers.ddf import LENGTH_UNITS_MM, DdfRecording, read_ddf
from muscle_jax.plausibility import Column, check_columns, muscle_scale
from muscle_jax.protocols import make_protocol

#: The recording kind of each stimulus command (workloopR's ``read_ddf`` reads the first one).
KIND_OF_COMMAND: Mapping[str, str] = {
    "Stimulus-Train": "workloop",
    "Stimulus-Twitch": "twitch",
    "Stimulus-Tetanus": "tetanus",
}
#: The ``muscle`` of a dataset imported without one: workloopR's documentation (its README,
#: vignettes, manual pages and paper) does not say what muscle its example recordings are of.
UNKNOWN_MUSCLE = "unknown muscle"
#: MTC length at the lever's zero (mm) where neither the option, the header nor the muscle gives
#: one: it keeps ``l_m_mm`` positive and inside the span of all muscles; it is no measurement.
NOMINAL_LENGTH_OFFSET_MM = 50.0
#: Suffix of the files a folder import reads (any letter case).
SUFFIX = ".ddf"

_ID_CHARACTER = re.compile(r"[^A-Za-z0-9_+.-]")


def recording_kind(recording: DdfRecording) -> str:
    """``"workloop"``, ``"twitch"`` or ``"tetanus"`` by the protocol's first stimulus command,
    ``"other"`` where it has none of these first."""
    for command in recording.protocol:
        if command.command.startswith("Stimulus"):
            return KIND_OF_COMMAND.get(command.command, "other")
    return "other"


def _start_times(recording: DdfRecording) -> list[float]:
    """The time (s) each protocol command runs at: each waits ``wait_s`` after the previous one,
    and a ``Sine Wave`` holds the sequence for ``cycles / frequency_Hz`` (docs/ddf.md, Timing)."""
    times, t = [], 0.0
    for command in recording.protocol:
        t += command.wait_s
        times.append(t)
        if command.command == "Sine Wave" and command.settings["frequency_Hz"] > 0:
            t += command.settings["cycles"] / command.settings["frequency_Hz"]
    return times


def protocol_object(recording: DdfRecording, kind: str) -> dict[str, Any]:
    """What the trial's manifest ``protocol`` keeps of the file's protocol (module docstring).

    For a work loop, ``stim_phase_cycle`` is the first recorded pulse's onset after the start
    of the ``Sine Wave`` command, as a fraction of its cycle, ``((t_pulse - t_sine) f) mod 1``
    (``stim_phase_deg`` the same in degrees), and ``amplitude_mm`` the sine's amplitude at the
    muscle (the command's, at the lever, divided by the gear ratio)."""
    info: dict[str, Any] = {"kind": kind}
    starts = _start_times(recording)
    train = next((c for c in recording.protocol if c.command in KIND_OF_COMMAND), None)
    sine = next((i for i, c in enumerate(recording.protocol) if c.command == "Sine Wave"), None)
    onsets = recording.pulse_onsets_s
    if kind == "workloop" and sine is not None and train is not None:
        settings = recording.protocol[sine].settings
        f = float(settings["frequency_Hz"])
        info["frequency_Hz"] = f
        info["amplitude_mm"] = float(settings["amplitude"]) / recording.gear_ratio
        info["lever_amplitude_mm"] = float(settings["amplitude"])
        info["cycles"] = float(settings["cycles"])
        if onsets.size and f > 0:
            phase = ((float(onsets[0]) - starts[sine]) * f) % 1.0
            info["stim_phase_cycle"] = phase
            info["stim_phase_deg"] = 360.0 * phase
        info["pulses_per_cycle"] = float(train.settings["pulses"])
        info["pulse_rate_Hz"] = float(train.settings["pulse_frequency_Hz"])
        info["pulse_width_ms"] = float(train.settings["pulse_width_ms"])
    elif train is not None and kind in ("twitch", "tetanus"):
        info.update({k: float(v) for k, v in train.settings.items()})
    info["stimulated"] = bool(onsets.size)
    info["stim_on_s"] = float(onsets[0]) if onsets.size else None
    info["pulses"] = int(onsets.size)
    info["pulse_onsets_s"] = [round(float(t), 12) for t in onsets]
    info["pulse_widths_s"] = [round(float(w), 12) for w in recording.pulse_widths_s]
    info["protocol_array"] = [
        {
            "wait_s": c.wait_s,
            "command": c.command,
            "port": c.port,
            "settings": dict(c.settings),
            "start_s": round(t, 12),
        }
        for c, t in zip(recording.protocol, starts, strict=True)
    ]
    return info


def length_offset(recording: DdfRecording, muscle: str, given: float | None) -> tuple[float, str]:
    """The MTC length at the lever's zero (mm) and where it comes from (module docstring)."""
    if given is not None:
        if not math.isfinite(given):
            raise DataImportError(f"--length-offset must be a finite number of mm, got {given!r}")
        return float(given), "given"
    reference = recording.references.get("Length")
    if reference is not None and reference.value is not None:
        if reference.unit not in LENGTH_UNITS_MM:
            raise DataImportError(
                f"{display_path(recording.path)}: the header's Reference Length is in "
                f"{reference.unit!r}, not a length unit ({', '.join(LENGTH_UNITS_MM)}); give "
                "--length-offset"
            )
        return reference.value * LENGTH_UNITS_MM[reference.unit], "the header's Reference Length"
    scale = muscle_scale(muscle)
    if scale.l_mtc[0] == scale.l_mtc[1]:
        return scale.l_mtc[0], f"l_oce + l_osee of {scale.source}"
    return NOMINAL_LENGTH_OFFSET_MM, "nominal: no reference length in the header, no known muscle"


def ddf_files(path: str | os.PathLike[str]) -> list[Path]:
    """The ``.ddf`` file ``path``, or the ``.ddf`` files of folder ``path`` (sorted by name; not
    its subfolders). A folder without one is refused."""
    path = Path(path)
    if not path.is_dir():
        return [path]
    files = sorted(p for p in path.iterdir() if p.suffix.lower() == SUFFIX and not p.is_dir())
    if not files:
        raise DataImportError(f"{display_path(path)}: the folder holds no {SUFFIX} file")
    return files


def trial_id(path: Path) -> str:
    """A trial id from a file name: its stem, each character other than letters, digits and
    ``_ + - .`` as ``_``, a leading ``.`` as ``_``."""
    text = _ID_CHARACTER.sub("_", path.stem)
    return "_" + text[1:] if text.startswith(".") else text or "_"


def ddf_trial(
    recording: DdfRecording,
    trial: str,
    muscle: str,
    length_offset_mm: float | None,
    excitation_s: float = EXCITATION_S,
) -> Trial:
    """One recording as a :class:`~muscle_jax.datasets.Trial` (module docstring), its columns
    checked against ``muscle``'s scale (:mod:`muscle_jax.plausibility`), its pulses to open the
    excitation for ``excitation_s`` (s) each."""
    where = display_path(recording.path)
    offset, source = length_offset(recording, muscle, length_offset_mm)
    l_m = offset + recording.length_mm
    check_columns(
        where,
        DataImportError,
        [
            (
                muscle_scale(muscle),
                {
                    "time": Column(recording.time_s, "the sample times", 1.0),
                    "length": Column(
                        recording.length_mm, f"channel {recording.length_channel} (length)", 1.0
                    ),
                    "force": Column(recording.force_N, f"channel {recording.force_channel}", 1.0),
                },
                bool(recording.pulse_onsets_s.size),
            )
        ],
        offset_mm=offset,
    )
    try:
        protocol = make_protocol(recording.time_s, l_m, recording.stim)
    except ProtocolError as exc:
        raise DataImportError(
            f"{where}: {exc} (MTC length = {offset:g} mm from {source} + the lever position; "
            "give --length-offset)"
        ) from None
    info = protocol_object(recording, recording_kind(recording))
    info.update(
        {
            "source_file": Path(recording.path).name,
            "gear_ratio": recording.gear_ratio,
            "sample_frequency_Hz": recording.sample_frequency_Hz,
            "length_channel": recording.length_channel,
            "force_channel": recording.force_channel,
            "length_offset_mm": offset,
            "length_offset_source": source,
            "stimulation": "pulses",
            "excitation_s": excitation_s,
        }
    )
    return Trial(trial, None, protocol, np.asarray(recording.force_N, dtype=float), info)


def ddf_dataset(
    paths: Iterable[str | os.PathLike[str]],
    *,
    gear_ratio: float = 1.0,
    muscle: str | None = None,
    length_offset_mm: float | None = None,
    provenance: str | None = None,
    temperature_C: float | None = None,
    excitation_s: float = EXCITATION_S,
) -> Dataset:
    """The ``.ddf`` files ``paths`` as one dataset, one trial per file, ids from the file names
    (:func:`trial_id`), each pulse of ``Stim`` opening the excitation for ``excitation_s``
    (``T_e``, s; in ``(0, MAX_EXCITATION_S]``). Raises
    :class:`~muscle_jax.errors.DataImportError` with one line naming the file for a file that
    does not read (:func:`~muscle_jax.importers.ddf.read_ddf`), whose columns are implausible
    for ``muscle``, or whose id another file already gives."""
    if isinstance(excitation_s, bool) or not (
        isinstance(excitation_s, int | float)
        and math.isfinite(excitation_s)
        and 0 < excitation_s <= MAX_EXCITATION_S
    ):
        raise DataImportError(
            f"excitation_s must be a number of seconds in (0, {MAX_EXCITATION_S:g}], got "
            f"{excitation_s!r}"
        )
    muscle = UNKNOWN_MUSCLE if muscle is None else muscle
    trials: list[Trial] = []
    seen: dict[str, Path] = {}
    files = [Path(p) for p in paths]
    for path in files:
        tid = trial_id(path)
        if tid.lower() in seen:
            raise DataImportError(
                f"{display_path(path)}: gives the trial id {tid!r}, as "
                f"{display_path(seen[tid.lower()])} does (ids differ in more than letter case)"
            )
        seen[tid.lower()] = path
        recording = read_ddf(path, gear_ratio=gear_ratio)
        trials.append(ddf_trial(recording, tid, muscle, length_offset_mm, float(excitation_s)))
    if not trials:
        raise DataImportError("no .ddf file given")
    names: Sequence[str] = [p.name for p in files]
    return Dataset(
        muscle=muscle,
        temperature_C=temperature_C,
        provenance=provenance
        if provenance is not None
        else "Aurora Scientific DMC .ddf recording(s): " + ", ".join(names),
        synthetic=False,
        subjects={},
        trials=tuple(trials),
        generator=None,
    )
