"""A dataset from traces read one trial at a time (:mod:`muscle_jax.importers.long_csv`,
:mod:`muscle_jax.importers.digitised`), as a mapping (:mod:`muscle_jax.importers.mapping`)
describes them.

Each :class:`Trace` is one trial on its own uniform time grid: force (N), the length change from
the reference length (mm, as in a wide export) and, where the file has one, its stimulation. The
trial's MTC length is ``length_offset_mm`` plus its length; its stimulation is, in this order, the
trial's own window in the mapping, the file's stimulation column, the mapping's window, or the
window inferred from the trial's own force (:func:`muscle_jax.stimulation.infer_stimulation`);
an unstimulated trial (role ``"passive"`` or ``"stimulated": false``) gets 0 throughout. A trial
whose label the mapping does not list gets its label as id and no role. The mapping's
``length_smoothing_s`` smooths each trial's length as in a wide import; its ``infer_from``
(one stimulation for a whole file) is refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import DataImportError, ProtocolError
from muscle_jax.importers.mapping import END_S, ID, ImportMapping, TrialMapping, recorded_off_s
from muscle_jax.importers.report import ImportReport
from muscle_jax.importers.spikes import handle_spikes
from muscle_jax.plausibility import Column, check_columns, muscle_scale
from muscle_jax.protocols import make_protocol
from muscle_jax.smoothing import smooth_length, smoothing_width
from muscle_jax.stimulation import infer_stimulation, stimulation_gate


@dataclass(frozen=True)
class Trace:
    """One trial as read from its file(s), before the mapping is applied.

    Attributes:
      label: the trial's label (a long-format file's name without ``.csv``, a digitised curve's
        trial label); the mapping's ``trial`` names it.
      where: the file(s) it came from, as messages name them.
      time: sample times (s), uniform.
      force: force (N), one value per sample.
      length: length change from the reference length (mm), one value per sample.
      stimulation: the file's stimulation (0 to 1) per sample, or ``None`` where it has none.
      columns: the ``"time"``, ``"force"`` and ``"length"`` columns as read, for the plausibility
        checks (:func:`muscle_jax.plausibility.check_columns`).
      source: the manifest's ``source`` object: file(s), columns, rows.
      resampling: the manifest's ``resampling`` object where the trace was resampled, else
        ``None``.
    """

    label: str
    where: str
    time: np.ndarray
    force: np.ndarray
    length: np.ndarray
    stimulation: np.ndarray | None
    columns: dict[str, Column]
    source: dict[str, Any]
    resampling: dict[str, Any] | None = None


def _trial_mappings(traces: Sequence[Trace], mapping: ImportMapping) -> list[TrialMapping]:
    """The mapping's trial of each trace (by label, in any letter case), or a default one: the
    label as id, no role. A mapped label no trace has, or two kept trials with one id, raise."""
    by_label = {t.label.lower(): t for t in mapping.trials}
    labels = {t.label.lower() for t in traces}
    missing = [t.label for t in mapping.trials if t.label.lower() not in labels]
    if missing:
        raise DataImportError(
            f"{mapping.source} names trial(s) {missing}, which the files do not have; their "
            f"trials are {[t.label for t in traces]}"
        )
    chosen = []
    for trace in traces:
        tm = by_label.get(trace.label.lower())
        if tm is None:
            if not ID.fullmatch(trace.label):
                raise DataImportError(
                    f"{trace.where}: trial label {trace.label!r} cannot be a trial id (letters, "
                    "digits and _ + - ., not starting with '.'); give it an 'id' in the mapping"
                )
            tm = TrialMapping(trace.label, trace.label, None, {})
        chosen.append(tm)
    seen: dict[str, Trace] = {}
    for trace, tm in zip(traces, chosen, strict=True):
        if tm.exclude or tm.id is None:
            continue
        if tm.id.lower() in seen:
            raise DataImportError(
                f"{trace.where}: trial id {tm.id!r} is also the id of {seen[tm.id.lower()].where} "
                "(ids must differ in more than letter case; give each an 'id' in the mapping)"
            )
        seen[tm.id.lower()] = trace
    return chosen


def _stimulation(
    trace: Trace, tm: TrialMapping, mapping: ImportMapping, report: ImportReport
) -> tuple[np.ndarray, dict[str, Any]]:
    """The trial's stimulation per sample and what its manifest records of it."""
    tid = str(tm.id)
    t = trace.time
    if not tm.is_stimulated:
        return np.zeros(len(t)), {"stimulation_source": "none: an unstimulated trial"}
    if tm.stim_on_s is not None and tm.stim_off_s is not None:
        on, off = tm.stim_on_s, tm.stim_off_s
        source = f"given for the trial in {Path(mapping.source).name}"
        if trace.stimulation is not None:
            report.add(
                "note",
                f"trial {tid}: the stimulation column of {trace.where} replaced by the window "
                f"{Path(mapping.source).name} gives the trial",
                tid,
            )
    elif trace.stimulation is not None:
        return trace.stimulation, {"stimulation_source": "the file's stimulation column"}
    elif mapping.stim_on_s is not None and mapping.stim_off_s is not None:
        on, off = mapping.stim_on_s, mapping.stim_off_s
        source = f"given in {Path(mapping.source).name}"
    else:
        found = infer_stimulation(t, trace.force, where=f"{trace.where}: trial {tid}")
        on, off = float(t[found.on_index]), float(t[found.off_index])
        report.inferred[tid] = found
        source = "inferred from the trial's own force (docs/importing.md)"
        report.add(
            "note", f"trial {tid}: stimulation inferred from its force: {on:g}-{off:g} s", tid
        )
    if not np.any((t >= on) & (t < off)):
        raise DataImportError(
            f"{mapping.source}: trial {tid}: stimulation on at {on:g} s, off at {off:g} s: no "
            f"sample of {trace.where} ({t[0]:g} to {t[-1]:g} s) lies between them"
        )
    report.stimulation[tid] = (on, off)
    if off == END_S:
        source += " (to the end of the recording)"
    return stimulation_gate(t, on, off), {
        "stim_on_s": on,
        "stim_off_s": recorded_off_s(off, t),
        "stimulation_source": source,
    }


def assemble(
    traces: Sequence[Trace],
    mapping: ImportMapping,
    report: ImportReport,
    *,
    what: str,
    remove_spikes: bool = False,
) -> Dataset:
    """The dataset of ``traces`` as ``mapping`` describes them (module docstring); ``what`` names
    the import in the provenance (``"the long-format files a.csv, b.csv"``). Single-sample force
    spikes are reported, and with ``remove_spikes`` replaced
    (:func:`muscle_jax.importers.spikes.handle_spikes`).

    Raises :class:`~muscle_jax.errors.DataImportError` naming the file (and row or column) of
    the first trial that cannot be imported: a label the mapping names that no file has, two
    trials with one id, a column implausible for the muscle, a non-positive MTC length, a
    stimulation that can be neither read, given nor inferred.
    """
    if mapping.infer_from is not None:
        raise DataImportError(
            f"{mapping.source}: 'stimulation' 'infer_from' is for a wide export (one stimulation "
            "for the file); here each trial without a window or a stimulation column has its "
            "stimulation inferred from its own force"
        )
    chosen = _trial_mappings(traces, mapping)
    kept = [(trace, tm) for trace, tm in zip(traces, chosen, strict=True) if not tm.exclude]
    excluded = [tm.label for tm in chosen if tm.exclude]
    if excluded:
        report.add("note", f"trial(s) {excluded} excluded, as the mapping says")
    if not kept:
        raise DataImportError(f"{report.source}: every trial is excluded; nothing to import")
    for trace, tm in kept:
        scale = muscle_scale(mapping.muscle, mapping.subjects.get(tm.subject or ""), tm.subject)
        columns = dict(trace.columns)
        if tm.length_mm is not None:
            columns.pop("length", None)
        check_columns(
            trace.where,
            DataImportError,
            [(scale, columns, tm.is_stimulated)],
            offset_mm=mapping.length_offset_mm,
        )
    trials = []
    for trace, tm in kept:
        tid = str(tm.id)
        length = trace.length if tm.length_mm is None else np.full(len(trace.time), tm.length_mm)
        width = None
        if mapping.length_smoothing_s is not None and tm.length_mm is None:
            width = smoothing_width(mapping.length_smoothing_s, trace.time, trace.where)
            length = smooth_length(length, width)
            report.add(
                "note",
                f"trial {tid}: length smoothed by a centred moving average of {width} samples "
                f"({mapping.length_smoothing_s:g} s), as the mapping's length_smoothing_s says",
                tid,
            )
        l_m = mapping.length_offset_mm + length
        bad = np.flatnonzero(~(l_m > 0))
        if bad.size:
            k = int(bad[0])
            raise DataImportError(
                f"{trace.where}: trial {tid}: MTC length {l_m[k]:g} mm at {trace.time[k]:g} s "
                f"(length_offset_mm {mapping.length_offset_mm:g} + {length[k]:g} mm) is not "
                "positive"
            )
        force, spike_info = handle_spikes(
            tid, trace.time, trace.force, report, remove=remove_spikes
        )
        stim, stim_info = _stimulation(replace(trace, force=force), tm, mapping, report)
        try:
            protocol = make_protocol(trace.time, l_m, stim)
        except ProtocolError as exc:
            raise DataImportError(f"{trace.where}: trial {tid}: {exc}") from None
        info: dict[str, Any] = {"kind": tm.protocol.get("kind", tm.role or "unknown")}
        info.update(tm.protocol)
        info["source"] = trace.source
        info["length_offset_mm"] = mapping.length_offset_mm
        if tm.length_mm is not None:
            info["length_mm"] = tm.length_mm
        elif width is not None:
            info["length_smoothing_samples"] = width
        if trace.resampling is not None:
            info["resampling"] = trace.resampling
        info["stimulated"] = tm.is_stimulated
        info.update(stim_info)
        info.update(spike_info)
        info["notes"] = ([tm.note] if tm.note else []) + report.for_trial(tid)
        if tm.role is not None:
            info["role"] = tm.role
        trials.append(Trial(tid, tm.subject, protocol, force, info))
    sources = dict.fromkeys(t.info["stimulation_source"] for t in trials)
    report.stimulation_source = "; ".join(sources)
    provenance = (
        f"{mapping.provenance.strip()} Imported with muscle_jax.importers from {what} as "
        f"{Path(mapping.source).name} describes them: MTC length = "
        f"{mapping.length_offset_mm:g} mm + each file's length."
    )
    file_notes = [f"{m.level}: {m.text}" for m in report.messages if m.trial is None]
    if file_notes:
        provenance += " Import report: " + " ".join(
            n if n.endswith(".") else n + "." for n in file_notes
        )
    return Dataset(
        muscle=mapping.muscle,
        temperature_C=mapping.temperature_C,
        provenance=provenance,
        synthetic=mapping.synthetic,
        subjects=mapping.subjects,
        trials=tuple(trials),
    )


def check_samples(n: int, where: str) -> None:
    """Refuse a trace of fewer than two samples (no sample interval, no protocol)."""
    if n < 2:
        raise DataImportError(
            f"{where}: {n} sample{'' if n == 1 else 's'}: a trial needs at least 2 (a sample "
            "interval)"
        )
