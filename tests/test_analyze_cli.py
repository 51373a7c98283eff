"""``muscle-jax import FILE.ddf`` / ``import FOLDER`` and ``muscle-jax analyze``, on workloopR's
example recordings read in place from ``../shared/data/external/workloopr/`` (never copied: a
folder import is given a folder of symbolic links).

References: workloopR's own numbers (``tests/workloopr_reference.py``: ``analyze_workloop`` and
``isometric_timing`` run in R on the same files) and the recordings as
:func:`muscle_jax.importers.ddf.read_ddf` reads them. No JAX simulation is run.
"""

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from workloopr_reference import TIMING_R, WORKLOOP_R, WORKLOOP_R_CLOSED

from muscle_jax.analysis.trials import analyze_trial
from muscle_jax.cli import main
from muscle_jax.datasets import load_dataset, write_dataset
from muscle_jax.importers.ddf import read_ddf
from muscle_jax.importers.ddf_dataset import NOMINAL_LENGTH_OFFSET_MM, ddf_dataset

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = next(
    (p / "shared" / "data" / "external" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared" / "data" / "external",
)
WL = EXTERNAL / "workloopr"
FS = 10_000.0
BAD = ("bad_units.ddf", "invalid_exp.ddf", "non-numeric.ddf")

pytestmark = pytest.mark.skipif(not WL.is_dir(), reason=f"the workloopR recordings are not at {WL}")


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def _links(folder: Path, names) -> Path:
    """A folder of symbolic links to the recordings ``names`` (the files stay where they are)."""
    folder.mkdir()
    for name in names:
        os.symlink(WL / name, folder / Path(name).name)
    return folder


def _one_line_error(rc: int, err: str, names: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("muscle-jax: error: ")
    assert names in lines[0]
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def workloop_dataset(tmp_path_factory) -> Path:
    """``workloop.ddf`` imported at gear ratio 2, as workloopR's documented example."""
    out = tmp_path_factory.mktemp("wl") / "wl"
    assert main(["import", str(WL / "workloop.ddf"), "--gear-ratio", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def isometric_dataset(tmp_path_factory) -> Path:
    """``twitch.ddf`` and ``tetanus.ddf`` imported as one dataset from a folder (gear ratio 1,
    as workloopR's isometric_timing reads them)."""
    base = tmp_path_factory.mktemp("iso")
    folder = _links(base / "ddf", ["twitch.ddf", "tetanus.ddf"])
    out = base / "iso"
    assert main(["import", str(folder), "--out", str(out)]) == 0
    return out


def _analyze_json(capsys, data: Path, out: Path, *options) -> dict:
    rc, stdout, err = _run(capsys, "analyze", data, "--json", "--out", out, *options)
    assert rc == 0, err
    return json.loads(stdout)


# ---- the numbers against workloopR -------------------------------------------------------------


def test_workloop_cycles_4_to_6_match_workloopr(capsys, workloop_dataset, tmp_path):
    """Cycles 4-6, L0 to L0: the default (workloopr) convention gives workloopR's
    analyze_workloop to 1e-6, hence to 1 %; the closed convention gives R's closed-loop work."""
    doc = _analyze_json(capsys, workloop_dataset, tmp_path / "a", "--cycles", "4-6")
    (trial,) = doc["trials"]
    assert [c["index"] for c in trial["cycles"]] == [4, 5, 6]
    ref = WORKLOOP_R["lo"]
    for c, work, power in zip(
        trial["cycles"], ref["work_J"][3:], ref["net_power_W"][3:], strict=True
    ):
        assert c["work_J"] == pytest.approx(work, rel=1e-6)
        assert c["net_power_W"] == pytest.approx(power, rel=1e-6)
        assert abs(c["work_J"] / work - 1) < 0.01 and abs(c["net_power_W"] / power - 1) < 0.01
    closed = _analyze_json(
        capsys, workloop_dataset, tmp_path / "b", "--cycles", "4-6", "--convention", "closed"
    )
    works = [c["work_J"] for c in closed["trials"][0]["cycles"]]
    assert works == pytest.approx(WORKLOOP_R_CLOSED["work_J"], rel=1e-6)
    powers = [c["net_power_W"] for c in closed["trials"][0]["cycles"]]
    assert powers == pytest.approx([w * 28.0 for w in works], rel=1e-12)


@pytest.mark.parametrize("definition", ["lo", "p2p", "t2t"])
def test_every_cycle_of_every_definition_matches_workloopr(
    capsys, workloop_dataset, tmp_path, definition
):
    """All cycles (no --cycles) by each definition, indices 1..n in the whole recording; the
    reference has cycles 1-6 (``keep_cycles = 1:6``; t2t has a seventh)."""
    doc = _analyze_json(capsys, workloop_dataset, tmp_path / "a", "--cycle-def", definition)
    ref = WORKLOOP_R[definition]
    total = len(ref["boundary_rows"]) - 1
    assert [c["index"] for c in doc["trials"][0]["cycles"]] == list(range(1, total + 1))
    cycles = doc["trials"][0]["cycles"][:6]
    assert [c["work_J"] for c in cycles] == pytest.approx(ref["work_J"], rel=1e-6)
    assert [c["net_power_W"] for c in cycles] == pytest.approx(ref["net_power_W"], rel=1e-6)


def test_twitch_and_tetanus_timing_match_workloopr(capsys, isometric_dataset, tmp_path):
    """Every point of isometric_timing with workloopR's defaults at the same sample (workloopR
    times a sample one interval later) and its force to the dataset's 1 µN."""
    doc = _analyze_json(capsys, isometric_dataset, tmp_path / "a")
    by_id = {t["id"]: t for t in doc["trials"]}
    for name in ("twitch", "tetanus"):
        timing = by_id[name]["timing"]
        ref = TIMING_R[f"{name}.ddf"]["defaults"]
        assert set(timing) == {f"{k}_s" if k.startswith("time") else f"{k}_N" for k in ref}
        for key, value in ref.items():
            if key.startswith("time"):
                assert round((value - 1 / FS) * FS) == round(timing[f"{key}_s"] * FS), key
            else:
                assert timing[f"{key}_N"] == pytest.approx(value / 1000, abs=1e-6), key


# ---- the JSON contract, the dataset, the files written -----------------------------------------


def test_json_contract_keys_and_types(capsys, tmp_path):
    folder = _links(tmp_path / "ddf", ["workloop.ddf", "twitch.ddf", "tetanus.ddf"])
    assert main(["import", str(folder), "--gear-ratio", "2", "--out", str(tmp_path / "d")]) == 0
    capsys.readouterr()
    doc = _analyze_json(capsys, tmp_path / "d", tmp_path / "a", "--cycles", "4-6")
    assert list(doc) == ["trials"]
    kinds = {}
    for trial in doc["trials"]:
        assert list(trial) == ["id", "kind", "cycles", "timing"]
        assert isinstance(trial["id"], str) and isinstance(trial["cycles"], list)
        kinds[trial["id"]] = trial["kind"]
        if trial["kind"] == "workloop":
            assert trial["timing"] is None
            for c in trial["cycles"]:
                assert list(c) == ["index", "work_J", "net_power_W"]
                assert type(c["index"]) is int
                assert type(c["work_J"]) is float and type(c["net_power_W"]) is float
        else:
            assert trial["cycles"] == []
            assert {"time_stim_s", "force_stim_N", "time_peak_s", "force_peak_N"} <= set(
                trial["timing"]
            )
            assert all(type(v) is float for v in trial["timing"].values())
    assert kinds == {"workloop": "workloop", "twitch": "twitch", "tetanus": "tetanus"}
    written = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert written == [
        "analysis.csv",
        "analysis.json",
        "timing-tetanus.png",
        "timing-twitch.png",
        "workloop-workloop.png",
    ]
    table = json.loads((tmp_path / "a" / "analysis.json").read_text())
    assert table["trials"] == doc["trials"] and table["convention"] == "workloopr"
    rows = (tmp_path / "a" / "analysis.csv").read_text().splitlines()
    assert rows[0] == "trial,kind,cycle,work_J,net_power_W,point,time_s,force_N"
    cycle_rows = [r.split(",") for r in rows[1:] if r.startswith("workloop,")]
    assert [int(r[2]) for r in cycle_rows] == [4, 5, 6]
    assert [float(r[3]) for r in cycle_rows] == [c["work_J"] for c in doc["trials"][2]["cycles"]]


def test_folder_import_one_trial_per_file_each_with_its_own_stimulation(capsys, tmp_path):
    """Each trial's columns are its file's samples: stimulation the Stim channel, force after the
    gear ratio, MTC length the offset plus the position after it; its protocol the file's."""
    names = ["workloop.ddf", "twitch.ddf", "tetanus.ddf"]
    folder = _links(tmp_path / "ddf", names)
    out = tmp_path / "d"
    rc, _, err = _run(capsys, "import", folder, "--gear-ratio", "2", "--out", out)
    assert rc == 0, err
    dataset = load_dataset(out)
    assert [t.id for t in dataset.trials] == ["tetanus", "twitch", "workloop"]
    pulses = {"workloop": 24, "tetanus": 22, "twitch": 1}
    for trial in dataset.trials:
        rec = read_ddf(WL / f"{trial.id}.ddf", gear_ratio=2)
        np.testing.assert_array_equal(trial.protocol.stimulation, rec.stim)
        np.testing.assert_allclose(trial.force, rec.force_N, rtol=0, atol=5.1e-7)
        np.testing.assert_allclose(
            trial.protocol.l_m, NOMINAL_LENGTH_OFFSET_MM + rec.length_mm, rtol=1e-9
        )
        assert trial.info["pulses"] == pulses[trial.id]
        assert trial.info["pulse_onsets_s"] == pytest.approx(rec.pulse_onsets_s.tolist())
        assert trial.info["length_offset_mm"] == NOMINAL_LENGTH_OFFSET_MM
    wl = next(t for t in dataset.trials if t.id == "workloop").info
    assert (wl["frequency_Hz"], wl["amplitude_mm"], wl["cycles"]) == (28.0, 1.575, 6.0)
    assert (wl["pulses_per_cycle"], wl["pulse_rate_Hz"], wl["pulse_width_ms"]) == (4, 300, 0.2)
    # the first pulse at 0.0121 s, 0.0021 s after the sine's start at 0.01 s: 0.0588 of a cycle
    assert wl["stim_phase_cycle"] == pytest.approx(0.0021 * 28)
    assert [c["command"] for c in wl["protocol_array"]] == [
        "Stimulus-Train",
        "Sine Wave",
        "Stimulus-Train",
        "Stop",
    ]


def test_several_ddf_files_import_as_the_folder_of_them_does(capsys, tmp_path):
    """``import a.ddf b.ddf`` writes the dataset that a folder holding the two gives: the same
    manifest but for its provenance, and the same trial CSVs."""
    names = ["twitch.ddf", "tetanus.ddf"]
    folder = _links(tmp_path / "ddf", names)
    assert _run(capsys, "import", folder, "--out", tmp_path / "folder")[0] == 0
    rc, out, err = _run(capsys, "import", *(WL / n for n in names), "--out", tmp_path / "files")
    assert rc == 0, err
    assert (
        out.splitlines()[0]
        == f"imported {WL / names[0]}, {WL / names[1]}: 2 trial(s) of unknown muscle"
    )
    by_folder, by_files = (load_dataset(tmp_path / d) for d in ("folder", "files"))
    assert [t.id for t in by_files.trials] == ["twitch", "tetanus"]
    for a in by_folder.trials:
        b = next(t for t in by_files.trials if t.id == a.id)
        np.testing.assert_array_equal(a.force, b.force)
        np.testing.assert_array_equal(a.protocol.l_m, b.protocol.l_m)
        np.testing.assert_array_equal(a.protocol.stimulation, b.protocol.stimulation)
        assert a.info == b.info


def test_ddf_and_csv_files_in_one_import_exit_2(capsys, tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text("Time (s),Length (mm),Force (N)\n0,1,1\n0.001,1,1\n")
    rc, _, err = _run(capsys, "import", WL / "twitch.ddf", csv, "--out", tmp_path / "d")
    _one_line_error(rc, err, "PATH: .ddf recordings and CSV files in one import")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("header", "options", "offset"),
    [
        ("Reference Length: 12.5 mm", [], 12.5),
        ("Reference Length: 1.25 cm", [], 12.5),
        ("Reference Length: NaN mm", ["--muscle", "rat gm"], 45.0),
        ("Reference Length: 12.5 mm", ["--length-offset", "30"], 30.0),
    ],
)
def test_length_offset_from_option_header_or_muscle(capsys, tmp_path, header, options, offset):
    lines = (WL / "twitch.ddf").read_text().split("\n")
    assert lines[4].startswith("Reference Length:")
    path = tmp_path / "twitch.ddf"
    path.write_text("\n".join([*lines[:4], header, *lines[5:]]))
    rc, _, err = _run(capsys, "import", path, "--out", tmp_path / "d", *options)
    assert rc == 0, err
    (trial,) = load_dataset(tmp_path / "d").trials
    np.testing.assert_allclose(trial.protocol.l_m, offset + read_ddf(path).length_mm, rtol=1e-9)


# ---- refusals ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BAD)
def test_malformed_file_exit_2_one_line_nothing_written(capsys, tmp_path, name):
    before = set(tmp_path.iterdir())
    rc, out, err = _run(capsys, "import", WL / "bad" / name, "--out", tmp_path / "d")
    _one_line_error(rc, err, str(WL / "bad" / name))
    assert out == "" and set(tmp_path.iterdir()) == before


def test_folder_holding_a_malformed_file_exit_2_nothing_written(capsys, tmp_path):
    folder = _links(tmp_path / "ddf", ["twitch.ddf", "bad/non-numeric.ddf"])
    rc, _, err = _run(capsys, "import", folder, "--out", tmp_path / "d")
    _one_line_error(rc, err, str(folder / "non-numeric.ddf"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ddf"]


def test_implausible_recording_names_the_file(capsys, tmp_path):
    """workloop.ddf for a cat soleus (F_o 22 N) with its position read as the MTC length at
    0.5 mm: refused naming the file and the channel."""
    rc, _, err = _run(
        capsys,
        "import",
        WL / "workloop.ddf",
        "--muscle",
        "cat soleus",
        "--length-offset",
        "0.5",
        "--out",
        tmp_path / "d",
    )
    _one_line_error(rc, err, f"{WL / 'workloop.ddf'}: channel AI0 (length)")
    assert not (tmp_path / "d").exists()


def test_cycles_out_of_range_exit_2_one_line(capsys, workloop_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = _run(capsys, "analyze", workloop_dataset, "--cycles", "4-9")
    _one_line_error(rc, err, "cycles [7, 8, 9] are out of range")
    assert str(workloop_dataset) in err and "trial 'workloop'" in err
    rc, _, err = _run(capsys, "analyze", workloop_dataset, "--cycles", "four")
    _one_line_error(rc, err, "--cycles 'four'")
    assert out == "" and list(tmp_path.iterdir()) == []


def test_rerun_into_existing_out_needs_force(capsys, workloop_dataset, tmp_path, monkeypatch):
    out = tmp_path / "a"
    assert _run(capsys, "analyze", workloop_dataset, "--out", out)[0] == 0
    stamp = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    rc, _, err = _run(capsys, "analyze", workloop_dataset, "--out", out, "--cycles", "2")
    _one_line_error(rc, err, "already holds analysis.csv")
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == stamp
    assert _run(capsys, "analyze", workloop_dataset, "--out", out, "--force")[0] == 0
    monkeypatch.chdir(tmp_path)
    for _ in range(2):  # the default folder takes a second run
        assert _run(capsys, "analyze", workloop_dataset)[0] == 0
    assert (tmp_path / "out" / "analyze-wl" / "analysis.json").is_file()


def test_import_into_existing_out_needs_force(capsys, tmp_path):
    out = tmp_path / "d"
    assert _run(capsys, "import", WL / "twitch.ddf", "--out", out)[0] == 0
    rc, _, err = _run(capsys, "import", WL / "tetanus.ddf", "--out", out)
    _one_line_error(rc, err, f"--out {out}: exists and is not empty")
    assert [t.id for t in load_dataset(out).trials] == ["twitch"]


# ---- properties --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def workloop_recording():
    return read_ddf(WL / "workloop.ddf", gear_ratio=2)


@settings(
    max_examples=6,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(offset=st.floats(min_value=3.0, max_value=2000.0))
def test_work_and_power_do_not_depend_on_the_length_offset(tmp_path, workloop_recording, offset):
    """Work sums F dL and cycles are found on the length relative to its first sample, so the
    MTC length's offset changes no number beyond the CSV's 10 significant digits."""
    folder = Path(tempfile.mkdtemp(dir=tmp_path)) / "d"
    write_dataset(ddf_dataset([WL / "workloop.ddf"], gear_ratio=2, length_offset_mm=offset), folder)
    (trial,) = load_dataset(folder).trials
    loop = analyze_trial(trial, convention="workloopr").workloop
    assert loop.boundaries.tolist() == [b - 1 for b in WORKLOOP_R["lo"]["boundary_rows"]]
    assert [c.work_J for c in loop.cycles] == pytest.approx(WORKLOOP_R["lo"]["work_J"], rel=1e-6)
    assert [c.net_power_W for c in loop.cycles] == pytest.approx(
        WORKLOOP_R["lo"]["net_power_W"], rel=1e-6
    )


_GOOD = (WL / "twitch.ddf").read_bytes() if WL.is_dir() else b""


@st.composite
def _mutated(draw) -> bytes:
    """``twitch.ddf`` cut after a random line, with a random line dropped or a random cell of
    the first 40 lines replaced by text, NaN or nothing."""
    lines = _GOOD.split(b"\n")[: draw(st.integers(1, 60))]
    kind = draw(st.sampled_from(["cut", "drop", "cell"]))
    i = draw(st.integers(0, len(lines) - 1))
    if kind == "drop":
        lines = lines[:i] + lines[i + 1 :]
    elif kind == "cell":
        cells = lines[i].split(b"\t")
        j = draw(st.integers(0, len(cells) - 1))
        cells[j] = draw(st.sampled_from([b"x", b"nan", b"", b"1e999", b"-5"]))
        lines[i] = b"\t".join(cells)
    return b"\n".join(lines)


@settings(
    max_examples=25,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=_mutated())
def test_mutated_file_imports_or_exits_2_in_one_line(tmp_path, capsys, data):
    """A fuzzed variant of a good file either imports (exit 0, a dataset that loads) or exits 2
    with one line naming the file, writing nothing."""
    case = Path(tempfile.mkdtemp(dir=tmp_path))
    path = case / "fuzzed.ddf"
    path.write_bytes(data)
    rc, _, err = _run(capsys, "import", path, "--out", case / "d")
    if rc == 0:
        assert len(load_dataset(case / "d").trials) == 1
    else:
        _one_line_error(rc, err, str(path))
        assert sorted(p.name for p in case.iterdir()) == ["fuzzed.ddf"]
