"""Work-loop analysis (muscle_jax.analysis.workloop) against analytic loops, a separately
written peak finder and filter, and workloopR's own numbers on its example recording.

Analytic loops: a length ``L = A sin(theta)``, ``theta = 2 pi n / N`` (``N`` samples a cycle),
and a force ``F = F0 + k L + c dL/dt + F1 sin(theta + phi)``. Over one whole cycle of ``N``
trapezoid segments the sampled loop's work is exactly

    W_N = -pi A (F1 sin(phi) + c omega A) * sin(h) / h,      h = 2 pi / N

(sum the products ``(F_i + F_(i+1)) / 2 * (L_(i+1) - L_i)`` with the sum-to-product identities;
``sum cos^2`` over ``N >= 3`` equally spaced phases is ``N / 2``): a spring (``k``) and a
constant force give 0, a damper ``c`` gives ``-pi c omega A^2`` (it absorbs work), a force
``F1`` lagging the length by ``-phi`` gives ``-pi F1 A sin(phi)``. Against the continuous value
the relative error is ``1 - sin(h) / h <= h^2 / 6``: that is the discretisation tolerance.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from workloopr_reference import WORKLOOP_R, WORKLOOP_R_CLOSED

from muscle_jax.analysis import workloop as wl
from muscle_jax.errors import AnalysisError
from muscle_jax.importers.ddf import read_ddf

FS = 10_000.0
ROOT = Path(__file__).resolve().parents[1]
#: ``shared/data/external/workloopr`` beside the project (``../shared``) or a folder above it.
WLR = next(
    (p / "shared/data/external/workloopr" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared/data/external/workloopr",
)
needs_recordings = pytest.mark.skipif(
    not WLR.is_dir(), reason=f"the workloopR recordings are not at {WLR}"
)


def _loop(
    n_per_cycle: int,
    cycles: int,
    *,
    amplitude_mm: float = 1.5,
    offset_rad: float = 0.0,
    f0: float = 0.0,
    k: float = 0.0,
    c: float = 0.0,
    f1: float = 0.0,
    phi: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time (s), length (mm) and force (N) of the analytic loop; ``c`` in N s/m, ``k`` in N/mm."""
    n = np.arange(n_per_cycle * cycles + 1)
    theta = 2 * np.pi * n / n_per_cycle + offset_rad
    omega = 2 * np.pi * FS / n_per_cycle
    length = amplitude_mm * np.sin(theta)
    velocity = amplitude_mm / 1000 * omega * np.cos(theta)
    force = f0 + k * length + c * velocity + f1 * np.sin(theta + phi)
    return n / FS, length, force


def _exact_work(n_per_cycle: int, amplitude_mm: float, c: float, f1: float, phi: float) -> float:
    h = 2 * np.pi / n_per_cycle
    omega = 2 * np.pi * FS / n_per_cycle
    a = amplitude_mm / 1000
    return -np.pi * a * (f1 * np.sin(phi) + c * omega * a) * np.sin(h) / h


def test_linear_spring_gives_zero_net_work():
    """Zero over each whole cycle; over any path, exactly the telescoped
    ``-(F0 (L_b - L_a) + k (L_b^2 - L_a^2) / 2)`` (the lo definition's first and last cycles end
    at a trough and a peak, not at L0)."""
    n, f0, k = 240, 0.3, 2.0
    t, length, force = _loop(n, 6, f0=f0, k=k)
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    assert result.total_cycles >= 4
    scale = k * 1.5 * 1.5e-3
    for cycle in result.cycles:
        a, b = length[cycle.start], length[cycle.stop]
        telescoped = -(f0 * (b - a) + k * (b * b - a * a) / 2) / 1000
        assert cycle.work_J == pytest.approx(telescoped, rel=1e-12, abs=1e-16)
    for cycle in result.cycles[1:-1]:
        assert cycle.stop - cycle.start == n
        assert abs(cycle.work_J) < 1e-13 * scale
        assert abs(cycle.net_power_W) < 1e-13 * scale * FS / n


def test_pure_damper_gives_its_loop_area():
    n, c = 200, 3.0
    t, length, force = _loop(n, 6, c=c)
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    omega, a = 2 * np.pi * FS / n, 1.5e-3
    continuous = -np.pi * c * omega * a**2
    h = 2 * np.pi / n
    for cycle in result.cycles[1:-1]:
        assert cycle.stop - cycle.start == n
        assert cycle.work_J < 0
        assert cycle.work_J == pytest.approx(_exact_work(n, 1.5, c, 0.0, 0.0), rel=1e-10)
        assert abs(cycle.work_J - continuous) <= abs(continuous) * h**2 / 6
        assert cycle.net_power_W == pytest.approx(cycle.work_J * FS / n, rel=1e-14)


@pytest.mark.parametrize("phi", [-np.pi / 2, -np.pi / 4, 0.0, np.pi / 3, np.pi / 2])
def test_loop_with_a_known_phase_shift(phi):
    n, f1 = 320, 2.5
    t, length, force = _loop(n, 5, f0=1.0, f1=f1, phi=phi)
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    expected = _exact_work(n, 1.5, 0.0, f1, phi)
    for cycle in result.cycles[1:-1]:
        assert cycle.stop - cycle.start == n
        assert cycle.work_J == pytest.approx(expected, rel=1e-9, abs=1e-15)
    if phi == -np.pi / 2:
        # Force highest while shortening (cos theta < 0): the muscle does positive work.
        assert expected > 0 and result.cycles[0].work_J > 0


def test_irregular_cycle_boundaries():
    """Cycles of 180, 248 and 300 samples, each a whole sine with its own amplitude; the force
    ``F1 sin(theta + phi)`` is continuous at the joins, where the boundaries are."""
    periods, amplitudes, f1, phi = (180, 248, 300), (1.0, 2.0, 0.5), 1.2, -1.0
    lengths, forces = [], []
    for period, amplitude in zip(periods, amplitudes, strict=True):
        theta = 2 * np.pi * np.arange(period) / period
        lengths.append(amplitude * np.sin(theta))
        forces.append(f1 * np.sin(theta + phi))
    length = np.concatenate([*lengths, [0.0]])
    force = np.concatenate([*forces, [f1 * np.sin(phi)]])
    boundaries = np.cumsum([0, *periods])
    work = wl.cycle_work_J(length, force, boundaries)
    expected = [_exact_work(p, a, 0.0, f1, phi) for p, a in zip(periods, amplitudes, strict=True)]
    np.testing.assert_allclose(work, expected, rtol=1e-10)
    # The closed cycles add up to the work over their whole span.
    assert work.sum() == pytest.approx(wl.loop_work_J(length, force), rel=1e-12)


@pytest.mark.parametrize("definition", wl.CYCLE_DEFINITIONS)
def test_boundaries_of_a_sine_and_cycles_selected_by_index(definition):
    n = 240
    t, length, force = _loop(n, 7, offset_rad=0.3, f1=1.0, phi=-1.2)
    all_cycles = wl.analyze_workloop(
        t, length, force, cycle_frequency_Hz=FS / n, definition=definition
    )
    b = all_cycles.boundaries
    np.testing.assert_array_equal(np.diff(b)[1:-1], n)
    theta = (2 * np.pi * b[1:-1] / n + 0.3) % (2 * np.pi)
    at = {"lo": 0.0, "p2p": np.pi / 2, "t2t": 3 * np.pi / 2}[definition]
    assert np.all(np.abs(theta - at) <= 2 * np.pi / n)
    picked = wl.analyze_workloop(
        t, length, force, cycle_frequency_Hz=FS / n, definition=definition, cycles=[4, 2]
    )
    assert [c.index for c in picked.cycles] == [2, 4]
    for cycle in picked.cycles:
        assert cycle == all_cycles.cycles[cycle.index - 1]
        assert (cycle.start, cycle.stop) == (b[cycle.index - 1], b[cycle.index])


def test_instantaneous_power_is_force_times_shortening_velocity():
    n = 200
    t, length, force = _loop(n, 3, f0=2.0, c=1.0)
    power = wl.instantaneous_power_W(t, length, force)
    velocity = -np.gradient(length / 1000, t)
    np.testing.assert_allclose(power, force * velocity, rtol=1e-14)
    # Central differences of the sampled sine: interior velocity is exactly
    # -A omega cos(theta) sin(h) / h.
    h = 2 * np.pi / n
    exact = -1.5e-3 * (2 * np.pi * FS / n) * np.cos(2 * np.pi * np.arange(t.size) / n)
    np.testing.assert_allclose(velocity[1:-1], exact[1:-1] * np.sin(h) / h, atol=1e-12)
    # Over a whole cycle the mean of the power (trapezoid in time) equals W x f to O(h^2).
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    cycle = result.cycles[1]
    p = power[cycle.start : cycle.stop + 1]
    mean_power = 0.5 * np.sum(p[1:] + p[:-1]) / n
    assert mean_power == pytest.approx(cycle.net_power_W, rel=2 * h**2)


@settings(max_examples=30, derandomize=True, deadline=None)
@given(
    n=st.integers(min_value=100, max_value=400),
    amplitude=st.floats(min_value=0.05, max_value=5.0),
    offset=st.floats(min_value=0.0, max_value=2 * np.pi),
    f0=st.floats(min_value=-2.0, max_value=2.0),
    k=st.floats(min_value=0.0, max_value=5.0),
    c=st.floats(min_value=0.0, max_value=20.0),
    f1=st.floats(min_value=0.0, max_value=10.0),
    phi=st.floats(min_value=-np.pi, max_value=np.pi),
    definition=st.sampled_from(wl.CYCLE_DEFINITIONS),
)
def test_work_matches_the_analytic_loop(n, amplitude, offset, f0, k, c, f1, phi, definition):
    """Samples a cycle from 100 (a cycle frequency of 0.01 fs, below the smoothing filter's
    cut-off of 0.025 fs) to 400. The smoothing filter starts from rest, and its transient
    decays as 0.895 per sample (its poles' radius): cycles within 200 samples of either end
    may be cut short by a sample, and the first and last cycles of a definition are its edge
    cases (``lo`` ends at the last peak), so only the inner cycles clear of them are compared.
    A peak or trough midway between two samples is a tie that rounding decides (either sample
    may be taken, and a cycle be a sample short or long): such phases are left out here."""
    for extremum in (0.25, 0.75):
        position = (extremum - offset / (2 * np.pi)) * n
        assume(abs(position - math.floor(position) - 0.5) > 0.05)
    t, length, force = _loop(
        n,
        4 + math.ceil(400 / n),
        amplitude_mm=amplitude,
        offset_rad=offset,
        f0=f0,
        k=k,
        c=c,
        f1=f1,
        phi=phi,
    )
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n, definition=definition)
    h = 2 * np.pi / n
    a = amplitude / 1000
    omega = 2 * np.pi * FS / n
    continuous = -np.pi * a * (f1 * np.sin(phi) + c * omega * a)
    exact = continuous * np.sin(h) / h
    scale = np.pi * a * (f1 + c * omega * a + abs(f0) + k * amplitude) + 1e-300
    inner = [c for c in result.cycles[1:-1] if c.start >= 200 and c.stop <= t.size - 200]
    assert len(inner) >= 2
    for cycle in inner:
        assert cycle.stop - cycle.start == n
        assert abs(cycle.work_J - exact) <= 1e-9 * scale
        assert abs(cycle.work_J - continuous) <= abs(continuous) * h**2 / 6 + 1e-9 * scale
        assert cycle.net_power_W == pytest.approx(cycle.work_J * FS / n, rel=1e-12, abs=1e-300)


def test_cycles_of_an_absolute_length():
    """A simulated MTC's length is absolute (46.5 mm here), a lever's is relative to its zero:
    the same three cycles must be found in both (filtered from rest at 0 mm, the start-up
    transient of a 46.5 mm step swallowed the first and last peaks)."""
    n = 240
    t, length, force = _loop(n, 4, f1=1.0, phi=-1.0)
    relative = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    absolute = wl.analyze_workloop(t, 46.5 + length, force, cycle_frequency_Hz=FS / n)
    assert relative.total_cycles == 3
    np.testing.assert_array_equal(absolute.boundaries, relative.boundaries)


def test_a_peak_midway_between_two_samples_is_found():
    """250 samples a cycle: each peak and trough lies midway between two samples, whose
    smoothed values differ by rounding only; the sign of that difference must not split the
    rise or the fall (it did: two of the four peaks were lost, one cycle of three)."""
    n = 250
    t, length, force = _loop(n, 4)
    result = wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / n)
    assert result.total_cycles == 3
    assert np.all(np.abs(np.diff(result.boundaries)[1:-1] - n) <= 1)


def test_find_peaks_flat_steps():
    """An exactly flat step between a rise and a fall ends the rise (the pattern definition);
    as a step smaller than ``flat`` it joins the rise instead."""
    x = np.array([0.0, 1, 2, 3, 3, 2, 1, 0])
    assert wl.find_peaks(x, 3).peak.size == 0
    peaks = wl.find_peaks(x, 3, flat=1e-9)
    assert (peaks.peak.tolist(), peaks.start.tolist(), peaks.end.tolist()) == ([3], [0], [7])
    assert wl.find_peaks(np.array([3.0, 3, 4, 5, 6, 5, 4, 3]), 3, flat=0.5).start.tolist() == [1]


@settings(max_examples=25, derandomize=True, deadline=None)
@given(
    offset=st.floats(min_value=-1e3, max_value=1e3),
    n=st.integers(min_value=100, max_value=300),
    phase=st.floats(min_value=0.0, max_value=2 * np.pi),
    definition=st.sampled_from(wl.CYCLE_DEFINITIONS),
)
def test_cycles_do_not_depend_on_the_length_zero(offset, n, phase, definition):
    """Where length is measured from (a lever's zero, an absolute MTC length) does not move the
    boundaries: they are those of the same trace shifted to start at 0."""
    for extremum in (0.25, 0.75):
        position = (extremum - phase / (2 * np.pi)) * n
        assume(abs(position - math.floor(position) - 0.5) > 0.05)
    t, length, force = _loop(n, 5, offset_rad=phase)
    kwargs = {"cycle_frequency_Hz": FS / n, "definition": definition}
    reference = wl.analyze_workloop(t, length - length[0], force, **kwargs)
    shifted = wl.analyze_workloop(t, length + offset, force, **kwargs)
    np.testing.assert_array_equal(shifted.boundaries, reference.boundaries)


def _regex_peaks(x: np.ndarray, min_run: int) -> list[tuple[int, int, int]]:
    """pracma's findpeaks as its documentation describes it: the pattern
    ``[+]{q,}[-]{q,}`` on the string of the signs of ``diff(x)``; 0-based (peak, start, end)."""
    signs = "".join({1.0: "+", -1.0: "-", 0.0: "0"}[s] for s in np.sign(np.diff(x)))
    out = []
    for m in re.finditer(f"[+]{{{min_run},}}[-]{{{min_run},}}", signs):
        segment = x[m.start() : m.end() + 1]
        out.append((m.start() + int(np.argmax(segment)), m.start(), m.end()))
    return out


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    steps=st.lists(st.sampled_from([-1, 0, 1, 1, -1]), min_size=2, max_size=80),
    min_run=st.integers(min_value=1, max_value=4),
)
def test_find_peaks_matches_the_pattern_definition(steps, min_run):
    x = np.concatenate([[0.0], np.cumsum(steps)]).astype(float)
    peaks = wl.find_peaks(x, min_run)
    got = list(zip(peaks.peak.tolist(), peaks.start.tolist(), peaks.end.tolist(), strict=True))
    assert got == _regex_peaks(x, min_run)


def test_smoothing_filter_against_scipy():
    from scipy import signal

    b, a = wl.butterworth(0.05)
    b_ref, a_ref = signal.butter(2, 0.05)
    np.testing.assert_allclose(b, b_ref, rtol=1e-12)
    np.testing.assert_allclose(a, a_ref, rtol=1e-12)
    x = np.sin(np.linspace(0, 20, 500)) + np.linspace(0, 1, 500) ** 2
    forward = signal.lfilter(b_ref, a_ref, np.concatenate([x, np.zeros(6)]))
    expected = signal.lfilter(b_ref, a_ref, forward[::-1])[::-1][: x.size]
    np.testing.assert_allclose(wl.smooth(x), expected, rtol=1e-12, atol=1e-14)


@pytest.fixture(scope="module")
def workloop_recording():
    return read_ddf(WLR / "workloop.ddf", gear_ratio=2)


@needs_recordings
@pytest.mark.parametrize("definition", wl.CYCLE_DEFINITIONS)
def test_workloopr_convention_reproduces_analyze_workloop(workloop_recording, definition):
    """workloopR's boundaries (its 1-based rows), work and net power per cycle on
    ``workloop.ddf`` with gear ratio 2, as workloopR 1.1.4 prints them (tests/
    workloopr_reference.py says where each number comes from)."""
    rec = workloop_recording
    reference = WORKLOOP_R[definition]
    result = wl.analyze_workloop(
        rec.time_s,
        rec.length_mm,
        rec.force_N,
        cycle_frequency_Hz=28,
        definition=definition,
        convention="workloopr",
        cycles=range(1, len(reference["work_J"]) + 1),
    )
    np.testing.assert_array_equal(result.boundaries + 1, reference["boundary_rows"])
    np.testing.assert_allclose([c.work_J for c in result.cycles], reference["work_J"], rtol=1e-8)
    np.testing.assert_allclose(
        [c.net_power_W for c in result.cycles], reference["net_power_W"], rtol=1e-8
    )


@needs_recordings
def test_closed_convention_on_workloop_ddf(workloop_recording):
    """Cycles 4-6, L0 to L0: the closed loop's work as R's trapezoidal_integration gives it over
    the same rows plus the opening boundary's, and net power = work x 28 Hz."""
    rec = workloop_recording
    result = wl.analyze_workloop(
        rec.time_s, rec.length_mm, rec.force_N, cycle_frequency_Hz=28, cycles=range(4, 7)
    )
    assert [c.index for c in result.cycles] == [4, 5, 6]
    work = [c.work_J for c in result.cycles]
    np.testing.assert_allclose(work, WORKLOOP_R_CLOSED["work_J"], rtol=1e-8)
    np.testing.assert_allclose(
        [c.net_power_W for c in result.cycles], np.multiply(work, 28), rtol=1e-14
    )


def _trace(samples: int = 400):
    return _loop(100, samples // 100)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"force_N": np.zeros(399)},
            "force_N has 399 samples but time_s has 401; they must have one value per sample each",
        ),
        ({"length_mm": "abc"}, "length_mm is not an array of numbers"),
        ({"force_N": np.zeros((401, 2))}, "force_N must be 1-D (one value per sample), got "),
        ("nan", "length_mm[7] is nan; every value must be a finite number"),
        ({"cycle_frequency_Hz": 0}, "cycle_frequency_Hz must be a finite number > 0 Hz, got 0"),
        ({"cycle_frequency_Hz": 2000.0}, "a cycle of 2000 Hz at 10000 Hz sampling has 5 "),
        ({"definition": "x2x"}, "cycle definition 'x2x' is not one of 'lo', 'p2p', 't2t'"),
        ({"convention": "area"}, "convention 'area' is not one of 'closed', 'workloopr'"),
        (
            {"cycles": [0, 2]},
            "cycles [0] are out of range: the recording has cycles 1 to 3 by the 'lo' definition",
        ),
        ({"cycles": [9]}, "cycles [9] are out of range"),
        ({"cycles": [1.5]}, "cycle index 1.5 is not a whole number"),
        ({"cycles": []}, "no cycles asked for: give at least one 1-based cycle index"),
        (
            "uneven",
            "time_s must be uniformly sampled: time_s[11] - time_s[10] = 0.0002 s, the first step "
            "is 0.0001 s",
        ),
        (
            "flat",
            "too few cycles: the length has 0 peak(s) of at least 24 rising and 24 falling "
            "samples, and one 'lo' cycle needs 2",
        ),
    ],
)
def test_bad_input_is_refused_in_one_line(change, message):
    t, length, force = _trace()
    kwargs = {"time_s": t, "length_mm": length, "force_N": force, "cycle_frequency_Hz": FS / 100}
    if change == "nan":
        kwargs["length_mm"] = np.where(np.arange(t.size) == 7, np.nan, length)
    elif change == "uneven":
        kwargs["time_s"] = np.where(np.arange(t.size) > 10, t + 1e-4, t)
    elif change == "flat":
        kwargs["length_mm"] = np.zeros(t.size)
    else:
        kwargs.update(change)
    with pytest.raises(AnalysisError) as caught:
        wl.analyze_workloop(**kwargs)
    text = str(caught.value)
    assert "\n" not in text
    assert text.startswith(message)


@pytest.mark.parametrize("boundaries", [[0], [0, 0, 5], [5, 2], [0, 401], [-1, 10], [0.0, 10.0]])
def test_bad_boundaries_are_refused(boundaries):
    _, length, force = _trace()
    with pytest.raises(AnalysisError) as caught:
        wl.cycle_work_J(length, force, boundaries)
    assert str(caught.value) == (
        "boundaries must be at least 2 increasing sample indices from 0 to 400, 1 or more "
        f"apart, got {boundaries}"
    )


def test_too_few_cycles_when_the_recording_has_one_peak():
    t, length, force = _loop(200, 1, offset_rad=0.0)
    with pytest.raises(AnalysisError, match=r"^too few cycles: the length has 1 peak\(s\)"):
        wl.analyze_workloop(t, length, force, cycle_frequency_Hz=FS / 200, definition="p2p")
