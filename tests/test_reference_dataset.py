"""The built-in synthetic reference dataset ``data/rat_gm/``: contents, provenance, that the
stored force is the MH model plus the stated noise, and that the generator rebuilds it byte for
byte."""

import importlib.util
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.elements import Muscle, optimum_mtc_length

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "rat_gm"
SUBJECTS = ["m1", "m2", "m3", "m4", "m5"]
ROLES = {"isometric": 1, "isometric_long": 1, "isokinetic": 7, "fig4": 2, "fig5a": 1, "fig5b": 2}


def _generator():
    """``data/make_rat_gm.py`` as a module."""
    spec = importlib.util.spec_from_file_location("make_rat_gm", ROOT / "data" / "make_rat_gm.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up while being defined
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def dataset():
    return mj.load_dataset(DATA)


def _muscle(dataset, trial):
    """The element constants the trial was generated with, from the manifest alone."""
    return mj.subject_muscle(dataset, trial, Muscle(**dataset.generator["element_constants"]))


def test_says_it_is_synthetic(dataset):
    manifest = json.loads((DATA / "manifest.json").read_text())
    assert manifest["synthetic"] is True
    assert dataset.synthetic is True
    assert dataset.provenance.startswith("SYNTHETIC DATA, NOT MEASUREMENTS.")
    assert (dataset.muscle, dataset.temperature_C) == ("rat medial gastrocnemius", 30.0)
    assert "synthetic" in (ROOT / "data" / "README.md").read_text().lower()
    gen = dataset.generator
    assert (gen["model"], gen["parameter_set"], gen["script"]) == (
        "mh",
        "mh_table1",
        "data/make_rat_gm.py",
    )
    assert (gen["seed"], gen["noise_sd_N"], gen["dt_s"], gen["sample_rate_Hz"]) == (
        2000,
        0.02,
        mj.DEFAULT_DT,
        1000.0,
    )
    assert gen["history_constants"] == mj.load_params("mh_table1", model="mh").history._asdict()


def test_subjects_and_trials(dataset):
    assert sorted(dataset.subjects) == SUBJECTS
    assert len(dataset.trials) == 5 * 14
    for sid in SUBJECTS:
        trials = [t for t in dataset.trials if t.subject == sid]
        assert len(trials) == 14
        assert Counter(t.info["role"] for t in trials) == ROLES
        assert all(t.id.startswith(f"{sid}_") for t in trials)
    ids = {t.id for t in dataset.trials}
    assert {"m1_isometric", "m1_isometric_long", "m3_ramp_-27", "m5_ramp_8", "m2_fig4_fast"} <= ids
    durations = {t.id: float(t.protocol.time[-1]) for t in dataset.trials}
    assert durations["m1_isometric"] == pytest.approx(0.35)
    assert durations["m1_isometric_long"] == pytest.approx(1.25)
    assert durations["m1_fig4_slow"] == pytest.approx(0.45)
    assert durations["m1_fig5a_-35"] == pytest.approx(1.3)
    assert durations["m1_fig5b_8"] == pytest.approx(0.9)
    for trial in dataset.trials:
        assert trial.protocol.sample_dt == pytest.approx(1e-3, rel=1e-9)
        assert trial.protocol.time[0] == 0.0
        assert len(trial.force) == len(trial.protocol.time)


def test_subject_constants_follow_the_rules(dataset):
    means = {"F_o": (11.5, 0.7), "l_oce": (14.2, 1.1), "l_osee": (30.8, 0.7)}
    for sid, c in dataset.subjects.items():
        assert set(c) == {"F_o", "l_oce", "l_osee", "see_s", "pee_p"}
        for name, value in c.items():
            assert float(f"{value:.4g}") == value, (sid, name)
        for name, (mean, sd) in means.items():
            assert abs(c[name] - mean) < 3 * sd, (sid, name)
        assert c["see_s"] == pytest.approx(c["F_o"] / (0.05 * c["l_osee"]) ** 2, rel=1e-3)
        l_m_opt = c["l_oce"] + 1.05 * c["l_osee"]
        assert c["pee_p"] == pytest.approx(0.02 * c["F_o"] * np.exp(-0.5 * l_m_opt), rel=1e-3)
    assert len({c["F_o"] for c in dataset.subjects.values()}) == 5


def test_protocols_match_the_manifest(dataset):
    for trial in dataset.trials:
        p, info = trial.protocol, trial.info
        t, l_m, stim = p.time, p.l_m, p.stimulation
        on = (t >= info["stim_on_s"] - 1e-9) & (t < info["stim_off_s"] - 1e-9)
        np.testing.assert_array_equal(stim, on.astype(float), err_msg=trial.id)
        l_opt = float(optimum_mtc_length(_muscle(dataset, trial)))
        if info["kind"] == "isometric":
            np.testing.assert_allclose(l_m, info["l_m_mm"], rtol=1e-9)
            assert info["l_m_mm"] == pytest.approx(l_opt, rel=1e-9)
            continue
        v, d, start = info["velocity_mm_s"], info["duration_s"], info["start_s"]
        assert info["amplitude_mm"] == pytest.approx(abs(v) * d)
        assert info["stim_off_s"] == pytest.approx(start + d + info["after_s"])
        assert l_m[0] == pytest.approx(info["l_m_start_mm"], rel=1e-9)
        assert l_m[-1] == pytest.approx(info["l_m_start_mm"] + v * d, rel=1e-9)
        mid = round((start + 0.5 * d) / p.sample_dt)
        assert l_m[mid] == pytest.approx(l_opt, rel=1e-9), trial.id


def test_force_is_the_mh_model_plus_the_stated_noise(dataset):
    trial = next(t for t in mj.select_trials(dataset, ["m3_ramp_-27"]).trials)
    gen = dataset.generator
    history = mj.MODELS[gen["model"]].constants(**gen["history_constants"])
    params = mj.Params(_muscle(dataset, trial), history)
    assert params.muscle.F_o == dataset.subjects["m3"]["F_o"]
    trace = mj.simulate(gen["model"], params, trial.protocol, dt=gen["dt_s"])
    model = np.asarray(trace.F)
    residual = trial.force - model
    sd = gen["noise_sd_N"]
    assert np.max(np.abs(residual)) < 5 * sd
    assert abs(np.std(residual) - sd) < 0.2 * sd
    assert abs(np.mean(residual)) < 4 * sd / np.sqrt(len(residual))
    assert np.max(model) > 0.7 * params.muscle.F_o


def test_rebuild_is_byte_identical(tmp_path):
    out = _generator().build(tmp_path / "rat_gm")
    names = sorted(p.name for p in DATA.iterdir())
    assert names == sorted(p.name for p in out.iterdir())
    assert len(names) == 1 + 5 * 14
    for name in names:
        assert (out / name).read_bytes() == (DATA / name).read_bytes(), name
