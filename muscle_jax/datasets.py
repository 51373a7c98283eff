"""Datasets of measured (or synthetic) contractions: a folder with ``manifest.json`` and one CSV
per trial.

The manifest describes the muscle, the subjects (each a set of overrides of element constants of
:class:`~muscle_jax.elements.Muscle`) and the trials (id, CSV file, subject, a free description
of the protocol, an optional role). Each trial CSV holds time, MTC length, stimulation and force
with the unit in each column name; :func:`load_dataset` converts them to s, mm and N and checks
every value, naming the file, row and column of the first problem in a
:class:`~muscle_jax.errors.DatasetError`. :func:`write_dataset` writes a dataset into a
temporary folder and renames it into place. The format is described in ``docs/datasets.md``.

A trial's stimulation column is what was recorded: a gate by default, or, where its manifest
``protocol`` says ``"stimulation": "pulses"``, the stimulation pulses (0 or 1 per sample, e.g. a
``.ddf`` file's ``Stim`` channel). The model is driven by :func:`model_protocol`, which turns
pulses into the excitation gate of :func:`muscle_jax.activation.excitation_gate` (each pulse
opens it for ``T_e`` = the protocol's ``excitation_s``); the column itself stays as recorded.
"""

from __future__ import annotations

import array
import csv
import dataclasses
import io
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from muscle_jax.activation import EXCITATION_S, excitation_gate
from muscle_jax.elements import Muscle
from muscle_jax.errors import DatasetError, ProtocolError
from muscle_jax.files import display_path, open_input, read_input_bytes
from muscle_jax.plausibility import Column, Scale, check_columns, muscle_scale
from muscle_jax.protocols import Protocol, make_protocol

#: The ``format`` string of a manifest this module reads and writes.
FORMAT = "muscle-jax-dataset/1"
#: Name of the manifest file inside a dataset folder.
MANIFEST = "manifest.json"
#: Largest trial CSV read (bytes): 200 MB.
MAX_CSV_BYTES = 200_000_000
#: Largest manifest read (bytes): 10 MB, some ten thousand trials.
MAX_MANIFEST_BYTES = 10_000_000
#: Relative tolerance on the sample interval of a trial's time column (as
#: :func:`muscle_jax.protocols.make_protocol` checks it).
UNIFORM_RTOL = 1e-6

#: Quantities with a unit in their column name: column prefix, and per unit suffix the factors
#: ``(multiply, divide)`` that convert it to the unit used inside muscle_jax (s, mm, N).
_UNITS: dict[str, tuple[str, dict[str, tuple[float, float]]]] = {
    "time": ("time_", {"s": (1.0, 1.0), "ms": (1.0, 1000.0)}),
    "l_m": ("l_m_", {"mm": (1.0, 1.0), "m": (1000.0, 1.0)}),
    "force": ("force_", {"N": (1.0, 1.0), "mN": (1.0, 1000.0)}),
}
#: The quantities checked for plausibility, and their names in :mod:`muscle_jax.plausibility`.
_CHECKED = {"time": "time", "l_m": "length", "force": "force"}
#: The dimensionless stimulation column.
_STIMULATION = "stimulation"
#: The columns :func:`write_dataset` writes, and their number formats.
_HEADER = ("time_s", "l_m_mm", "stimulation", "force_N")
_ROW_FORMAT = "%.10g,%.10g,%.6f,%.6f\n"

#: The values of a manifest protocol's ``stimulation`` (what the trial's column holds), the
#: first the default.
STIMULATION_KINDS = ("gate", "pulses")
#: Largest excitation time ``T_e`` a pulses trial may give (s): 1 s, far beyond the 10 ms of
#: :data:`~muscle_jax.activation.EXCITATION_S` (a longer one is no longer one pulse's
#: excitation).
MAX_EXCITATION_S = 1.0

_REQUIRED_KEYS = ("format", "muscle", "provenance", "synthetic", "subjects", "trials")
_OPTIONAL_KEYS = ("temperature_C", "generator")
_TRIAL_KEYS = ("id", "file", "protocol")
_TRIAL_OPTIONAL_KEYS = ("subject", "role")
#: Trial ids :func:`write_dataset` accepts: they become file names (``<id>.csv``).
_SAFE_ID = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")


@dataclass(frozen=True, eq=False)
class Trial:
    """One recorded contraction.

    Attributes:
      id: the trial's id, unique in its dataset.
      subject: the id of the subject (a key of :attr:`Dataset.subjects`), or ``None`` for a
        trial without element overrides.
      protocol: the recorded MTC length (mm) and stimulation on the recorded time grid (s).
      force: the recorded MTC force (N), one value per sample of ``protocol.time``.
      info: the manifest's description of the protocol (at least ``kind``), plus ``role`` if the
        trial has one.
    """

    id: str
    subject: str | None
    protocol: Protocol
    force: np.ndarray
    info: dict


@dataclass(frozen=True)
class Dataset:
    """A set of trials of one muscle type and the subjects they were recorded from.

    Attributes:
      muscle: what muscle (free text, e.g. "rat medial gastrocnemius").
      temperature_C: the muscle's temperature (degrees C), or ``None`` if not given.
      provenance: where the data come from (free text).
      synthetic: whether the data are simulated rather than measured.
      subjects: per subject id, overrides of element constants (fields of
        :class:`~muscle_jax.elements.Muscle`, in its units).
      trials: the trials, in manifest order.
      generator: for synthetic data, how they were generated (free object), else ``None``.
      root: the folder the dataset was loaded from, or ``None``.
      files: the files it was read from (its manifest and trial CSVs), empty if not loaded.
    """

    muscle: str
    temperature_C: float | None
    provenance: str
    synthetic: bool
    subjects: dict[str, dict[str, float]]
    trials: tuple[Trial, ...]
    generator: dict | None = None
    root: Path | None = None
    files: tuple[Path, ...] = ()


# --- manifest ----------------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    """A JSON number (not a boolean) that a float can hold."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


def _check_keys(obj: dict, required: Iterable[str], optional: Iterable[str], where: str) -> None:
    required = tuple(required)
    missing = [k for k in required if k not in obj]
    if missing:
        raise DatasetError(f"{where}: missing key(s) {missing}")
    unknown = sorted(set(obj) - set(required) - set(optional))
    if unknown:
        raise DatasetError(f"{where}: unknown key(s) {unknown}")


def _parse_subjects(subjects: Any, where: str) -> dict[str, dict[str, float]]:
    """The subjects object: ``{subject id: {Muscle field: finite number}}``."""
    if not isinstance(subjects, dict):
        raise DatasetError(f"{where}: 'subjects' must be an object of subject ids and overrides")
    parsed: dict[str, dict[str, float]] = {}
    for sid, overrides in subjects.items():
        if not sid:
            raise DatasetError(f"{where}: subject ids must be non-empty")
        if not isinstance(overrides, dict):
            raise DatasetError(f"{where}: subject {sid!r} must be an object of element constants")
        unknown = sorted(set(overrides) - set(Muscle._fields))
        if unknown:
            raise DatasetError(
                f"{where}: subject {sid!r}: unknown element constant(s) {unknown}; "
                f"choose from {list(Muscle._fields)}"
            )
        values: dict[str, float] = {}
        for name, value in overrides.items():
            if not _is_number(value) or not math.isfinite(value):
                raise DatasetError(
                    f"{where}: subject {sid!r}: {name!r} must be a finite number, got {value!r}"
                )
            values[name] = float(value)
        parsed[sid] = values
    return parsed


def _trial_file(root: Path, file: Any, where: str) -> Path:
    """The path of a trial's CSV: relative, inside the dataset folder, an existing file."""
    if not isinstance(file, str) or not file:
        raise DatasetError(f"{where}: 'file' must be a non-empty string")
    rel = PurePosixPath(file)
    if rel.is_absolute() or "\\" in file or ".." in rel.parts or re.match(r"[A-Za-z]:", file):
        raise DatasetError(
            f"{where}: file {file!r} must be a relative path inside the dataset folder "
            "(no absolute path, no '..')"
        )
    path = root / rel
    try:
        inside = path.resolve().is_relative_to(root.resolve())
        found = os.path.lexists(path)
    except (OSError, ValueError) as exc:  # NUL bytes, unencodable or over-long names
        raise DatasetError(f"{where}: file {file!r} is not a usable file name ({exc})") from None
    if not inside:
        raise DatasetError(f"{where}: file {file!r} leads outside the dataset folder")
    if not found:
        raise DatasetError(f"{where}: file {file!r} not found in {display_path(root)}")
    return path


def _parse_trials(
    trials: Any, subjects: dict[str, dict[str, float]], root: Path, where: str
) -> list[tuple[str, str | None, Path, dict]]:
    """``(id, subject, CSV path, info)`` of each trial entry of the manifest."""
    if not isinstance(trials, list) or not trials:
        raise DatasetError(f"{where}: 'trials' must be a non-empty list")
    parsed = []
    seen: set[str] = set()
    for i, entry in enumerate(trials, start=1):
        at = f"{where}: trial {i}"
        if not isinstance(entry, dict):
            raise DatasetError(f"{at}: must be an object")
        tid = entry.get("id")
        if isinstance(tid, str) and tid:
            at = f"{where}: trial {i} ({tid!r})"
        _check_keys(entry, _TRIAL_KEYS, _TRIAL_OPTIONAL_KEYS, at)
        if not isinstance(tid, str) or not tid:
            raise DatasetError(f"{at}: 'id' must be a non-empty string")
        if tid in seen:
            raise DatasetError(f"{at}: duplicate trial id {tid!r}")
        seen.add(tid)
        subject = entry.get("subject")
        if subject is not None and (not isinstance(subject, str) or subject not in subjects):
            raise DatasetError(
                f"{at}: unknown subject {subject!r}; the manifest's subjects are {sorted(subjects)}"
            )
        protocol = entry["protocol"]
        if not isinstance(protocol, dict) or not isinstance(protocol.get("kind"), str):
            raise DatasetError(f"{at}: 'protocol' must be an object with a string 'kind'")
        if "role" in protocol:
            raise DatasetError(f"{at}: give 'role' on the trial, not inside 'protocol'")
        excitation_time(protocol, at)
        role = entry.get("role")
        if role is not None and not isinstance(role, str):
            raise DatasetError(f"{at}: 'role' must be a string, got {role!r}")
        info = dict(protocol) if role is None else {**protocol, "role": role}
        parsed.append((tid, subject, _trial_file(root, entry["file"], at), info))
    return parsed


def _read_manifest(root: Path) -> dict:
    where = display_path(root / MANIFEST)
    if root.is_file():
        raise DatasetError(
            f"{display_path(root)}: a file, not a dataset folder (the folder holding {MANIFEST})"
        )
    if not root.is_dir():
        raise DatasetError(f"{display_path(root)}: not a dataset folder (no such folder)")
    if not os.path.lexists(root / MANIFEST):
        raise DatasetError(f"{where}: missing; a dataset folder needs a {MANIFEST}")
    raw = read_input_bytes(
        root / MANIFEST, what="manifest", limit=MAX_MANIFEST_BYTES, error=DatasetError
    )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DatasetError(f"{where}: not a text file (not UTF-8)") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(
            f"{where}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except ValueError as exc:  # e.g. an integer literal longer than Python converts
        raise DatasetError(f"{where}: not usable JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise DatasetError(f"{where}: must be a JSON object")
    return doc


def excitation_time(protocol: dict, where: str) -> float | None:
    """The excitation time ``T_e`` (s) of a trial whose manifest ``protocol`` says
    ``"stimulation": "pulses"`` (its ``excitation_s``, default
    :data:`~muscle_jax.activation.EXCITATION_S`), or ``None`` for a trial whose column is a gate
    (``"stimulation": "gate"``, or no ``stimulation`` key). Raises
    :class:`~muscle_jax.errors.DatasetError` starting with ``where`` for another ``stimulation``,
    an ``excitation_s`` of a gate trial, or one that is not a number of seconds in
    ``(0, MAX_EXCITATION_S]``."""
    kind = protocol.get("stimulation", STIMULATION_KINDS[0])
    if kind not in STIMULATION_KINDS:
        raise DatasetError(
            f"{where}: 'protocol' 'stimulation' must be "
            + " or ".join(repr(k) for k in STIMULATION_KINDS)
            + f", got {kind!r}"
        )
    if kind != "pulses":
        if "excitation_s" in protocol:
            raise DatasetError(
                f"{where}: 'protocol' 'excitation_s' is for a trial of \"stimulation\": "
                '"pulses"; this one\'s column is a gate'
            )
        return None
    value = protocol.get("excitation_s", EXCITATION_S)
    if not (_is_number(value) and math.isfinite(value) and 0 < value <= MAX_EXCITATION_S):
        raise DatasetError(
            f"{where}: 'protocol' 'excitation_s' must be a number of seconds in "
            f"(0, {MAX_EXCITATION_S:g}], got {value!r}"
        )
    return float(value)


def _first_non_pulse(stimulation: np.ndarray) -> int | None:
    """The index of the first sample of ``stimulation`` that is neither 0 nor 1, or ``None``."""
    bad = np.flatnonzero((stimulation != 0) & (stimulation != 1))
    return int(bad[0]) if bad.size else None


# --- trial CSV ---------------------------------------------------------------------------------


def _columns(header: list[str], where: str) -> dict[str, tuple[int, str, float, float]]:
    """Per quantity (``time``, ``l_m``, ``stimulation``, ``force``): the column's index, its name,
    and the factors ``(multiply, divide)`` to s, mm, N."""
    found: dict[str, tuple[int, str, float, float]] = {}
    for j, name in enumerate(header):
        quantity = None
        if name == _STIMULATION:
            quantity, mul, div = _STIMULATION, 1.0, 1.0
        for q, (prefix, units) in _UNITS.items():
            if name.startswith(prefix):
                unit = name[len(prefix) :]
                if unit not in units:
                    choices = " or ".join(prefix + u for u in units)
                    raise DatasetError(
                        f"{where}: row 1, column {j + 1} {name!r}: unknown unit {unit!r} "
                        f"(use {choices})"
                    )
                quantity, (mul, div) = q, units[unit]
        if quantity is None:
            continue
        if quantity in found:
            raise DatasetError(
                f"{where}: row 1: columns {found[quantity][1]!r} and {name!r} both give {quantity}"
            )
        found[quantity] = (j, name, mul, div)
    missing = [q for q in ("time", "l_m", _STIMULATION, "force") if q not in found]
    if missing:
        names = {
            q: " or ".join(_UNITS[q][0] + u for u in _UNITS[q][1]) if q in _UNITS else q
            for q in missing
        }
        raise DatasetError(
            f"{where}: missing column(s): " + ", ".join(f"{q} ({names[q]})" for q in missing)
        )
    return found


def _read_rows(
    path: Path,
) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, str], dict[str, float]]:
    """The four required columns of a trial CSV, converted to s, mm, N (streamed row by row);
    the 1-based row number of each data row (rows holding only empty cells are skipped but
    counted, as a spreadsheet shows them); the column each quantity came from; and the factor
    its unit was converted with."""
    where = display_path(path)
    data = {q: array.array("d") for q in ("time", "l_m", _STIMULATION, "force")}
    rows = array.array("q")
    columns: dict[str, tuple[int, str, float, float]] = {}
    width = 0
    row = 0
    try:
        with (
            open_input(path, what="trial CSV", limit=MAX_CSV_BYTES, error=DatasetError) as raw,
            io.TextIOWrapper(raw, encoding="utf-8-sig", newline="") as fh,
        ):
            for row, cells in enumerate(csv.reader(fh), start=1):
                if not any(c.strip() for c in cells):
                    continue
                if not columns:
                    if row != 1:
                        raise DatasetError(f"{where}: row 1 is empty; the header must be row 1")
                    header = [c.strip() for c in cells]
                    columns, width = _columns(header, where), len(header)
                    continue
                if len(cells) != width:
                    raise DatasetError(
                        f"{where}: row {row}: {len(cells)} cells, but the header has {width}"
                        + (" (short row)" if len(cells) < width else "")
                    )
                for q, (j, name, mul, div) in columns.items():
                    cell = cells[j]
                    try:
                        value = float(cell)
                    except ValueError:
                        raise DatasetError(
                            f"{where}: row {row}, column {j + 1} {name!r}: {cell!r} is not a number"
                        ) from None
                    if not math.isfinite(value):
                        raise DatasetError(
                            f"{where}: row {row}, column {j + 1} {name!r}: {cell.strip()!r} is "
                            "not finite"
                        )
                    data[q].append(value * mul / div)
                rows.append(row)
    except UnicodeDecodeError:
        raise DatasetError(f"{where}: not a text file (not UTF-8)") from None
    except csv.Error as exc:
        raise DatasetError(f"{where}: row {row + 1}: not readable as CSV ({exc})") from None
    except OSError as exc:
        raise DatasetError(f"{where}: cannot read trial CSV ({exc.strerror or exc})") from None
    if not columns:
        raise DatasetError(f"{where}: empty file (no header row)")
    if not data["time"]:
        raise DatasetError(f"{where}: header only, no data rows")
    arrays = {q: np.frombuffer(a, dtype=float) for q, a in data.items()}
    names = {q: f"column {c[0] + 1} {c[1]!r}" for q, c in columns.items()}
    factors = {q: c[2] / c[3] for q, c in columns.items()}
    return arrays, np.frombuffer(rows, dtype=np.int64), names, factors


def _uniform_step(time: np.ndarray) -> tuple[float, int | None]:
    """The sample interval of ``time`` (s, the median step) and the index of the first sample
    whose step differs from it by more than :data:`UNIFORM_RTOL` (``None`` if uniform)."""
    steps = np.diff(time)
    step = float(np.median(steps))
    bad = np.flatnonzero(np.abs(steps - step) > UNIFORM_RTOL * step + 1e-12)
    return step, (int(bad[0]) + 1 if bad.size else None)


def _read_trial(path: Path, scale: Scale, pulses: bool) -> tuple[Protocol, np.ndarray]:
    """A trial CSV as a validated :class:`Protocol` (s, mm) and its force (N), each column
    plausible for a muscle of ``scale`` (:mod:`muscle_jax.plausibility`); the stimulation 0 or 1
    in every sample where the manifest says it holds ``pulses``."""
    where = display_path(path)
    data, rows, columns, factors = _read_rows(path)
    t, l_m, stim = data["time"], data["l_m"], data[_STIMULATION]

    def fail(k: int, quantity: str, what: str) -> DatasetError:
        return DatasetError(f"{where}: row {rows[k]}, {columns[quantity]}: {what}")

    if len(t) > 1:
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise fail(k, "time", f"time {t[k]:.10g} s is not after {t[k - 1]:.10g} s")
        step, k_bad = _uniform_step(t)
        if k_bad is not None:
            raise fail(
                k_bad,
                "time",
                f"not uniformly sampled: step {steps[k_bad - 1]:.10g} s, the file's sample "
                f"interval is {step:.10g} s",
            )
    outside = np.flatnonzero((stim < 0) | (stim > 1))
    if outside.size:
        k = int(outside[0])
        raise fail(k, _STIMULATION, f"stimulation {stim[k]:g} is outside [0, 1]")
    k_pulse = _first_non_pulse(stim) if pulses else None
    if k_pulse is not None:
        raise fail(
            k_pulse,
            _STIMULATION,
            f"stimulation {stim[k_pulse]:g} is not a pulse sample (0 or 1), which the manifest's "
            '"stimulation": "pulses" says the column holds',
        )
    non_positive = np.flatnonzero(l_m <= 0)
    if non_positive.size:
        k = int(non_positive[0])
        raise fail(k, "l_m", f"MTC length {l_m[k]:g} mm is not positive")
    check_columns(
        where,
        DatasetError,
        [
            (
                scale,
                {c: Column(data[q], columns[q], factors[q]) for q, c in _CHECKED.items()},
                any(stim > 0),
            )
        ],
    )
    try:
        protocol = make_protocol(t, l_m, stim)
    except ProtocolError as exc:
        raise DatasetError(f"{where}: {exc}") from None
    return protocol, data["force"]


# --- public API --------------------------------------------------------------------------------


def load_dataset(path: str | os.PathLike) -> Dataset:
    """Load and validate the dataset in folder ``path`` (``manifest.json`` plus trial CSVs).

    Values are converted to s, mm and N. Raises :class:`~muscle_jax.errors.DatasetError` naming
    the file, and the row and column where relevant, of the first problem found
    (``docs/datasets.md`` lists them).
    """
    root = Path(path)
    doc = _read_manifest(root)
    where = display_path(root / MANIFEST)
    if doc.get("format") != FORMAT:
        got = repr(doc["format"]) if "format" in doc else "nothing"
        raise DatasetError(f"{where}: 'format' must be {FORMAT!r}, got {got}")
    _check_keys(doc, _REQUIRED_KEYS, _OPTIONAL_KEYS, where)
    for key in ("muscle", "provenance"):
        if not isinstance(doc[key], str):
            raise DatasetError(f"{where}: {key!r} must be a string")
    if not isinstance(doc["synthetic"], bool):
        raise DatasetError(f"{where}: 'synthetic' must be true or false")
    temperature = doc.get("temperature_C")
    if temperature is not None and not (_is_number(temperature) and math.isfinite(temperature)):
        raise DatasetError(f"{where}: 'temperature_C' must be a finite number or null")
    generator = doc.get("generator")
    if generator is not None and not isinstance(generator, dict):
        raise DatasetError(f"{where}: 'generator' must be an object or null")
    subjects = _parse_subjects(doc["subjects"], where)
    trials, files = [], [root / MANIFEST]
    for tid, subject, csv_path, info in _parse_trials(doc["trials"], subjects, root, where):
        scale = muscle_scale(doc["muscle"], subjects.get(subject or ""), subject)
        protocol, force = _read_trial(csv_path, scale, excitation_time(info, where) is not None)
        trials.append(Trial(tid, subject, protocol, force, info))
        files.append(csv_path)
    return Dataset(
        muscle=doc["muscle"],
        temperature_C=None if temperature is None else float(temperature),
        provenance=doc["provenance"],
        synthetic=doc["synthetic"],
        subjects=subjects,
        trials=tuple(trials),
        generator=generator,
        root=root,
        files=tuple(files),
    )


def model_protocol(trial: Trial) -> Protocol:
    """The protocol the model is driven by in ``trial``: its recorded one where the stimulation
    column is a gate; for a trial of ``"stimulation": "pulses"``, the same time and length with
    the stimulation replaced by the excitation gate
    ``S = excitation_gate(column, sample_dt, T_e)`` (:func:`muscle_jax.activation.excitation_gate`:
    ``S = 1`` while a pulse sample lies less than ``T_e`` = ``excitation_s`` back, so that one
    pulse gives a twitch). Every simulation of a dataset trial goes through here; analyses of the
    recording and :func:`write_dataset` keep the column as recorded.

    Raises :class:`~muscle_jax.errors.DatasetError` naming the trial where its ``stimulation``
    or ``excitation_s`` is not usable, or a pulse column holds other values than 0 and 1."""
    where = f"trial {trial.id!r}"
    excitation_s = excitation_time(trial.info, where)
    if excitation_s is None:
        return trial.protocol
    column = np.asarray(trial.protocol.stimulation, dtype=float)
    k = _first_non_pulse(column)
    if k is not None:
        raise DatasetError(
            f"{where}: stimulation sample {k} is {column[k]:g}, not a pulse sample (0 or 1), "
            'which "stimulation": "pulses" says the column holds'
        )
    gate = excitation_gate(column, trial.protocol.sample_dt, excitation_s)
    return dataclasses.replace(trial.protocol, stimulation=gate)


def subject_muscle(dataset: Dataset, trial: Trial, base: Muscle) -> Muscle:
    """``base`` with the element constants of ``trial``'s subject replaced by the subject's
    overrides (unchanged for a trial without a subject)."""
    if trial.subject is None:
        return base
    if trial.subject not in dataset.subjects:
        raise DatasetError(f"trial {trial.id!r}: unknown subject {trial.subject!r}")
    overrides = dataset.subjects[trial.subject]
    unknown = sorted(set(overrides) - set(Muscle._fields))
    if unknown:
        raise DatasetError(f"subject {trial.subject!r}: unknown element constant(s) {unknown}")
    return base._replace(**overrides)


def select_trials(dataset: Dataset, ids_or_roles: Iterable[str]) -> Dataset:
    """The dataset with only the trials whose id or role is one of ``ids_or_roles`` (a single
    string counts as one name), in their original order; subjects are all kept.

    Raises :class:`~muscle_jax.errors.DatasetError` if a name matches no trial.
    """
    names = [ids_or_roles] if isinstance(ids_or_roles, str) else list(ids_or_roles)
    if not names:
        raise DatasetError("select_trials: no trial ids or roles given")
    wanted = set(names)
    kept = tuple(t for t in dataset.trials if t.id in wanted or t.info.get("role") in wanted)
    matched = {t.id for t in kept} | {t.info.get("role") for t in kept}
    unmatched = [n for n in names if n not in matched]
    if unmatched:
        roles = sorted({r for t in dataset.trials if isinstance(r := t.info.get("role"), str)})
        raise DatasetError(
            f"select_trials: no trial has the id or role {unmatched}; roles are {roles}"
        )
    return dataclasses.replace(dataset, trials=kept)


def _manifest(dataset: Dataset) -> dict[str, Any]:
    """The manifest document of ``dataset``, trial files named ``<id>.csv``."""
    doc: dict[str, Any] = {
        "format": FORMAT,
        "muscle": dataset.muscle,
        "temperature_C": dataset.temperature_C,
        "provenance": dataset.provenance,
        "synthetic": dataset.synthetic,
        "subjects": dataset.subjects,
    }
    if dataset.generator is not None:
        doc["generator"] = dataset.generator
    trials = []
    lowered: set[str] = set()
    for trial in dataset.trials:
        if not isinstance(trial.id, str) or not _SAFE_ID.fullmatch(trial.id):
            raise DatasetError(
                f"trial id {trial.id!r} cannot be a file name: use letters, digits and _ + - ."
            )
        if trial.id.lower() in lowered:
            raise DatasetError(f"trial id {trial.id!r}: ids must differ in more than letter case")
        lowered.add(trial.id.lower())
        entry: dict[str, Any] = {"id": trial.id, "file": f"{trial.id}.csv"}
        if trial.subject is not None:
            entry["subject"] = trial.subject
        entry["protocol"] = {k: v for k, v in trial.info.items() if k != "role"}
        if "role" in trial.info:
            entry["role"] = trial.info["role"]
        trials.append(entry)
    doc["trials"] = trials
    return doc


def _csv_text(trial: Trial) -> str:
    """A trial as CSV text (``time_s, l_m_mm, stimulation, force_N``)."""
    columns = [
        np.asarray(x, dtype=float)
        for x in (trial.protocol.time, trial.protocol.l_m, trial.protocol.stimulation, trial.force)
    ]
    if any(c.ndim != 1 or c.shape != columns[0].shape for c in columns):
        raise DatasetError(
            f"trial {trial.id!r}: time, length, stimulation and force must be one-dimensional "
            "and of equal length"
        )
    rows = zip(*(c.tolist() for c in columns), strict=True)
    return ",".join(_HEADER) + "\n" + "".join(_ROW_FORMAT % r for r in rows)


def _dir_mode() -> int:
    """The permission bits ``mkdir`` gives a new folder under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


def write_dataset(dataset: Dataset, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``dataset`` to folder ``path``: ``manifest.json`` and one ``<trial id>.csv`` per trial
    (``time_s, l_m_mm, stimulation, force_N``; time and length with 10 significant digits,
    stimulation and force with 6 decimals).

    Everything is written into a temporary folder beside ``path`` and renamed into place, so a
    failure never leaves a half-written dataset. An existing non-empty folder is refused unless
    ``overwrite``; then it is renamed away, the new one renamed in, and the old one deleted. The
    same dataset always gives byte-identical files. Returns ``path``.
    """
    path = Path(path)
    doc = _manifest(dataset)
    if path.exists() and not path.is_dir():
        raise DatasetError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise DatasetError(f"{path}: folder exists and is not empty (overwrite=True replaces it)")
    try:
        manifest_text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path / MANIFEST}: manifest not writable as JSON ({exc})") from None
    texts = {f"{t.id}.csv": _csv_text(t) for t in dataset.trials}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    try:
        (tmp / MANIFEST).write_text(manifest_text, encoding="utf-8")
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
        try:
            load_dataset(tmp)
        except DatasetError as exc:
            raise DatasetError(f"{path}: the dataset written would not load back: {exc}") from None
        os.chmod(tmp, _dir_mode())
        _swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _swap_in(new: Path, path: Path) -> None:
    """Rename folder ``new`` to ``path``, replacing what is there (an old folder is renamed away
    first, and renamed back if the second rename fails)."""
    if not path.exists():
        os.rename(new, path)
        return
    if not any(path.iterdir()):
        path.rmdir()
        os.rename(new, path)
        return
    old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".old"))
    os.rename(path, old)
    try:
        os.rename(new, path)
    except BaseException:
        os.rename(old, path)
        raise
    shutil.rmtree(old)
