"""The work-precision benchmark (benchmarks/work_precision.py) against simulations run here."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "work_precision.py"
_SPEC = importlib.util.spec_from_file_location("work_precision", _PATH)
wp = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(wp)

MODEL = "h"
STEPS = (2e-4, 1e-4)
REFERENCE_DT = 1e-5


def _smooth_protocol() -> mj.Protocol:
    """0.2 s at 1 kHz, stimulated throughout, the MTC length a 5 Hz sine of 0.5 mm about the
    optimum: no ramp corner and no stimulation edge after the start."""
    muscle = mj.load_params(None, model=MODEL).muscle
    t = np.arange(201) * 1e-3
    l_m = mj.elements.optimum_mtc_length(muscle) + 0.5 * np.sin(2 * np.pi * 5.0 * t)
    return mj.Protocol(t, l_m, np.ones_like(t), 1e-3)


@pytest.fixture(scope="module")
def measured():
    protocol = _smooth_protocol()
    case = wp.padded_case("smooth", None, [protocol], ["smooth"])
    line = wp.measure(case, MODEL, "backward_euler", STEPS, REFERENCE_DT, 1, False, batch=1)
    params = mj.load_params(None, model=MODEL)
    force = {dt: np.asarray(mj.simulate(MODEL, params, protocol, dt=dt).F) for dt in STEPS}
    reference = np.asarray(mj.simulate(MODEL, params, protocol, dt=REFERENCE_DT).F)
    return line, force, reference, params.muscle.F_o


def test_reported_error_is_the_largest_force_difference(measured):
    line, force, reference, F_o = measured
    for row in line["rows"]:
        direct = np.max(np.abs(force[row["dt_s"]] - reference))
        assert row["max_error_N"] == pytest.approx(direct, rel=1e-9)
        assert row["max_error_pct_Fo"] == pytest.approx(100 * direct / F_o, rel=1e-9)
        assert row["ce_steps"] == round(0.2 / row["dt_s"])


def test_error_halves_with_dt_on_a_smooth_protocol(measured):
    line, _, _, _ = measured
    (ratio,) = line["halving_ratios"]
    assert 1.5 < ratio < 2.5
    smallest = line["rows"][-1]["max_error_pct_Fo"]
    assert line["reference_change_pct_Fo"] < smallest / 5
