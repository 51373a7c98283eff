"""``muscle-jax import`` for long-format files and digitised curves: the format told from the
paths or given, the same dataset as the library's import, and hostile input (an empty file, a
folder with no CSV, duplicate trial ids, mixed units, a 1-sample file) refused with exit 2, one
line on stderr and nothing written.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.cli import main
from muscle_jax.cli.import_ import source_format
from muscle_jax.importers.long_csv import import_long
from muscle_jax.importers.mapping import parse_mapping

MUSCLE = ["--muscle", "rat medial gastrocnemius", "--provenance", "test", "--length-offset", "40"]
DT = 0.001
N = 1000


def _long(path: Path, *, stim: bool = True, spike: bool = False, time_header="Time (s)") -> Path:
    t = DT * np.arange(N)
    force = 1.0 + 5.0 * ((t >= 0.3) & (t < 0.8)) + 0.003 * np.random.default_rng(1).normal(size=N)
    if spike:
        force[200] += 1.0
    length = np.clip((t - 0.5) * 9.0, 0.0, 2.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([time_header, "Length (mm)", "Force (N)"] + (["Stimulation"] if stim else []))
        for k in range(N):
            extra = [f"{float((t[k] >= 0.3) & (t[k] < 0.8)):g}"] if stim else []
            w.writerow([f"{t[k]:.3f}", f"{length[k]:.4f}", f"{force[k]:.5f}", *extra])
    return path


def test_the_format_is_told_from_the_paths(tmp_path):
    a = _long(tmp_path / "long" / "a.csv")
    wide = tmp_path / "w.csv"
    wide.write_text("Time (s),F1 (N),L1 (mm)\n0,1,0\n")
    (tmp_path / "ddf").mkdir()
    (tmp_path / "ddf" / "x.ddf").write_text("")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "none").mkdir()
    assert source_format([a.parent], None) == "long"
    assert source_format([a], None) == "long"
    assert source_format([a, wide], None) == "long"
    assert source_format([wide], None) == "wide"
    assert source_format([tmp_path / "ddf"], None) == "ddf"
    assert source_format([tmp_path / "empty.csv"], None) == "long"
    assert source_format([wide], "digitised") == "digitised"
    dataset_csv = tmp_path / "t.csv"
    dataset_csv.write_text("time_s,l_m_mm,stimulation,force_N\n0,40,0,1\n")
    assert source_format([dataset_csv], None) == "long"
    assert source_format([tmp_path / "none"], None) == "ddf"  # whose reader refuses it


def test_a_folder_of_long_files_imports_as_the_library_does(tmp_path, capsys):
    _long(tmp_path / "in" / "a.csv")
    _long(tmp_path / "in" / "rest.csv", stim=False)
    out = tmp_path / "out"
    code = main(
        ["import", str(tmp_path / "in"), *MUSCLE, "--trial", "rest:p1:passive", "--out", str(out)]
    )
    assert code == 0, capsys.readouterr().err
    assert "(long): 2 trials of 1000 samples at 0.001 s" in capsys.readouterr().out
    written = mj.load_dataset(out)
    mapping = parse_mapping(
        {
            "format": "muscle-jax-import/1",
            "muscle": "rat medial gastrocnemius",
            "provenance": "test",
            "length_offset_mm": 40,
            "trials": [{"trial": "rest", "id": "p1", "role": "passive"}],
        },
        "m",
        require_trials=False,
    )
    expected, _ = import_long([tmp_path / "in"], mapping)
    assert [t.id for t in written.trials] == [t.id for t in expected.trials] == ["a", "p1"]
    for w, e in zip(written.trials, expected.trials, strict=True):
        np.testing.assert_allclose(w.force, e.force, rtol=1e-12)
        np.testing.assert_allclose(
            np.asarray(w.protocol.l_m), np.asarray(e.protocol.l_m), rtol=1e-12
        )
        np.testing.assert_array_equal(
            np.asarray(w.protocol.stimulation), np.asarray(e.protocol.stimulation)
        )
    assert (out / "overview.png").is_file()


def test_spikes_and_stimulation_to_the_end_from_the_command_line(tmp_path, capsys):
    path = _long(tmp_path / "s.csv", stim=False, spike=True)
    out = tmp_path / "out"
    code = main(
        [
            "import",
            str(path),
            *MUSCLE,
            "--stim-on",
            "0.3",
            "--stim-off",
            "end",
            "--remove-spikes",
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "muscle-jax: note: trial s: single-sample force spike at 0.2 s" in captured.err
    protocol = json.loads((out / "manifest.json").read_text())["trials"][0]["protocol"]
    assert [s["time_s"] for s in protocol["spikes_removed"]] == [0.2]
    assert protocol["stim_on_s"] == 0.3 and protocol["stim_off_s"] == pytest.approx(N * DT)


def test_digitised_curves_need_format_and_a_step(tmp_path, capsys):
    path = tmp_path / "curves.csv"
    path.write_text("F1 (N),,L1 (mm),\nX,Y,X,Y\n0,1,0,0\n0.1,2,0.25,1\n0.3,3,0.5,2\n0.45,3,,\n")
    args = [
        "import",
        str(path),
        "--format",
        "digitised",
        *MUSCLE,
        "--stim-on",
        "0",
        "--stim-off",
        "0.2",
    ]
    assert main([*args, "--out", str(tmp_path / "o1")]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"muscle-jax: error: {path}: rows 4-5, column 1 (x of 'F1 (N)'): not uniformly sampled: "
        "step 0.2 s, the first step is 0.1 s (give a resampling step, --resample DT in s, to "
        "resample it)\n"
    )
    assert not (tmp_path / "o1").exists()
    assert main([*args, "--resample", "0.05", "--out", str(tmp_path / "o2")]) == 0
    (trial,) = mj.load_dataset(tmp_path / "o2").trials
    grid = 0.05 * np.arange(10)
    np.testing.assert_allclose(np.asarray(trial.protocol.time), grid, atol=1e-12)
    np.testing.assert_allclose(trial.force, np.interp(grid, [0, 0.1, 0.3, 0.45], [1, 2, 3, 3]))


def _hostile(tmp_path: Path, case: str) -> list[str]:
    if case == "empty-file":
        (tmp_path / "e.csv").write_text("")
        return [str(tmp_path / "e.csv")]
    if case == "folder-without-csv":
        (tmp_path / "d").mkdir()
        (tmp_path / "d" / "notes.txt").write_text("x")
        return [str(tmp_path / "d")]
    if case == "duplicate-ids":
        return [str(_long(tmp_path / "d1" / "t.csv")), str(_long(tmp_path / "d2" / "T.csv"))]
    if case == "mixed-units":
        return [
            str(_long(tmp_path / "a.csv")),
            str(_long(tmp_path / "b.csv", time_header="Time (ms)")),
        ]
    if case == "one-sample":
        lines = _long(tmp_path / "o.csv").read_text().splitlines()[:2]
        (tmp_path / "o.csv").write_text("\n".join(lines) + "\n")
        return [str(tmp_path / "o.csv")]
    if case == "resample-wide":
        (tmp_path / "w.csv").write_text("Time (s),F1 (N),L1 (mm)\n0,1,0\n")
        return [str(tmp_path / "w.csv"), "--resample", "0.01"]
    raise AssertionError(case)


HOSTILE = {
    "empty-file": "<tmp>/e.csv: empty file (no header row)",
    "folder-without-csv": "<tmp>/d: the folder holds no .ddf file",
    "duplicate-ids": "<tmp>/d2/T.csv: trial id 'T' is also the id of <tmp>/d1/t.csv (ids must "
    "differ in more than letter case; give each an 'id' in the mapping)",
    "mixed-units": "<tmp>/b.csv: column 1 'Time (ms)': read as milliseconds, a sample interval "
    "of 1e-06 s",
    "one-sample": "<tmp>/o.csv: 1 sample: a trial needs at least 2 (a sample interval)",
    "resample-wide": "--resample: not for a wide export (one file, uniformly sampled); see "
    "docs/importing.md",
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, case):
    paths = _hostile(tmp_path, case)
    code = main(["import", *paths, *MUSCLE, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.replace(str(tmp_path), "<tmp>")
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"muscle-jax: error: {HOSTILE[case]}"), err
    assert not (tmp_path / "out").exists()


def test_an_output_folder_holding_an_input_is_not_replaced(tmp_path, capsys):
    path = _long(tmp_path / "raw" / "a.csv")
    code = main(["import", str(path), *MUSCLE, "--out", str(tmp_path / "raw"), "--force"])
    assert code == 2
    assert capsys.readouterr().err == (
        f"muscle-jax: error: {tmp_path / 'raw'}: holds {path}, which this run reads as a "
        "long-format file; replacing the folder would delete it: choose another output folder\n"
    )
    assert path.is_file()


@pytest.mark.parametrize(
    ("given", "missing"),
    [
        ([], "--muscle NAME, --provenance TEXT, --length-offset MM: "),
        (MUSCLE[:2], "--provenance TEXT, --length-offset MM: "),
        (MUSCLE[:4], "--length-offset MM: "),
    ],
    ids=["none", "muscle", "muscle-provenance"],
)
def test_an_import_without_a_mapping_names_the_options_it_lacks(tmp_path, capsys, given, missing):
    path = _long(tmp_path / "in" / "a.csv")
    out = tmp_path / "out"
    assert main(["import", str(path), *given, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert (
        err[0]
        == f"muscle-jax: error: {missing}required without --mapping MAP.json (docs/importing.md)"
    )
    assert not out.exists()


def test_a_wide_export_without_a_mapping_asks_for_its_trials(tmp_path, capsys):
    path = tmp_path / "wide.csv"
    path.write_text("Time (s),F1 (N),L1 (mm)\n0,1,2\n0.001,1,2\n")
    out = tmp_path / "out"
    assert main(["import", str(path), *MUSCLE, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "muscle-jax: error: --trial LABEL:ID (one per trial): required without --mapping"
        " MAP.json (docs/importing.md)"
    ]
    assert not out.exists()
