"""What docs/workloop-tutorial.md claims of its parameter file, checked cheaply: the file loads
with the fitted values and the SEE strain it states, the recordings are plausible at its scale,
and the twitch predicted with it (no fit) has the RMSE and the timing the tutorial gives."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.analysis.timing import isometric_timing
from muscle_jax.analysis.workloop import analyze_workloop
from muscle_jax.importers.ddf import read_ddf
from muscle_jax.plausibility import force_problem, muscle_scale

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "data/workloopr/workloopr_muscle.json"
#: ``shared/data/external/workloopr`` beside the project (``../shared``) or a folder above it.
WLR = next(
    (p / "shared/data/external/workloopr" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared/data/external/workloopr",
)
needs_recordings = pytest.mark.skipif(
    not WLR.is_dir(), reason=f"the workloopR recordings are not at {WLR}"
)

#: The tutorial's numbers for the twitch predicted by H with the file (no fit): RMSE (N), and
#: the peak and 50 % relaxation times after the stimulation (ms).
TWITCH_RMSE_N = 0.032
TWITCH_PEAK_MS = 10.8
TWITCH_RELAXED_50_MS = 17.1


def _script():
    spec = importlib.util.spec_from_file_location("workloop_fit", ROOT / "docs/workloop_fit.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameter_file_loads_with_the_fitted_values():
    params = mj.load_params(PARAMS, model="h")
    rat = mj.load_params("rat_gm", model="h")
    m = params.muscle
    fitted = {"F_o": 7.11013, "tau_rise": 0.0275932, "tau_decay": 0.00596721, "see_s": 0.843906}
    for name, value in fitted.items():
        assert float(getattr(m, name)) == value
    for name in ("l_oce", "l_osee", "fv_vmax", "pee_r", "Q_min"):
        assert float(getattr(m, name)) == float(getattr(rat.muscle, name))
    # "SEE strain at F_o 9.4 %" (quadratic SEE, Eq 1).
    assert float(m.see_u) == 2.0
    strain = math.sqrt(float(m.F_o) / float(m.see_s)) / float(m.l_osee)
    assert round(100 * strain, 1) == 9.4


@needs_recordings
@pytest.mark.parametrize(
    ("name", "gear_ratio"), [("twitch.ddf", 1.0), ("tetanus.ddf", 1.0), ("workloop.ddf", 2.0)]
)
def test_recordings_are_plausible_at_the_files_scale(name, gear_ratio):
    m = mj.load_params(PARAMS, model="h").muscle
    overrides = {k: float(getattr(m, k)) for k in ("F_o", "l_oce", "l_osee")}
    scale = muscle_scale("unknown muscle", overrides, "workloopr_muscle")
    rec = read_ddf(WLR / name, gear_ratio=gear_ratio)
    assert force_problem(rec.force_N, scale, column=name, factor=1.0, stimulated=True) is None


@needs_recordings
def test_twitch_predicted_with_the_file_has_the_stated_rmse_and_timing():
    script = _script()
    params = mj.load_params(PARAMS, model="h")
    rec, trial, subject = script.recording_trial(
        WLR, "twitch.ddf", params, gear_ratio=1.0, centre=True
    )
    trace = mj.simulate("h", mj.params.with_values(params, subject), trial.protocol, dt=script.DT)
    assert mj.solver_status(trace).converged
    force = np.asarray(trace.F)
    rmse = float(np.sqrt(np.mean((force - rec.force_N) ** 2)))
    assert rmse <= TWITCH_RMSE_N + 0.0005
    timing = isometric_timing(rec.time_s, force, rec.stim).as_dict()
    peak_ms = 1e3 * (timing["time_peak_s"] - timing["time_stim_s"])
    relaxed_ms = 1e3 * (timing["time_relaxing_50_s"] - timing["time_stim_s"])
    # One sample (0.1 ms) either way: the tutorial's times are from the 25 us check step.
    assert abs(peak_ms - TWITCH_PEAK_MS) <= 0.15
    assert abs(relaxed_ms - TWITCH_RELAXED_50_MS) <= 0.15


#: The tutorial's work-loop results (step 4): each model's fitted constants as printed, and its
#: work in cycles 4-6 (mJ) and force RMSE over them (N), from the solved 25 us check simulation.
WORKLOOP_RESULTS = {
    "H, activation fitted": (
        "h",
        {"tau_rise": 0.00394215, "tau_decay": 0.00659626},
        (0.303, 0.300, 0.334),
        1.0854,
    ),
    "MH, h_ec, h_co fitted on H's activation": (
        "mh",
        {"tau_rise": 0.00394215, "tau_decay": 0.00659626, "h_ec": -0.344601, "h_co": -1.17626},
        (0.391, 0.407, 0.460),
        1.0780,
    ),
    "ED, activation + B, D fitted": (
        "ed",
        {"tau_rise": 0.0223564, "tau_decay": 0.0106049, "B": 10.9025, "D": -5.56701},
        (2.769, 3.129, 3.500),
        0.3583,
    ),
}


@needs_recordings
@pytest.mark.parametrize("label", list(WORKLOOP_RESULTS))
def test_workloop_results_are_solved_with_the_stated_work_and_rmse(label):
    model, fitted, work_mJ, rmse_N = WORKLOOP_RESULTS[label]
    script = _script()
    elements = mj.load_params(PARAMS, model="h")
    rec, trial, subject = script.recording_trial(
        WLR, "workloop.ddf", elements, gear_ratio=script.GEAR_RATIO, centre=False
    )
    measured = analyze_workloop(
        rec.time_s,
        rec.length_mm,
        rec.force_N,
        cycle_frequency_Hz=28.0,
        cycles=script.CYCLES,
        convention="workloopr",
    )
    first, last = measured.boundaries[script.CYCLES[0] - 1], measured.boundaries[script.CYCLES[-1]]
    params = script.default_set(model)
    values = mj.params.params_to_values(params)
    start = {k: v for k, v in mj.params.params_to_values(elements).items() if k in values}
    if model in script.HISTORY_AMPLITUDES:
        amplitudes = script.HISTORY_AMPLITUDES[model]
        start |= {k: script.HISTORY_START_FRACTION * values[k] for k in amplitudes}
    params = mj.params.with_values(params, start | fitted)
    # ``simulated`` raises SolverError where the check simulation is not solved.
    model_force = script.simulated(model, params, script.cut(trial, last + 1), subject)
    force = np.concatenate([model_force, rec.force_N[last + 1 :]])
    loop = analyze_workloop(
        rec.time_s,
        rec.length_mm,
        force,
        cycle_frequency_Hz=28.0,
        cycles=script.CYCLES,
        convention="workloopr",
    )
    # Half a unit of the tutorial's last digit, and as much again for the constants' 6 digits.
    assert [c.work_J * 1e3 for c in loop.cycles] == pytest.approx(work_mJ, abs=0.001)
    span = slice(first, last + 1)
    rmse = float(np.sqrt(np.mean((force[span] - rec.force_N[span]) ** 2)))
    assert rmse == pytest.approx(rmse_N, abs=0.0001)
