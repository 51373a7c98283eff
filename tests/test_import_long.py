"""The long-format importer (``muscle_jax.importers.long_csv``): one trial per CSV file.

Files are written here from known traces; the dataset is checked against those traces and against
the files read back with the csv module alone (an independent reading), and every refusal
against its one-line message.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from muscle_jax.errors import DataImportError
from muscle_jax.importers.long_csv import import_long
from muscle_jax.importers.mapping import parse_mapping
from muscle_jax.stimulation import infer_stimulation

MAPPING = {
    "format": "muscle-jax-import/1",
    "muscle": "rat medial gastrocnemius",
    "provenance": "synthetic test traces",
    "length_offset_mm": 40.0,
}
DT = 0.001


def _mapping(**extra):
    return parse_mapping({**MAPPING, **extra}, "m.json", require_trials=False)


def _trace(n: int = 1500, seed: int = 0):
    """A ramp of 3 mm at 9 mm/s from 0.8 s and a force rising from 0.4 s to 1.2 s, with noise."""
    t = DT * np.arange(n)
    length = np.clip((t - 0.8) * 9.0, 0.0, 3.0)
    force = 1.0 + 8.0 * ((t >= 0.4) & (t < 1.2)) + 0.01 * np.random.default_rng(seed).normal(size=n)
    stim = ((t >= 0.4) & (t < 1.2)).astype(float)
    return t, length, force, stim


def _write(path: Path, header, columns, fmt="{:.6g}") -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in zip(*columns, strict=True):
            w.writerow([fmt.format(v) for v in row])
    return path


def _read_back(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])}


def test_a_folder_imports_one_trial_per_file(tmp_path):
    t, length, force, stim = _trace()
    a = _write(
        tmp_path / "ramp1.csv",
        ["Time (s)", "Length (mm)", "Force (N)", "Stimulation"],
        [t, length, force, stim],
    )
    b = _write(tmp_path / "rest.csv", ["Time (s)", "Length (mm)", "Force (N)"], [t, length, force])
    mapping = _mapping(trials=[{"trial": "rest", "id": "p1", "role": "passive"}])
    dataset, _ = import_long([tmp_path], mapping)
    assert [tr.id for tr in dataset.trials] == ["ramp1", "p1"]
    ramp, rest = dataset.trials
    cols = _read_back(a)
    np.testing.assert_allclose(np.asarray(ramp.protocol.l_m), 40.0 + cols["Length (mm)"])
    np.testing.assert_allclose(ramp.force, cols["Force (N)"])
    np.testing.assert_array_equal(np.asarray(ramp.protocol.stimulation), cols["Stimulation"])
    np.testing.assert_array_equal(np.asarray(rest.protocol.stimulation), 0.0)
    assert ramp.info["source"]["file"] == "ramp1.csv" and rest.info["role"] == "passive"
    assert ramp.info["stimulation_source"] == "the file's stimulation column"
    assert rest.info["source"]["rows"] == [2, len(t) + 1] and b.exists()


def test_units_in_the_names_are_converted(tmp_path):
    t, length, force, stim = _trace(800)
    _write(
        tmp_path / "si.csv",
        ["Time (s)", "Length (mm)", "Force (N)", "Stim"],
        [t, length, force, stim],
    )
    _write(
        tmp_path / "milli.csv",
        ["t (ms)", "L (m)", "F (mN)", "Stim"],
        [1e3 * t, 1e-3 * length, 1e3 * force, stim],
        fmt="{:.10g}",
    )
    dataset, _ = import_long([tmp_path / "si.csv", tmp_path / "milli.csv"], _mapping())
    si, milli = dataset.trials
    np.testing.assert_allclose(
        np.asarray(milli.protocol.time), np.asarray(si.protocol.time), atol=1e-9
    )
    np.testing.assert_allclose(
        np.asarray(milli.protocol.l_m), np.asarray(si.protocol.l_m), atol=1e-6
    )
    np.testing.assert_allclose(milli.force, si.force, rtol=1e-5)


def test_stimulation_inferred_from_the_trials_own_force(tmp_path):
    t, length, force, _ = _trace()
    _write(tmp_path / "iso.csv", ["Time (s)", "Length (mm)", "Force (N)"], [t, 0 * length, force])
    dataset, report = import_long([tmp_path], _mapping())
    trial = dataset.trials[0]
    alone = infer_stimulation(np.asarray(trial.protocol.time), trial.force)
    on_s, off_s = t[alone.on_index], t[alone.off_index]
    assert (trial.info["stim_on_s"], trial.info["stim_off_s"]) == (on_s, off_s)
    assert 0.35 < on_s < 0.45 and 1.15 < off_s < 1.25
    expected = ((t >= on_s) & (t < off_s)).astype(float)
    np.testing.assert_array_equal(np.asarray(trial.protocol.stimulation), expected)
    assert "inferred" in trial.info["stimulation_source"] and "iso" in report.inferred


def _bad(tmp_path: Path, case: str) -> list[Path]:
    t, length, force, stim = _trace(600)
    header = ["Time (s)", "Length (mm)", "Force (N)"]
    if case == "empty":
        (tmp_path / "e.csv").write_text("")
        return [tmp_path / "e.csv"]
    if case == "header-only":
        (tmp_path / "e.csv").write_text(",".join(header) + "\n")
        return [tmp_path / "e.csv"]
    if case == "one-sample":
        return [_write(tmp_path / "e.csv", header, [t[:1], length[:1], force[:1]])]
    if case == "no-csv-in-folder":
        (tmp_path / "notes.txt").write_text("x")
        return [tmp_path]
    if case == "duplicate-ids":
        (tmp_path / "d1").mkdir()
        (tmp_path / "d2").mkdir()
        return [
            _write(tmp_path / "d1" / "A.csv", header, [t, length, force]),
            _write(tmp_path / "d2" / "a.csv", header, [t, length, force]),
        ]
    if case == "mixed-units":
        # force in mN labelled N beside a length in mm: 1000 times the muscle's force
        return [_write(tmp_path / "e.csv", header, [t, length, 1e3 * force])]
    if case == "unknown-column":
        return [_write(tmp_path / "e.csv", [*header, "Temp (C)"], [t, length, force, t])]
    if case == "no-force":
        return [_write(tmp_path / "e.csv", header[:2], [t, length])]
    if case == "blank-cell":
        path = _write(tmp_path / "e.csv", header, [t, length, force])
        lines = path.read_text().splitlines()
        lines[10] = lines[10].rsplit(",", 1)[0] + ","
        path.write_text("\n".join(lines) + "\n")
        return [path]
    if case == "stimulation-above-1":
        return [_write(tmp_path / "e.csv", [*header, "Stimulation"], [t, length, force, 5 * stim])]
    if case == "non-uniform":
        t2 = t.copy()
        t2[100:] += 0.0006
        return [_write(tmp_path / "e.csv", header, [t2, length, force], fmt="{:.10g}")]
    raise AssertionError(case)


BAD = {
    "empty": "<tmp>/e.csv: empty file (no header row)",
    "header-only": "<tmp>/e.csv: 0 samples: a trial needs at least 2 (a sample interval)",
    "one-sample": "<tmp>/e.csv: 1 sample: a trial needs at least 2 (a sample interval)",
    "no-csv-in-folder": "<tmp>: no .csv file in the folder",
    "duplicate-ids": "<tmp>/d2/a.csv: trial id 'a' is also the id of <tmp>/d1/A.csv (ids must "
    "differ in more than letter case; give each an 'id' in the mapping)",
    "mixed-units": "<tmp>/e.csv: column 3 'Force (N)'",
    "unknown-column": "<tmp>/e.csv: row 1, column 4 'Temp (C)': not a time, length, force or "
    "stimulation column (expected 'Time (s)' or 'Time (ms)', 'Length (mm)' or 'Length (m)', "
    "'Force (N)' or 'Force (mN)', and optionally 'Stimulation')",
    "no-force": "<tmp>/e.csv: row 1: no force column",
    "blank-cell": "<tmp>/e.csv: row 11, column 3 'Force (N)': blank cell (a trial file must have "
    "a value in every column of every row)",
    "stimulation-above-1": "<tmp>/e.csv: row 402, column 4 'Stimulation': 5 is outside 0 to 1",
    "non-uniform": "<tmp>/e.csv: row 102, column 1 'Time (s)': not uniformly sampled: step "
    "0.0016 s, the file's sample interval is 0.001 s",
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_are_refused_with_one_line(tmp_path, case):
    paths = _bad(tmp_path, case)
    with pytest.raises(DataImportError) as info:
        import_long(paths, _mapping(stimulation={"on_s": 0.4, "off_s": 0.5}))
    message = str(info.value).replace(str(tmp_path), "<tmp>")
    assert "\n" not in message
    assert message.startswith(BAD[case]), message


@settings(max_examples=40, derandomize=True, deadline=None)
@given(
    edits=st.lists(
        st.tuples(
            st.integers(0, 60),
            st.integers(0, 3),
            st.sampled_from(["", "x", "nan", "inf", "-1e400", "1e308", "0", "-5", ",", '"']),
        ),
        max_size=4,
    ),
    cut=st.integers(0, 3000),
)
def test_a_mutated_file_imports_or_raises_data_import_error(edits, cut):
    import tempfile

    t, length, force, stim = _trace(60)
    with tempfile.TemporaryDirectory() as tmp:
        path = _write(
            Path(tmp) / "f.csv",
            ["Time (s)", "Length (mm)", "Force (N)", "Stimulation"],
            [t, length, force, stim],
        )
        rows = [line.split(",") for line in path.read_text().splitlines()]
        for r, c, value in edits:
            if r < len(rows) and c < len(rows[r]):
                rows[r][c] = value
        text = "\n".join(",".join(r) for r in rows)
        path.write_text(text[: cut if cut < len(text) else None])
        try:
            dataset, _ = import_long([path], _mapping(stimulation={"on_s": 0.0, "off_s": 0.05}))
        except DataImportError as exc:
            assert "\n" not in str(exc)
        else:
            assert np.all(np.isfinite(dataset.trials[0].force))


def test_ignored_columns_and_length_smoothing_apply_per_file(tmp_path):
    t, length, force, _ = _trace(400)
    noisy = length + 0.01 * np.random.default_rng(5).normal(size=len(t))
    _write(
        tmp_path / "r.csv",
        ["Time (s)", "Temp (C)", "Length (mm)", "Force (N)"],
        [t, 0 * t + 37, noisy, force],
        fmt="{:.10g}",
    )
    mapping = _mapping(
        ignore_columns=["Temp (C)"],
        length_smoothing_s=0.005,
        stimulation={"on_s": 0.1, "off_s": 0.3},
    )
    dataset, _ = import_long([tmp_path], mapping)
    (trial,) = dataset.trials
    cols = _read_back(tmp_path / "r.csv")
    raw = cols["Length (mm)"]
    # the centred moving average of 5 samples, written out, the series extended by its first and
    # last value at the ends
    ext = [raw[0]] * 2 + list(raw) + [raw[-1]] * 2
    expected = np.array([sum(ext[k : k + 5]) / 5 for k in range(len(raw))])
    np.testing.assert_allclose(np.asarray(trial.protocol.l_m), 40.0 + expected, rtol=1e-12)
    assert trial.info["length_smoothing_samples"] == 5


def test_infer_from_is_refused_for_per_file_trials(tmp_path):
    t, length, force, _ = _trace(300)
    _write(tmp_path / "a.csv", ["Time (s)", "Length (mm)", "Force (N)"], [t, length, force])
    with pytest.raises(DataImportError) as info:
        import_long([tmp_path], _mapping(stimulation={"infer_from": ["a"]}))
    assert str(info.value) == (
        "m.json: 'stimulation' 'infer_from' is for a wide export (one stimulation for the file); "
        "here each trial without a window or a stimulation column has its stimulation inferred "
        "from its own force"
    )
