"""Import of digitised or irregularly sampled traces: several curves per file, force and length
in the same or separate files, time not uniform.

A curve is one trace of one trial: its name says what it is, as a wide export's column name does
(``F51 (N)``, ``L51 (mm)``: force or length, the trial's label, the unit; rename the curves so
in the digitiser before exporting), and its points are ``(x, y)`` with ``x`` the time. These CSV
layouts are read, as WebPlotDigitizer exports them:

- one curve per pair of columns, row 1 naming each curve over its pair and row 2 ``X,Y`` under
  each (its "export all datasets" layout): ``F51 (N),,L51 (mm),`` / ``X,Y,X,Y``; curves may have
  different numbers of points (blank cells below the shorter);
- one header row of pairs, the time's name over ``x`` and the curve's name over ``y`` (one
  dataset's export: ``x,F51 (N)``, or ``Time (ms),F51 (N),Time (ms),L51 (mm)``), and several
  such blocks one below the other, each starting at its header row;
- three columns ``curve,x,y``, one point per row, the curve's name in the first.

The time unit is the ``x`` column's (``Time (s)``, ``t (ms)``), or ``time_unit`` where it is a
bare ``x``. Each curve's points must be in increasing time. Digitised points are never uniform:
without a resampling step the import is refused, naming the file and the first non-uniform step;
with one, each trial's force and length curves are resampled onto one uniform grid over the span
they share (:mod:`muscle_jax.importers.resample`), and the method, the step and each curve's
source point count go into the trial's manifest ``resampling`` object. A trial needs a force and
a length curve; the dataset is built as for long-format files
(:func:`muscle_jax.importers.assemble.assemble`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muscle_jax.datasets import Dataset
from muscle_jax.errors import DataImportError
from muscle_jax.files import display_path
from muscle_jax.importers.assemble import Trace, assemble, check_samples
from muscle_jax.importers.long_csv import csv_files
from muscle_jax.importers.mapping import ImportMapping
from muscle_jax.importers.report import ImportReport
from muscle_jax.importers.resample import (
    check_increasing,
    first_irregular_step,
    resample,
    resampling_record,
)
from muscle_jax.importers.wide_csv import (
    FORCE_NAME,
    FORCE_UNITS,
    HEADER_UNIT,
    LENGTH_NAME,
    LENGTH_UNITS,
    TIME_NAME,
    TIME_UNITS,
    HeaderColumn,
    cell_number,
    csv_rows,
    read_text,
)
from muscle_jax.plausibility import Column

#: Header cells of the first column of the ``curve,x,y`` layout.
_CURVE_HEADERS = ("curve", "dataset", "name", "series")
_BARE_X = re.compile(r"^x$", re.IGNORECASE)
_BARE_Y = re.compile(r"^y$", re.IGNORECASE)


@dataclass(frozen=True)
class Curve:
    """One digitised curve.

    Attributes:
      name: its name (``F51 (N)``).
      quantity: ``"force"`` or ``"length"``.
      label: the trial's label (``51``).
      where: the file, as messages name it.
      column: the column its ``y`` values are in (1-based), for messages.
      t: time of each point (s).
      y: value of each point (N or mm).
      rows: the spreadsheet row of each point.
      factor: the factor its unit was converted with.
    """

    name: str
    quantity: str
    label: str
    where: str
    column: int
    t: np.ndarray
    y: np.ndarray
    rows: np.ndarray
    factor: float


def _curve_kind(name: str, where: str, row: int, column: int) -> tuple[str, str, float]:
    """``(quantity, trial label, unit factor)`` of a curve name such as ``F51 (N)``."""
    match = HEADER_UNIT.match(name)
    base, unit = (match["name"].strip(), match["unit"]) if match else (name, None)
    for pattern, quantity, units in (
        (FORCE_NAME, "force", FORCE_UNITS),
        (LENGTH_NAME, "length", LENGTH_UNITS),
    ):
        m = pattern.match(base)
        if m is None:
            continue
        if unit not in units:
            raise DataImportError(
                f"{where}: row {row}, column {column}: curve {name!r}: "
                + (f"unknown {quantity} unit {unit!r}" if unit else "no unit in the name")
                + f" (use {' or '.join(repr(u) for u in units)})"
            )
        return quantity, m["label"], units[unit]
    raise DataImportError(
        f"{where}: row {row}, column {column}: curve {name!r} is not a force or length curve of "
        "a trial (name it like 'F51 (N)' or 'L51 (mm)' in the digitiser)"
    )


def _time_factor(name: str, time_unit: str, where: str, column: int, row: int = 1) -> float:
    """The factor to s of an ``x`` column named ``name`` (a bare ``x`` is in ``time_unit``)."""
    if _BARE_X.match(name.strip()):
        return TIME_UNITS[time_unit]
    match = HEADER_UNIT.match(name.strip())
    if match and TIME_NAME.match(match["name"].strip()) and match["unit"] in TIME_UNITS:
        return TIME_UNITS[match["unit"]]
    raise DataImportError(
        f"{where}: row {row}, column {column} {name!r}: not a time column ('x', 'Time (s)' or "
        "'Time (ms)')"
    )


def _points(
    rows: list[tuple[int, list[str]]], start: int, j: int, factor_t: float, where: str, name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of the curve in columns ``j`` (x) and ``j + 1`` (y) from ``rows[start:]``: a
    row blank in both is past the curve's end; one blank cell of a pair is refused."""
    t, y, at = [], [], []
    xcol = HeaderColumn(j, f"x of {name}", "time", "", factor_t)
    ycol = HeaderColumn(j + 1, name, "y", "", 1.0)
    for row, cells in rows[start:]:
        cx = cells[j].strip() if j < len(cells) else ""
        cy = cells[j + 1].strip() if j + 1 < len(cells) else ""
        if not cx and not cy:
            continue
        if not cx or not cy:
            raise DataImportError(
                f"{where}: row {row}, column {j + (1 if not cx else 2)}: curve {name!r} has "
                f"{'no x' if not cx else 'no y'} beside its {'y' if not cx else 'x'}"
            )
        t.append(cell_number(cx, where, row, xcol))
        y.append(cell_number(cy, where, row, ycol))
        at.append(row)
    return np.asarray(t), np.asarray(y), np.asarray(at, dtype=np.int64)


def read_curves(path: str | os.PathLike, *, time_unit: str = "s") -> list[Curve]:
    """The curves of one digitised file, in any of the layouts of the module docstring.
    Raises :class:`~muscle_jax.errors.DataImportError` naming the file, row and column of what
    cannot be read."""
    path = Path(path)
    where = display_path(path)
    if time_unit not in TIME_UNITS:
        raise DataImportError(f"time unit {time_unit!r}: use {' or '.join(map(repr, TIME_UNITS))}")
    text, _ = read_text(path)
    rows = [(r, c) for r, c in csv_rows(text, where) if any(x.strip() for x in c)]
    if not rows:
        raise DataImportError(f"{where}: empty file (no header row)")
    head = [c.strip() for c in rows[0][1]]
    while head and not head[-1]:
        head.pop()
    curves: list[Curve] = []
    if len(head) == 3 and head[0].lower() in _CURVE_HEADERS:
        factor_t = _time_factor(head[1], time_unit, where, 2)
        groups: dict[str, list[tuple[int, list[str]]]] = {}
        for row, cells in rows[1:]:
            name = cells[0].strip() if cells else ""
            if not name:
                raise DataImportError(f"{where}: row {row}, column 1: a point without a curve name")
            groups.setdefault(name, []).append((row, ["", *cells[1:3]]))
        for name, points in groups.items():
            t, y, at = _points(points, 0, 1, factor_t, where, name)
            curves.append(_curve(name, where, points[0][0], 3, t, y, at))
    else:
        blocks = [rows] if _is_xy_row(rows[1][1] if len(rows) > 1 else []) else _blocks(rows)
        for block in blocks:
            curves.extend(_pair_curves(block, where, time_unit))
    return curves


def _is_xy_row(cells: list[str]) -> bool:
    """Whether a row is the ``X,Y,X,Y`` second header row of the "export all" layout."""
    named = [c.strip() for c in cells]
    while named and not named[-1]:
        named.pop()
    return bool(named) and all(
        (_BARE_X if k % 2 == 0 else _BARE_Y).match(c) for k, c in enumerate(named)
    )


def _blocks(rows: list[tuple[int, list[str]]]) -> list[list[tuple[int, list[str]]]]:
    """The file cut into blocks, each starting at a header row (a row whose first cell is not a
    number): one dataset's exports pasted one below the other (``x,Curve1`` ... ``x,Curve2``)."""
    blocks: list[list[tuple[int, list[str]]]] = []
    for row, cells in rows:
        first = cells[0].strip() if cells else ""
        try:
            float(first)
            header = False
        except ValueError:
            header = bool(first)
        if header or not blocks:
            blocks.append([])
        blocks[-1].append((row, cells))
    return blocks


def _pair_curves(rows: list[tuple[int, list[str]]], where: str, time_unit: str) -> list[Curve]:
    """The curves of one block of pairs of columns: its header row, the ``X,Y`` row under it
    where the block has one, then the points."""
    row1, cells = rows[0]
    head = [c.strip() for c in cells]
    while head and not head[-1]:
        head.pop()
    two_rows = len(rows) > 1 and _is_xy_row(rows[1][1])
    if len(head) % 2 and not two_rows:
        raise DataImportError(
            f"{where}: row {row1}: {len(head)} named columns; a digitised file holds pairs "
            "of columns (x, then the curve), or the columns 'curve,x,y'"
        )
    curves = []
    for j in range(0, len(head), 2):
        if two_rows:
            name, factor_t = head[j], TIME_UNITS[time_unit]
        else:
            name = head[j + 1]
            factor_t = _time_factor(head[j], time_unit, where, j + 1, row1)
        if not name:
            raise DataImportError(f"{where}: row {row1}, column {j + 1}: a curve without a name")
        t, y, at = _points(rows, 2 if two_rows else 1, j, factor_t, where, name)
        curves.append(_curve(name, where, row1, j + 2, t, y, at))
    return curves


def _curve(
    name: str, where: str, row: int, column: int, t: np.ndarray, y: np.ndarray, at: np.ndarray
) -> Curve:
    quantity, label, factor = _curve_kind(name, where, row, column)
    check_samples(len(t), f"{where}: curve {name!r}")
    check_increasing(t, at, where, f"{column - 1} (x of {name!r})")
    return Curve(name, quantity, label, where, column, t, y * factor, at, factor)


def _irregular(curve: Curve) -> str | None:
    """The message for a curve whose time is not uniform, or ``None``."""
    i = first_irregular_step(curve.t)
    if i is None:
        return None
    step, first = curve.t[i + 1] - curve.t[i], curve.t[1] - curve.t[0]
    return (
        f"{curve.where}: rows {curve.rows[i]}-{curve.rows[i + 1]}, column {curve.column - 1} "
        f"(x of {curve.name!r}): not uniformly sampled: step {step:.6g} s, the first step is "
        f"{first:.6g} s (give a resampling step, --resample DT in s, to resample it)"
    )


def _trace(label: str, force: Curve, length: Curve, resample_dt: float | None) -> Trace:
    """The trial of a force and a length curve, on one uniform grid."""
    where = force.where if force.where == length.where else f"{force.where} and {length.where}"
    if resample_dt is None:
        for curve in (force, length):
            message = _irregular(curve)
            if message:
                raise DataImportError(message)
        if len(force.t) != len(length.t) or not np.allclose(force.t, length.t, rtol=0, atol=1e-9):
            raise DataImportError(
                f"{where}: curves {force.name!r} and {length.name!r} are not sampled at the same "
                "times (give a resampling step, --resample DT in s, to resample both)"
            )
        t, f, ln, resampling = force.t, force.y, length.y, None
    else:
        t, values = resample(
            {"force": (force.t, force.y), "length": (length.t, length.y)},
            resample_dt,
            f"{where}: trial {label}",
        )
        f, ln = values["force"], values["length"]
        resampling = resampling_record(
            resample_dt, {"force": len(force.t), "length": len(length.t)}, t
        )
    check_samples(len(t), f"{where}: trial {label}")
    return Trace(
        label=label,
        where=where,
        time=t,
        force=f,
        length=ln,
        stimulation=None,
        columns={
            "time": Column(t, f"the time of curve {force.name!r}", 1.0),
            "force": Column(f, f"curve {force.name!r}", force.factor),
            "length": Column(ln, f"curve {length.name!r}", length.factor),
        },
        source={
            "files": {"force": Path(force.where).name, "length": Path(length.where).name},
            "curves": {"force": force.name, "length": length.name},
            "rows": {
                "force": [int(force.rows[0]), int(force.rows[-1])],
                "length": [int(length.rows[0]), int(length.rows[-1])],
            },
        },
        resampling=resampling,
    )


def import_digitised(
    paths: Sequence[str | os.PathLike],
    mapping: ImportMapping,
    *,
    resample_dt: float | None = None,
    time_unit: str = "s",
    remove_spikes: bool = False,
) -> tuple[Dataset, ImportReport]:
    """Import digitised curves from ``paths`` (files, or folders read for their ``*.csv``): one
    trial per label with a force and a length curve (module docstring), as the mapping describes
    them; ``remove_spikes`` replaces single-sample force spikes
    (:mod:`muscle_jax.importers.spikes`). Returns the dataset and the report."""
    files = csv_files(paths)
    report = ImportReport(files[0].parent if len(files) > 1 else files[0])
    by_trial: dict[str, dict[str, Curve]] = {}
    for f in files:
        for curve in read_curves(f, time_unit=time_unit):
            have = by_trial.setdefault(curve.label.lower(), {})
            if curve.quantity in have:
                first = have[curve.quantity]
                raise DataImportError(
                    f"{curve.where}: curve {curve.name!r} gives the {curve.quantity} of trial "
                    f"{curve.label}, as curve {first.name!r} of {first.where} does"
                )
            have[curve.quantity] = curve
    traces = []
    for found in by_trial.values():
        one = next(iter(found.values()))
        missing = [q for q in ("force", "length") if q not in found]
        if missing:
            raise DataImportError(
                f"{one.where}: trial {one.label} has a {one.quantity} curve ({one.name!r}) but "
                f"no {missing[0]} curve in the files"
            )
        traces.append(_trace(found["force"].label, found["force"], found["length"], resample_dt))
        if resample_dt is not None:
            n = len(traces[-1].time)
            report.add(
                "note",
                f"trial {found['force'].label}: curves {found['force'].name!r} "
                f"({len(found['force'].t)} points) and {found['length'].name!r} "
                f"({len(found['length'].t)} points) resampled at {resample_dt:g} s by linear "
                f"interpolation to {n} samples",
            )
    names = ", ".join(f.name for f in files)
    dataset = assemble(
        traces, mapping, report, what=f"the digitised file(s) {names}", remove_spikes=remove_spikes
    )
    return dataset, report
