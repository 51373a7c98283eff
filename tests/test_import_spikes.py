"""Single-sample force spikes (``muscle_jax.importers.spikes``): found, reported, removed only
when asked.

Property tests: spikes injected at known samples of a smooth noisy trace are all found, and only
they; a clean noisy ramp has none. A step of force at a ramp corner is not a spike: the synthetic
reference trace ``data/rat_gm`` m1_ramp_-60 has a corner sample that departs from its
neighbours' mean by more than the threshold (checked here, so that the test can fail), and is
not taken for a spike because its neighbours disagree.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from muscle_jax.datasets import write_dataset
from muscle_jax.importers.long_csv import import_long
from muscle_jax.importers.mapping import parse_mapping
from muscle_jax.importers.spikes import SPIKE_K, find_spikes, remove_spikes

ROOT = Path(__file__).resolve().parents[1]
DT = 0.001
N = 600
T = DT * np.arange(N)


def _smooth(amplitude: float, slope: float) -> np.ndarray:
    """A force rising smoothly (a logistic of 20 ms) from 1 N by ``amplitude`` N at 0.2 s, then a
    ramp of ``slope`` N/s from 0.4 s."""
    return 1.0 + amplitude / (1.0 + np.exp(-(T - 0.2) / 0.02)) + slope * np.clip(T - 0.4, 0, None)


@settings(max_examples=40, derandomize=True, deadline=None)
@given(
    sigma=st.floats(0.001, 0.05),
    seed=st.integers(0, 2**16),
    where=st.lists(st.integers(2, N // 4 - 2), min_size=1, max_size=6, unique=True),
    sizes=st.lists(st.floats(30.0, 200.0), min_size=6, max_size=6),
    signs=st.lists(st.sampled_from([-1.0, 1.0]), min_size=6, max_size=6),
)
def test_injected_spikes_are_all_found_and_only_they(sigma, seed, where, sizes, signs):
    smooth = _smooth(5.0, 2.0)
    force = smooth + sigma * np.random.default_rng(seed).normal(size=N)
    injected = sorted(4 * w for w in where)  # at least 8 samples apart
    # A spike is told from the trace where it stands out of the noise and of the trace's own
    # change over two samples (its neighbours must agree): sizes of 30 to 200 noise SDs on top
    # of twice the steepest change of the trace over two samples.
    floor = 2.0 * float(np.max(np.abs(smooth[2:] - smooth[:-2])))
    spiked = force.copy()
    for i, k in enumerate(injected):
        spiked[k] += signs[i] * (sizes[i] * sigma + floor)
    found = find_spikes(T, spiked)
    assert [s.sample for s in found] == injected
    for s in found:
        expected = spiked[s.sample] - 0.5 * (spiked[s.sample - 1] + spiked[s.sample + 1])
        assert np.isclose(s.size_N, expected, rtol=1e-12, atol=0) and s.time_s == T[s.sample]
    cleaned = remove_spikes(spiked, found)
    for k in injected:
        assert cleaned[k] == 0.5 * (spiked[k - 1] + spiked[k + 1])
    keep = np.setdiff1d(np.arange(N), injected)
    np.testing.assert_array_equal(cleaned[keep], spiked[keep])


@settings(max_examples=40, derandomize=True, deadline=None)
@given(
    sigma=st.floats(0.0005, 0.1),
    slope=st.floats(-50.0, 50.0),
    seed=st.integers(0, 2**16),
)
def test_a_clean_noisy_ramp_has_no_spike(sigma, slope, seed):
    force = 5.0 + slope * T + sigma * np.random.default_rng(seed).normal(size=N)
    assert find_spikes(T, force) == []


def _departures(force: np.ndarray) -> np.ndarray:
    """Samples past the departure threshold alone, without the neighbours' agreement."""
    second = force[:-2] - 2 * force[1:-1] + force[2:]
    s = 1.4826 * np.median(np.abs(second - np.median(second)))
    return np.flatnonzero(np.abs(second / 2) > SPIKE_K * s) + 1


def test_a_step_of_force_at_a_ramp_corner_is_not_a_spike():
    dataset = mj.load_dataset(ROOT / "data" / "rat_gm")
    trial = next(t for t in dataset.trials if t.id == "m1_ramp_-60")
    t = np.asarray(trial.protocol.time)
    corner = _departures(np.asarray(trial.force))
    assert corner.size == 1
    velocity = np.gradient(np.asarray(trial.protocol.l_m), t)
    assert np.ptp(velocity[corner[0] - 3 : corner[0] + 4]) > 10.0  # at the ramp's corner
    assert find_spikes(t, trial.force) == []
    step = np.where(T < 0.3, 1.0, 9.0) + 0.01 * np.random.default_rng(0).normal(size=N)
    assert _departures(step).size >= 1 and find_spikes(T, step) == []


BASE = {
    "format": "muscle-jax-import/1",
    "muscle": "rat medial gastrocnemius",
    "provenance": "synthetic test traces",
    "length_offset_mm": 40.0,
    "stimulation": {"on_s": 0.1, "off_s": "end"},
}


def _long_with_a_spike(path: Path) -> tuple[Path, np.ndarray]:
    force = _smooth(5.0, 0.0) + 0.002 * np.random.default_rng(3).normal(size=N)
    force[300] += 0.5
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Time (s)", "Length (mm)", "Force (N)"])
        w.writerows([[f"{t:.3f}", "0", repr(float(f))] for t, f in zip(T, force, strict=True)])
    return path, force


def test_spikes_are_reported_and_removed_only_when_asked(tmp_path):
    path, force = _long_with_a_spike(tmp_path / "s.csv")
    mapping = parse_mapping(BASE, "m.json", require_trials=False)
    size = force[300] - 0.5 * (force[299] + force[301])
    kept, report = import_long([path], mapping)
    np.testing.assert_array_equal(kept.trials[0].force, force)
    assert report.lines() == [
        f"warning: trial s: single-sample force spike at 0.3 s, {size:+.3g} N off its neighbours' "
        f"mean (more than 5 robust SDs of the force's second difference; docs/importing.md); "
        "kept (--remove-spikes replaces it)"
    ]
    assert "spikes_removed" not in kept.trials[0].info
    removed, report = import_long([path], mapping, remove_spikes=True)
    expected = force.copy()
    expected[300] = 0.5 * (force[299] + force[301])
    np.testing.assert_array_equal(removed.trials[0].force, expected)
    assert report.messages[0].level == "note" and "replaced by that mean" in report.lines()[0]
    manifest = json.loads((write_dataset(removed, tmp_path / "out") / "manifest.json").read_text())
    protocol = manifest["trials"][0]["protocol"]
    assert protocol["spikes_removed"] == [{"time_s": 0.3, "size_N": size}]
    assert protocol["spike_threshold_sd"] == SPIKE_K
