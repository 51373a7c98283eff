"""Import of "long" lab exports: one CSV file per trial, a folder of them or a list of files.

Each file holds one trial: row 1 names its columns with the unit in each name, as a wide export
does but without a trial label (``Time (s),Length (mm),Force (N)``, or ``t (ms),L (m),F (mN)``),
and optionally a ``Stimulation`` (or ``Stim``) column of values from 0 to 1; then one row per
sample. The length is the length change from the reference length, as in a wide export: the MTC
length is the mapping's ``length_offset_mm`` plus it. The trial's label is the file's name
without ``.csv``; the mapping's ``trial`` names it (ids default to the label). Time must be
uniformly sampled (stamps within :data:`~muscle_jax.importers.wide_csv.GRID_TOLERANCE` of a
grid are put on it, as in a wide export), or resampled when asked
(:mod:`muscle_jax.importers.resample`). Blank cells are refused: a trial file has no other
trial to be cut against. ``docs/importing.md`` has the format and its messages.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from muscle_jax.datasets import Dataset
from muscle_jax.errors import DataImportError
from muscle_jax.files import display_path
from muscle_jax.importers.assemble import Trace, assemble, check_samples
from muscle_jax.importers.mapping import ImportMapping
from muscle_jax.importers.report import ImportReport
from muscle_jax.importers.resample import (
    check_increasing,
    resample,
    resampling_record,
)
from muscle_jax.importers.wide_csv import (
    FORCE_UNITS,
    HEADER_UNIT,
    LENGTH_UNITS,
    TIME_NAME,
    TIME_UNITS,
    HeaderColumn,
    cell_number,
    csv_rows,
    drop_repeats,
    read_text,
    uniform_time,
)
from muscle_jax.plausibility import Column

#: Suffix of the files a folder import reads (any letter case).
SUFFIX = ".csv"
#: The name (without its unit) of a long-format file's force column.
LONG_FORCE = re.compile(r"^(?:force|f)$", re.IGNORECASE)
_LENGTH = re.compile(r"^(?:length|l)$", re.IGNORECASE)
_STIMULATION = re.compile(r"^(?:stimulation|stim)$", re.IGNORECASE)
#: The units a stimulation column may name: none, or a dimensionless one.
_STIMULATION_UNITS = ("", "1", "-")
_EXPECTED = (
    "expected 'Time (s)' or 'Time (ms)', 'Length (mm)' or 'Length (m)', 'Force (N)' or "
    "'Force (mN)', and optionally 'Stimulation'"
)


def csv_files(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """The files of a long-format import: each path a CSV file, or a folder whose ``*.csv``
    files (any letter case, sorted by name) are read. A folder without one raises."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() == SUFFIX and f.is_file())
            if not found:
                raise DataImportError(f"{display_path(p)}: no {SUFFIX} file in the folder")
            files.extend(found)
        else:
            files.append(p)
    if not files:
        raise DataImportError("no file to import")
    return files


def _classify(j: int, name: str, where: str) -> HeaderColumn:
    """What header cell ``name`` (column ``j``, 0-based) of a long-format file gives."""
    match = HEADER_UNIT.match(name)
    base, unit = (match["name"].strip(), match["unit"]) if match else (name, "")
    if _STIMULATION.match(base):
        if unit not in _STIMULATION_UNITS:
            raise DataImportError(
                f"{where}: row 1, column {j + 1} {name!r}: a stimulation column is "
                f"dimensionless (0 to 1), not in {unit!r}"
            )
        return HeaderColumn(j, name, "stimulation", "", 1.0)
    if match is None:
        raise DataImportError(
            f"{where}: row 1, column {j + 1} {name!r}: no unit in the name ({_EXPECTED})"
        )
    for pattern, quantity, units in (
        (TIME_NAME, "time", TIME_UNITS),
        (LONG_FORCE, "force", FORCE_UNITS),
        (_LENGTH, "length", LENGTH_UNITS),
    ):
        if pattern.match(base):
            if unit not in units:
                raise DataImportError(
                    f"{where}: row 1, column {j + 1} {name!r}: unknown {quantity} unit {unit!r} "
                    f"(use {' or '.join(repr(u) for u in units)})"
                )
            return HeaderColumn(j, name, quantity, "", units[unit])
    raise DataImportError(
        f"{where}: row 1, column {j + 1} {name!r}: not a time, length, force or stimulation "
        f"column ({_EXPECTED})"
    )


def _header(cells: list[str], ignore: Iterable[str], where: str) -> dict[str, HeaderColumn]:
    """The columns of row 1 by quantity: time, force and length required, stimulation optional;
    columns named in ``ignore`` (the mapping's ``ignore_columns``) are skipped."""
    found: dict[str, HeaderColumn] = {}
    skip = set(ignore)
    for j, raw in enumerate(cells):
        name = raw.strip()
        if name in skip:
            continue
        if not name:
            raise DataImportError(f"{where}: row 1, column {j + 1}: a column without a name")
        col = _classify(j, name, where)
        if col.quantity in found:
            first = found[col.quantity]
            raise DataImportError(
                f"{where}: row 1: columns {first.index + 1} {first.name!r} and {j + 1} {name!r} "
                f"both give the {col.quantity}"
            )
        found[col.quantity] = col
    missing = [q for q in ("time", "length", "force") if q not in found]
    if missing:
        raise DataImportError(f"{where}: row 1: no {' or '.join(missing)} column ({_EXPECTED})")
    return found


def read_long_csv(
    path: str | os.PathLike,
    *,
    resample_dt: float | None = None,
    ignore_columns: Iterable[str] = (),
    report: ImportReport | None = None,
) -> Trace:
    """Read one long-format file as a :class:`~muscle_jax.importers.assemble.Trace` (module
    docstring). With ``resample_dt`` (s) the samples are resampled onto that uniform step by
    linear interpolation; without it, time that is not uniform raises, naming the first
    non-uniform step. Columns named in ``ignore_columns`` are skipped. Raises
    :class:`~muscle_jax.errors.DataImportError` naming the file, row and column of what cannot
    be read."""
    path = Path(path)
    where = display_path(path)
    report = report if report is not None else ImportReport(path)
    text, digest = read_text(path)
    columns: dict[str, HeaderColumn] = {}
    width = 0
    values: dict[str, list[float]] = {}
    rows: list[int] = []
    for row, cells in csv_rows(text, where):
        blank = not any(c.strip() for c in cells)
        if not columns:
            if blank or row != 1:
                raise DataImportError(f"{where}: row 1 is empty; the header must be row 1")
            columns = _header(cells, ignore_columns, where)
            width = len(cells)
            values = {q: [] for q in columns}
            continue
        if blank:
            continue
        if any(c.strip() for c in cells[width:]):
            raise DataImportError(
                f"{where}: row {row}: {len(cells)} cells, but the header has {width} (a value "
                "beyond the last named column)"
            )
        for q, col in columns.items():
            value = cell_number(cells[col.index] if col.index < len(cells) else "", where, row, col)
            if math.isnan(value):
                raise DataImportError(
                    f"{where}: row {row}, column {col.index + 1} {col.name!r}: blank cell (a "
                    "trial file must have a value in every column of every row)"
                )
            values[q].append(value)
        rows.append(row)
    if not columns:
        raise DataImportError(f"{where}: empty file (no header row)")
    check_samples(len(rows), where)
    row_numbers = np.asarray(rows, dtype=np.int64)
    by_index = {columns[q].index: np.asarray(v, dtype=float) for q, v in values.items()}
    time_col = columns["time"]
    keep = drop_repeats(by_index, row_numbers, time_col, path, report)
    data = {q: np.asarray(values[q], dtype=float)[keep] for q in columns}
    row_numbers = row_numbers[keep]
    check_samples(len(row_numbers), where)
    if "stimulation" in data:
        stim = data["stimulation"]
        bad = np.flatnonzero((stim < 0) | (stim > 1))
        if bad.size:
            col = columns["stimulation"]
            raise DataImportError(
                f"{where}: row {row_numbers[bad[0]]}, column {col.index + 1} {col.name!r}: "
                f"{stim[bad[0]]:g} is outside 0 to 1"
            )
    t = data["time"]
    resampling = None
    if resample_dt is None:
        t, _ = uniform_time(t, row_numbers, time_col, path, report)
    else:
        check_increasing(t, row_numbers, where, f"{time_col.index + 1} {time_col.name!r}")
        curves = {q: (t, v) for q, v in data.items() if q != "time"}
        t, resampled = resample(curves, resample_dt, where)
        resampling = resampling_record(resample_dt, {q: len(row_numbers) for q in curves}, t)
        data = {**resampled, "time": t}
        report.add(
            "note",
            f"{path.name}: {len(row_numbers)} samples resampled at {resample_dt:g} s by linear "
            f"interpolation to {len(t)}",
        )
    quantities = ("time", "force", "length")
    return Trace(
        label=path.stem,
        where=where,
        time=t,
        force=data["force"],
        length=data["length"],
        stimulation=data.get("stimulation"),
        columns={
            q: Column(
                data[q] if q != "time" else t,
                f"column {columns[q].index + 1} {columns[q].name!r}",
                columns[q].factor,
            )
            for q in quantities
        },
        source={
            "file": path.name,
            "sha256": digest,
            "columns": {q: columns[q].name for q in columns},
            "rows": [int(row_numbers[0]), int(row_numbers[-1])],
        },
        resampling=resampling,
    )


def import_long(
    paths: Sequence[str | os.PathLike],
    mapping: ImportMapping,
    *,
    resample_dt: float | None = None,
    remove_spikes: bool = False,
) -> tuple[Dataset, ImportReport]:
    """Import long-format files (a trial per file; folders are read for their ``*.csv``) as the
    mapping describes them (:func:`~muscle_jax.importers.assemble.assemble`); ``remove_spikes``
    replaces single-sample force spikes (:mod:`muscle_jax.importers.spikes`). Returns the dataset
    and the report of what was found and done."""
    files = csv_files(paths)
    report = ImportReport(files[0].parent if len(files) > 1 else files[0])
    traces = [
        read_long_csv(
            f, resample_dt=resample_dt, ignore_columns=mapping.ignore_columns, report=report
        )
        for f in files
    ]
    names = ", ".join(f.name for f in files)
    dataset = assemble(
        traces,
        mapping,
        report,
        what=f"the long-format file(s) {names}",
        remove_spikes=remove_spikes,
    )
    return dataset, report
