"""The importer of wide lab exports (``muscle_jax.importers``), the stimulation inferred from force
(``muscle_jax.stimulation``) and ``muscle-jax import``.

- The three Herzog & Leonard (2002) exports, read from ``../shared/data/external/`` (never
  copied): trial and sample counts, the trial-50 rows without time stamps, the trial-51 length
  warning, MTC lengths against the files' columns read separately, and the inferred stimulation
  against where each force trace leaves its rest and its plateau, found by a level test here.
- Broken copies of ``Figure7B.csv`` written into ``tmp_path``, each with its message.
- The stimulation inference on synthetic traces with known onset and end: first-order rise and
  fall with noise, and contractions simulated by the H model.
- ``muscle-jax import`` end to end, and a hypothesis fuzz test: a mutated export or mapping
  imports or raises DataImportError, never another exception.
"""

from __future__ import annotations

import csv
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from fitting.loss import make_batches
from muscle_jax.cli import main
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.importers.mapping import (
    load_mapping,
    mapping_document,
    parse_mapping,
    trial_option,
)
from muscle_jax.importers.wide import import_wide
from muscle_jax.importers.wide_csv import read_wide_csv
from muscle_jax.importers.write import OVERVIEW
from muscle_jax.params import with_values
from muscle_jax.smoothing import smooth_length
from muscle_jax.stimulation import (
    StimulationTimes,
    combine,
    infer_stimulation,
    stimulation_gate,
)

ROOT = Path(__file__).resolve().parents[1]
#: ``shared/data/external/herzog_leonard_2002`` beside the project (``../shared``) or a folder above
#: it (a worktree of the project sits deeper than its main checkout).
HL = next(
    (
        p / "shared" / "data" / "external" / "herzog_leonard_2002"
        for p in ROOT.parents
        if (p / "shared" / "data" / "external" / "herzog_leonard_2002").is_dir()
    ),
    ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002",
)
MAPPINGS = ROOT / "data" / "herzog_leonard_2002"
#: (export, mapping, trials, samples per trial)
FILES = {
    "Figure5.csv": ("figure5.json", ["hl31", "hl32", "hl37"], 1500),
    "Figure6and7A.csv": (
        "figure6and7a.json",
        ["hl43", "hl44", "hl45", "hl47", "hl49", "hl50"],
        1500,
    ),
    "Figure7B.csv": ("figure7b.json", ["hl51", "hl52", "hl53", "hl55", "hl57", "hl58"], 1350),
}
OFFSET_MM = 100.8

pytestmark = pytest.mark.skipif(
    not HL.is_dir(), reason=f"the Herzog & Leonard exports are not at {HL}"
)


def _columns(path: Path) -> tuple[list[str], list[list[str]]]:
    """The export's header and rows, read with the csv module alone (an independent reading)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


@pytest.fixture(scope="module")
def imported():
    """Each real export imported with its shipped mapping: ``{file: (dataset, report)}``."""
    return {
        name: import_wide(HL / name, load_mapping(MAPPINGS / mapping))
        for name, (mapping, _, _) in FILES.items()
    }


# --- the real files ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(FILES))
def test_real_files_import_with_their_trials_and_samples(imported, name):
    dataset, _ = imported[name]
    _, ids, samples = FILES[name]
    assert [t.id for t in dataset.trials] == ids
    assert all(len(t.protocol.time) == samples for t in dataset.trials)
    assert all(t.protocol.sample_dt == pytest.approx(0.01) for t in dataset.trials)
    assert dataset.muscle == "cat soleus" and dataset.temperature_C is None
    assert not dataset.synthetic and dataset.subjects == {}
    assert "1275-1283" in dataset.provenance and name in dataset.provenance
    for trial in dataset.trials:
        stim = trial.protocol.stimulation
        if trial.info["role"] == "passive":
            assert not stim.any() and trial.info["stimulated"] is False
        else:
            on, off = trial.info["stim_on_s"], trial.info["stim_off_s"]
            t = trial.protocol.time
            np.testing.assert_array_equal(stim, ((t >= on) & (t < off)).astype(float))


@pytest.mark.parametrize("name", list(FILES))
def test_lengths_are_the_offset_plus_the_files_columns(imported, name):
    header, rows = _columns(HL / name)
    dataset, _ = imported[name]
    for trial in dataset.trials:
        label = trial.id[2:]
        column = header.index(f"L{label} (mm)")
        recorded = np.array([float(r[column]) for r in rows[: len(trial.protocol.time)]])
        if "length_mm" in trial.info:
            np.testing.assert_array_equal(trial.protocol.l_m, OFFSET_MM + trial.info["length_mm"])
        else:
            # The shipped mappings smooth the length over 0.1 s: 11 samples, centred, the ends
            # held (summed here sample by sample, independently of the importer's convolution).
            assert trial.info["length_smoothing_samples"] == 11
            held = np.concatenate([np.full(5, recorded[0]), recorded, np.full(5, recorded[-1])])
            smoothed = np.array([held[k : k + 11].sum() / 11 for k in range(len(recorded))])
            np.testing.assert_allclose(trial.protocol.l_m, OFFSET_MM + smoothed, rtol=0, atol=1e-9)
        force = np.array([float(r[header.index(f"F{label} (N)")]) for r in rows[:1500]])
        np.testing.assert_array_equal(trial.force, force[: len(trial.force)])


def test_trial_50_rows_without_time_stamps_are_dropped_with_a_message(imported):
    dataset, report = imported["Figure6and7A.csv"]
    _, rows = _columns(HL / "Figure6and7A.csv")
    untimed = [i + 2 for i, r in enumerate(rows) if not r[0].strip()]
    assert untimed == list(range(1502, 1502 + len(untimed))) and len(untimed) == 14072
    (note,) = [m.text for m in report.messages if "without a time stamp" in m.text]
    assert note == (
        "Figure6and7A.csv: dropped 14072 rows without a time stamp (rows 1502-15573); only "
        "column(s) 'F50 (N)', 'L50 (mm)' hold values there"
    )
    assert len(next(t for t in dataset.trials if t.id == "hl50").force) == 1500
    assert "dropped 14072 rows" in dataset.provenance


def test_trial_51_length_column_is_flagged_by_its_passive_force():
    doc = json.loads((MAPPINGS / "figure7b.json").read_text())
    entry = doc["trials"][0]
    assert entry["trial"] == "51"
    del entry["length_mm"], entry["note"]
    _, report = import_wide(HL / "Figure7B.csv", parse_mapping(doc, "figure7b.json"))
    (warning,) = report.warnings
    assert warning.trial == "hl51"
    header, rows = _columns(HL / "Figure7B.csv")
    rest = [float(r[header.index("F51 (N)")]) for r in rows[:80]]
    assert f"its passive force there, {np.median(rest):.2f} N" in warning.text
    assert "matches the trials at about +0.01 mm" in warning.text
    assert " N: hl57, hl58), not the " in warning.text
    assert " N of those at +9.07 mm (hl52)" in warning.text
    assert '"length_mm": 0' in warning.text


def test_trial_51_with_its_length_override_gets_a_note_not_a_warning(imported):
    dataset, report = imported["Figure7B.csv"]
    assert report.warnings == []
    (note,) = [m.text for m in report.messages if m.trial == "hl51"]
    assert "replaced by 0 mm" in note and "agrees with that of the other trials" in note
    trial = dataset.trials[0]
    assert trial.info["length_mm"] == 0 and "L51" in trial.info["notes"][0]
    assert any("replaced by 0 mm" in n for n in trial.info["notes"])


def test_tared_forces_of_figure5_are_flagged(imported):
    _, report = imported["Figure5.csv"]
    assert [m.trial for m in report.warnings] == ["hl31", "hl32"]
    assert all("zeroed (tared)" in m.text for m in report.warnings)


def _departure(force: np.ndarray, k_mid: int, fit: range, n_sd: float = 3.0) -> int:
    """Walking back from sample ``k_mid`` (inside a rise or a fall), the first sample whose force
    lies within ``n_sd`` noise SDs of the straight line fitted to the samples ``fit`` (the rest,
    or the plateau, before the edge): the last sample before the force leaves that level."""
    window = np.asarray(fit)
    line = np.polyfit(window, force[window], 1)
    sd = max(float(np.std(force[window] - np.polyval(line, window))), 1e-3)
    k = k_mid
    while abs(force[k] - np.polyval(line, k)) > n_sd * sd:
        k -= 1
    return k


@pytest.mark.parametrize("name", list(FILES))
def test_inferred_stimulation_is_where_the_force_leaves_rest_and_plateau(imported, name):
    dataset, report = imported[name]
    isometric = [t for t in dataset.trials if t.info["role"] == "isometric"]
    assert sorted(report.inferred) == sorted(t.id for t in isometric)
    for trial in isometric:
        f = np.asarray(trial.force)
        level = 0.5 * (np.median(f[:50]) + np.max(f))
        above = np.flatnonzero(f > level)
        on = _departure(f, int(above[0]), range(0, int(above[0]) - 20))
        off = _departure(f, int(above[-1]), range(int(above[-1]) - 100, int(above[-1]) - 20))
        inferred = report.inferred[trial.id]
        assert abs(inferred.on_index - on) <= 1, (trial.id, inferred.on_index, on)
        assert abs(inferred.off_index - off) <= 2, (trial.id, inferred.off_index, off)


def test_imported_datasets_load_back_and_make_fitting_batches(imported, tmp_path):
    params = mj.load_params("rat_gm", model="h")
    for name, (dataset, report) in imported.items():
        out = mj.write_import(dataset, report, tmp_path / name)
        assert (out / OVERVIEW).stat().st_size > 0
        loaded = mj.load_dataset(out)
        assert [t.id for t in loaded.trials] == [t.id for t in dataset.trials]
        for a, b in zip(loaded.trials, dataset.trials, strict=True):
            np.testing.assert_allclose(a.force, b.force, atol=5e-7)
            np.testing.assert_array_equal(a.protocol.stimulation, b.protocol.stimulation)
            assert a.info == b.info
        (batch,) = make_batches(loaded, params)
        assert batch.force.shape == (len(dataset.trials), len(dataset.trials[0].force))


# --- broken copies -----------------------------------------------------------------------------


def _lines(name: str = "Figure7B.csv") -> list[str]:
    return (HL / name).read_text().splitlines()


def _write(tmp_path: Path, lines: list[str], name: str = "Figure7B.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _set(lines: list[str], row: int, column: int, value: str) -> None:
    """Cell (``row``, ``column``) as a spreadsheet numbers them (both from 1)."""
    cells = lines[row - 1].split(",")
    cells[column - 1] = value
    lines[row - 1] = ",".join(cells)


@pytest.fixture(scope="module")
def mapping_7b():
    return load_mapping(MAPPINGS / "figure7b.json")


def _import_error(path: Path, mapping) -> str:
    with pytest.raises(mj.DataImportError) as info:
        import_wide(path, mapping)
    return str(info.value)


def test_truncated_file_cuts_the_trials_whose_columns_end_early(tmp_path, mapping_7b):
    lines = _lines()
    lines[-1] = ",".join(lines[-1].split(",")[:5]) + ","
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    n = {t.id: len(t.protocol.time) for t in dataset.trials}
    assert n == {"hl51": 1350, "hl52": 1350, "hl53": 1349, "hl55": 1349, "hl57": 1349, "hl58": 1349}
    notes = [m for m in report.messages if "end early" in m.text]
    assert [m.trial for m in notes] == ["hl53", "hl55", "hl57", "hl58"]
    assert notes[0].text == (
        "trial hl53: its columns end early: cut after its last complete row, row 1350 "
        "(t = 13.48 s), 1 row before the file's end"
    )


def test_a_column_ending_early_names_the_other_column(tmp_path, mapping_7b):
    lines = _lines()
    for row in range(1300, 1352):
        _set(lines, row, 6, "")
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    assert len(dataset.trials[2].force) == 1298
    (note,) = [m.text for m in report.messages if "end early" in m.text]
    assert note.endswith("52 rows before the file's end; 'L53 (mm)' holds values to row 1351")


def test_isolated_blank_cell_is_interpolated(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 500, 6, "")
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    _, rows = _columns(HL / "Figure7B.csv")
    f = [float(r[5]) for r in rows]
    assert dataset.trials[2].force[498] == pytest.approx(0.5 * (f[497] + f[499]))
    (note,) = [m.text for m in report.messages if "blank" in m.text]
    assert note == (
        "trial hl53: blank cell(s) in 'F53 (N)' at row(s) 500 filled by linear interpolation"
    )
    assert note in dataset.trials[2].info["notes"][0]


def test_two_blank_cells_in_a_row_are_refused(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 500, 7, "")
    _set(lines, 501, 7, "")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "Figure7B.csv: rows 500-501, column 7 'L53 (mm)': 2 blank cells in a row inside trial 53; "
        "only an isolated blank cell is filled (cut the trial, or exclude it)"
    )


def test_non_numeric_cell(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 100, 4, "abc")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message == f"{tmp_path}/Figure7B.csv: row 100, column 4 'F52 (N)': 'abc' is not a number"


def test_infinite_cell(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 7, 2, "inf")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith("row 7, column 2 'F51 (N)': 'inf' is not finite")


def test_duplicate_header(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 1, 4, "F51 (N)")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "row 1: columns 2 'F51 (N)' and 4 'F51 (N)' both give the force of trial 51"
    )


def test_missing_length_column(tmp_path, mapping_7b):
    lines = [",".join(line.split(",")[:-1]) for line in _lines()]
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "row 1: trial 58 has a force column (12 'F58 (N)') but no length column (e.g. 'L58 (mm)')"
    )


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        pytest.param("Stim (V)", "not a time, force or length column", id="unknown-name"),
        pytest.param("F51 (kN)", "unknown force unit 'kN' (use 'N' or 'mN')", id="unknown-unit"),
        pytest.param("F51", "no unit in the name", id="no-unit"),
    ],
)
def test_unknown_header(tmp_path, mapping_7b, header, expected):
    lines = _lines()
    _set(lines, 1, 2, header)
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert f"row 1, column 2 {header!r}: {expected}" in message


def test_unknown_column_can_be_ignored(tmp_path):
    lines = [line + ",5" for line in _lines()]
    lines[0] = lines[0][:-2] + ",Stim (V)"
    doc = json.loads((MAPPINGS / "figure7b.json").read_text())
    doc["ignore_columns"] = ["Stim (V)"]
    dataset, _ = import_wide(_write(tmp_path, lines), parse_mapping(doc))
    assert len(dataset.trials) == 6


def test_time_running_backwards(tmp_path, mapping_7b):
    lines = _lines()
    lines[10], lines[11] = lines[11], lines[10]
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "row 12, column 1 'Time (s)': time 0.09 s is before 0.1 s (row 11); rows must be in time "
        "order"
    )


def test_repeated_time_with_other_values(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 12, 1, "0.09")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "rows 11 and 12, column 1 'Time (s)': time 0.09 s repeats with different values"
    )


def test_repeated_row_is_dropped(tmp_path, mapping_7b):
    lines = _lines()
    lines.insert(11, lines[10])
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    assert len(dataset.trials[0].force) == 1350
    assert "Figure7B.csv: dropped 1 row repeating the row before (rows 12)" in report.lines()[0]


def test_missing_samples_are_refused(tmp_path, mapping_7b):
    lines = _lines()
    del lines[100:103]
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "rows 100-101, column 1 'Time (s)': time jumps from 0.98 s to 1.02 s: 3 samples of "
        "0.01 s missing"
    )


def test_irregular_step_is_refused(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 50, 1, "0.484")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert "row 50, column 1 'Time (s)': not uniformly sampled: step 0.014 s" in message


def test_rounded_time_stamps_are_put_on_the_grid(tmp_path, mapping_7b):
    lines = _lines()
    for row in range(2, len(lines) + 1, 7):
        _set(lines, row, 1, f"{(row - 2) * 0.01 + 0.001:.3f}")
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    np.testing.assert_allclose(dataset.trials[0].protocol.time, np.arange(1350) * 0.01, atol=2e-3)
    assert "time stamps deviate from a uniform grid by up to" in report.lines()[0]


def test_rows_without_time_stamps_in_the_middle(tmp_path, mapping_7b):
    lines = _lines()
    lines.insert(300, ",1.5,2.5,,,,,,,,,,")
    lines.insert(301, "NaN,1.5,2.5,,,,,,,,,,")
    dataset, report = import_wide(_write(tmp_path, lines), mapping_7b)
    assert len(dataset.trials[0].force) == 1350
    assert report.lines()[0] == (
        "note: Figure7B.csv: dropped 2 rows without a time stamp (rows 301-302); only column(s) "
        "'F51 (N)', 'L51 (mm)' hold values there"
    )


def test_a_sample_whose_time_stamp_is_blank_leaves_a_gap(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 300, 1, "")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert "rows 299-301, column 1 'Time (s)': time jumps from 2.97 s to 2.99 s" in message


def test_trial_starting_late_is_refused(tmp_path, mapping_7b):
    lines = _lines()
    _set(lines, 2, 2, "")
    _set(lines, 3, 2, "")
    message = _import_error(_write(tmp_path, lines), mapping_7b)
    assert message.endswith(
        "row 2, trial 51: 'F51 (N)' blank until row 4; a trial must start at the file's first "
        "sample (t = 0 s)"
    )


def test_not_utf8_empty_and_header_only(tmp_path, mapping_7b):
    path = tmp_path / "x.csv"
    path.write_bytes(b"\xff\xfe\x00garbage")
    assert _import_error(path, mapping_7b).endswith("x.csv: not a text file (not UTF-8)")
    path.write_text("")
    assert _import_error(path, mapping_7b).endswith("x.csv: empty file (no header row)")
    path.write_text(_lines()[0] + "\n")
    assert _import_error(path, mapping_7b).endswith("x.csv: no rows with a time stamp")
    assert _import_error(tmp_path / "nothing.csv", mapping_7b).endswith(
        "nothing.csv: cannot read export (No such file or directory)"
    )


def test_units_are_converted():
    text = "Time (ms),Force 1 (mN),Length 1 (m)\n" + "".join(
        f"{k * 10},{1000 * (1 + k)},{0.001 * k}\n" for k in range(5)
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "u.csv"
        path.write_text(text)
        table = read_wide_csv(path)
    np.testing.assert_allclose(table.time, [0, 0.01, 0.02, 0.03, 0.04])
    np.testing.assert_allclose(table.trials["1"].force, [1, 2, 3, 4, 5])
    np.testing.assert_allclose(table.trials["1"].length, [0, 1, 2, 3, 4])


# --- the mapping -------------------------------------------------------------------------------


def _doc() -> dict:
    return json.loads((MAPPINGS / "figure7b.json").read_text())


def test_mapping_naming_a_trial_not_in_the_file(mapping_7b):
    doc = _doc()
    doc["trials"].append({"trial": "99", "id": "hl99", "role": "stretch"})
    message = _import_error(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    assert message.endswith(
        "Figure7B.csv: m.json names trial(s) ['99'], which the file does not have; its trials "
        "are ['51', '52', '53', '55', '57', '58']"
    )


def test_file_trial_missing_from_the_mapping_is_refused():
    doc = _doc()
    del doc["trials"][5]
    message = _import_error(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    assert message.endswith(
        "Figure7B.csv: trial(s) ['58'] of the file are not in m.json; add each (with "
        '"exclude": true to leave one out)'
    )
    doc["trials"].append({"trial": "58", "exclude": True})
    dataset, report = import_wide(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    assert [t.id for t in dataset.trials] == ["hl51", "hl52", "hl53", "hl55", "hl57"]
    assert "trial(s) ['58'] excluded, as the mapping says" in report.lines()[0]


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        pytest.param(
            lambda d: d.update(colour="red"),
            "m.json: unknown key(s) ['colour']; allowed are",
            id="unknown-key",
        ),
        pytest.param(
            lambda d: d.pop("length_offset_mm"),
            "m.json: missing key(s) ['length_offset_mm']",
            id="missing-key",
        ),
        pytest.param(
            lambda d: d.update(format="x/2"),
            "m.json: 'format' must be 'muscle-jax-import/1'",
            id="wrong-format",
        ),
        pytest.param(
            lambda d: d["trials"][1].update(id="hl51"),
            "m.json: trial 2 (52): duplicate id 'hl51' (also trial 1; ids must differ",
            id="duplicate-id",
        ),
        pytest.param(
            lambda d: d["trials"][1].update(trial="51"),
            "m.json: trial 2 (51): trial 51 is mapped twice (also trial 1)",
            id="trial-mapped-twice",
        ),
        pytest.param(
            lambda d: d["trials"][2].update(speed=9),
            "m.json: trial 3 (53): unknown key(s) ['speed']; allowed are",
            id="unknown-trial-key",
        ),
        pytest.param(
            lambda d: d["trials"][2].pop("id"),
            "m.json: trial 3 (53): missing key 'id'",
            id="trial-without-id",
        ),
        pytest.param(
            lambda d: d["trials"][2].update(id="../x"),
            "m.json: trial 3 (53): 'id' must be letters, digits and _ + - .",
            id="unusable-id",
        ),
        pytest.param(
            lambda d: d["trials"][2]["protocol"].update(stim_on_s=1),
            "m.json: trial 3 (53): 'protocol' must not hold ['stim_on_s']",
            id="protocol-with-importer-key",
        ),
        pytest.param(
            lambda d: d.update(length_offset_mm="100.8"),
            "m.json: 'length_offset_mm' must be a finite number (mm), got '100.8'",
            id="offset-not-a-number",
        ),
        pytest.param(
            lambda d: d.update(length_smoothing_s=-0.1),
            "m.json: 'length_smoothing_s' must be positive, got -0.1",
            id="negative-smoothing",
        ),
        pytest.param(
            lambda d: d.update(stimulation={"on_s": 1.0}),
            "m.json: 'stimulation': give both 'on_s' and 'off_s' (s)",
            id="stimulation-without-off",
        ),
        pytest.param(
            lambda d: d.update(stimulation={"infer_from": ["hl99"]}),
            "m.json: 'stimulation' 'infer_from' names ['hl99'], not trials of the mapping",
            id="infer-from-unknown-trial",
        ),
        pytest.param(
            lambda d: d.update(subjects={"cat1": {"F_max": 30}}),
            "m.json: subject 'cat1': unknown element constant(s) ['F_max']",
            id="unknown-subject-constant",
        ),
        pytest.param(
            lambda d: d.update(trials=[]),
            "m.json: 'trials' must be a non-empty list",
            id="no-trials",
        ),
    ],
)
def test_bad_mappings(edit, expected):
    doc = _doc()
    edit(doc)
    with pytest.raises(mj.DataImportError) as info:
        parse_mapping(doc, "m.json")
    assert str(info.value).startswith(expected)


def test_bad_mapping_json(tmp_path):
    path = tmp_path / "m.json"
    path.write_text('{"format": "muscle-jax-import/1",')
    with pytest.raises(mj.DataImportError) as info:
        load_mapping(path)
    assert str(info.value) == (
        f"{path}: not valid JSON (Expecting property name enclosed in double quotes at line 1 "
        "column 34)"
    )
    path.write_text("[1, 2]")
    with pytest.raises(mj.DataImportError, match="must be a JSON object"):
        load_mapping(path)


def test_explicit_stimulation_and_infer_from():
    doc = _doc()
    doc["stimulation"] = {"on_s": 1.0, "off_s": 8.0}
    dataset, report = import_wide(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    stim = dataset.trials[0].protocol.stimulation
    assert stim.sum() == 700 and stim[100] == 1 and stim[99] == 0
    assert dataset.trials[0].info["stimulation_source"] == "given in m.json"
    doc["stimulation"] = {"infer_from": ["hl52"]}
    _, report = import_wide(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    assert list(report.inferred) == ["hl52"]


def test_disagreeing_trials_draw_a_warning():
    doc = _doc()
    doc["trials"][2]["role"] = "isometric"
    _, report = import_wide(HL / "Figure7B.csv", parse_mapping(doc, "m.json"))
    (warning,) = [m.text for m in report.warnings if "disagree" in m.text]
    assert warning.startswith("the trials disagree on the stimulation times by more than 3")
    assert "hl53 0.98-8.3 s" in warning


def test_trial_option_and_mapping_document_match_the_mapping_file():
    entry = trial_option('51:hl51:isometric:length_mm=0,at_mm=0,note="from the command line"')
    assert entry == {
        "trial": "51",
        "id": "hl51",
        "role": "isometric",
        "length_mm": 0,
        "note": "from the command line",
        "protocol": {"at_mm": 0},
    }
    assert trial_option("58:::exclude=true") == {"trial": "58", "exclude": True}
    with pytest.raises(mj.DataImportError, match="is not KEY=VALUE"):
        trial_option("51:hl51:isometric:length_mm")
    doc = mapping_document(_doc(), muscle="cat soleus (right)", trials=[entry])
    mapping = parse_mapping(doc)
    assert mapping.muscle == "cat soleus (right)" and mapping.trials[0].note == entry["note"]
    assert len(mapping.trials) == 6


# --- stimulation inference on synthetic traces -------------------------------------------------


def _first_order(t, on, off, tau_rise, tau_fall, amplitude=20.0, rest=0.5):
    """Rest, then ``rest + A (1 - exp(-(t - on)/tau_rise))`` from ``on``, decaying from ``off``
    as ``exp(-(t - off)/tau_fall)`` (N)."""
    rise = amplitude * (1.0 - np.exp(-np.clip(t - on, 0.0, None) / tau_rise))
    at_off = amplitude * (1.0 - np.exp(-(off - on) / tau_rise))
    fall = at_off * np.exp(-np.clip(t - off, 0.0, None) / tau_fall)
    return rest + np.where(t < off, rise, fall)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("noise", [0.0, 0.05, 0.2])
def test_first_order_rise_and_fall_are_recovered(seed, noise):
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = np.arange(600) * dt
    k_on, k_off = int(rng.integers(60, 150)), int(rng.integers(300, 450))
    tau_rise, tau_fall = rng.uniform(0.02, 0.1), rng.uniform(0.03, 0.1)
    force = _first_order(t, t[k_on], t[k_off], tau_rise, tau_fall)
    force = force + rng.normal(0.0, noise, len(t))
    found = infer_stimulation(t, force)
    assert abs(found.on_index - k_on) <= (0 if noise == 0 else 1)
    assert abs(found.off_index - k_off) <= (0 if noise == 0 else 1)
    assert found.on_s == t[found.on_index] and found.off_s == t[found.off_index]


@pytest.fixture(scope="module")
def h_model_traces():
    """Isometric H-model contractions at the optimum length, sampled at 100 Hz, stimulated from
    0.3 s to 1.0 s, with fast (rat GM) and slow activation: ``{(tau_rise, tau_decay): force}``."""
    base = mj.load_params("rat_gm", model="h")
    t = np.arange(160) * 0.01
    stim = stimulation_gate(t, 0.3, 1.0)
    protocol = mj.make_protocol(t, np.full(len(t), float(optimum_mtc_length(base.muscle))), stim)
    traces = {}
    for taus in [(0.01, 0.03), (0.03, 0.1)]:
        params = with_values(base, {"tau_rise": taus[0], "tau_decay": taus[1]})
        traces[taus] = np.asarray(mj.simulate("h", params, protocol, dt=1e-3).F)
    return t, stim, traces


@pytest.mark.parametrize("taus", [(0.01, 0.03), (0.03, 0.1)])
def test_h_model_stimulation_is_recovered(h_model_traces, taus):
    t, stim, traces = h_model_traces
    k_on, k_off = int(np.flatnonzero(stim)[0]), int(np.flatnonzero(stim)[-1]) + 1
    exact = infer_stimulation(t, traces[taus])
    assert (exact.on_index, exact.off_index) == (k_on, k_off)
    rng = np.random.default_rng(7)
    for _ in range(10):
        found = infer_stimulation(t, traces[taus] + rng.normal(0.0, 0.02, len(t)))
        assert abs(found.on_index - k_on) <= 2 and abs(found.off_index - k_off) <= 2


def test_inference_refuses_traces_without_a_contraction():
    t = np.arange(300) * 0.01
    rng = np.random.default_rng(0)
    with pytest.raises(mj.DataImportError, match="no rise of force stands out of the noise"):
        infer_stimulation(t, rng.normal(0.0, 0.1, len(t)))
    with pytest.raises(mj.DataImportError, match="does not fall after its rise"):
        infer_stimulation(t, _first_order(t, 1.0, 10.0, 0.05, 0.05))
    with pytest.raises(mj.DataImportError, match="already rises at the start"):
        infer_stimulation(t, _first_order(t, 0.0, 2.0, 0.05, 0.05))
    with pytest.raises(mj.DataImportError, match="too few to infer"):
        infer_stimulation(t[:10], t[:10])


def test_combine_takes_the_lower_median():
    times = [StimulationTimes(0, 0, on, off, 0, 0, 0) for on, off in [(5, 50), (7, 40), (6, 45)]]
    assert combine(times) == (6, 45)
    assert combine(times[:2]) == (5, 40)


# --- the command line --------------------------------------------------------------------------


def test_cli_imports_end_to_end(tmp_path, capsys):
    out = tmp_path / "hl-9mm-s"
    argv = ["import", str(HL / "Figure7B.csv"), "--mapping", str(MAPPINGS / "figure7b.json")]
    assert main([*argv, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["manifest.json", OVERVIEW] + [f"hl{n}.csv" for n in (51, 52, 53, 55, 57, 58)]
    )
    assert captured.err.splitlines()[0].startswith(
        "muscle-jax: note: stimulation inferred from the force of 2 trials"
    )
    assert f"wrote {out} (manifest.json, 6 trial CSVs, overview.png)" in captured.out
    loaded = mj.load_dataset(out)
    assert loaded.trials[0].info["stim_on_s"] == pytest.approx(0.99)
    assert main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"muscle-jax: error: --out {out}: exists and is not empty; use --force to replace it\n"
    )
    assert main([*argv, "--out", str(out), "--force", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [t["samples"] for t in summary["trials"]] == [1350] * 6
    assert summary["trials"][5]["stim_on_s"] is None


def test_cli_without_a_mapping_gives_the_same_dataset(tmp_path, capsys):
    doc = _doc()
    trials = []
    for entry in doc["trials"]:
        extra = {k: entry[k] for k in ("length_mm",) if k in entry} | entry["protocol"]
        items = ",".join(f"{k}={json.dumps(v)}" for k, v in extra.items())
        trials += ["--trial", f"{entry['trial']}:{entry['id']}:{entry['role']}:{items}"]
    argv = ["import", str(HL / "Figure7B.csv"), "--muscle", "cat soleus", "--provenance", "HL"]
    argv += ["--length-offset", "100.8", "--length-smoothing", "0.1"]
    assert main([*argv, *trials, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    a = mj.load_dataset(tmp_path / "a")
    b, _ = import_wide(HL / "Figure7B.csv", load_mapping(MAPPINGS / "figure7b.json"))
    for x, y in zip(a.trials, b.trials, strict=True):
        np.testing.assert_allclose(x.protocol.l_m, y.protocol.l_m, atol=1e-9)
        np.testing.assert_array_equal(x.protocol.stimulation, y.protocol.stimulation)


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        pytest.param(
            ["--mapping", "nowhere.json"], "nowhere.json: cannot read mapping file", id="no-mapping"
        ),
        pytest.param(
            ["--muscle", "x"],
            "--provenance TEXT, --length-offset MM, --trial LABEL:ID (one per trial): required "
            "without --mapping MAP.json",
            id="options-incomplete",
        ),
        pytest.param(
            ["--trial", ":hl1"],
            "--trial ':hl1': give LABEL:ID[:ROLE[:KEY=VALUE,...]]",
            id="bad-trial",
        ),
        pytest.param(
            ["--mapping", str(MAPPINGS / "figure7b.json"), "--stim-on", "1"],
            "'stimulation': give both 'on_s' and 'off_s' (s)",
            id="stim-on-alone",
        ),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, expected):
    code = main(["import", str(HL / "Figure7B.csv"), *extra, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("muscle-jax: error: ") and expected in err
    assert not (tmp_path / "o").exists()


# --- fuzz --------------------------------------------------------------------------------------

FUZZ = settings(max_examples=150, deadline=None, derandomize=True)
_CELLS = st.sampled_from(["", " ", "x", "nan", "inf", "-1e400", "1e308", "0", "-5", "1" * 400])


def _small_export() -> tuple[str, dict]:
    """A small valid export (two isometric trials and a passive one, 100 Hz, 2 s) and its
    mapping document."""
    t = np.arange(200) * 0.01
    rows = ["Time (s),F1 (N),L1 (mm),F2 (N),L2 (mm),F3 (N),L3 (mm)"]
    f1, f2 = _first_order(t, 0.5, 1.5, 0.05, 0.05), _first_order(t, 0.5, 1.5, 0.04, 0.06, 15, 2)
    for k in range(len(t)):
        rows.append(f"{t[k]:.2f},{f1[k]:.4f},0.01,{f2[k]:.4f},3.0,{0.5 + 0.001 * k:.4f},0.0")
    mapping = {
        "format": "muscle-jax-import/1",
        "muscle": "m",
        "provenance": "p",
        "length_offset_mm": 50.0,
        "trials": [
            {"trial": "1", "id": "a", "role": "isometric"},
            {"trial": "2", "id": "b", "role": "isometric"},
            {"trial": "3", "id": "c", "role": "passive"},
        ],
    }
    return "\n".join(rows) + "\n", mapping


def _mutate(data, text: str) -> bytes:
    lines = text.split("\n")
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        row = data.draw(st.integers(0, len(lines) - 1), label="row")
        cells = lines[row].split(",")
        kind = data.draw(
            st.sampled_from(["cell", "cell", "drop", "twice", "swap", "blank", "truncate"]),
            label="edit",
        )
        if kind == "cell":
            cells[data.draw(st.integers(0, len(cells) - 1), label="column")] = data.draw(_CELLS)
            lines[row] = ",".join(cells)
        elif kind == "drop":
            del lines[row]
        elif kind == "twice":
            lines.insert(row, lines[row])
        elif kind == "swap":
            other = data.draw(st.integers(0, len(lines) - 1), label="other")
            lines[row], lines[other] = lines[other], lines[row]
        elif kind == "blank":
            lines.insert(row, "," * data.draw(st.integers(0, 8), label="commas"))
        else:
            joined = "\n".join(lines)
            lines = joined[: data.draw(st.integers(0, len(joined)), label="cut")].split("\n")
        if not lines:
            lines = [""]
    return "\n".join(lines).encode()


@FUZZ
@given(data=st.data())
def test_mutated_export_imports_or_raises_data_import_error(data):
    text, doc = _small_export()
    if data.draw(st.integers(0, 9), label="how") == 0:
        raw = data.draw(st.binary(max_size=400), label="bytes")
    else:
        raw = _mutate(data, text)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "e.csv"
        path.write_bytes(raw)
        try:
            dataset, _ = import_wide(path, parse_mapping(doc))
        except mj.DataImportError as exc:
            event(f"refused: {str(exc).split(': ', 2)[-1][:40]}")
            return
        try:
            mj.write_dataset(dataset, Path(tmp) / "ds")
        except mj.DatasetError:
            event("imported, not writable")
            return
        event("imported")
        assert len(mj.load_dataset(Path(tmp) / "ds").trials) == 3


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**400), 10**400),
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@FUZZ
@given(data=st.data())
def test_mutated_mapping_parses_or_raises_data_import_error(data):
    _, doc = _small_export()
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        trials = doc.get("trials")
        first = trials[0] if isinstance(trials, list) and trials else None
        top = data.draw(st.booleans(), label="top") or not isinstance(first, dict)
        target = doc if top else first
        keys = [*target, "protocol", "stimulation", "subjects", "exclude", "length_mm", "x"]
        key = data.draw(st.sampled_from(keys), label="key")
        if data.draw(st.booleans(), label="delete") and key in target:
            del target[key]
        else:
            target[key] = data.draw(_VALUES, label="value")
    try:
        mapping = parse_mapping(doc)
    except mj.DataImportError as exc:
        event(f"refused: {str(exc).split(': ', 1)[-1][:30]}")
        return
    text, _ = _small_export()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "e.csv"
        path.write_text(text)
        try:
            import_wide(path, mapping)
        except mj.DataImportError:
            event("parsed, import refused")
            return
        event("parsed and imported")


def test_small_export_imports(tmp_path):
    text, doc = _small_export()
    path = tmp_path / "e.csv"
    path.write_text(text)
    dataset, report = import_wide(path, parse_mapping(doc))
    assert [t.id for t in dataset.trials] == ["a", "b", "c"]
    assert report.stimulation["a"] == (0.5, 1.5)


def test_all_passive_trials_need_no_stimulation(tmp_path):
    text, doc = _small_export()
    path = tmp_path / "e.csv"
    path.write_text(text)
    for entry in doc["trials"]:
        entry["role"] = "passive"
    dataset, report = import_wide(path, parse_mapping(doc))
    assert not any(t.protocol.stimulation.any() for t in dataset.trials)
    assert report.stimulation_source == "none: no trial is stimulated"


def test_length_override_of_a_blank_length_column(tmp_path):
    text, doc = _small_export()
    lines = text.splitlines()
    for row in range(2, len(lines) + 1):
        _set(lines, row, 7, "")
    path = _write(tmp_path, lines, "e.csv")
    doc["trials"][2]["length_mm"] = 0.0
    dataset, report = import_wide(path, parse_mapping(doc))
    np.testing.assert_array_equal(dataset.trials[2].protocol.l_m, 50.0)
    (note,) = report.for_trial("c")
    assert note.startswith("note: trial c: length column 'L3 (mm)' (blank before the stimulation)")


def test_length_smoothing_keeps_ramps_and_constants_and_removes_jitter():
    """``smooth_length``: a centred average leaves a constant and the inside of a linear ramp
    exactly as they are, and cuts white noise by about the square root of its width."""
    n, width = 400, 11
    ramp = np.concatenate([np.zeros(100), np.linspace(0.0, 9.0, 200), np.full(100, 9.0)])
    smoothed = smooth_length(ramp, width)
    inside = np.r_[0:95, 106:294, 306:n]
    np.testing.assert_allclose(smoothed[inside], ramp[inside], rtol=0, atol=1e-12)
    noise = np.random.default_rng(0).normal(0.0, 0.04, 20000)
    assert np.std(smooth_length(noise, width)) == pytest.approx(0.04 / np.sqrt(width), rel=0.05)
    with pytest.raises(ValueError, match="odd"):
        smooth_length(ramp, 10)
