"""Reader of the ``.ddf`` files that Aurora Scientific's Dynamic Muscle Control software (DMC)
writes for its dual-mode lever systems: :func:`read_ddf` returns a :class:`DdfRecording`.

A ``.ddf`` file is tab-separated text in five parts, in this order (``docs/ddf.md``):

1. the header: ``DMCv5.3 Data File``, then ``name: value`` lines, among them
   ``Sample Frequency (Hz): 10000`` and ``Reference Area: NaN sq. mm`` (NaN: not set);
2. ``Calibration Data:``, a table with one column per channel (``AI0``..``AI7`` recorded,
   ``AO0``, ``AO1`` commanded) and the rows ``Channel``, ``Units``, ``Scale (units/V)``,
   ``Offset (volts)`` and ``TADs``;
3. ``Test Comments:``, free text;
4. ``Protocol Array:``, one command a line: wait (s), command, port, comma-separated settings;
5. ``Test Data in Volts:``, a header ``Sample AI0 ... AO1 Stim``, then one sample a line; the
   ``Stim`` column is the stimulator's output, 0 or 1.

A channel's value in its units is ``(volts - offset) * scale``. The lever's gear ratio ``R`` (the
lever arm ratio between the motor and the muscle) is applied as workloopR's ``fix_GR`` applies it:
force ``x R``, position ``/ R``. DMC ends the test data with one row of zeros in every channel,
an artefact (workloopR's twitch vignette shows it as a drop to 0 N); it is dropped.

Every malformed file raises :class:`~muscle_jax.errors.DataImportError` with one line that names
the file, and the line and column where there is one.
"""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from muscle_jax.errors import DataImportError
from muscle_jax.files import read_input_bytes

#: Largest ``.ddf`` file read (bytes), as for a CSV export (``importers.wide_csv.MAX_CSV_BYTES``).
MAX_DDF_BYTES = 200_000_000

#: Length units a calibration may give, and the factor to mm.
LENGTH_UNITS_MM: Mapping[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3, "µm": 1e-3}
#: Force units a calibration may give, and the factor to N.
FORCE_UNITS_N: Mapping[str, float] = {"mN": 1e-3, "N": 1.0, "uN": 1e-6, "µN": 1e-6}
#: The other units a calibration may give: none (an unused channel), a TTL level, volts.
OTHER_UNITS = ("", "TTL", "V")

#: The protocol commands DMC writes, with the names (and units) of their settings in order. The
#: three stimulus commands are the ones workloopR reads; ``Stimulus-Train`` gives the delay from
#: the command to the first pulse, the pulse rate, the pulse width, the pulses per train and the
#: train rate (one train per length cycle in a work loop). ``amplitude`` and ``size`` are in the
#: units of the command's port (mm for ``Length Out`` in the workloopR files).
COMMANDS: Mapping[str, tuple[str, ...]] = {
    "Stimulus-Train": (
        "delay_s",
        "pulse_frequency_Hz",
        "pulse_width_ms",
        "pulses",
        "train_frequency_Hz",
    ),
    "Stimulus-Twitch": ("delay_s", "pulse_width_ms"),
    "Stimulus-Tetanus": ("delay_s", "pulse_frequency_Hz", "pulse_width_ms", "duration_s"),
    "Sine Wave": ("frequency_Hz", "amplitude", "cycles"),
    "Sum-Sine Wave": (
        "frequency_1_Hz",
        "amplitude_1",
        "frequency_2_Hz",
        "amplitude_2",
        "duration_s",
    ),
    "Step": ("size",),
    "Ramp": ("size", "duration_s"),
    "Trigger": ("value",),
    "Stop": (),
}

_FIRST_LINE = re.compile(r"^DMC\s*v?(?P<version>[0-9][0-9A-Za-z.]*)\s+Data File$")
_CALIBRATION = "Calibration Data:"
_COMMENTS = "Test Comments:"
_PROTOCOL = "Protocol Array:"
_DATA = "Test Data in Volts:"
_SAMPLE_FREQUENCY = "Sample Frequency (Hz)"
_REFERENCE = "Reference "
#: Calibration rows: label in the file -> field; ``TADs`` may be absent.
_CALIBRATION_ROWS = {
    "Units": "unit",
    "Scale (units/V)": "scale",
    "Offset (volts)": "offset",
    "TADs": "tads",
}
_REQUIRED_ROWS = ("Units", "Scale (units/V)", "Offset (volts)")
_SAMPLE = "Sample"
_STIM = "Stim"
_RECORDED = "AI"
_QUOTE_LIMIT = 40


class Reference(NamedTuple):
    """A reference quantity of the header (``Reference Length: 12.5 mm``): its value, ``None``
    where DMC writes ``NaN`` (not set), and its unit as written."""

    value: float | None
    unit: str


@dataclass(frozen=True)
class Calibration:
    """One channel's column of the calibration table: its value in ``unit`` is
    ``(volts - offset_V) * scale_units_per_V``. ``tads`` is DMC's ``TADs`` row as written
    (``None`` where the file has no such row); it is kept, not used."""

    channel: str
    unit: str
    scale_units_per_V: float
    offset_V: float
    tads: float | None


@dataclass(frozen=True)
class ProtocolCommand:
    """One line of the protocol array: DMC waits ``wait_s`` (s) after the previous command, then
    runs ``command`` on ``port``. ``settings`` are its numbers, named as in :data:`COMMANDS`
    (``{"delay_s": 0.012, "pulse_frequency_Hz": 300.0, ...}``). ``line`` is its line in the
    file."""

    line: int
    wait_s: float
    command: str
    port: str
    settings: Mapping[str, float]


@dataclass(frozen=True, eq=False)
class DdfRecording:
    """A ``.ddf`` file as read by :func:`read_ddf`; all arrays have one entry per sample.

    ``channels`` holds every channel of the test data in its calibrated unit
    (``calibration[name].unit``), before the gear ratio. ``length_mm`` (the lever position, mm,
    divided by ``gear_ratio``) and ``force_N`` (N, multiplied by ``gear_ratio``) come from
    ``length_channel`` and ``force_channel``. ``stim`` is the ``Stim`` column (0 or 1); its
    pulses start at ``pulse_onsets_s`` (s, the first sample at 1) and last ``pulse_widths_s``
    (s, samples at 1 times the sample interval). ``time_s`` is ``Sample / sample_frequency_Hz``.
    ``final_zero_row_dropped`` says whether the all-zero row DMC writes last was there (and left
    out).
    """

    path: str
    dmc_version: str
    sample_frequency_Hz: float
    header: Mapping[str, str]
    references: Mapping[str, Reference]
    calibration: Mapping[str, Calibration]
    comments: str
    protocol: tuple[ProtocolCommand, ...]
    sample: np.ndarray
    time_s: np.ndarray
    channels: Mapping[str, np.ndarray]
    stim: np.ndarray
    pulse_onsets_s: np.ndarray
    pulse_widths_s: np.ndarray
    length_channel: str
    force_channel: str
    gear_ratio: float
    length_mm: np.ndarray
    force_N: np.ndarray
    final_zero_row_dropped: bool

    @property
    def length_unit(self) -> str:
        """The unit the length channel was recorded in (before conversion to mm)."""
        return self.calibration[self.length_channel].unit

    @property
    def force_unit(self) -> str:
        """The unit the force channel was recorded in (before conversion to N)."""
        return self.calibration[self.force_channel].unit


def read_ddf(
    path: str | os.PathLike[str],
    *,
    gear_ratio: float = 1.0,
    length_channel: str | None = None,
    force_channel: str | None = None,
) -> DdfRecording:
    """Read the DMC ``.ddf`` file at ``path``.

    ``gear_ratio`` (> 0) is the lever arm ratio: force is multiplied by it and position divided
    by it (workloopR's ``fix_GR``). The length and force channels are the recorded (``AI``)
    channels whose calibration unit is a length (:data:`LENGTH_UNITS_MM`) or a force
    (:data:`FORCE_UNITS_N`); where there is none or more than one, or to take another (an ``AO``
    command channel, say), name it with ``length_channel`` or ``force_channel``.

    Raises :class:`~muscle_jax.errors.DataImportError` (one line naming the file, line and
    column) for a file that is not a readable DMC data file or whose parts are malformed.
    """
    where = _where(path)
    if (
        isinstance(gear_ratio, bool)
        or not isinstance(gear_ratio, numbers.Real)
        or not math.isfinite(gear_ratio)
        or gear_ratio <= 0
    ):
        raise DataImportError(
            f"{where}: gear_ratio must be a finite number > 0, got {gear_ratio!r}"
        )
    lines = _read_lines(Path(path), where)
    match = _FIRST_LINE.match(lines[0].strip())
    if match is None:
        raise DataImportError(
            f"{where}: line 1: not a DMC data file (expected 'DMCv<version> Data File', got "
            f"{_quote(lines[0])})"
        )
    calibration_at = _find(lines, _CALIBRATION, 1, where, "calibration table")
    comments_at = _find(lines, _COMMENTS, calibration_at + 1, where, "test comments")
    protocol_at = _find(lines, _PROTOCOL, comments_at + 1, where, "protocol array")
    data_at = _find(lines, _DATA, protocol_at + 1, where, "test data")

    header, references, frequency = _parse_header(lines, calibration_at, where)
    calibration = _parse_calibration(lines, calibration_at + 1, comments_at, where)
    comments = "\n".join(lines[comments_at + 1 : protocol_at]).strip()
    protocol = _parse_protocol(lines, protocol_at + 1, data_at, where)
    columns, values, rows = _parse_data(lines, data_at + 1, calibration, where)

    values, rows, dropped = _check_samples(values, rows, where)

    channels: dict[str, np.ndarray] = {}
    with np.errstate(over="ignore", invalid="ignore"):
        for j, name in enumerate(columns[1:-1], start=1):
            cal = calibration[name]
            channels[name] = (values[:, j] - cal.offset_V) * cal.scale_units_per_V
            _check_finite(channels[name], values[:, j], rows, name, cal.unit, where)
        time_s = values[:, 0] / frequency
    if not np.all(np.isfinite(time_s)):
        raise DataImportError(
            f"{where}: the sample frequency of {frequency:g} Hz gives sample times that are not "
            "finite numbers"
        )

    length_name = _choose(length_channel, "length", LENGTH_UNITS_MM, columns, calibration, where)
    force_name = _choose(force_channel, "force", FORCE_UNITS_N, columns, calibration, where)
    for name in (length_name, force_name):
        if calibration[name].scale_units_per_V == 0:
            raise DataImportError(
                f"{where}: calibration, column {name}: the scale is 0 units/V, so the channel "
                "records nothing"
            )
    with np.errstate(over="ignore", invalid="ignore"):
        length_mm = channels[length_name] * LENGTH_UNITS_MM[calibration[length_name].unit]
        length_mm = length_mm / gear_ratio
        force_N = channels[force_name] * FORCE_UNITS_N[calibration[force_name].unit] * gear_ratio
    for name, array, unit in ((length_name, length_mm, "mm"), (force_name, force_N, "N")):
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise DataImportError(
                f"{where}: line {rows[bad[0]]}, column {name}: the value in {unit} after the "
                f"gear ratio {gear_ratio:g} is not a finite number"
            )

    gate = values[:, -1].astype(np.int8)
    edges = np.diff(np.concatenate([[0], gate, [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return DdfRecording(
        path=str(path),
        dmc_version=match["version"],
        sample_frequency_Hz=frequency,
        header=header,
        references=references,
        calibration=calibration,
        comments=comments,
        protocol=protocol,
        sample=values[:, 0].astype(np.int64),
        time_s=time_s,
        channels=channels,
        stim=gate,
        pulse_onsets_s=time_s[starts],
        pulse_widths_s=(ends - starts) / frequency,
        length_channel=length_name,
        force_channel=force_name,
        gear_ratio=float(gear_ratio),
        length_mm=length_mm,
        force_N=force_N,
        final_zero_row_dropped=dropped,
    )


def _check_samples(
    values: np.ndarray, rows: np.ndarray, where: str
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The test data's rows without DMC's final all-zero row, their line numbers, and whether
    that row was there; ``Sample`` must count up by 1 from a whole number >= 0, ``Stim`` be 0 or
    1, and at least 2 samples be left."""
    sample = values[:, 0]
    skips = np.flatnonzero(np.diff(sample) != 1)
    if skips.size:
        i = skips[0] + 1
        raise DataImportError(
            f"{where}: line {rows[i]}: Sample {sample[i]:g} follows {sample[i - 1]:g}; "
            "samples count up by 1 (a line is missing or repeated)"
        )
    if len(sample) and (sample[0] < 0 or sample[0] != round(sample[0])):
        raise DataImportError(
            f"{where}: line {rows[0]}: Sample {sample[0]:g} is not a whole number >= 0"
        )
    stim = values[:, -1]
    bad = np.flatnonzero((stim != 0) & (stim != 1))
    if bad.size:
        raise DataImportError(
            f"{where}: line {rows[bad[0]]}, column {_STIM}: {stim[bad[0]]:g} is not 0 or 1"
        )
    dropped = len(sample) > 0 and not np.any(values[-1, 1:])
    if dropped:
        values, rows = values[:-1], rows[:-1]
    if len(values) < 2:
        raise DataImportError(
            f"{where}: the test data hold {len(values)} sample(s)"
            + (" besides DMC's final all-zero row" if dropped else "")
            + "; at least 2 are needed"
        )
    return values, rows, bool(dropped)


def _where(path: str | os.PathLike[str]) -> str:
    """The path as messages name it, escaped where it holds characters that would break the
    one-line message."""
    text = os.fspath(path)
    return text if text.isprintable() else ascii(text)


def _quote(text: str) -> str:
    """``text`` for a message: quoted, escaped, cut after :data:`_QUOTE_LIMIT` characters."""
    return repr(text if len(text) <= _QUOTE_LIMIT else text[:_QUOTE_LIMIT] + "...")


def _read_lines(path: Path, where: str) -> list[str]:
    """The file's lines (``\\n`` or ``\\r\\n`` ends), read by
    :func:`muscle_jax.files.read_input_bytes` (a regular file only, at most
    :data:`MAX_DDF_BYTES`); the text is UTF-8 (a byte-order mark allowed) or, failing that,
    Latin-1, as Windows writes ``µ``."""
    raw = read_input_bytes(path, what=".ddf file", limit=MAX_DDF_BYTES, error=DataImportError)
    if not raw.strip():
        raise DataImportError(f"{where}: empty file")
    if b"\x00" in raw:
        raise DataImportError(f"{where}: not a text file (it holds NUL bytes)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return [line.removesuffix("\r") for line in text.split("\n")]


def _find(lines: Sequence[str], title: str, start: int, where: str, part: str) -> int:
    """The index of the first line from ``start`` that reads ``title``."""
    for i in range(start, len(lines)):
        if lines[i].strip() == title:
            return i
    raise DataImportError(f"{where}: no {title!r} line after line {start} (it starts the {part})")


def _number(text: str, where: str, what: str) -> float:
    """``text`` as a finite number; ``what`` says where it is and what it means."""
    try:
        value = float(text)
    except ValueError:
        raise DataImportError(f"{where}: {what}: {_quote(text)} is not a number") from None
    if not math.isfinite(value):
        raise DataImportError(f"{where}: {what}: {_quote(text)} is not a finite number")
    return value


def _parse_header(
    lines: Sequence[str], end: int, where: str
) -> tuple[dict[str, str], dict[str, Reference], float]:
    """The header's ``name: value`` lines after the first, its references and its sample
    frequency (Hz), from ``lines[1:end]``."""
    header: dict[str, str] = {}
    numbers: dict[str, int] = {}
    references: dict[str, Reference] = {}
    for i in range(1, end):
        line = lines[i].strip()
        if not line:
            continue
        name, colon, value = line.partition(":")
        name, value = name.strip(), value.strip()
        if not colon or not name:
            raise DataImportError(
                f"{where}: line {i + 1}: header line {_quote(line)} is not 'name: value'"
            )
        if name in header:
            raise DataImportError(f"{where}: line {i + 1}: header {_quote(name)} is repeated")
        header[name] = value
        numbers[name] = i + 1
        if name.startswith(_REFERENCE):
            number, _, unit = value.partition(" ")
            amount = _reference_value(number)
            if amount is not None and not math.isfinite(amount):
                raise DataImportError(
                    f"{where}: line {i + 1}: {name} {_quote(value)} is not a number and a unit "
                    "(NaN where not set)"
                )
            references[name.removeprefix(_REFERENCE)] = Reference(amount, unit.strip())
    if _SAMPLE_FREQUENCY not in header:
        raise DataImportError(f"{where}: the header has no {_SAMPLE_FREQUENCY!r} line")
    at = f"line {numbers[_SAMPLE_FREQUENCY]}"
    frequency = _number(header[_SAMPLE_FREQUENCY], where, f"{at}: {_SAMPLE_FREQUENCY}")
    if frequency <= 0:
        raise DataImportError(
            f"{where}: {at}: the sample frequency must be > 0 Hz, got {frequency:g}"
        )
    return header, references, frequency


def _reference_value(text: str) -> float | None:
    """A reference's number: ``None`` for ``NaN`` (not set), ``inf`` for what is not a number."""
    try:
        value = float(text)
    except ValueError:
        return math.inf
    return None if math.isnan(value) else value


def _parse_calibration(
    lines: Sequence[str], start: int, end: int, where: str
) -> dict[str, Calibration]:
    """The calibration table in ``lines[start:end]``: a ``Channel`` row naming the channels, then
    one row per field (:data:`_CALIBRATION_ROWS`)."""
    table = [(i + 1, lines[i].split("\t")) for i in range(start, end) if lines[i].strip()]
    if not table or table[0][1][0].strip() != "Channel":
        raise DataImportError(
            f"{where}: line {start + 1}: the calibration table must start with a 'Channel' row"
        )
    names = [name.strip() for name in table[0][1][1:]]
    while names and not names[-1]:
        names.pop()
    if not names:
        raise DataImportError(f"{where}: line {table[0][0]}: the calibration names no channel")
    for j, name in enumerate(names):
        if not name or name in names[:j]:
            raise DataImportError(
                f"{where}: line {table[0][0]}: channel {j + 1} is "
                + ("unnamed" if not name else f"{_quote(name)} again")
            )
    fields: dict[str, list[str]] = {}
    for line, cells in table[1:]:
        label = cells[0].strip()
        if label not in _CALIBRATION_ROWS:
            raise DataImportError(
                f"{where}: line {line}: calibration row {_quote(label)} is not one DMC writes "
                f"({', '.join(_CALIBRATION_ROWS)})"
            )
        if label in fields:
            raise DataImportError(f"{where}: line {line}: calibration row {label!r} is repeated")
        row = cells[1:]
        if len(row) > len(names) and not any(cell.strip() for cell in row[len(names) :]):
            row = row[: len(names)]
        if len(row) != len(names):
            raise DataImportError(
                f"{where}: line {line}: calibration row {label!r} has {len(row)} cells for "
                f"{len(names)} channels"
            )
        fields[label] = [cell.strip() for cell in row]
        if label == "Units":
            _check_units(fields[label], names, line, where)
        else:
            for name, cell in zip(names, fields[label], strict=True):
                _number(cell, where, f"line {line}, column {name} ({label})")
    missing = [label for label in _REQUIRED_ROWS if label not in fields]
    if missing:
        raise DataImportError(
            f"{where}: the calibration table (line {start}) has no {', '.join(missing)} row"
        )
    return {
        name: Calibration(
            channel=name,
            unit=fields["Units"][j],
            scale_units_per_V=float(fields["Scale (units/V)"][j]),
            offset_V=float(fields["Offset (volts)"][j]),
            tads=float(fields["TADs"][j]) if "TADs" in fields else None,
        )
        for j, name in enumerate(names)
    }


def _check_units(units: Sequence[str], names: Sequence[str], line: int, where: str) -> None:
    """Every unit of the calibration must be one it can mean (:data:`LENGTH_UNITS_MM`,
    :data:`FORCE_UNITS_N`, :data:`OTHER_UNITS`)."""
    for name, unit in zip(names, units, strict=True):
        if unit not in LENGTH_UNITS_MM and unit not in FORCE_UNITS_N and unit not in OTHER_UNITS:
            raise DataImportError(
                f"{where}: line {line}, column {name}: unit {_quote(unit)} is not one the "
                f"calibration can mean (length {', '.join(LENGTH_UNITS_MM)}; force "
                f"{', '.join(FORCE_UNITS_N)}; {', '.join(OTHER_UNITS[1:])} or none)"
            )


def _parse_protocol(
    lines: Sequence[str], start: int, end: int, where: str
) -> tuple[ProtocolCommand, ...]:
    """The protocol array in ``lines[start:end]``: ``wait (s) <tab> command <tab> port <tab>
    settings``, a trailing tab allowed; blank lines are skipped."""
    commands = []
    for i in range(start, end):
        if not lines[i].strip():
            continue
        at = f"line {i + 1}"
        cells = lines[i].split("\t")
        while len(cells) > 4 and not cells[-1].strip():
            cells.pop()
        if len(cells) != 4:
            raise DataImportError(
                f"{where}: {at}: a protocol line has 4 tab-separated cells (wait, command, port, "
                f"settings), this one {len(cells)}"
            )
        wait = _number(cells[0].strip(), where, f"{at}: the wait (s)")
        if wait < 0:
            raise DataImportError(f"{where}: {at}: the wait must be >= 0 s, got {wait:g}")
        command = cells[1].strip()
        if command not in COMMANDS:
            raise DataImportError(
                f"{where}: {at}: protocol command {_quote(command)} is not one DMC writes "
                f"({', '.join(COMMANDS)})"
            )
        names = COMMANDS[command]
        text = cells[3].strip()
        given = [cell.strip() for cell in text.split(",")] if text else []
        if len(given) != len(names):
            raise DataImportError(
                f"{where}: {at}: {command} takes {len(names)} setting(s) "
                f"({', '.join(names) or 'none'}), got {len(given)}"
            )
        settings = {
            name: _number(cell, where, f"{at}: {command} {name}")
            for name, cell in zip(names, given, strict=True)
        }
        commands.append(ProtocolCommand(i + 1, wait, command, cells[2].strip(), settings))
    return tuple(commands)


def _parse_data(
    lines: Sequence[str], start: int, calibration: Mapping[str, Calibration], where: str
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The test data after line ``start``: its columns (``Sample``, channels, ``Stim``), the
    values (volts; one row per sample) and each row's line number."""
    header_at = next((i for i in range(start, len(lines)) if lines[i].strip()), None)
    if header_at is None:
        raise DataImportError(f"{where}: the test data (line {start}) have no header line")
    columns = [cell.strip() for cell in lines[header_at].split("\t")]
    while columns and not columns[-1]:
        columns.pop()
    at = f"line {header_at + 1}"
    if len(columns) < 2 or columns[0] != _SAMPLE or columns[-1] != _STIM:
        raise DataImportError(
            f"{where}: {at}: the test data header must start with {_SAMPLE!r} and end with "
            f"{_STIM!r}; it starts with {_quote(columns[0])} and ends with {_quote(columns[-1])}"
        )
    for j, name in enumerate(columns[1:-1], start=1):
        if name not in calibration:
            raise DataImportError(
                f"{where}: {at}: column {_quote(name)} of the test data is not a channel of the "
                "calibration table"
            )
        if name in columns[:j]:
            raise DataImportError(f"{where}: {at}: column {_quote(name)} is repeated")
    end = len(lines)
    while end > header_at + 1 and not lines[end - 1].strip():
        end -= 1
    cells = []
    for i in range(header_at + 1, end):
        row = lines[i].split("\t")
        if len(row) == len(columns) + 1 and not row[-1].strip():
            row.pop()
        if len(row) != len(columns):
            raise DataImportError(
                f"{where}: line {i + 1}: {len(row)} cells for the {len(columns)} columns of the "
                "test data"
                + (" (a blank line inside the test data)" if not lines[i].strip() else "")
            )
        cells.append(row)
    rows = np.arange(header_at + 2, end + 1)
    try:
        values = np.array(cells, dtype=np.float64).reshape(len(cells), len(columns))
    except ValueError:
        values = np.empty((len(cells), len(columns)))
        for r, row in enumerate(cells):
            for j, cell in enumerate(row):
                values[r, j] = _number(cell, where, f"line {rows[r]}, {_data_column(columns, j)}")
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        r, j = bad[0]
        raise DataImportError(
            f"{where}: line {rows[r]}, {_data_column(columns, j)}: {_quote(cells[r][j])} is not "
            "a finite number"
        )
    return columns, values, rows


def _data_column(columns: Sequence[str], j: int) -> str:
    """Column ``j`` of the test data for a message: a channel's cells are volts."""
    return f"column {columns[j]}" + (" (volts)" if 0 < j < len(columns) - 1 else "")


def _check_finite(
    values: np.ndarray, volts: np.ndarray, rows: np.ndarray, name: str, unit: str, where: str
) -> None:
    """A calibrated channel must be finite where its volts are (a huge reading times the scale
    can overflow)."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise DataImportError(
            f"{where}: line {rows[bad[0]]}, column {name}: {volts[bad[0]]:g} V is not a finite "
            f"number of {unit or 'units'} after the calibration"
        )


def _choose(
    given: str | None,
    kind: str,
    units: Mapping[str, float],
    columns: Sequence[str],
    calibration: Mapping[str, Calibration],
    where: str,
) -> str:
    """The ``kind`` (length or force) channel: ``given`` if named, else the one recorded (``AI``)
    channel of the test data whose unit is in ``units``."""
    channels = columns[1:-1]
    option = f"{kind}_channel"
    if given is not None:
        if given not in channels:
            raise DataImportError(
                f"{where}: {option} {_quote(given)} is not a channel of the test data "
                f"({', '.join(channels)})"
            )
        if calibration[given].unit not in units:
            raise DataImportError(
                f"{where}: {option} {given} is in {_quote(calibration[given].unit)}, not a "
                f"{kind} unit ({', '.join(units)})"
            )
        return given
    found = [
        name for name in channels if name.startswith(_RECORDED) and calibration[name].unit in units
    ]
    if len(found) == 1:
        return found[0]
    if not found:
        raise DataImportError(
            f"{where}: no recorded ({_RECORDED}) channel is in a {kind} unit "
            f"({', '.join(units)}); name one with {option}"
        )
    raise DataImportError(
        f"{where}: channels {', '.join(found)} are all in a {kind} unit; name one with {option}"
    )
