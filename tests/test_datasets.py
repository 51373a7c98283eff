"""Dataset folders: write and load round trip, units, subjects, selection, and every error."""

import json
import os

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.datasets import MAX_CSV_BYTES

GOOD_CSV = "time_s,l_m_mm,stimulation,force_N\n0,46.5,0,0.2\n0.001,46.5,1,0.4\n0.002,46.4,1,0.9\n"


def _manifest(**changes):
    """A valid manifest with one subject and one trial ``t1`` in ``t1.csv``; ``changes`` replace
    top-level keys (``None`` removes one)."""
    doc = {
        "format": "muscle-jax-dataset/1",
        "muscle": "rat medial gastrocnemius",
        "temperature_C": 30.0,
        "provenance": "test",
        "synthetic": True,
        "subjects": {"m1": {"F_o": 12.0, "l_oce": 14.5}},
        "trials": [
            {
                "id": "t1",
                "file": "t1.csv",
                "subject": "m1",
                "protocol": {"kind": "isometric", "l_m_mm": 46.5},
                "role": "isometric",
            }
        ],
    }
    for key, value in changes.items():
        if value is None:
            del doc[key]
        else:
            doc[key] = value
    return doc


def _folder(tmp_path, csv_text=GOOD_CSV, manifest=None):
    """A dataset folder holding ``manifest`` (default :func:`_manifest`) and ``t1.csv``."""
    root = tmp_path / "ds"
    root.mkdir()
    doc = _manifest() if manifest is None else manifest
    (root / "manifest.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
    if csv_text is not None:
        (root / "t1.csv").write_text(csv_text)
    return root


def _fails(root, *parts):
    """Loading ``root`` raises DatasetError whose message contains every one of ``parts``."""
    with pytest.raises(mj.DatasetError) as info:
        mj.load_dataset(root)
    message = str(info.value)
    for part in parts:
        assert part in message, message
    return message


def _trial(tid, n, *, subject=None, role=None, seed=0, kind="isokinetic"):
    rng = np.random.default_rng(seed)
    t = 0.2 + np.arange(n) * 1e-3
    l_m = 45.0 + rng.uniform(-2, 2, n)
    stim = rng.uniform(0, 1, n)
    protocol = mj.make_protocol(t, l_m, stim)
    info = {"kind": kind, "velocity_mm_s": -27.0}
    if role is not None:
        info["role"] = role
    return mj.Trial(tid, subject, protocol, rng.normal(5.0, 3.0, n), info)


@pytest.fixture
def dataset():
    return mj.Dataset(
        muscle="rat medial gastrocnemius",
        temperature_C=30.0,
        provenance="unit test",
        synthetic=True,
        subjects={"m1": {"F_o": 12.25, "pee_p": 1.7e-11}, "m2": {"l_oce": 13.5}},
        trials=(
            _trial("m1_a", 50, subject="m1", role="isokinetic", seed=1),
            _trial("m2_b", 40, subject="m2", role="fig4", seed=2),
            _trial("free", 30, seed=3, kind="isometric"),
        ),
        generator={"seed": 7, "model": "mh"},
    )


# --- round trip --------------------------------------------------------------------------------


def test_round_trip(tmp_path, dataset):
    root = mj.write_dataset(dataset, tmp_path / "out")
    loaded = mj.load_dataset(root)
    assert loaded.root == root
    assert (loaded.muscle, loaded.temperature_C, loaded.provenance, loaded.synthetic) == (
        "rat medial gastrocnemius",
        30.0,
        "unit test",
        True,
    )
    assert loaded.subjects == dataset.subjects
    assert loaded.generator == {"seed": 7, "model": "mh"}
    assert [t.id for t in loaded.trials] == ["m1_a", "m2_b", "free"]
    assert [t.subject for t in loaded.trials] == ["m1", "m2", None]
    for got, want in zip(loaded.trials, dataset.trials, strict=True):
        assert got.info == want.info
        np.testing.assert_allclose(got.protocol.time, want.protocol.time, rtol=1e-9, atol=0)
        np.testing.assert_allclose(got.protocol.l_m, want.protocol.l_m, rtol=1e-9, atol=0)
        np.testing.assert_allclose(got.protocol.stimulation, want.protocol.stimulation, atol=5e-7)
        np.testing.assert_allclose(got.force, want.force, rtol=0, atol=5e-7)
        assert got.protocol.sample_dt == pytest.approx(1e-3, rel=1e-9)
    assert sorted(p.name for p in root.iterdir()) == [
        "free.csv",
        "m1_a.csv",
        "m2_b.csv",
        "manifest.json",
    ]
    first = (root / "m1_a.csv").read_text().splitlines()
    assert first[0] == "time_s,l_m_mm,stimulation,force_N"
    assert len(first) == 51
    want = dataset.trials[0]
    t, l_m, stim = want.protocol.time[0], want.protocol.l_m[0], want.protocol.stimulation[0]
    force = want.force[0]
    assert first[1] == f"{t:.10g},{l_m:.10g},{stim:.6f},{force:.6f}"
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["trials"][0] == {
        "id": "m1_a",
        "file": "m1_a.csv",
        "subject": "m1",
        "protocol": {"kind": "isokinetic", "velocity_mm_s": -27.0},
        "role": "isokinetic",
    }


def test_write_is_deterministic(tmp_path, dataset):
    a = mj.write_dataset(dataset, tmp_path / "a")
    b = mj.write_dataset(mj.load_dataset(a), tmp_path / "b")
    for name in ("manifest.json", "m1_a.csv", "m2_b.csv", "free.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert (a / "manifest.json").read_text().endswith("}\n")


def test_write_refuses_non_empty_folder_and_overwrites(tmp_path, dataset):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("keep me")
    with pytest.raises(mj.DatasetError, match="not empty"):
        mj.write_dataset(dataset, target)
    assert (target / "old.txt").read_text() == "keep me"
    mj.write_dataset(dataset, target, overwrite=True)
    assert not (target / "old.txt").exists()
    assert len(mj.load_dataset(target).trials) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_write_into_empty_folder(tmp_path, dataset):
    (tmp_path / "out").mkdir()
    mj.write_dataset(dataset, tmp_path / "out")
    assert len(mj.load_dataset(tmp_path / "out").trials) == 3


def test_failed_write_leaves_nothing_behind(tmp_path, dataset):
    bad = _trial("bad", 10)
    bad = mj.Trial("bad", None, bad.protocol, np.full(10, np.nan), bad.info)
    broken = mj.Dataset(**{**dataset.__dict__, "trials": (*dataset.trials, bad)})
    with pytest.raises(mj.DatasetError, match="would not load back"):
        mj.write_dataset(broken, tmp_path / "new")
    assert list(tmp_path.iterdir()) == []
    old = mj.write_dataset(dataset, tmp_path / "old")
    before = {p.name: p.read_bytes() for p in old.iterdir()}
    with pytest.raises(mj.DatasetError, match=r"bad\.csv"):
        mj.write_dataset(broken, old, overwrite=True)
    assert {p.name: p.read_bytes() for p in old.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]


def test_write_refuses_unusable_trial_ids(tmp_path, dataset):
    trial = dataset.trials[0]
    for tid in ("../x", "a/b", ".hidden"):
        bad = mj.Dataset(
            **{
                **dataset.__dict__,
                "trials": (mj.Trial(tid, None, trial.protocol, trial.force, {"kind": "x"}),),
            }
        )
        with pytest.raises(mj.DatasetError, match="cannot be a file name"):
            mj.write_dataset(bad, tmp_path / "out")
    twins = (trial, mj.Trial("M1_A", None, trial.protocol, trial.force, {"kind": "x"}))
    with pytest.raises(mj.DatasetError, match="letter case"):
        mj.write_dataset(mj.Dataset(**{**dataset.__dict__, "trials": twins}), tmp_path / "out")


# --- units, subjects, selection ----------------------------------------------------------------


def test_units_are_converted(tmp_path):
    text = (
        "time_ms,note,l_m_m,stimulation,force_mN\n"
        "0,a,0.0465,0,200\n"
        "1,b,0.0466,1,450.5\n"
        "2,c,0.0467,0.5,-12\n"
    )
    trial = mj.load_dataset(_folder(tmp_path, text)).trials[0]
    np.testing.assert_allclose(trial.protocol.time, [0.0, 0.001, 0.002], rtol=1e-15)
    np.testing.assert_allclose(trial.protocol.l_m, [46.5, 46.6, 46.7], rtol=1e-15)
    np.testing.assert_array_equal(trial.protocol.stimulation, [0.0, 1.0, 0.5])
    np.testing.assert_allclose(trial.force, [0.2, 0.4505, -0.012], rtol=1e-15)
    assert trial.protocol.sample_dt == pytest.approx(1e-3, rel=1e-12)
    assert trial.info == {"kind": "isometric", "l_m_mm": 46.5, "role": "isometric"}


def test_blank_lines_are_skipped_but_counted(tmp_path):
    root = _folder(tmp_path, GOOD_CSV.replace("\n0.002", "\n\n0.002") + "\n\n")
    assert len(mj.load_dataset(root).trials[0].force) == 3
    text = "time_s,l_m_mm,stimulation,force_N\n0,46.5,0,0.2\n\n0.001,46.5,x,0.4\n"
    (root / "t1.csv").write_text(text)
    _fails(root, "t1.csv", "row 4", "'stimulation'")


def test_subject_overrides(tmp_path):
    base = mj.load_params("rat_gm", model="h").muscle
    ds = mj.load_dataset(_folder(tmp_path))
    muscle = mj.subject_muscle(ds, ds.trials[0], base)
    assert (muscle.F_o, muscle.l_oce) == (12.0, 14.5)
    assert muscle._replace(F_o=base.F_o, l_oce=base.l_oce) == base
    free = mj.Trial("free", None, ds.trials[0].protocol, ds.trials[0].force, {"kind": "x"})
    assert mj.subject_muscle(ds, free, base) is base
    stray = mj.Trial("stray", "m9", ds.trials[0].protocol, ds.trials[0].force, {"kind": "x"})
    with pytest.raises(mj.DatasetError, match="unknown subject 'm9'"):
        mj.subject_muscle(ds, stray, base)


def test_select_trials(dataset):
    assert [t.id for t in mj.select_trials(dataset, ["fig4"]).trials] == ["m2_b"]
    assert [t.id for t in mj.select_trials(dataset, ["free", "isokinetic"]).trials] == [
        "m1_a",
        "free",
    ]
    assert [t.id for t in mj.select_trials(dataset, "m2_b").trials] == ["m2_b"]
    chosen = mj.select_trials(dataset, ("m1_a",))
    assert chosen.subjects == dataset.subjects
    assert chosen.muscle == dataset.muscle
    with pytest.raises(mj.DatasetError, match=r"\['nope'\]"):
        mj.select_trials(dataset, ["m1_a", "nope"])
    with pytest.raises(mj.DatasetError, match="no trial ids or roles given"):
        mj.select_trials(dataset, [])


# --- manifest errors ---------------------------------------------------------------------------


def test_missing_folder(tmp_path):
    _fails(tmp_path / "nowhere", "nowhere", "no such folder")
    _fails(_folder(tmp_path) / "manifest.json", "manifest.json: a file, not a dataset folder")


def test_missing_manifest(tmp_path):
    (tmp_path / "ds").mkdir()
    _fails(tmp_path / "ds", "manifest.json", "missing")


def test_manifest_not_json(tmp_path):
    _fails(_folder(tmp_path, manifest='{"format": '), "manifest.json", "not valid JSON", "line 1")


def test_manifest_binary_garbage(tmp_path):
    root = _folder(tmp_path)
    (root / "manifest.json").write_bytes(bytes(range(128, 256)) * 4)
    _fails(root, "manifest.json", "not a text file")


def test_manifest_not_an_object(tmp_path):
    _fails(_folder(tmp_path, manifest="[1, 2]"), "manifest.json", "must be a JSON object")


@pytest.mark.parametrize(
    ("fmt", "got"), [("muscle-jax-dataset/2", "'muscle-jax-dataset/2'"), (None, "nothing")]
)
def test_manifest_format(tmp_path, fmt, got):
    root = _folder(tmp_path, manifest=_manifest(format=fmt))
    _fails(root, "manifest.json", "'format' must be 'muscle-jax-dataset/1'", f"got {got}")


@pytest.mark.parametrize("key", ["muscle", "provenance", "synthetic", "subjects", "trials"])
def test_manifest_missing_key(tmp_path, key):
    _fails(_folder(tmp_path, manifest=_manifest(**{key: None})), "manifest.json", f"['{key}']")


def test_manifest_unknown_key(tmp_path):
    root = _folder(tmp_path, manifest=_manifest(temperature_c=30.0))
    _fails(root, "manifest.json", "unknown key(s) ['temperature_c']")


def test_manifest_bad_values(tmp_path):
    root = _folder(tmp_path, manifest=_manifest(synthetic="yes"))
    _fails(root, "manifest.json", "'synthetic' must be true or false")
    (root / "manifest.json").write_text(json.dumps(_manifest(temperature_C="warm")))
    _fails(root, "manifest.json", "'temperature_C'")
    (root / "manifest.json").write_text(json.dumps(_manifest(trials=[])))
    _fails(root, "manifest.json", "'trials' must be a non-empty list")


def test_temperature_is_optional(tmp_path):
    assert (
        mj.load_dataset(_folder(tmp_path, manifest=_manifest(temperature_C=None))).temperature_C
        is None
    )


def test_subject_with_unknown_constant(tmp_path):
    root = _folder(tmp_path, manifest=_manifest(subjects={"m1": {"F_max": 12.0}}))
    _fails(root, "manifest.json", "subject 'm1'", "unknown element constant(s) ['F_max']")


@pytest.mark.parametrize("value", [float("nan"), "12", True])
def test_subject_with_bad_value(tmp_path, value):
    root = _folder(tmp_path, manifest=_manifest(subjects={"m1": {"F_o": value}}))
    _fails(root, "manifest.json", "subject 'm1'", "'F_o' must be a finite number")


def test_unknown_subject(tmp_path):
    doc = _manifest()
    doc["trials"][0]["subject"] = "m7"
    _fails(
        _folder(tmp_path, manifest=doc), "manifest.json", "trial 1 ('t1')", "unknown subject 'm7'"
    )


def test_duplicate_trial_id(tmp_path):
    doc = _manifest()
    doc["trials"].append(dict(doc["trials"][0]))
    _fails(_folder(tmp_path, manifest=doc), "manifest.json", "trial 2 ('t1')", "duplicate trial id")


def test_trial_missing_key(tmp_path):
    doc = _manifest()
    del doc["trials"][0]["protocol"]
    _fails(_folder(tmp_path, manifest=doc), "manifest.json", "trial 1 ('t1')", "['protocol']")


def test_trial_protocol_needs_kind(tmp_path):
    doc = _manifest()
    doc["trials"][0]["protocol"] = {"velocity_mm_s": -27.0}
    _fails(_folder(tmp_path, manifest=doc), "manifest.json", "string 'kind'")


def test_manifest_points_at_missing_file(tmp_path):
    doc = _manifest()
    doc["trials"][0]["file"] = "gone.csv"
    _fails(_folder(tmp_path, manifest=doc), "manifest.json", "'gone.csv' not found")


@pytest.mark.parametrize("file", ["../t1.csv", "/etc/passwd", "sub/../../t1.csv"])
def test_trial_file_outside_folder(tmp_path, file):
    doc = _manifest()
    doc["trials"][0]["file"] = file
    _fails(_folder(tmp_path, manifest=doc), "manifest.json", f"file {file!r}", "relative path")


def test_trial_file_in_subfolder(tmp_path):
    doc = _manifest()
    doc["trials"][0]["file"] = "traces/t1.csv"
    root = _folder(tmp_path, manifest=doc, csv_text=None)
    (root / "traces").mkdir()
    (root / "traces" / "t1.csv").write_text(GOOD_CSV)
    assert len(mj.load_dataset(root).trials[0].force) == 3


# --- CSV errors --------------------------------------------------------------------------------


def test_empty_csv(tmp_path):
    _fails(_folder(tmp_path, ""), "t1.csv", "empty file")


def test_header_only(tmp_path):
    _fails(_folder(tmp_path, "time_s,l_m_mm,stimulation,force_N\n"), "t1.csv", "header only")


def test_missing_columns(tmp_path):
    root = _folder(tmp_path, "time_s,stimulation\n0,0\n0.001,1\n")
    _fails(
        root, "t1.csv", "missing column(s)", "l_m (l_m_mm or l_m_m)", "force (force_N or force_mN)"
    )


@pytest.mark.parametrize(
    ("column", "unit"), [("time_us", "us"), ("l_m_cm", "cm"), ("force_kN", "kN")]
)
def test_unknown_unit(tmp_path, column, unit):
    header = {"time": "time_s", "l_m_": "l_m_mm", "force": "force_N"}
    names = [column if column.startswith(k) else v for k, v in header.items()] + ["stimulation"]
    root = _folder(tmp_path, ",".join(names) + "\n0,46,0,0\n1,46,0,0\n")
    _fails(root, "t1.csv", "row 1", f"{column!r}", f"unknown unit {unit!r}")


def test_two_columns_for_one_quantity(tmp_path):
    root = _folder(tmp_path, "time_s,time_ms,l_m_mm,stimulation,force_N\n0,0,46,0,0\n")
    _fails(root, "t1.csv", "'time_s' and 'time_ms' both give time")


def test_non_numeric_cell(tmp_path):
    text = GOOD_CSV.replace("0.001,46.5,1,0.4", "0.001,46.5,1,heavy")
    _fails(
        _folder(tmp_path, text), "t1.csv", "row 3, column 4 'force_N'", "'heavy' is not a number"
    )


@pytest.mark.parametrize("cell", ["nan", "inf", "-Infinity"])
def test_non_finite_cell(tmp_path, cell):
    text = GOOD_CSV.replace("0.002,46.4,1,0.9", f"0.002,{cell},1,0.9")
    _fails(_folder(tmp_path, text), "t1.csv", "row 4, column 2 'l_m_mm'", "not finite")


def test_short_row(tmp_path):
    text = GOOD_CSV.replace("0.001,46.5,1,0.4", "0.001,46.5")
    _fails(_folder(tmp_path, text), "t1.csv", "row 3", "2 cells, but the header has 4 (short row)")


def test_long_row(tmp_path):
    text = GOOD_CSV.replace("0.001,46.5,1,0.4", "0.001,46.5,1,0.4,7")
    _fails(_folder(tmp_path, text), "t1.csv", "row 3", "5 cells, but the header has 4")


def test_time_not_increasing(tmp_path):
    text = GOOD_CSV.replace("0.002,46.4", "0.001,46.4")
    _fails(_folder(tmp_path, text), "t1.csv", "row 4, column 1 'time_s'", "is not after")


def test_time_not_uniform(tmp_path):
    rows = "".join(f"{t},46.5,1,1\n" for t in (0, 0.001, 0.002, 0.0035, 0.0045))
    root = _folder(tmp_path, "time_s,l_m_mm,stimulation,force_N\n" + rows)
    _fails(root, "t1.csv", "row 5, column 1 'time_s'", "not uniformly sampled")


def test_stimulation_outside_range(tmp_path):
    text = GOOD_CSV.replace("0.001,46.5,1,0.4", "0.001,46.5,1.5,0.4")
    _fails(_folder(tmp_path, text), "t1.csv", "row 3, column 3 'stimulation'", "outside [0, 1]")


def test_non_positive_length(tmp_path):
    text = GOOD_CSV.replace("0.002,46.4", "0.002,0")
    _fails(_folder(tmp_path, text), "t1.csv", "row 4, column 2 'l_m_mm'", "not positive")


def test_single_row_is_refused_by_make_protocol(tmp_path):
    root = _folder(tmp_path, "time_s,l_m_mm,stimulation,force_N\n0,46,0,0\n")
    _fails(root, "t1.csv", "at least two samples")


def test_binary_csv(tmp_path):
    root = _folder(tmp_path)
    (root / "t1.csv").write_bytes(b"time_s,l_m_mm\n\xff\xfe\x00\x81garbage\n")
    _fails(root, "t1.csv", "not a text file")


def test_header_not_in_row_1(tmp_path):
    _fails(_folder(tmp_path, "\n" + GOOD_CSV), "t1.csv", "the header must be row 1")


def test_csv_too_large(tmp_path):
    root = _folder(tmp_path)
    with open(root / "t1.csv", "r+b") as fh:
        fh.truncate(MAX_CSV_BYTES + 1)
    assert os.path.getsize(root / "t1.csv") == MAX_CSV_BYTES + 1
    _fails(root, "t1.csv", "larger than the 200 MB")
