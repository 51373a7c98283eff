"""Import of "wide" lab exports into a :class:`~muscle_jax.Dataset`.

A wide export is one CSV file holding one time column and, per trial ``n``, a force column and a
length column, the unit in each name (``Time (s),F43 (N),L43 (mm),F44 (N),L44 (mm),...``). The
length is the MTC length change from a reference length; a dataset needs the absolute MTC length,
so the importer adds ``length_offset_mm``, the MTC length at the file's 0 mm. What each trial is
(its id, role and protocol) and what the muscle is come from a mapping (a small JSON file, format
:data:`FORMAT`, or the same fields from the command line), read by :func:`load_mapping` or
:func:`parse_mapping`.

:func:`import_wide` reads the file, handles its quirks with a message (rows without a time stamp,
trials whose columns end early, isolated blank cells, repeated rows, rounded time stamps, a length
column that disagrees with the passive force), infers the stimulation from the force of the
isometric trials when the mapping gives none (:mod:`muscle_jax.stimulation`), and returns the
dataset with an :class:`ImportReport`; :func:`write_import` writes both, with an overview figure,
atomically. What cannot be imported raises :class:`~muscle_jax.errors.DataImportError` naming the
file, row, column or key. The format, the mapping and every rule are in ``docs/importing.md``.
"""

from __future__ import annotations

import array
import csv
import hashlib
import io
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muscle_jax.datasets import Dataset, Trial, _swap_in, write_dataset
from muscle_jax.elements import Muscle
from muscle_jax.errors import DataImportError, ProtocolError
from muscle_jax.files import atomic_open, check_inputs_kept, display_path, read_input_bytes
from muscle_jax.plausibility import Column, Scale, check_columns, muscle_scale
from muscle_jax.protocols import make_protocol
from muscle_jax.smoothing import smooth_length, smoothing_width
from muscle_jax.stimulation import (
    AGREEMENT_SAMPLES,
    StimulationTimes,
    combine,
    infer_stimulation,
    stimulation_gate,
)

#: The ``format`` string of a mapping file.
FORMAT = "muscle-jax-import/1"
#: Largest export read (bytes): 200 MB, as for a dataset's trial CSV.
MAX_CSV_BYTES = 200_000_000
#: Largest mapping file read (bytes).
MAX_MAPPING_BYTES = 1_000_000
#: Longest run of blank cells inside a trial's column that is filled by linear interpolation.
MAX_FILL_SAMPLES = 1
#: Time stamps within this fraction of the sample interval of a uniform grid are put on it.
GRID_TOLERANCE = 0.25
#: Relative step tolerance of a uniformly sampled time column (as the dataset loader checks it).
UNIFORM_RTOL = 1e-6
#: Trials whose lengths before stimulation differ by at most this much (mm) are "at one length"
#: in the check of length against passive force.
SAME_LENGTH_MM = 0.5
#: Passive forces agree when they differ by at most this much (N) ...
PASSIVE_ABS_N = 0.25
#: ... or this fraction of the larger, whichever is larger.
PASSIVE_REL = 0.25
#: Samples left out before the stimulation onset when the passive force is taken.
_REST_MARGIN = 5
#: Fewest samples of rest before stimulation for the passive-force check.
_MIN_REST = 10
#: The file name of the overview figure :func:`write_import` writes into the dataset folder.
OVERVIEW = "overview.png"
#: The role that marks an unstimulated trial (stimulation 0 throughout, unless said otherwise).
PASSIVE_ROLE = "passive"
#: The role whose trials the stimulation is inferred from (unless the mapping says otherwise).
ISOMETRIC_ROLE = "isometric"

_TIME_UNITS = {"s": 1.0, "ms": 1e-3}
_LENGTH_UNITS = {"mm": 1.0, "m": 1e3}
_FORCE_UNITS = {"N": 1.0, "mN": 1e-3}
_HEADER_UNIT = re.compile(r"^(?P<name>[^()\[\]]*?)\s*[(\[]\s*(?P<unit>[^()\[\]]*?)\s*[)\]]$")
_TIME_NAME = re.compile(r"^(?:time|t)$", re.IGNORECASE)
_FORCE_NAME = re.compile(r"^(?:force|f)[\s_]*(?P<label>[A-Za-z0-9]+)$", re.IGNORECASE)
_LENGTH_NAME = re.compile(r"^(?:length|l)[\s_]*(?P<label>[A-Za-z0-9]+)$", re.IGNORECASE)
#: Trial ids: letters, digits and ``_ + - .``, not starting with ``.`` (they become file names).
_ID = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")

_REQUIRED_KEYS = ("format", "muscle", "provenance", "length_offset_mm", "trials")
_OPTIONAL_KEYS = (
    "temperature_C",
    "stimulation",
    "subjects",
    "ignore_columns",
    "synthetic",
    "length_smoothing_s",
)
_TRIAL_KEYS = (
    "trial",
    "id",
    "role",
    "protocol",
    "length_mm",
    "exclude",
    "note",
    "subject",
    "stimulated",
)
_STIMULATION_KEYS = ("on_s", "off_s", "infer_from")
#: Keys of a trial's protocol object that the importer writes itself.
_IMPORTER_KEYS = (
    "role",
    "source",
    "length_offset_mm",
    "length_mm",
    "stimulated",
    "stim_on_s",
    "stim_off_s",
    "stimulation_source",
    "notes",
)


# --- the report --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """One finding of an import.

    Attributes:
      level: ``"warning"`` (something in the data may be wrong: look at it) or ``"note"`` (what
        the importer did).
      text: the message, naming the file, rows, columns or trial.
      trial: the id of the trial it concerns, or ``None`` for the whole file.
    """

    level: str
    text: str
    trial: str | None = None


@dataclass
class ImportReport:
    """What :func:`import_wide` found and did.

    Attributes:
      source: the export read.
      messages: warnings and notes, in the order found.
      stimulation: per stimulated trial id, ``(on_s, off_s)`` (s).
      inferred: per trial the stimulation was inferred from, the times inferred from it alone.
      stimulation_source: how the stimulation times were found (text).
    """

    source: Path
    messages: list[Message] = field(default_factory=list)
    stimulation: dict[str, tuple[float, float]] = field(default_factory=dict)
    inferred: dict[str, StimulationTimes] = field(default_factory=dict)
    stimulation_source: str = ""

    def add(self, level: str, text: str, trial: str | None = None) -> None:
        """Record a message."""
        self.messages.append(Message(level, text, trial))

    @property
    def warnings(self) -> list[Message]:
        """The warnings only."""
        return [m for m in self.messages if m.level == "warning"]

    def lines(self) -> list[str]:
        """``"warning: ..."`` and ``"note: ..."``, one line per message."""
        return [f"{m.level}: {m.text}" for m in self.messages]

    def for_trial(self, trial_id: str) -> list[str]:
        """The messages about one trial, as ``"warning: ..."`` lines."""
        return [f"{m.level}: {m.text}" for m in self.messages if m.trial == trial_id]


# --- reading the export ------------------------------------------------------------------------


@dataclass(frozen=True)
class WideTrial:
    """The force and length columns of one trial of a wide export.

    Attributes:
      label: the trial's label in the column names (``43`` for ``F43 (N)``).
      force: force (N), one value per kept sample of the file, NaN where blank.
      length: length change from the reference length (mm), NaN where blank.
      force_column, length_column: the two columns' names in the header.
      force_number, length_number: the two columns' numbers (the first column is 1).
    """

    label: str
    force: np.ndarray
    length: np.ndarray
    force_column: str
    length_column: str
    force_number: int
    length_number: int


@dataclass(frozen=True)
class WideTable:
    """A wide export as read, before any trial is cut or filled.

    Attributes:
      path: the file.
      time: sample times (s), increasing, uniformly sampled.
      rows: the spreadsheet row number of each sample (the header is row 1).
      time_column: the time column's name.
      trials: the trials in column order, by label.
      sample_dt: the sample interval (s).
      sha256: the file's SHA-256 (hex).
      factors: per column name, the factor its unit is converted to s, N or mm with.
    """

    path: Path
    time: np.ndarray
    rows: np.ndarray
    time_column: str
    trials: dict[str, WideTrial]
    sample_dt: float
    sha256: str
    factors: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Column:
    """A header cell: its index, name, what it gives (``time``, ``force``, ``length``), the
    trial label and the factor to s, N or mm."""

    index: int
    name: str
    quantity: str
    label: str
    factor: float


def _ranges(rows: Sequence[int], limit: int = 6) -> str:
    """Row numbers as ranges: ``"12, 40-45, 1502-15573"`` (the first ``limit`` ranges)."""
    spans: list[list[int]] = []
    for r in rows:
        if spans and r == spans[-1][1] + 1:
            spans[-1][1] = r
        else:
            spans.append([r, r])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans[:limit])
    if len(spans) > limit:
        text += f" and {len(spans) - limit} more range(s)"
    return text


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _classify(j: int, name: str, where: str) -> _Column:
    """What header cell ``name`` (column ``j``, 0-based) gives, and its unit's factor."""
    expected = (
        "expected 'Time (s)' or 'Time (ms)', 'F<trial> (N)' or 'F<trial> (mN)', 'L<trial> (mm)' "
        "or 'L<trial> (m)'"
    )
    match = _HEADER_UNIT.match(name)
    if match is None:
        raise DataImportError(
            f"{where}: row 1, column {j + 1} {name!r}: no unit in the name ({expected}; or list "
            "it in the mapping's 'ignore_columns')"
        )
    base, unit = match["name"].strip(), match["unit"]
    for pattern, quantity, units in (
        (_TIME_NAME, "time", _TIME_UNITS),
        (_FORCE_NAME, "force", _FORCE_UNITS),
        (_LENGTH_NAME, "length", _LENGTH_UNITS),
    ):
        m = pattern.match(base)
        if m is None:
            continue
        if unit not in units:
            raise DataImportError(
                f"{where}: row 1, column {j + 1} {name!r}: unknown {quantity} unit {unit!r} "
                f"(use {' or '.join(repr(u) for u in units)})"
            )
        label = m.groupdict().get("label") or ""
        return _Column(j, name, quantity, label, units[unit])
    raise DataImportError(
        f"{where}: row 1, column {j + 1} {name!r}: not a time, force or length column ({expected};"
        " or list it in the mapping's 'ignore_columns')"
    )


def _header(cells: list[str], ignore: Iterable[str], where: str) -> tuple[list[_Column], list[int]]:
    """The columns of the header row, checked: one time column, and a force and a length column
    per trial label. Returns them and the indices of the columns without a name (which must stay
    blank); columns named in ``ignore`` are left out."""
    ignore = set(ignore)
    columns: list[_Column] = []
    unnamed: list[int] = []
    seen: dict[tuple[str, str], _Column] = {}
    for j, raw in enumerate(cells):
        name = raw.strip()
        if not name:
            unnamed.append(j)
            continue
        if name in ignore:
            continue
        col = _classify(j, name, where)
        key = (col.quantity, col.label.lower())
        if key in seen:
            first = seen[key]
            what = "time" if col.quantity == "time" else f"the {col.quantity} of trial {col.label}"
            raise DataImportError(
                f"{where}: row 1: columns {first.index + 1} {first.name!r} and {j + 1} {name!r} "
                f"both give {what}"
            )
        seen[key] = col
        columns.append(col)
    if ("time", "") not in seen:
        raise DataImportError(f"{where}: row 1: no time column ('Time (s)' or 'Time (ms)')")
    labels = {c.label.lower(): c.label for c in columns if c.quantity != "time"}
    if not labels:
        raise DataImportError(f"{where}: row 1: no trial columns ('F<trial> (N)', 'L<trial> (mm)')")
    for low, label in labels.items():
        for quantity, other, example in (
            ("force", "length", f"'L{label} (mm)'"),
            ("length", "force", f"'F{label} (N)'"),
        ):
            if (quantity, low) in seen and (other, low) not in seen:
                have = seen[(quantity, low)]
                raise DataImportError(
                    f"{where}: row 1: trial {label} has a {quantity} column "
                    f"({have.index + 1} {have.name!r}) but no {other} column (e.g. {example})"
                )
    return columns, unnamed


def _number(cell: str, where: str, row: int, col: _Column) -> float:
    """A cell as a float (NaN for a blank or ``nan`` cell); other text and infinities refused."""
    text = cell.strip()
    if not text or text.lower() == "nan":
        return math.nan
    try:
        value = float(text)
    except ValueError:
        raise DataImportError(
            f"{where}: row {row}, column {col.index + 1} {col.name!r}: {text[:40]!r} is not a "
            "number"
        ) from None
    if not math.isfinite(value):
        raise DataImportError(
            f"{where}: row {row}, column {col.index + 1} {col.name!r}: {text[:40]!r} is not finite"
        )
    return value * col.factor


def _read_text(path: Path) -> tuple[str, str]:
    """The file's text (UTF-8, a byte-order mark allowed) and its SHA-256."""
    where = display_path(path)
    raw = read_input_bytes(path, what="export", limit=MAX_CSV_BYTES, error=DataImportError)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataImportError(f"{where}: not a text file (not UTF-8)") from None
    return text, hashlib.sha256(raw).hexdigest()


def _rows(text: str, where: str) -> Iterable[tuple[int, list[str]]]:
    """``(spreadsheet row number, cells)`` of every CSV record."""
    row = 0
    try:
        for row, cells in enumerate(csv.reader(io.StringIO(text, newline="")), start=1):
            yield row, cells
    except csv.Error as exc:
        raise DataImportError(f"{where}: row {row + 1}: not readable as CSV ({exc})") from None


def read_wide_csv(
    path: str | os.PathLike,
    *,
    ignore_columns: Iterable[str] = (),
    report: ImportReport | None = None,
) -> WideTable:
    """Read a wide export: the header (row 1), then one row per sample.

    Rows without a time stamp are dropped (with a note naming them and the columns that held
    values there); rows holding only blank cells are skipped; a row that repeats the row before it
    exactly is dropped; time stamps off a uniform grid by at most :data:`GRID_TOLERANCE` of the
    sample interval are put on it (each with a note in ``report``). Blank trial cells are kept as
    NaN: :func:`import_wide` cuts and fills trials. Raises
    :class:`~muscle_jax.errors.DataImportError` for everything else.
    """
    path = Path(path)
    where = display_path(path)
    report = report if report is not None else ImportReport(path)
    text, digest = _read_text(path)
    columns: list[_Column] = []
    unnamed: list[int] = []
    width = 0
    values: dict[int, array.array] = {}
    rows = array.array("q")
    untimed: list[int] = []
    untimed_columns: set[int] = set()
    blank_rows = 0
    time_col: _Column | None = None
    for row, cells in _rows(text, where):
        blank = not any(c.strip() for c in cells)
        if not columns:
            if blank or row != 1:
                raise DataImportError(f"{where}: row 1 is empty; the header must be row 1")
            columns, unnamed = _header(cells, ignore_columns, where)
            width = len(cells)
            time_col = next(c for c in columns if c.quantity == "time")
            values = {c.index: array.array("d") for c in columns}
            continue
        if blank:
            blank_rows += 1
            continue
        extra = [c for c in cells[width:] if c.strip()]
        if extra:
            raise DataImportError(
                f"{where}: row {row}: {len(cells)} cells, but the header has {width} (a value "
                "beyond the last named column)"
            )
        stray = [j for j in unnamed if j < len(cells) and cells[j].strip()]
        if stray:
            raise DataImportError(
                f"{where}: row {row}, column {stray[0] + 1}: {cells[stray[0]].strip()[:40]!r} in a "
                "column without a name in row 1"
            )
        assert time_col is not None
        stamp = cells[time_col.index] if time_col.index < len(cells) else ""
        if math.isnan(_number(stamp, where, row, time_col)):
            untimed.append(row)
            untimed_columns.update(
                c.index
                for c in columns
                if c is not time_col and c.index < len(cells) and cells[c.index].strip()
            )
            continue
        for col in columns:
            cell = cells[col.index] if col.index < len(cells) else ""
            values[col.index].append(_number(cell, where, row, col))
        rows.append(row)
    if not columns:
        raise DataImportError(f"{where}: empty file (no header row)")
    assert time_col is not None
    if untimed:
        named = [c.name for c in columns if c.index in untimed_columns]
        held = (
            "only column(s) " + ", ".join(repr(n) for n in named) + " hold values there"
            if named
            else "no named column holds a value there"
        )
        report.add(
            "note",
            f"{path.name}: dropped {_plural(len(untimed), 'row')} without a time stamp (rows "
            f"{_ranges(untimed)}); {held}",
        )
    if blank_rows:
        report.add("note", f"{path.name}: skipped {_plural(blank_rows, 'blank row')}")
    if not rows:
        raise DataImportError(f"{where}: no rows with a time stamp")
    data = {j: np.frombuffer(a, dtype=float).copy() for j, a in values.items()}
    row_numbers = np.frombuffer(rows, dtype=np.int64).copy()
    keep = _drop_repeats(data, row_numbers, time_col, path, report)
    data = {j: a[keep] for j, a in data.items()}
    row_numbers = row_numbers[keep]
    time, dt = _uniform_time(data[time_col.index], row_numbers, time_col, path, report)
    trials: dict[str, WideTrial] = {}
    by_label: dict[str, dict[str, _Column]] = {}
    for col in columns:
        if col.quantity != "time":
            by_label.setdefault(col.label.lower(), {})[col.quantity] = col
    for cols in by_label.values():
        f, ln = cols["force"], cols["length"]
        trials[f.label] = WideTrial(
            f.label, data[f.index], data[ln.index], f.name, ln.name, f.index + 1, ln.index + 1
        )
    factors = {c.name: c.factor for c in columns}
    return WideTable(path, time, row_numbers, time_col.name, trials, dt, digest, factors)


def _drop_repeats(
    data: dict[int, np.ndarray], rows: np.ndarray, time_col: _Column, path: Path, report
) -> np.ndarray:
    """A mask keeping every sample but exact repeats of the row before; a repeated time stamp
    with different values, or time running backwards, raises."""
    where = display_path(path)
    t = data[time_col.index]
    keep = np.ones(len(t), dtype=bool)
    if len(t) < 2:
        return keep
    with np.errstate(invalid="ignore", over="ignore"):
        steps = np.diff(t)
    back = np.flatnonzero(steps < 0)
    if back.size:
        k = int(back[0]) + 1
        raise DataImportError(
            f"{where}: row {rows[k]}, column {time_col.index + 1} {time_col.name!r}: time "
            f"{t[k]:.10g} s is before {t[k - 1]:.10g} s (row {rows[k - 1]}); rows must be in "
            "time order"
        )
    same = np.flatnonzero(steps == 0)
    dropped = []
    for i in same:
        k = int(i) + 1
        equal = all(
            (a[k] == a[k - 1]) or (math.isnan(a[k]) and math.isnan(a[k - 1])) for a in data.values()
        )
        if not equal:
            raise DataImportError(
                f"{where}: rows {rows[k - 1]} and {rows[k]}, column {time_col.index + 1} "
                f"{time_col.name!r}: time {t[k]:.10g} s repeats with different values"
            )
        keep[k] = False
        dropped.append(int(rows[k]))
    if dropped:
        report.add(
            "note",
            f"{path.name}: dropped {_plural(len(dropped), 'row')} repeating the row before "
            f"(rows {_ranges(dropped)})",
        )
    return keep


def _uniform_time(
    t: np.ndarray, rows: np.ndarray, time_col: _Column, path: Path, report: ImportReport
) -> tuple[np.ndarray, float]:
    """The time column on a uniform grid, and its sample interval (s).

    Steps within :data:`UNIFORM_RTOL` of the median step are uniform already. Otherwise, when
    every stamp lies within :data:`GRID_TOLERANCE` sample intervals of the least-squares grid
    ``t_0 + k dt``, the stamps are replaced by that grid (with a note); a gap of missing samples
    or any other irregular step raises."""
    where = display_path(path)
    name = f"column {time_col.index + 1} {time_col.name!r}"
    if len(t) < 2:
        return t, 0.0
    with np.errstate(invalid="ignore", over="ignore"):
        steps = np.diff(t)
        dt = float(np.median(steps))
        if not (math.isfinite(dt) and dt > 0):
            raise DataImportError(f"{where}: {name}: the time steps are not usable ({dt!r} s)")
        off = np.abs(steps - dt) > UNIFORM_RTOL * dt
    if not off.any():
        return t, dt
    k = np.arange(len(t), dtype=float)
    slope, intercept = np.polyfit(k, t, 1)
    deviation = np.abs(t - (intercept + slope * k))
    worst = int(np.argmax(deviation))
    if np.all(np.abs(steps - dt) < 0.5 * dt) and deviation[worst] <= GRID_TOLERANCE * slope:
        report.add(
            "note",
            f"{path.name}: time stamps deviate from a uniform grid by up to "
            f"{deviation[worst]:.3g} s ({100 * deviation[worst] / slope:.2g} % of the "
            f"{slope:.6g} s sample interval, row {rows[worst]}); replaced by the grid",
        )
        return intercept + slope * k, float(slope)
    i = int(np.flatnonzero(off)[0])
    step = float(steps[i])
    missing = round(step / dt) - 1
    if missing >= 1 and abs(step - (missing + 1) * dt) <= GRID_TOLERANCE * dt:
        raise DataImportError(
            f"{where}: rows {rows[i]}-{rows[i + 1]}, {name}: time jumps from {t[i]:.10g} s to "
            f"{t[i + 1]:.10g} s: {_plural(missing, 'sample')} of {dt:.6g} s missing"
        )
    raise DataImportError(
        f"{where}: row {rows[i + 1]}, {name}: not uniformly sampled: step {step:.10g} s, the "
        f"file's sample interval is {dt:.10g} s"
    )


# --- the mapping -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialMapping:
    """What one trial of the export is.

    Attributes:
      label: the trial's label in the file's column names (``"43"`` for ``F43 (N)``).
      id: the trial's id in the dataset (``None`` only for an excluded trial).
      role: what the trial is for (``"isometric"``, ``"stretch"``, ``"passive"``, ...), or
        ``None``.
      protocol: free description of the protocol (``kind``, start and end length, speed, ...).
      length_mm: a constant length change (mm, the file's frame) replacing the length column, or
        ``None`` to use the column.
      exclude: leave the trial out of the dataset.
      note: free text, copied into the trial's notes.
      subject: a key of :attr:`ImportMapping.subjects`, or ``None``.
      stimulated: whether the trial was stimulated; ``None``: unless its role is ``"passive"``.
    """

    label: str
    id: str | None
    role: str | None
    protocol: dict[str, Any]
    length_mm: float | None = None
    exclude: bool = False
    note: str | None = None
    subject: str | None = None
    stimulated: bool | None = None

    @property
    def is_stimulated(self) -> bool:
        """``stimulated``, or by default every role but ``"passive"``."""
        return self.stimulated if self.stimulated is not None else self.role != PASSIVE_ROLE


@dataclass(frozen=True)
class ImportMapping:
    """The muscle and the trials of one export (the mapping file's contents, checked).

    Attributes:
      muscle: what muscle.
      provenance: where the data come from (the citation).
      length_offset_mm: the MTC length at the file's 0 mm (mm); added to every length.
      trials: one entry per trial of the file, in the order the dataset lists them.
      temperature_C: the muscle's temperature (degrees C), or ``None``.
      stim_on_s, stim_off_s: stimulation times given explicitly (s), or ``None`` to infer them.
      infer_from: ids of the trials to infer the stimulation from, or ``None`` for every
        isometric trial.
      subjects: subject overrides of element constants (normally none: element constants come
        from a parameter set, and a dataset that pins them would keep a fit from freeing them).
      ignore_columns: header names of columns to skip.
      synthetic: whether the data are simulated.
      length_smoothing_s: width (s) of the centred moving average applied to every length
        column (:func:`smooth_length`), or ``None`` to keep the recorded samples.
      source: what the mapping came from, for messages (a file name, or "the command line").
    """

    muscle: str
    provenance: str
    length_offset_mm: float
    trials: tuple[TrialMapping, ...]
    temperature_C: float | None = None
    stim_on_s: float | None = None
    stim_off_s: float | None = None
    infer_from: tuple[str, ...] | None = None
    subjects: dict[str, dict[str, float]] = field(default_factory=dict)
    ignore_columns: tuple[str, ...] = ()
    synthetic: bool = False
    length_smoothing_s: float | None = None
    source: str = "a mapping"


def _is_number(value: Any) -> bool:
    """A finite JSON number (not a boolean) that a float can hold."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _check_keys(obj: dict, required: Iterable[str], allowed: Iterable[str], where: str) -> None:
    missing = [k for k in required if k not in obj]
    if missing:
        raise DataImportError(f"{where}: missing key(s) {missing}")
    unknown = sorted(str(k) for k in set(obj) - set(allowed))
    if unknown:
        raise DataImportError(f"{where}: unknown key(s) {unknown}; allowed are {sorted(allowed)}")


def _number_key(obj: dict, key: str, where: str, unit: str) -> float:
    value = obj[key]
    if not _is_number(value):
        raise DataImportError(f"{where}: {key!r} must be a finite number ({unit}), got {value!r}")
    return float(value)


def _parse_stimulation(value: Any, where: str) -> tuple[float | None, float | None, tuple | None]:
    """``stimulation``: ``{"on_s": .., "off_s": ..}`` or ``{"infer_from": [ids]}``."""
    if value is None:
        return None, None, None
    if not isinstance(value, dict):
        raise DataImportError(
            f'{where}: \'stimulation\' must be an object: {{"on_s": S, "off_s": S}} or '
            '{"infer_from": [trial ids]}'
        )
    at = f"{where}: 'stimulation'"
    _check_keys(value, (), _STIMULATION_KEYS, at)
    if "infer_from" in value:
        if "on_s" in value or "off_s" in value:
            raise DataImportError(f"{at}: give 'on_s' and 'off_s', or 'infer_from', not both")
        ids = value["infer_from"]
        if not isinstance(ids, list) or not ids or not all(isinstance(i, str) for i in ids):
            raise DataImportError(f"{at}: 'infer_from' must be a non-empty list of trial ids")
        return None, None, tuple(ids)
    if "on_s" not in value or "off_s" not in value:
        raise DataImportError(f"{at}: give both 'on_s' and 'off_s' (s)")
    on, off = _number_key(value, "on_s", at, "s"), _number_key(value, "off_s", at, "s")
    if not off > on:
        raise DataImportError(f"{at}: 'off_s' ({off:g} s) must be after 'on_s' ({on:g} s)")
    return on, off, None


def _parse_subjects(value: Any, where: str) -> dict[str, dict[str, float]]:
    if not isinstance(value, dict):
        raise DataImportError(f"{where}: 'subjects' must be an object of subject ids and overrides")
    subjects: dict[str, dict[str, float]] = {}
    for sid, overrides in value.items():
        at = f"{where}: subject {sid!r}"
        if not sid or not isinstance(overrides, dict):
            raise DataImportError(f"{at}: must be a non-empty id with an object of constants")
        unknown = sorted(set(overrides) - set(Muscle._fields))
        if unknown:
            raise DataImportError(
                f"{at}: unknown element constant(s) {unknown}; choose from {list(Muscle._fields)}"
            )
        subjects[sid] = {k: _number_key(overrides, k, at, "its unit") for k in overrides}
    return subjects


def _parse_trial(i: int, entry: Any, subjects: Mapping[str, Any], where: str) -> TrialMapping:
    at = f"{where}: trial {i + 1}"
    if not isinstance(entry, dict):
        raise DataImportError(f"{at}: must be an object with at least 'trial' and 'id'")
    _check_keys(entry, ("trial",), entry, at)
    label = entry["trial"]
    if isinstance(label, bool) or not isinstance(label, str | int) or not str(label).strip():
        raise DataImportError(
            f"{at}: 'trial' must be the trial's label in the file's column names (e.g. \"43\" "
            f"for 'F43 (N)'), got {label!r}"
        )
    label = str(label).strip()
    at = f"{where}: trial {i + 1} ({label})"
    _check_keys(entry, (), _TRIAL_KEYS, at)
    exclude = entry.get("exclude", False)
    if not isinstance(exclude, bool):
        raise DataImportError(f"{at}: 'exclude' must be true or false")
    tid = entry.get("id")
    if tid is None and not exclude:
        raise DataImportError(f"{at}: missing key 'id' (the trial's id in the dataset)")
    if tid is not None and (not isinstance(tid, str) or not _ID.fullmatch(tid)):
        raise DataImportError(
            f"{at}: 'id' must be letters, digits and _ + - . (not starting with '.'), got {tid!r}"
        )
    role = entry.get("role")
    if role is not None and (not isinstance(role, str) or not role):
        raise DataImportError(f"{at}: 'role' must be a non-empty string or null")
    protocol = entry.get("protocol", {})
    if not isinstance(protocol, dict):
        raise DataImportError(f"{at}: 'protocol' must be an object (a free description)")
    taken = sorted(set(protocol) & set(_IMPORTER_KEYS))
    if taken:
        raise DataImportError(
            f"{at}: 'protocol' must not hold {taken}: the importer writes those (give 'role' and "
            "'length_mm' beside 'protocol')"
        )
    if "kind" in protocol and not isinstance(protocol["kind"], str):
        raise DataImportError(f"{at}: 'protocol' 'kind' must be a string")
    length = entry.get("length_mm")
    if length is not None:
        length = _number_key(entry, "length_mm", at, "mm")
    note = entry.get("note")
    if note is not None and not isinstance(note, str):
        raise DataImportError(f"{at}: 'note' must be a string")
    subject = entry.get("subject")
    if subject is not None and subject not in subjects:
        raise DataImportError(
            f"{at}: unknown subject {subject!r}; the mapping's subjects are {sorted(subjects)}"
        )
    stimulated = entry.get("stimulated")
    if stimulated is not None and not isinstance(stimulated, bool):
        raise DataImportError(f"{at}: 'stimulated' must be true, false or null")
    return TrialMapping(
        label, tid, role, dict(protocol), length, exclude, note, subject, stimulated
    )


def parse_mapping(doc: Any, where: str = "mapping") -> ImportMapping:
    """Check a mapping document (the parsed JSON of a mapping file) and return it as an
    :class:`ImportMapping`. ``where`` starts every error message (a file name, say).

    Raises :class:`~muscle_jax.errors.DataImportError` for a wrong ``format``, missing or
    unknown keys, values of the wrong type, duplicate trial labels or ids, an unknown subject,
    or an ``infer_from`` naming no trial of the mapping.
    """
    if not isinstance(doc, dict):
        raise DataImportError(f"{where}: must be a JSON object")
    if doc.get("format") != FORMAT:
        got = repr(doc["format"]) if "format" in doc else "nothing"
        raise DataImportError(f"{where}: 'format' must be {FORMAT!r}, got {got}")
    _check_keys(doc, _REQUIRED_KEYS, _REQUIRED_KEYS + _OPTIONAL_KEYS, where)
    for key in ("muscle", "provenance"):
        if not isinstance(doc[key], str) or not doc[key].strip():
            raise DataImportError(f"{where}: {key!r} must be a non-empty string")
    offset = _number_key(doc, "length_offset_mm", where, "mm")
    temperature = doc.get("temperature_C")
    if temperature is not None:
        temperature = _number_key(doc, "temperature_C", where, "degrees C")
    synthetic = doc.get("synthetic", False)
    if not isinstance(synthetic, bool):
        raise DataImportError(f"{where}: 'synthetic' must be true or false")
    ignore = doc.get("ignore_columns", [])
    if not isinstance(ignore, list) or not all(isinstance(c, str) for c in ignore):
        raise DataImportError(f"{where}: 'ignore_columns' must be a list of column names")
    subjects = _parse_subjects(doc.get("subjects", {}), where)
    smoothing = doc.get("length_smoothing_s")
    if smoothing is not None:
        smoothing = _number_key(doc, "length_smoothing_s", where, "s")
        if smoothing <= 0:
            raise DataImportError(
                f"{where}: 'length_smoothing_s' must be positive, got {smoothing}"
            )
    on, off, infer_from = _parse_stimulation(doc.get("stimulation"), where)
    entries = doc["trials"]
    if not isinstance(entries, list) or not entries:
        raise DataImportError(f"{where}: 'trials' must be a non-empty list of trial objects")
    trials = [_parse_trial(i, e, subjects, where) for i, e in enumerate(entries)]
    labels: dict[str, int] = {}
    ids: dict[str, int] = {}
    for i, t in enumerate(trials):
        if t.label.lower() in labels:
            raise DataImportError(
                f"{where}: trial {i + 1} ({t.label}): trial {t.label} is mapped twice (also "
                f"trial {labels[t.label.lower()] + 1})"
            )
        labels[t.label.lower()] = i
        if t.id is not None:
            if t.id.lower() in ids:
                raise DataImportError(
                    f"{where}: trial {i + 1} ({t.label}): duplicate id {t.id!r} (also trial "
                    f"{ids[t.id.lower()] + 1}; ids must differ in more than letter case)"
                )
            ids[t.id.lower()] = i
    if infer_from is not None:
        kept = {t.id for t in trials if not t.exclude}
        unknown = [i for i in infer_from if i not in kept]
        if unknown:
            raise DataImportError(
                f"{where}: 'stimulation' 'infer_from' names {unknown}, not trials of the mapping "
                f"(ids {sorted(i for i in kept if i is not None)})"
            )
    return ImportMapping(
        muscle=doc["muscle"],
        provenance=doc["provenance"],
        length_offset_mm=offset,
        trials=tuple(trials),
        temperature_C=temperature,
        stim_on_s=on,
        stim_off_s=off,
        infer_from=infer_from,
        subjects=subjects,
        ignore_columns=tuple(ignore),
        synthetic=synthetic,
        length_smoothing_s=smoothing,
        source=where,
    )


def read_mapping_document(path: str | os.PathLike) -> Any:
    """The parsed JSON of a mapping file, unchecked (:func:`load_mapping` checks it)."""
    where = display_path(path)
    raw = read_input_bytes(
        path, what="mapping file", limit=MAX_MAPPING_BYTES, error=DataImportError
    )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataImportError(f"{where}: not a text file (not UTF-8)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataImportError(
            f"{where}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise DataImportError(f"{where}: not usable JSON ({exc})") from None


def load_mapping(path: str | os.PathLike) -> ImportMapping:
    """Read and check a mapping file (JSON, format :data:`FORMAT`; ``docs/importing.md``)."""
    return parse_mapping(read_mapping_document(path), display_path(path))


#: Keys of a ``--trial`` option that belong to the trial; every other key goes into its protocol.
_TRIAL_OPTION_KEYS = ("length_mm", "exclude", "note", "subject", "stimulated")


def trial_option(text: str) -> dict[str, Any]:
    """A mapping's trial object from the command line's ``LABEL:ID[:ROLE[:KEY=VALUE,...]]``.

    ``KEY=VALUE`` pairs set ``length_mm``, ``exclude``, ``note``, ``subject`` or ``stimulated``,
    and any other key of the trial's ``protocol`` (``from_mm=0,to_mm=9,speed_mm_s=3``). A value
    that reads as JSON (a number, ``true``, ``false``, ``null``, a quoted string) is that value,
    else the text itself. An empty ID or ROLE is left out (``49::passive``, ``49:::exclude=true``).
    """
    parts = text.split(":", 3)
    label = parts[0].strip()
    if not label:
        raise DataImportError(
            f"--trial {text!r}: give LABEL:ID[:ROLE[:KEY=VALUE,...]], e.g. 43:hl43:isometric"
        )
    entry: dict[str, Any] = {"trial": label}
    if len(parts) > 1 and parts[1].strip():
        entry["id"] = parts[1].strip()
    if len(parts) > 2 and parts[2].strip():
        entry["role"] = parts[2].strip()
    protocol: dict[str, Any] = {}
    for item in parts[3].split(",") if len(parts) > 3 and parts[3].strip() else []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise DataImportError(f"--trial {text!r}: {item!r} is not KEY=VALUE")
        try:
            value = json.loads(raw)
        except ValueError:
            value = raw.strip()
        (entry if key in _TRIAL_OPTION_KEYS else protocol)[key] = value
    if protocol:
        entry["protocol"] = protocol
    return entry


def mapping_document(
    base: Any = None,
    *,
    muscle: str | None = None,
    temperature_C: float | None = None,
    provenance: str | None = None,
    length_offset_mm: float | None = None,
    length_smoothing_s: float | None = None,
    trials: Sequence[dict[str, Any]] = (),
    stim_on_s: float | None = None,
    stim_off_s: float | None = None,
    where: str = "mapping",
) -> dict[str, Any]:
    """A mapping document from a mapping file's document (or none) and options that override it
    (the command line's): each given value replaces the document's, and each trial object
    replaces the document's trial of the same label, or is added. Check the result with
    :func:`parse_mapping`; ``where`` names the base document in messages."""
    if base is not None and not isinstance(base, dict):
        raise DataImportError(f"{where}: must be a JSON object")
    doc: dict[str, Any] = dict(base) if base is not None else {"format": FORMAT}
    for key, value in (
        ("muscle", muscle),
        ("temperature_C", temperature_C),
        ("provenance", provenance),
        ("length_offset_mm", length_offset_mm),
        ("length_smoothing_s", length_smoothing_s),
    ):
        if value is not None:
            doc[key] = value
    if stim_on_s is not None or stim_off_s is not None:
        doc["stimulation"] = {
            k: v for k, v in (("on_s", stim_on_s), ("off_s", stim_off_s)) if v is not None
        }
    if trials:
        listed = doc.get("trials", [])
        merged = list(listed) if isinstance(listed, list) else []
        for entry in trials:
            label = str(entry.get("trial", "")).lower()
            same = [
                i
                for i, old in enumerate(merged)
                if isinstance(old, dict) and str(old.get("trial", "")).lower() == label
            ]
            if same:
                merged[same[0]] = entry
            else:
                merged.append(entry)
        doc["trials"] = merged
    return doc


# --- the import --------------------------------------------------------------------------------


@dataclass
class _Prepared:
    """One trial cut and filled: its samples ``[0, n)`` of the file's grid."""

    mapping: TrialMapping
    wide: WideTrial
    n: int
    force: np.ndarray
    length_file: np.ndarray


def _fill(
    values: np.ndarray, number: int, name: str, label: str, rows: np.ndarray, where: str
) -> tuple[np.ndarray, list[int]]:
    """``values`` with runs of at most :data:`MAX_FILL_SAMPLES` NaN filled by linear
    interpolation between their neighbours (which exist: the trial starts and ends on complete
    rows); a longer run raises. Returns the values and the rows filled."""
    blank = np.isnan(values)
    if not blank.any():
        return values, []
    idx = np.flatnonzero(blank)
    starts = idx[np.r_[True, np.diff(idx) > 1]]
    ends = idx[np.r_[np.diff(idx) > 1, True]]
    for a, b in zip(starts, ends, strict=True):
        if b - a + 1 > MAX_FILL_SAMPLES:
            raise DataImportError(
                f"{where}: rows {rows[a]}-{rows[b]}, column {number} {name!r}: "
                f"{b - a + 1} blank cells in a row inside trial {label}; only "
                f"{'an isolated blank cell is' if MAX_FILL_SAMPLES == 1 else 'short gaps are'} "
                "filled (cut the trial, or exclude it)"
            )
    good = np.flatnonzero(~blank)
    filled = values.copy()
    filled[idx] = np.interp(idx, good, values[good])
    return filled, [int(rows[k]) for k in idx]


def _prepare(tm: TrialMapping, wide: WideTrial, table: WideTable, report: ImportReport):
    """Cut the trial at its last complete row, refuse a late start, fill isolated blanks."""
    where = display_path(table.path)
    tid = tm.id or tm.label
    rows = table.rows
    force, length = wide.force, wide.length
    use_length = tm.length_mm is None
    complete = ~np.isnan(force) & (~np.isnan(length) if use_length else True)
    present = np.flatnonzero(complete)
    columns = f"{wide.force_column!r}" + (f", {wide.length_column!r}" if use_length else "")
    if present.size == 0:
        raise DataImportError(f"{where}: trial {wide.label}: no row holds a value in {columns}")
    first, last = int(present[0]), int(present[-1])
    if first > 0:
        raise DataImportError(
            f"{where}: row {rows[0]}, trial {wide.label}: {columns} blank until row {rows[first]};"
            f" a trial must start at the file's first sample (t = {table.time[0]:g} s)"
        )
    n = last + 1
    if n < len(table.time):
        later = {}
        for name, values in ((wide.force_column, force), (wide.length_column, length)):
            held = np.flatnonzero(~np.isnan(values))
            if held.size and held[-1] > last:
                later[name] = int(rows[held[-1]])
        more = "".join(f"; {name!r} holds values to row {r}" for name, r in later.items())
        report.add(
            "note",
            f"trial {tid}: its columns end early: cut after its last complete row, row "
            f"{rows[last]} (t = {table.time[last]:g} s), {_plural(len(table.time) - n, 'row')} "
            f"before the file's end{more}",
            tm.id,
        )
    force, filled_f = _fill(
        force[:n], wide.force_number, wide.force_column, wide.label, rows, where
    )
    if use_length:
        length, filled_l = _fill(
            length[:n], wide.length_number, wide.length_column, wide.label, rows, where
        )
    else:
        length, filled_l = np.full(n, float(tm.length_mm or 0.0)), []
    for name, filled in ((wide.force_column, filled_f), (wide.length_column, filled_l)):
        if filled:
            report.add(
                "note",
                f"trial {tid}: blank cell(s) in {name!r} at row(s) {_ranges(filled)} filled by "
                "linear interpolation",
                tm.id,
            )
    return _Prepared(tm, wide, n, force, length)


def _infer(
    prepared: Sequence[_Prepared], mapping: ImportMapping, table: WideTable, report: ImportReport
) -> tuple[float, float, int]:
    """The file's stimulation onset and end (s), given or inferred, and the index of the first
    sample with stimulation on."""
    where = display_path(table.path)
    t = table.time
    if mapping.stim_on_s is not None and mapping.stim_off_s is not None:
        on = int(np.searchsorted(t, mapping.stim_on_s - 1e-9 * table.sample_dt))
        off = int(np.searchsorted(t, mapping.stim_off_s - 1e-9 * table.sample_dt))
        if on >= len(t) or on >= off:
            raise DataImportError(
                f"{mapping.source}: 'stimulation' on at {mapping.stim_on_s:g} s, off at "
                f"{mapping.stim_off_s:g} s: no sample of {where} ({t[0]:g} to {t[-1]:g} s) lies "
                "between them"
            )
        report.stimulation_source = f"given in {Path(mapping.source).name}"
        return mapping.stim_on_s, mapping.stim_off_s, on
    if not any(p.mapping.is_stimulated for p in prepared):
        report.stimulation_source = "none: no trial is stimulated"
        return math.nan, math.nan, 0
    if mapping.infer_from is not None:
        chosen = [p for p in prepared if p.mapping.id in mapping.infer_from]
    else:
        chosen = [p for p in prepared if p.mapping.role == ISOMETRIC_ROLE]
    if not chosen:
        raise DataImportError(
            f"{mapping.source}: no isometric trial to infer the stimulation from; give "
            '\'stimulation\': {"on_s": S, "off_s": S} or {"infer_from": [trial ids]}'
        )
    found: dict[str, StimulationTimes] = {}
    failures: list[DataImportError] = []
    for p in chosen:
        tid = str(p.mapping.id)
        try:
            found[tid] = infer_stimulation(t[: p.n], p.force, where=f"{where}: trial {tid}")
        except DataImportError as exc:
            failures.append(exc)
            report.add("warning", f"{exc}; not used to infer the stimulation", tid)
    if not found:
        raise failures[0]
    on, off = combine(list(found.values()))
    ids = list(found)
    report.inferred = found
    report.stimulation_source = (
        f"inferred from the force of trial(s) {ids} (the median of each trial's onset and end; "
        "docs/importing.md)"
    )
    each = ", ".join(f"{i} {x.on_s:g}-{x.off_s:g} s" for i, x in found.items())
    report.add(
        "note",
        f"stimulation inferred from the force of {_plural(len(ids), 'trial')}: on at {t[on]:g} s, "
        f"off at {t[off]:g} s (each trial: {each})",
    )
    far = [
        i
        for i, x in found.items()
        if max(abs(x.on_index - on), abs(x.off_index - off)) > AGREEMENT_SAMPLES
    ]
    if far:
        report.add(
            "warning",
            f"the trials disagree on the stimulation times by more than {AGREEMENT_SAMPLES} "
            f"samples ({AGREEMENT_SAMPLES * table.sample_dt:g} s): {each}; using the median, "
            f"{t[on]:g}-{t[off]:g} s (give 'stimulation' in the mapping to choose)",
        )
    return float(t[on]), float(t[off]), on


def _clusters(lengths: Mapping[str, float]) -> list[list[str]]:
    """Trial ids grouped by length: sorted by length, a new group where the gap to the previous
    trial exceeds :data:`SAME_LENGTH_MM`."""
    groups: list[list[str]] = []
    last = -math.inf
    for tid in sorted(lengths, key=lambda i: lengths[i]):
        if lengths[tid] - last > SAME_LENGTH_MM or not groups:
            groups.append([])
        groups[-1].append(tid)
        last = lengths[tid]
    return groups


def _agree(a: float, b: float) -> bool:
    """Two passive forces (N) agree: within :data:`PASSIVE_ABS_N`, or :data:`PASSIVE_REL` of the
    larger."""
    return abs(a - b) <= max(PASSIVE_ABS_N, PASSIVE_REL * max(abs(a), abs(b)))


def _check_lengths(
    prepared: Sequence[_Prepared], on: int, table: WideTable, report: ImportReport
) -> None:
    """Compare each trial's passive force before stimulation with the other trials at about the
    same length, and warn where it matches the trials at another length instead."""
    rest = on - _REST_MARGIN
    usable = [p for p in prepared if p.n > on]
    if rest < _MIN_REST:
        if len(usable) > 1:
            report.add(
                "note",
                f"{table.path.name}: {_plural(max(rest, 0), 'sample')} of rest before the "
                "stimulation: too few to compare the trials' passive forces with their lengths",
            )
        return
    force: dict[str, float] = {}
    length: dict[str, float] = {}
    column: dict[str, float] = {}
    by_id = {str(p.mapping.id): p for p in usable}
    for tid, p in by_id.items():
        window = p.force[:rest]
        if np.ptp(window) == 0.0:
            report.add(
                "warning",
                f"trial {tid}: the force is exactly {window[0]:g} N in all {rest} samples before "
                "the stimulation: it was probably zeroed (tared) before the contraction, so its "
                "passive force is not absolute; left out of the check of lengths against "
                "passive forces",
                tid,
            )
            continue
        force[tid] = float(np.median(window))
        length[tid] = float(np.median(p.length_file[:rest]))
        recorded = p.wide.length[:rest]
        recorded = recorded[~np.isnan(recorded)]
        column[tid] = float(np.median(recorded)) if recorded.size else math.nan
    groups = _clusters(length)
    home = {tid: g for g in groups for tid in g}

    order = list(force)

    def summary(ids: Sequence[str]) -> tuple[float, float, str]:
        """Median passive force (N) and length (mm) of ``ids``, and the ids in mapping order."""
        return (
            float(np.median([force[i] for i in ids])),
            float(np.median([length[i] for i in ids])),
            ", ".join(sorted(ids, key=order.index)),
        )

    flagged: set[str] = set()
    for tid in force:
        own = [i for i in home[tid] if i != tid]
        if not own or _agree(force[tid], summary(own)[0]):
            continue
        matches = [
            summary(g) for g in groups if g is not home[tid] and _agree(force[tid], summary(g)[0])
        ]
        if not matches:
            continue
        p_own, _, own_ids = summary(own)
        p_match, l_match, match_ids = min(matches, key=lambda m: abs(m[0] - force[tid]))
        flagged.add(tid)
        p = by_id[tid]
        if p.mapping.length_mm is None:
            told = f"its length column {p.wide.length_column!r} reads {length[tid]:+.2f} mm"
            advice = (
                "if the length column is wrong, give the trial's length in the mapping "
                f'("length_mm": {round(l_match, 1) + 0.0:g})'
            )
        else:
            told = f"the mapping's length_mm puts it at {length[tid]:+.2f} mm"
            advice = "check its length_mm"
        report.add(
            "warning",
            f"trial {tid}: {told} before the stimulation, but its passive force there, "
            f"{force[tid]:.2f} N, matches the trials at about {l_match:+.2f} mm ({p_match:.2f} N: "
            f"{match_ids}), not the {p_own:.2f} N of those at {length[tid]:+.2f} mm ({own_ids}); "
            f"{advice}",
            tid,
        )
    for tid in force:
        if tid in flagged:
            continue
        p = by_id[tid]
        own = [i for i in home[tid] if i != tid and i not in flagged]
        if p.mapping.length_mm is not None:
            reads = (
                f"{column[tid]:+.2f} mm before the stimulation"
                if math.isfinite(column[tid])
                else "blank before the stimulation"
            )
            text = (
                f"trial {tid}: length column {p.wide.length_column!r} ({reads}) replaced by "
                f"{p.mapping.length_mm:g} mm, as the mapping's length_mm says"
            )
            if own:
                p_own, _, own_ids = summary(own)
                verdict = "agrees" if _agree(force[tid], p_own) else "does not agree"
                text += (
                    f"; its passive force before the stimulation, {force[tid]:.2f} N, {verdict} "
                    f"with that of the other trials at that length ({p_own:.2f} N: {own_ids})"
                )
            report.add("note", text, tid)
        elif own and not _agree(force[tid], summary(own)[0]):
            p_own, _, own_ids = summary(own)
            report.add(
                "note",
                f"trial {tid}: its passive force before the stimulation, {force[tid]:.2f} N, "
                f"differs from that of the other trials at {length[tid]:+.2f} mm ({p_own:.2f} N: "
                f"{own_ids}), and matches no other length",
                tid,
            )


def _check_units(prepared: Sequence[_Prepared], mapping: ImportMapping, table: WideTable) -> None:
    """Refuse columns implausible for the muscle by a unit factor (:mod:`muscle_jax.plausibility`;
    a length column as the MTC length it gives)."""
    f = table.factors
    time = Column(table.time, repr(table.time_column), f[table.time_column])
    trials: list[tuple[Scale | None, dict[str, Column], bool]] = [(None, {"time": time}, False)]
    for p in prepared:
        tm, w = p.mapping, p.wide
        named = {"force": (p.force, w.force_number, w.force_column)}
        if tm.length_mm is None:
            named["length"] = (p.length_file, w.length_number, w.length_column)
        columns = {q: Column(v, f"column {n} {c!r}", f[c]) for q, (v, n, c) in named.items()}
        scale = muscle_scale(mapping.muscle, mapping.subjects.get(tm.subject or ""), tm.subject)
        trials.append((scale, columns, tm.is_stimulated))
    check_columns(
        display_path(table.path), DataImportError, trials, offset_mm=mapping.length_offset_mm
    )


def import_wide(path: str | os.PathLike, mapping: ImportMapping) -> tuple[Dataset, ImportReport]:
    """Import the wide export at ``path`` as the mapping describes it.

    Every trial of the file must be in the mapping (``exclude`` leaves one out), and every trial
    of the mapping in the file. Each trial's MTC length is ``length_offset_mm`` plus its length
    column (or its ``length_mm``); its stimulation is 1 from the onset to the end of stimulation
    (given in the mapping, or inferred from the force of the isometric trials) unless it is
    passive; its protocol object records where each value came from and its notes. Returns the
    dataset and the report of what was found and done.

    Raises :class:`~muscle_jax.errors.DataImportError` naming the file, row and column, or the
    mapping key, of the first problem that cannot be handled.
    """
    path = Path(path)
    where = display_path(path)
    report = ImportReport(path)
    table = read_wide_csv(path, ignore_columns=mapping.ignore_columns, report=report)
    in_file = {label.lower(): label for label in table.trials}
    mapped = {t.label.lower() for t in mapping.trials}
    missing = [t.label for t in mapping.trials if t.label.lower() not in in_file]
    if missing:
        raise DataImportError(
            f"{where}: {mapping.source} names trial(s) {missing}, which the file does not have; "
            f"its trials are {list(table.trials)}"
        )
    unmapped = [label for label in table.trials if label.lower() not in mapped]
    if unmapped:
        raise DataImportError(
            f"{where}: trial(s) {unmapped} of the file are not in {mapping.source}; add each "
            '(with "exclude": true to leave one out)'
        )
    excluded = [t.label for t in mapping.trials if t.exclude]
    if excluded:
        report.add("note", f"{path.name}: trial(s) {excluded} excluded, as the mapping says")
    prepared = [
        _prepare(t, table.trials[in_file[t.label.lower()]], table, report)
        for t in mapping.trials
        if not t.exclude
    ]
    if not prepared:
        raise DataImportError(f"{where}: every trial is excluded; nothing to import")
    _check_units(prepared, mapping, table)
    on_s, off_s, on = _infer(prepared, mapping, table, report)
    if math.isfinite(on_s):
        _check_lengths(prepared, on, table, report)
    t = table.time
    width = None
    if mapping.length_smoothing_s is not None:
        width = smoothing_width(mapping.length_smoothing_s, t, mapping.source)
        report.add(
            "note",
            f"{path.name}: length columns smoothed by a centred moving average of {width} "
            f"samples ({mapping.length_smoothing_s:g} s), as the mapping's length_smoothing_s "
            "says",
        )
    trials = []
    for p in prepared:
        tm = p.mapping
        tid = str(tm.id)
        time = t[: p.n]
        length = p.length_file
        if width is not None and tm.length_mm is None:
            length = smooth_length(length, width)
        l_m = mapping.length_offset_mm + length
        bad = np.flatnonzero(~(l_m > 0))
        if bad.size:
            k = int(bad[0])
            raise DataImportError(
                f"{where}: row {table.rows[k]}, column {p.wide.length_number} "
                f"{p.wide.length_column!r}: MTC length {l_m[k]:g} mm (length_offset_mm "
                f"{mapping.length_offset_mm:g} + {length[k]:g} mm) is not positive"
            )
        stimulated = tm.is_stimulated
        stim = stimulation_gate(time, on_s, off_s) if stimulated else np.zeros(p.n)
        if stimulated:
            report.stimulation[tid] = (on_s, off_s)
            if off_s > time[-1]:
                report.add(
                    "warning",
                    f"trial {tid}: ends at {time[-1]:g} s, before the stimulation "
                    + ("starts" if on_s > time[-1] else "ends"),
                    tid,
                )
        try:
            protocol = make_protocol(time, l_m, stim)
        except ProtocolError as exc:
            raise DataImportError(f"{where}: trial {tm.label}: {exc}") from None
        trials.append((p, protocol, stimulated))
    dataset_trials = []
    for p, protocol, stimulated in trials:
        tm = p.mapping
        tid = str(tm.id)
        info: dict[str, Any] = {"kind": tm.protocol.get("kind", tm.role or "unknown")}
        info.update(tm.protocol)
        info["source"] = {
            "file": path.name,
            "force_column": p.wide.force_column,
            "length_column": p.wide.length_column,
            "rows": [int(table.rows[0]), int(table.rows[p.n - 1])],
        }
        info["length_offset_mm"] = mapping.length_offset_mm
        if tm.length_mm is not None:
            info["length_mm"] = tm.length_mm
        elif width is not None:
            info["length_smoothing_samples"] = width
        info["stimulated"] = stimulated
        if stimulated:
            info["stim_on_s"] = on_s
            info["stim_off_s"] = off_s
            info["stimulation_source"] = report.stimulation_source
        else:
            info["stimulation_source"] = "none: an unstimulated trial"
        info["notes"] = ([tm.note] if tm.note else []) + report.for_trial(tid)
        if tm.role is not None:
            info["role"] = tm.role
        dataset_trials.append(Trial(tid, tm.subject, protocol, p.force, info))
    file_notes = [f"{m.level}: {m.text}" for m in report.messages if m.trial is None]
    provenance = (
        f"{mapping.provenance.strip()} Imported with muscle_jax.importing from {path.name} "
        f"(SHA-256 {table.sha256}) as {Path(mapping.source).name} describes it: MTC length = "
        f"{mapping.length_offset_mm:g} mm + the file's length column."
    )
    if file_notes:
        provenance += " Import report: " + " ".join(
            n if n.endswith(".") else n + "." for n in file_notes
        )
    dataset = Dataset(
        muscle=mapping.muscle,
        temperature_C=mapping.temperature_C,
        provenance=provenance,
        synthetic=mapping.synthetic,
        subjects=mapping.subjects,
        trials=tuple(dataset_trials),
    )
    return dataset, report


# --- writing -----------------------------------------------------------------------------------


def plot_overview(dataset: Dataset, report: ImportReport | None = None):
    """One panel per trial: force (N, left axis) and MTC length (mm, right axis) against time (s),
    the stimulation window shaded, and the samples the onset and end were inferred at marked on
    the trials they were inferred from. Returns a :class:`matplotlib.figure.Figure`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trials = dataset.trials
    cols = min(3, len(trials))
    rows = -(-len(trials) // cols)
    fig = Figure(figsize=(4.6 * cols, 2.9 * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    source = report.source.name if report is not None else dataset.muscle
    fig.suptitle(
        f"{source}: {len(trials)} trials ({dataset.muscle}); force black, MTC length blue; "
        "shaded: stimulation; triangles: the samples it was inferred at"
    )
    lo = min(float(np.min(t.protocol.l_m)) for t in trials)
    hi = max(float(np.max(t.protocol.l_m)) for t in trials)
    pad = max(0.5, 0.05 * (hi - lo))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[len(trials) :]:
        ax.set_visible(False)
    for ax, trial in zip(axes.flat, trials, strict=False):
        t = np.asarray(trial.protocol.time)
        stim = np.asarray(trial.protocol.stimulation)
        on = np.flatnonzero(stim > 0)
        if on.size:
            end = t[on[-1] + 1] if on[-1] + 1 < len(t) else t[-1]
            ax.axvspan(t[on[0]], end, color="C1", alpha=0.15, lw=0)
        ax.plot(t, trial.force, color="k", lw=0.8)
        inferred = report.inferred.get(trial.id) if report is not None else None
        if inferred is not None:
            k = [inferred.on_index, inferred.off_index]
            ax.plot(t[k], np.asarray(trial.force)[k], "v", color="C3", ms=6)
        ax.set_ylabel("force (N)")
        ax.set_xlabel("time (s)")
        length = ax.twinx()
        length.plot(t, np.asarray(trial.protocol.l_m), color="C0", lw=0.8)
        length.set_ylim(lo - pad, hi + pad)
        length.set_ylabel("MTC length (mm)", color="C0")
        ax.set_zorder(length.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax.set_title(f"{trial.id} ({trial.info.get('role')})", fontsize="medium")
    return fig


def write_import(
    dataset: Dataset,
    report: ImportReport,
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
) -> Path:
    """Write an imported dataset to folder ``path`` (:func:`muscle_jax.write_dataset`) with the
    overview figure :data:`OVERVIEW` (:func:`plot_overview`) beside its manifest.

    Both are written into a temporary folder beside ``path`` and renamed into place together, so
    a failure leaves the earlier folder or none. An existing non-empty folder is refused unless
    ``overwrite``. :func:`muscle_jax.load_dataset` reads only the manifest and the trial files it
    lists, so the figure does not disturb it. Returns ``path``.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise DataImportError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DataImportError(f"{out}: folder exists and is not empty (overwrite=True replaces it)")
    check_inputs_kept([], [("the export", report.source)], replaced=out)
    figure = plot_overview(dataset, report)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".import"))
    try:
        folder = write_dataset(dataset, staging / "dataset")
        with atomic_open(folder / OVERVIEW, binary=True) as fh:
            figure.savefig(fh, format="png", dpi=100)
        _swap_in(folder, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out
