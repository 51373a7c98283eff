"""Import of "wide" lab exports into a :class:`~muscle_jax.Dataset`.

A wide export (:mod:`muscle_jax.importers.wide_csv`) is one CSV file holding one time column and,
per trial ``n``, a force column and a length column, the unit in each name. The length is the MTC
length change from a reference length; a dataset needs the absolute MTC length, so the importer
adds ``length_offset_mm``, the MTC length at the file's 0 mm. What each trial is (its id, role and
protocol) and what the muscle is come from a mapping (:mod:`muscle_jax.importers.mapping`).

:func:`import_wide` reads the file, handles its quirks with a message (rows without a time stamp,
trials whose columns end early, isolated blank cells, repeated rows, rounded time stamps, a length
column that disagrees with the passive force), infers the stimulation from the force of the
isometric trials when the mapping gives none (:mod:`muscle_jax.stimulation`), and returns the
dataset with an :class:`~muscle_jax.importers.report.ImportReport`;
:func:`muscle_jax.importers.write.write_import` writes both, with an overview figure, atomically.
What cannot be imported raises :class:`~muscle_jax.errors.DataImportError` naming the file, row,
column or key. The format, the mapping and every rule are in ``docs/importing.md``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import DataImportError, ProtocolError
from muscle_jax.files import display_path
from muscle_jax.importers.mapping import (
    END_S,
    ISOMETRIC_ROLE,
    ImportMapping,
    TrialMapping,
    recorded_off_s,
)
from muscle_jax.importers.report import ImportReport, plural, ranges
from muscle_jax.importers.spikes import handle_spikes
from muscle_jax.importers.wide_csv import WideTable, WideTrial, read_wide_csv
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

#: Longest run of blank cells inside a trial's column that is filled by linear interpolation.
MAX_FILL_SAMPLES = 1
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
            f"{rows[last]} (t = {table.time[last]:g} s), {plural(len(table.time) - n, 'row')} "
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
                f"trial {tid}: blank cell(s) in {name!r} at row(s) {ranges(filled)} filled by "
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
    if not any(p.mapping.is_stimulated and p.mapping.stim_on_s is None for p in prepared):
        report.stimulation_source = (
            f"given per trial in {Path(mapping.source).name}"
            if any(p.mapping.is_stimulated for p in prepared)
            else "none: no trial is stimulated"
        )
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
        f"stimulation inferred from the force of {plural(len(ids), 'trial')}: on at {t[on]:g} s, "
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
                f"{table.path.name}: {plural(max(rest, 0), 'sample')} of rest before the "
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


def import_wide(
    path: str | os.PathLike, mapping: ImportMapping, *, remove_spikes: bool = False
) -> tuple[Dataset, ImportReport]:
    """Import the wide export at ``path`` as the mapping describes it.

    Every trial of the file must be in the mapping (``exclude`` leaves one out), and every trial
    of the mapping in the file. Each trial's MTC length is ``length_offset_mm`` plus its length
    column (or its ``length_mm``); its stimulation is 1 from the onset to the end of stimulation
    (given in the mapping, or inferred from the force of the isometric trials) unless it is
    passive; its protocol object records where each value came from and its notes. Single-sample
    force spikes are reported, and with ``remove_spikes`` replaced
    (:func:`muscle_jax.importers.spikes.handle_spikes`). Returns the dataset and the report of what
    was found and done.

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
    spike_info = {}
    for p in prepared:
        tid = str(p.mapping.id)
        p.force, spike_info[tid] = handle_spikes(
            tid, table.time[: p.n], p.force, report, remove=remove_spikes
        )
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
        own = tm.stim_on_s is not None and tm.stim_off_s is not None
        trial_on, trial_off = (tm.stim_on_s, tm.stim_off_s) if own else (on_s, off_s)
        stim = stimulation_gate(time, trial_on, trial_off) if stimulated else np.zeros(p.n)
        if stimulated:
            if own and not stim.any():
                raise DataImportError(
                    f"{mapping.source}: trial {tm.label}: 'stimulation' on at {trial_on:g} s, "
                    f"off at {trial_off:g} s: no sample of the trial ({time[0]:g} to "
                    f"{time[-1]:g} s) lies between them"
                )
            report.stimulation[tid] = (trial_on, trial_off)
            if trial_off > time[-1] and trial_off != END_S:
                report.add(
                    "warning",
                    f"trial {tid}: ends at {time[-1]:g} s, before the stimulation "
                    + ("starts" if trial_on > time[-1] else "ends"),
                    tid,
                )
        try:
            protocol = make_protocol(time, l_m, stim)
        except ProtocolError as exc:
            raise DataImportError(f"{where}: trial {tm.label}: {exc}") from None
        trials.append((p, protocol, stimulated, trial_on, trial_off, own))
    dataset_trials = []
    for p, protocol, stimulated, trial_on, trial_off, own in trials:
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
            info["stim_on_s"] = trial_on
            info["stim_off_s"] = recorded_off_s(trial_off, protocol.time)
            info["stimulation_source"] = (
                f"given for the trial in {Path(mapping.source).name}"
                if own
                else report.stimulation_source
            )
            if trial_off == END_S:
                info["stimulation_source"] += " (to the end of the recording)"
        else:
            info["stimulation_source"] = "none: an unstimulated trial"
        info.update(spike_info[tid])
        info["notes"] = ([tm.note] if tm.note else []) + report.for_trial(tid)
        if tm.role is not None:
            info["role"] = tm.role
        dataset_trials.append(Trial(tid, tm.subject, protocol, p.force, info))
    file_notes = [f"{m.level}: {m.text}" for m in report.messages if m.trial is None]
    provenance = (
        f"{mapping.provenance.strip()} Imported with muscle_jax.importers.wide from {path.name} "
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
