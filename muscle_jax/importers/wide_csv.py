"""The reader of a "wide" lab export: one CSV file holding one time column and, per trial ``n``,
a force column and a length column, the unit in each name (``Time (s),F43 (N),L43 (mm),F44 (N),
L44 (mm),...``); :func:`read_wide_csv` returns it as a :class:`WideTable` (``docs/importing.md``).
"""

from __future__ import annotations

import array
import csv
import hashlib
import io
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from muscle_jax.errors import DataImportError
from muscle_jax.files import display_path, read_input_bytes
from muscle_jax.importers.report import ImportReport, plural, ranges

#: Largest export read (bytes): 200 MB, as for a dataset's trial CSV.
MAX_CSV_BYTES = 200_000_000
#: Time stamps within this fraction of the sample interval of a uniform grid are put on it.
GRID_TOLERANCE = 0.25
#: Relative step tolerance of a uniformly sampled time column (as the dataset loader checks it).
UNIFORM_RTOL = 1e-6

#: Units a column name may give, and their factors to s, mm and N.
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
LENGTH_UNITS = {"mm": 1.0, "m": 1e3}
FORCE_UNITS = {"N": 1.0, "mN": 1e-3}
#: A column name with its unit in brackets: ``Time (s)``, ``F43 [mN]``.
HEADER_UNIT = re.compile(r"^(?P<name>[^()\[\]]*?)\s*[(\[]\s*(?P<unit>[^()\[\]]*?)\s*[)\]]$")
TIME_NAME = re.compile(r"^(?:time|t)$", re.IGNORECASE)
FORCE_NAME = re.compile(r"^(?:force|f)[\s_]*(?P<label>[A-Za-z0-9]+)$", re.IGNORECASE)
LENGTH_NAME = re.compile(r"^(?:length|l)[\s_]*(?P<label>[A-Za-z0-9]+)$", re.IGNORECASE)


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
class HeaderColumn:
    """A header cell: its index, name, what it gives (``time``, ``force``, ``length``), the
    trial label and the factor to s, N or mm."""

    index: int
    name: str
    quantity: str
    label: str
    factor: float


def _classify(j: int, name: str, where: str) -> HeaderColumn:
    """What header cell ``name`` (column ``j``, 0-based) gives, and its unit's factor."""
    expected = (
        "expected 'Time (s)' or 'Time (ms)', 'F<trial> (N)' or 'F<trial> (mN)', 'L<trial> (mm)' "
        "or 'L<trial> (m)'"
    )
    match = HEADER_UNIT.match(name)
    if match is None:
        raise DataImportError(
            f"{where}: row 1, column {j + 1} {name!r}: no unit in the name ({expected}; or list "
            "it in the mapping's 'ignore_columns')"
        )
    base, unit = match["name"].strip(), match["unit"]
    for pattern, quantity, units in (
        (TIME_NAME, "time", TIME_UNITS),
        (FORCE_NAME, "force", FORCE_UNITS),
        (LENGTH_NAME, "length", LENGTH_UNITS),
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
        return HeaderColumn(j, name, quantity, label, units[unit])
    raise DataImportError(
        f"{where}: row 1, column {j + 1} {name!r}: not a time, force or length column ({expected};"
        " or list it in the mapping's 'ignore_columns')"
    )


def _header(
    cells: list[str], ignore: Iterable[str], where: str
) -> tuple[list[HeaderColumn], list[int]]:
    """The columns of the header row, checked: one time column, and a force and a length column
    per trial label. Returns them and the indices of the columns without a name (which must stay
    blank); columns named in ``ignore`` are left out."""
    ignore = set(ignore)
    columns: list[HeaderColumn] = []
    unnamed: list[int] = []
    seen: dict[tuple[str, str], HeaderColumn] = {}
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


def cell_number(cell: str, where: str, row: int, col: HeaderColumn) -> float:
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


def read_text(path: Path) -> tuple[str, str]:
    """The file's text (UTF-8, a byte-order mark allowed) and its SHA-256."""
    where = display_path(path)
    raw = read_input_bytes(path, what="export", limit=MAX_CSV_BYTES, error=DataImportError)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataImportError(f"{where}: not a text file (not UTF-8)") from None
    return text, hashlib.sha256(raw).hexdigest()


def csv_rows(text: str, where: str) -> Iterable[tuple[int, list[str]]]:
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
    text, digest = read_text(path)
    columns: list[HeaderColumn] = []
    unnamed: list[int] = []
    width = 0
    values: dict[int, array.array] = {}
    rows = array.array("q")
    untimed: list[int] = []
    untimed_columns: set[int] = set()
    blank_rows = 0
    time_col: HeaderColumn | None = None
    for row, cells in csv_rows(text, where):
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
        if math.isnan(cell_number(stamp, where, row, time_col)):
            untimed.append(row)
            untimed_columns.update(
                c.index
                for c in columns
                if c is not time_col and c.index < len(cells) and cells[c.index].strip()
            )
            continue
        for col in columns:
            cell = cells[col.index] if col.index < len(cells) else ""
            values[col.index].append(cell_number(cell, where, row, col))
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
            f"{path.name}: dropped {plural(len(untimed), 'row')} without a time stamp (rows "
            f"{ranges(untimed)}); {held}",
        )
    if blank_rows:
        report.add("note", f"{path.name}: skipped {plural(blank_rows, 'blank row')}")
    if not rows:
        raise DataImportError(f"{where}: no rows with a time stamp")
    data = {j: np.frombuffer(a, dtype=float).copy() for j, a in values.items()}
    row_numbers = np.frombuffer(rows, dtype=np.int64).copy()
    keep = drop_repeats(data, row_numbers, time_col, path, report)
    data = {j: a[keep] for j, a in data.items()}
    row_numbers = row_numbers[keep]
    time, dt = uniform_time(data[time_col.index], row_numbers, time_col, path, report)
    trials: dict[str, WideTrial] = {}
    by_label: dict[str, dict[str, HeaderColumn]] = {}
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


def drop_repeats(
    data: dict[int, np.ndarray], rows: np.ndarray, time_col: HeaderColumn, path: Path, report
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
            f"{path.name}: dropped {plural(len(dropped), 'row')} repeating the row before "
            f"(rows {ranges(dropped)})",
        )
    return keep


def uniform_time(
    t: np.ndarray, rows: np.ndarray, time_col: HeaderColumn, path: Path, report: ImportReport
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
            f"{t[i + 1]:.10g} s: {plural(missing, 'sample')} of {dt:.6g} s missing"
        )
    raise DataImportError(
        f"{where}: row {rows[i + 1]}, {name}: not uniformly sampled: step {step:.10g} s, the "
        f"file's sample interval is {dt:.10g} s"
    )
