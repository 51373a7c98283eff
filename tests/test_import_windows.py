"""Per-trial stimulation windows in the mapping, and ``"off_s": "end"`` (stimulated to the end of
the recording), for wide exports and long-format files alike.

Each trial's stimulation is checked sample by sample against the window written out here with a
Python loop (an independent statement of ``on_s <= t < off_s``), and the manifest's ``stim_off_s``
for ``"end"`` against the recording's last sample plus one interval.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from muscle_jax.datasets import write_dataset
from muscle_jax.errors import DataImportError
from muscle_jax.importers.long_csv import import_long
from muscle_jax.importers.mapping import parse_mapping, trial_option
from muscle_jax.importers.wide import import_wide

DT = 0.01
N = 200
BASE = {
    "format": "muscle-jax-import/1",
    "muscle": "rat medial gastrocnemius",
    "provenance": "synthetic test traces",
    "length_offset_mm": 40.0,
}


def _loop_gate(time, on, off) -> np.ndarray:
    return np.array([1.0 if on <= t and (off == "end" or t < off) else 0.0 for t in time])


def _wide(path: Path) -> Path:
    t = DT * np.arange(N)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Time (s)", "F1 (N)", "L1 (mm)", "F2 (N)", "L2 (mm)"])
        for k in range(N):
            w.writerow([f"{t[k]:.2f}", f"{1 + (t[k] > 0.5):.3f}", "0", f"{1 + 0.01 * k:.3f}", "0"])
    return path


def _long(path: Path, stim: bool = False) -> Path:
    t = DT * np.arange(N)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Time (s)", "Length (mm)", "Force (N)"] + (["Stimulation"] if stim else []))
        for k in range(N):
            w.writerow([f"{t[k]:.2f}", "0", f"{1 + (t[k] > 0.5):.3f}"] + (["1"] if stim else []))
    return path


def test_wide_trials_take_their_own_window_and_end(tmp_path):
    mapping = parse_mapping(
        {
            **BASE,
            "trials": [
                {"trial": "1", "id": "a", "stimulation": {"on_s": 0.5, "off_s": 1.2}},
                {"trial": "2", "id": "b", "stimulation": {"on_s": 0.3, "off_s": "end"}},
            ],
        },
        "m.json",
    )
    dataset, report = import_wide(_wide(tmp_path / "w.csv"), mapping)
    a, b = dataset.trials
    t = np.asarray(a.protocol.time)
    np.testing.assert_array_equal(np.asarray(a.protocol.stimulation), _loop_gate(t, 0.5, 1.2))
    np.testing.assert_array_equal(np.asarray(b.protocol.stimulation), _loop_gate(t, 0.3, "end"))
    assert b.info["stim_off_s"] == pytest.approx(t[-1] + DT, abs=1e-12)
    assert (
        b.info["stimulation_source"]
        == "given for the trial in m.json (to the end of the recording)"
    )
    assert report.stimulation_source == "given per trial in m.json"
    manifest = json.loads((write_dataset(dataset, tmp_path / "out") / "manifest.json").read_text())
    assert manifest["trials"][1]["protocol"]["stim_off_s"] == pytest.approx(2.0, abs=1e-12)


def test_the_file_window_to_the_end_and_a_trial_window_beside_it(tmp_path):
    mapping = parse_mapping(
        {
            **BASE,
            "stimulation": {"on_s": 0.25, "off_s": "end"},
            "trials": [
                {"trial": "1", "id": "a"},
                {"trial": "2", "id": "b", "stimulation": {"on_s": 0.1, "off_s": 0.2}},
            ],
        },
        "m.json",
    )
    dataset, _ = import_wide(_wide(tmp_path / "w.csv"), mapping)
    a, b = dataset.trials
    t = np.asarray(a.protocol.time)
    np.testing.assert_array_equal(np.asarray(a.protocol.stimulation), _loop_gate(t, 0.25, "end"))
    np.testing.assert_array_equal(np.asarray(b.protocol.stimulation), _loop_gate(t, 0.1, 0.2))


def test_a_long_trials_window_replaces_its_stimulation_column(tmp_path):
    _long(tmp_path / "s.csv", stim=True)
    mapping = parse_mapping(
        {**BASE, "trials": [{"trial": "s", "stimulation": {"on_s": 1.0, "off_s": "end"}}]},
        "m.json",
        require_trials=False,
    )
    dataset, report = import_long([tmp_path], mapping)
    (trial,) = dataset.trials
    t = np.asarray(trial.protocol.time)
    np.testing.assert_array_equal(np.asarray(trial.protocol.stimulation), _loop_gate(t, 1.0, "end"))
    assert "replaced by the window m.json gives the trial" in report.lines()[0]


def test_trial_option_gives_the_window():
    assert trial_option("51:hl51:isometric:on_s=0.5,off_s=end") == {
        "trial": "51",
        "id": "hl51",
        "role": "isometric",
        "stimulation": {"on_s": 0.5, "off_s": "end"},
    }


@pytest.mark.parametrize(
    ("trial", "message"),
    [
        (
            {"trial": "1", "id": "a", "role": "passive", "stimulation": {"on_s": 0, "off_s": 1}},
            "m.json: trial 1 (1): 'stimulation' given for an unstimulated trial (role 'passive', "
            "'stimulated' None)",
        ),
        (
            {"trial": "1", "id": "a", "stimulation": {"infer_from": ["a"]}},
            'm.json: trial 1 (1): \'stimulation\': a trial\'s own window is {"on_s": S, "off_s": '
            "S or 'end'}; 'infer_from' belongs to the mapping's 'stimulation'",
        ),
        (
            {"trial": "1", "id": "a", "stimulation": {"on_s": 0, "off_s": "later"}},
            "m.json: trial 1 (1): 'stimulation': 'off_s' must be a finite number (s, or 'end'), "
            "got 'later'",
        ),
    ],
)
def test_bad_trial_windows_are_refused(trial, message):
    with pytest.raises(DataImportError) as info:
        parse_mapping({**BASE, "trials": [trial]}, "m.json")
    assert str(info.value) == message


def test_a_trial_window_outside_the_recording_is_refused(tmp_path):
    mapping = parse_mapping(
        {
            **BASE,
            "trials": [
                {"trial": "1", "id": "a", "stimulation": {"on_s": 5, "off_s": 6}},
                {"trial": "2", "id": "b", "role": "passive"},
            ],
        },
        "m.json",
    )
    with pytest.raises(DataImportError) as info:
        import_wide(_wide(tmp_path / "w.csv"), mapping)
    assert str(info.value) == (
        "m.json: trial 1: 'stimulation' on at 5 s, off at 6 s: no sample of the trial (0 to 1.99 "
        "s) lies between them"
    )


@settings(max_examples=30, derandomize=True, deadline=None)
@given(on=st.integers(0, N - 1), length=st.one_of(st.just("end"), st.integers(1, N)))
def test_any_window_gates_exactly_its_samples(on, length):
    import tempfile

    on_s = round(on * DT, 10)
    off_s = "end" if length == "end" else round((on + length) * DT, 10)
    with tempfile.TemporaryDirectory() as tmp:
        _long(Path(tmp) / "s.csv")
        mapping = parse_mapping(
            {**BASE, "stimulation": {"on_s": on_s, "off_s": off_s}}, "m.json", require_trials=False
        )
        dataset, _ = import_long([tmp], mapping)
    (trial,) = dataset.trials
    expected = np.zeros(N)
    expected[on : N if length == "end" else on + length] = 1.0
    np.testing.assert_array_equal(np.asarray(trial.protocol.stimulation), expected)
