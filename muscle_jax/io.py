"""CSV output of traces and sweeps, with the unit of every column in its name.

Values are written as plain decimal floats with 10 significant digits (``'%.10g'``). Files are
written through a temporary file and a rename (:func:`muscle_jax.files.write_text_atomic`), so a
failure never leaves a partial file.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Sequence

import numpy as np

from muscle_jax.files import write_text_atomic
from muscle_jax.simulate import Trace
from muscle_jax.sweep import SweepRow

#: Number format of every value written.
FLOAT_FORMAT = "%.10g"

#: The trace fields written, in order, and their column names (unit suffixed).
TRACE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("time", "time_s"),
    ("l_m", "l_m_mm"),
    ("stimulation", "stimulation"),
    ("Q", "Q"),
    ("l_ce", "l_ce_mm"),
    ("v_ce", "v_ce_mm_s"),
    ("F_see", "F_see_N"),
    ("F_pee", "F_pee_N"),
    ("F", "F_N"),
    ("F_history", "F_history_N"),
)

#: The sweep row fields written, in order; their names already carry their units.
SWEEP_COLUMNS: tuple[str, ...] = SweepRow._fields

#: History state fields that are velocities (``l_oce``/s); all others are lengths (``l_oce``).
_HISTORY_VELOCITIES = frozenset({"v_ef"})


def history_column(field: str) -> str:
    """The CSV column name of a history state field: ``<field>_l_oce``, or ``<field>_l_oce_s``
    for a velocity (``v_ef``)."""
    return f"{field}_l_oce_s" if field in _HISTORY_VELOCITIES else f"{field}_l_oce"


def _history_items(history) -> list[tuple[str, np.ndarray]]:
    """``(field, values)`` of a trace's history state; none for the H model's empty ``()``."""
    fields = getattr(history, "_fields", None)
    if fields is None:
        if len(history):
            raise ValueError("trace history must be a NamedTuple of arrays, or () for none")
        return []
    return [(f, np.asarray(getattr(history, f), dtype=float)) for f in fields]


def _csv_text(header: Sequence[str], columns: Sequence[np.ndarray]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in zip(*columns, strict=True):
        writer.writerow([FLOAT_FORMAT % value for value in row])
    return buffer.getvalue()


def write_trace_csv(trace: Trace, path: str | os.PathLike) -> None:
    """Write one (unbatched) :class:`~muscle_jax.simulate.Trace` to ``path`` as CSV.

    Columns: ``time_s, l_m_mm, stimulation, Q, l_ce_mm, v_ce_mm_s, F_see_N, F_pee_N, F_N,
    F_history_N``, then one per history state field (:func:`history_column`), one row per sample.
    """
    items = [
        (column, np.asarray(getattr(trace, field), dtype=float)) for field, column in TRACE_COLUMNS
    ]
    items += [(history_column(f), values) for f, values in _history_items(trace.history)]
    n = len(items[0][1])
    for column, values in items:
        if values.shape != (n,):
            raise ValueError(
                f"write_trace_csv needs one trace of {n} samples; column {column!r} has shape "
                f"{values.shape} (index a batched trace first)"
            )
    write_text_atomic(path, _csv_text([c for c, _ in items], [v for _, v in items]))


def write_sweep_csv(rows: Iterable[SweepRow], path: str | os.PathLike) -> None:
    """Write :class:`~muscle_jax.sweep.SweepRow` summaries to ``path`` as CSV, one row each.

    Columns: ``velocity_mm_s, amplitude_mm, force_mid_ramp_N, force_after_N,
    force_isometric_after_N``.
    """
    table = np.array([[float(v) for v in row] for row in rows], dtype=float)
    table = table.reshape(-1, len(SWEEP_COLUMNS))
    write_text_atomic(path, _csv_text(SWEEP_COLUMNS, list(table.T)))
