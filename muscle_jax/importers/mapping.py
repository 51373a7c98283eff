"""The import mapping: what each trial of a lab export is and what the muscle is (a small JSON
file, format :data:`FORMAT`, or the same fields from the command line), read by
:func:`load_mapping` or :func:`parse_mapping` (``docs/importing.md``)."""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from muscle_jax.elements import Muscle
from muscle_jax.errors import DataImportError
from muscle_jax.files import display_path, read_input_bytes

#: The ``format`` string of a mapping file.
FORMAT = "muscle-jax-import/1"
#: Largest mapping file read (bytes).
MAX_MAPPING_BYTES = 1_000_000
#: The role that marks an unstimulated trial (stimulation 0 throughout, unless said otherwise).
PASSIVE_ROLE = "passive"
#: The role whose trials the stimulation is inferred from (unless the mapping says otherwise).
ISOMETRIC_ROLE = "isometric"
#: Trial ids: letters, digits and ``_ + - .``, not starting with ``.`` (they become file names).
ID = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")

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
    "stimulation",
)
_STIMULATION_KEYS = ("on_s", "off_s", "infer_from")
#: ``"off_s": "end"``: stimulated to the end of the recording (through its last sample).
END = "end"
#: How :data:`END` is held in an :class:`ImportMapping` or :class:`TrialMapping` (s): the gate
#: ``on_s <= t < off_s`` (:func:`muscle_jax.stimulation.stimulation_gate`) is then open to the
#: last sample; the manifest records the end of the recording instead (:func:`recorded_off_s`).
END_S = math.inf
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
    "resampling",
    "spikes_removed",
    "spike_threshold_sd",
)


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
      stim_on_s, stim_off_s: the trial's own stimulation window (s; :data:`END_S` for ``"end"``),
        which replaces the mapping's, or ``None``.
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
    stim_on_s: float | None = None
    stim_off_s: float | None = None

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
    """``stimulation``: ``{"on_s": .., "off_s": ..}`` or ``{"infer_from": [ids]}``; ``off_s``
    may be :data:`END` (returned as :data:`END_S`)."""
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
    on = _number_key(value, "on_s", at, "s")
    off = END_S if value["off_s"] == END else _number_key(value, "off_s", at, f"s, or {END!r}")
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


def _parse_trial(
    i: int, entry: Any, subjects: Mapping[str, Any], where: str, label_is_id: bool = False
) -> TrialMapping:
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
    if tid is None and not exclude and label_is_id:
        tid = label
    if tid is None and not exclude:
        raise DataImportError(f"{at}: missing key 'id' (the trial's id in the dataset)")
    if tid is not None and (not isinstance(tid, str) or not ID.fullmatch(tid)):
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
    on, off, infer_from = _parse_stimulation(entry.get("stimulation"), at)
    if infer_from is not None:
        raise DataImportError(
            f'{at}: \'stimulation\': a trial\'s own window is {{"on_s": S, "off_s": S or '
            f"{END!r}}}; 'infer_from' belongs to the mapping's 'stimulation'"
        )
    if stimulated is not None and not isinstance(stimulated, bool):
        raise DataImportError(f"{at}: 'stimulated' must be true, false or null")
    tm = TrialMapping(
        label, tid, role, dict(protocol), length, exclude, note, subject, stimulated, on, off
    )
    if on is not None and not tm.is_stimulated:
        raise DataImportError(
            f"{at}: 'stimulation' given for an unstimulated trial (role {role!r}, 'stimulated' "
            f"{stimulated!r})"
        )
    return tm


def parse_mapping(
    doc: Any, where: str = "mapping", *, require_trials: bool = True
) -> ImportMapping:
    """Check a mapping document (the parsed JSON of a mapping file) and return it as an
    :class:`ImportMapping`. ``where`` starts every error message (a file name, say). Without
    ``require_trials`` (a long-format or digitised import, whose trials are named by their files
    or curves) ``trials`` may be missing or empty, and a trial's ``id`` defaults to its label.

    Raises :class:`~muscle_jax.errors.DataImportError` for a wrong ``format``, missing or
    unknown keys, values of the wrong type, duplicate trial labels or ids, an unknown subject,
    or an ``infer_from`` naming no trial of the mapping.
    """
    if not isinstance(doc, dict):
        raise DataImportError(f"{where}: must be a JSON object")
    if doc.get("format") != FORMAT:
        got = repr(doc["format"]) if "format" in doc else "nothing"
        raise DataImportError(f"{where}: 'format' must be {FORMAT!r}, got {got}")
    required = (
        _REQUIRED_KEYS if require_trials else tuple(k for k in _REQUIRED_KEYS if k != "trials")
    )
    _check_keys(doc, required, _REQUIRED_KEYS + _OPTIONAL_KEYS, where)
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
    entries = doc.get("trials", [])
    if not isinstance(entries, list) or (require_trials and not entries):
        raise DataImportError(f"{where}: 'trials' must be a non-empty list of trial objects")
    trials = [
        _parse_trial(i, e, subjects, where, label_is_id=not require_trials)
        for i, e in enumerate(entries)
    ]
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
    if infer_from is not None and require_trials:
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
#: Keys of a ``--trial`` option that give the trial's own stimulation window.
_TRIAL_WINDOW_KEYS = ("on_s", "off_s")


def trial_option(text: str) -> dict[str, Any]:
    """A mapping's trial object from the command line's ``LABEL:ID[:ROLE[:KEY=VALUE,...]]``.

    ``KEY=VALUE`` pairs set ``length_mm``, ``exclude``, ``note``, ``subject`` or ``stimulated``,
    ``on_s`` and ``off_s`` the trial's own stimulation window (``off_s=end``: to the end of the
    recording), and any other key the trial's ``protocol`` (``from_mm=0,to_mm=9``). A value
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
        if key in _TRIAL_WINDOW_KEYS:
            entry.setdefault("stimulation", {})[key] = value
        else:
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
    stim_off_s: float | str | None = None,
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


def recorded_off_s(off_s: float, time: Any) -> float:
    """The end of stimulation as a manifest records it (s): ``off_s``, or for :data:`END_S` the
    end of the recording, one sample interval after its last sample (``time``, uniform)."""
    if off_s != END_S:
        return off_s
    return float(time[-1] + (time[-1] - time[-2] if len(time) > 1 else 0.0))
