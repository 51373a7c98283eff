"""Twitch and tetanus timing (muscle_jax.analysis.timing) against workloopR's
``isometric_timing`` on its example recordings, a piecewise-linear twitch worked by hand, and a
plain-loop reading of the definition; and the recording-level analysis by kind."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from workloopr_reference import TIMING_R, WORKLOOP_R_CLOSED

from muscle_jax.analysis.recording import analyze_recording, recording_kind
from muscle_jax.analysis.timing import isometric_timing
from muscle_jax.errors import AnalysisError
from muscle_jax.importers.ddf import read_ddf

ROOT = Path(__file__).resolve().parents[1]
#: ``shared/data/external/workloopr`` beside the project (``../shared``) or a folder above it.
WLR = next(
    (p / "shared/data/external/workloopr" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared/data/external/workloopr",
)
needs_recordings = pytest.mark.skipif(
    not WLR.is_dir(), reason=f"the workloopR recordings are not at {WLR}"
)

#: The set points of each reference call (``tests/workloopr_reference.py``).
CALLS = {
    "defaults": {},
    "rising=43, relaxing=34": {"rising": (43,), "relaxing": (34,)},
    "rising=25,50,75, relaxing=75,50,25": {"rising": (25, 50, 75), "relaxing": (75, 50, 25)},
    "rising=25,50,75": {"rising": (25, 50, 75)},
}


@needs_recordings
@pytest.mark.parametrize(
    ("file", "call"), [(file, call) for file, calls in TIMING_R.items() for call in calls]
)
def test_timing_matches_workloopr(file, call):
    """The same sample for every point (workloopR's clock runs one sample ahead: it times row
    ``r`` at ``r / fs``), and its force in mN to the 7 digits it prints."""
    rec = read_ddf(WLR / file)
    result = analyze_recording(rec, **CALLS[call]).timing.as_dict()
    reference = TIMING_R[file][call]
    assert len(result) == len(reference)
    for name, value in reference.items():
        if name.startswith("time_"):
            assert result[name + "_s"] + 1 / rec.sample_frequency_Hz == pytest.approx(
                value, abs=1e-9
            ), name
        else:
            assert result[name + "_N"] * 1000 == pytest.approx(value, rel=1e-6), name


def test_piecewise_linear_twitch_by_hand():
    """1 N until the stimulation at sample 100, a straight rise to 3 N at sample 200, a straight
    fall to 1 N at sample 400. Level ``x``: ``1 + 2 x / 100``; rising it is passed after sample
    ``100 + x`` (12.5 -> 113, 77.7 -> 178), relaxing the force is above it before sample
    ``400 - 2 x`` (33.3 -> 333, 80.5 -> 238)."""
    n = np.arange(600)
    force = np.interp(n, [0, 100, 200, 400, 599], [1.0, 1.0, 3.0, 1.0, 1.0])
    stim = ((n >= 100) & (n < 102)).astype(float)
    timing = isometric_timing(n / 1000, force, stim, rising=(12.5, 77.7), relaxing=(80.5, 33.3))
    assert (timing.stim_sample, timing.peak_sample) == (100, 200)
    assert timing.force_peak_N == 3.0 and timing.force_stim_N == 1.0
    assert [p.sample for p in timing.rising] == [113, 178]
    assert [p.sample for p in timing.relaxing] == [238, 333]
    assert timing.as_dict()["time_rising_12.5_s"] == pytest.approx(0.113)
    assert timing.as_dict()["force_relaxing_33.3_N"] == pytest.approx(3 - 2 * 133 / 200)


def test_the_peak_is_taken_from_the_stimulation_on():
    """A trace that starts above its twitch (a stretch relaxing, say): the peak and the
    crossings are those after the stimulation."""
    n = np.arange(300)
    force = np.interp(n, [0, 50, 100, 150, 299], [5.0, 1.0, 1.0, 2.0, 1.0])
    stim = (n == 100).astype(float)
    timing = isometric_timing(n / 1000, force, stim)
    assert timing.peak_sample == 150
    assert [p.sample for p in timing.rising] == [106, 146]


def _loop_timing(force, stim, rising, relaxing):
    """The definition read literally, one sample at a time."""
    s = next(i for i, v in enumerate(stim) if v > 0)
    p = s
    for i in range(s, len(force)):
        if force[i] > force[p]:
            p = i
    out = []
    for x in rising:
        level = force[s] + x / 100 * (force[p] - force[s])
        out.append(next(i for i in range(s, p + 1) if force[i] > level))
    for x in relaxing:
        level = force[s] + x / 100 * (force[p] - force[s])
        out.append(max(i for i in range(p, len(force)) if force[i] > level))
    return s, p, out


@settings(max_examples=40, derandomize=True, deadline=None)
@given(
    onset=st.integers(min_value=0, max_value=200),
    tau_rise=st.floats(min_value=2.0, max_value=40.0),
    tau_fall=st.floats(min_value=45.0, max_value=300.0),
    baseline=st.floats(min_value=-1.0, max_value=1.0),
    noise=st.integers(min_value=0, max_value=2**32 - 1),
    rising=st.lists(st.floats(min_value=1.0, max_value=99.0), min_size=1, max_size=3, unique=True),
    relaxing=st.lists(st.floats(min_value=1.0, max_value=99.0), max_size=3, unique=True),
)
def test_timing_matches_the_definition(
    onset, tau_rise, tau_fall, baseline, noise, rising, relaxing
):
    """Noisy difference-of-exponentials twitches: the same samples as the literal loop, rising
    times in the order of their percentages and relaxing times in the reverse order."""
    n = np.arange(1200)
    t = np.clip(n - onset, 0, None).astype(float)
    force = baseline + np.exp(-t / tau_fall) - np.exp(-t / tau_rise)
    force += 0.002 * np.random.default_rng(noise).standard_normal(n.size)
    stim = (n == onset).astype(float)
    timing = isometric_timing(n / 1e4, force, stim, rising=rising, relaxing=relaxing)
    s, p, samples = _loop_timing(force.tolist(), stim.tolist(), rising, relaxing)
    assert (timing.stim_sample, timing.peak_sample) == (s, p)
    assert [q.sample for q in timing.rising + timing.relaxing] == samples
    by_percent = sorted(timing.rising, key=lambda q: q.percent)
    assert [q.sample for q in by_percent] == sorted(q.sample for q in by_percent)
    by_percent = sorted(timing.relaxing, key=lambda q: -q.percent)
    assert [q.sample for q in by_percent] == sorted(q.sample for q in by_percent)


def _twitch():
    n = np.arange(200)
    return n / 1000, np.interp(n, [0, 50, 80, 199], [0.0, 0.0, 1.0, 0.0]), (n == 50) * 1.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"stim": np.zeros(200)},
            "no stimulation: stim is 0 at every sample, so there is no onset to time from",
        ),
        (
            {"force_N": np.zeros(199)},
            "force_N has 199 samples but time_s has 200; they must have one value per sample each",
        ),
        (
            {"force_N": np.where(np.arange(200) == 3, np.inf, 0.0)},
            "force_N[3] is inf; every value must be a finite number",
        ),
        (
            {"force_N": np.ones(200)},
            "the force does not rise after the stimulation at sample 50 (t = 0.05 s): nothing "
            "to time",
        ),
        ({"rising": (0,)}, "rising set point 0 is not a percentage strictly between 0 and 100"),
        (
            {"relaxing": (100,)},
            "relaxing set point 100 is not a percentage strictly between 0 and 100",
        ),
        ({"rising": (float("nan"),)}, "rising set point nan is not a percentage strictly"),
        ({"rising": (True,)}, "rising set point True is not a percentage strictly"),
        ({"relaxing": (50, 50.0)}, "relaxing set point 50.0 is given twice"),
    ],
)
def test_bad_input_is_refused_in_one_line(change, message):
    t, force, stim = _twitch()
    kwargs = {"time_s": t, "force_N": force, "stim": stim, **change}
    with pytest.raises(AnalysisError) as caught:
        isometric_timing(**kwargs)
    assert "\n" not in str(caught.value)
    assert str(caught.value).startswith(message)


@needs_recordings
def test_recordings_analysed_by_kind():
    kinds = {f: recording_kind(read_ddf(WLR / f)) for f in ("workloop.ddf", "twitch.ddf")}
    assert kinds == {"workloop.ddf": "workloop", "twitch.ddf": "twitch"}
    tetanus = analyze_recording(read_ddf(WLR / "tetanus.ddf"))
    assert tetanus.kind == "tetanus" and tetanus.workloop is None
    assert tetanus.timing.relaxing == ()
    loop = analyze_recording(read_ddf(WLR / "workloop.ddf", gear_ratio=2), cycles=[4, 5, 6])
    assert loop.kind == "workloop" and loop.timing is None
    assert loop.workloop.cycle_frequency_Hz == 28.0
    np.testing.assert_allclose(
        [c.work_J for c in loop.workloop.cycles], WORKLOOP_R_CLOSED["work_J"], rtol=1e-8
    )


@needs_recordings
def test_recording_refusals_name_the_file():
    rec = read_ddf(WLR / "workloop.ddf", gear_ratio=2)
    with pytest.raises(AnalysisError) as caught:
        analyze_recording(rec, cycles=[7])
    assert str(caught.value) == (
        f"{WLR / 'workloop.ddf'}: cycles [7] are out of range: the recording has cycles 1 to 6 "
        "by the 'lo' definition"
    )
