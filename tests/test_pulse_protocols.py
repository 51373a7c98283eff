"""Work loops, twitches and tetani (muscle_jax.pulse_protocols): the protocols against their
definitions, and the paper's H muscle driven by them against what physics requires.

Simulations are short (1 kHz samples, a few hundred of them) and share their compiled functions:
every single work loop has the shape of ``LOOP`` (601 samples at dt 1 ms), every batch of two
that of the phase sweep.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from muscle_jax import pulse_protocols as pp
from muscle_jax.activation import EXCITATION_S
from muscle_jax.analysis.workloop import loop_work_J
from muscle_jax.elements import ACTIVE_FLOOR, force_velocity, optimum_mtc_length, pee_force
from muscle_jax.errors import ProtocolError

SAMPLE_DT = 1e-3
#: The work loop of the simulations: 5 Hz, 1 mm, 2 cycles, 0.1 s rests: 601 samples.
LOOP = pp.WorkLoop(frequency_Hz=5.0, amplitude_mm=1.0, cycles=2, phase=0.25)
LOOP_DT = 1e-3
#: Twitch and tetani need a finer step where the gate closes and the CE starts to lengthen.
TETANUS_DT = 2e-4


@pytest.fixture(scope="module")
def params():
    return mj.load_params(None, model="h")


# --- pulses ------------------------------------------------------------------------------


def test_a_pulse_narrower_than_the_sample_interval_still_counts():
    """DMC's 0.2 ms pulses at 1 kHz: one sample each, from the first sample at or after the
    onset (0.0121 s -> sample 13; 0.015 s, on a sample, -> sample 15)."""
    train = pp.PulseTrain((0.0121, 0.015), 0.2)
    samples = train.samples(40, SAMPLE_DT)
    np.testing.assert_array_equal(np.flatnonzero(samples), [13, 15])
    gate = train.gate(40, SAMPLE_DT)
    # Each opens the gate for T_e = 10 samples from its own sample.
    np.testing.assert_array_equal(np.flatnonzero(gate), np.arange(13, 25))


@settings(derandomize=True, max_examples=60, deadline=None)
@given(
    onsets=st.lists(st.floats(0.0, 0.5), min_size=1, max_size=8, unique=True),
    width_ms=st.floats(0.01, 3.0),
    sample_dt=st.sampled_from([1e-4, 2e-4, 5e-4, 1e-3]),
)
def test_every_pulse_lands_on_its_first_sample_at_or_after_its_onset(onsets, width_ms, sample_dt):
    onsets = sorted(onsets)
    n = round(0.6 / sample_dt)
    train = pp.PulseTrain(tuple(onsets), width_ms)
    samples = train.samples(n, sample_dt)
    width = max(1, round(width_ms * 1e-3 / sample_dt))
    expected = np.zeros(n)
    for onset in onsets:
        k = math.ceil(onset / sample_dt - 1e-9)
        assert k * sample_dt >= onset - 1e-9 and (k - 1) * sample_dt < onset
        expected[k : k + width] = 1.0
    np.testing.assert_array_equal(samples, expected)
    # The gate is on exactly where a pulse sample lies less than T_e back.
    window = round(EXCITATION_S / sample_dt)
    on = np.flatnonzero(samples)
    gate = np.zeros(n, dtype=bool)
    for k in on:
        gate[k : k + window] = True
    np.testing.assert_array_equal(train.gate(n, sample_dt), gate.astype(float))


def test_tetanus_pulse_count_and_times_are_dmcs():
    """DMC's ``Stimulus-Tetanus .1,275,.2,.081``: floor(275 x 0.081) = 22 pulses (docs/ddf.md)."""
    assert pp.tetanus_pulses(275.0, 0.081) == 22
    protocol = pp.tetanus(45.0, 50.0, 0.1, stim_on=0.02, pulse_width_ms=0.2, relaxation_s=0.05)
    onsets = np.flatnonzero(np.diff(np.concatenate([[0.0], protocol.stimulation])) > 0)
    # 5 pulses every 20 ms from 20 ms, each opening the gate for 10 ms.
    np.testing.assert_array_equal(onsets, [20, 40, 60, 80, 100])
    assert protocol.stimulation.sum() == 5 * 10
    assert np.all(protocol.l_m == 45.0) and protocol.time[-1] == pytest.approx(0.17)


# --- work-loop protocol ------------------------------------------------------------------


def test_sine_work_loop_is_the_stated_sine(params):
    loop = pp.WorkLoop(frequency_Hz=5.0, amplitude_mm=1.5, cycles=3, rest_before_s=0.05)
    protocol = pp.work_loop(loop, muscle=params.muscle)
    t = protocol.time
    mean = float(optimum_mtc_length(params.muscle))
    inside = (t >= 0.05) & (t <= 0.05 + 3 / 5.0)
    expected = np.where(inside, mean + 1.5 * np.sin(2 * np.pi * 5.0 * (t - 0.05)), mean)
    np.testing.assert_allclose(protocol.l_m, expected, atol=1e-12)
    # Zero at L_mean going into lengthening, as DMC's Sine Wave; amplitude zero to peak.
    k0 = round(0.05 / SAMPLE_DT)
    assert protocol.l_m[k0] == pytest.approx(mean) and protocol.l_m[k0 + 1] > mean
    assert np.ptp(protocol.l_m) == pytest.approx(2 * 1.5)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(
    fraction=st.floats(0.05, 0.95),
    frequency=st.sampled_from([2.0, 4.0, 5.0, 8.0, 10.0]),
    phase=st.floats(0.0, 0.99),
    pulses=st.integers(0, 4),
)
def test_sawtooth_and_phase_as_defined(fraction, frequency, phase, pulses):
    """The sawtooth lengthens for ``fraction`` of each cycle (to the two corner samples), peaks at
    ``L_mean + A`` and ``L_mean - A``; the first pulse of each cycle starts at the first sample
    at or after ``rest + (c + phase) / f``: the ``stim_phase_cycle`` the importer reads."""
    loop = pp.WorkLoop(
        frequency_Hz=frequency,
        amplitude_mm=2.0,
        cycles=2,
        waveform="sawtooth",
        lengthening_fraction=fraction,
        phase=phase,
        pulses_per_cycle=pulses,
        pulse_rate_Hz=400.0,
        l_m_mean=40.0,
    )
    protocol = pp.work_loop(loop, sample_dt=SAMPLE_DT)
    per_cycle = 1 / (frequency * SAMPLE_DT)
    b = pp.cycle_boundaries(loop, SAMPLE_DT)
    for c in range(loop.cycles):
        steps = np.diff(protocol.l_m[b[c] : b[c + 1] + 1])
        assert abs(np.sum(steps > 0) - fraction * per_cycle) <= 2.0
    assert protocol.l_m.max() == pytest.approx(42.0, abs=2.0 * 4 / (fraction * per_cycle))
    assert protocol.l_m.min() == pytest.approx(38.0, abs=2.0 * 4 / ((1 - fraction) * per_cycle))
    first = np.flatnonzero(np.diff(np.concatenate([[0.0], protocol.stimulation])) > 0)
    if pulses == 0:
        assert first.size == 0
        return
    for c in range(loop.cycles):
        onset = loop.rest_before_s + (c + phase) / frequency
        assert math.ceil(onset / SAMPLE_DT - 1e-9) in first.tolist()
    assert ((first[0] * SAMPLE_DT - loop.rest_before_s) * frequency) % 1.0 == pytest.approx(
        phase, abs=SAMPLE_DT * frequency
    )


BAD_FIELDS = [
    ("frequency_Hz", 0.0),
    ("frequency_Hz", float("nan")),
    ("amplitude_mm", -1.0),
    ("cycles", 0),
    ("cycles", 2.5),
    ("waveform", "square"),
    ("lengthening_fraction", 1.0),
    ("phase", 1.0),
    ("phase", -0.1),
    ("pulses_per_cycle", -1),
    ("pulse_rate_Hz", 0.0),
    ("pulse_width_ms", float("inf")),
    ("rest_before_s", -0.1),
    ("l_m_mean", 0.0),
]


@pytest.mark.parametrize(("field", "value"), BAD_FIELDS)
def test_a_bad_work_loop_field_is_named_in_one_line(field, value):
    with pytest.raises(ProtocolError) as info:
        pp.WorkLoop(**{field: value})
    message = str(info.value)
    assert field in message and "\n" not in message


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    field=st.sampled_from([f for f, _ in BAD_FIELDS]),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 0), st.text(max_size=3)
    ),
)
def test_any_work_loop_is_valid_or_refused_naming_its_field(field, value):
    """Whatever value a field gets, the loop is either built with it or refused by one line
    that names the field (never another exception)."""
    try:
        pp.WorkLoop(**{field: value})
    except ProtocolError as exc:
        assert field in str(exc) and "\n" not in str(exc)


def test_a_train_longer_than_a_cycle_is_refused():
    with pytest.raises(ProtocolError, match="pulses_per_cycle 10 at 100 Hz last"):
        pp.WorkLoop(frequency_Hz=20.0, pulses_per_cycle=10, pulse_rate_Hz=100.0)


# --- the muscle driven by them -----------------------------------------------------------


@pytest.fixture(scope="module")
def contractions(params):
    """A twitch and tetani of 20 Hz and 150 Hz for 0.3 s at the optimum MTC length, padded with
    rest to one length (551 samples, the shape of test_workloop_cli's tetanus) so that one
    compiled simulation serves all three."""
    muscle = params.muscle
    protocols = [
        pp.twitch(None, muscle=muscle),
        pp.tetanus(None, 20.0, 0.3, muscle=muscle),
        pp.tetanus(None, 150.0, 0.3, muscle=muscle),
    ]
    n = max(len(p.time) for p in protocols)
    batch = mj.stack([pp.pad_with_rest(p, n) for p in protocols])
    traces = [mj.simulate("h", params, pp.pad_with_rest(p, n), dt=TETANUS_DT) for p in protocols]
    assert all(mj.solver_status(trace).converged for trace in traces)
    return batch, np.array([t.F for t in traces]), np.array([t.Q for t in traces])


def test_twitch_peaks_well_below_the_fused_tetanus(params, contractions):
    """One pulse opens the gate for T_e, so ``q`` peaks at ``1 - exp(-T_e / tau_rise)`` and the
    CE force, at most ``Q F_o F_i`` while the CE shortens against the SEE, stays below that
    fraction of the fused tetanus, whose ``Q`` reaches 1."""
    _, force, active = contractions
    m = params.muscle
    q_twitch = 1 - math.exp(-EXCITATION_S / m.tau_rise)
    assert active[0].max() == pytest.approx(m.Q_min + (1 - m.Q_min) * q_twitch, rel=1e-3)
    assert active[2].max() == pytest.approx(1.0, abs=1e-6)
    assert force[0].max() < q_twitch * force[2].max()


def test_slow_train_is_unfused_and_fast_train_fused(params, contractions):
    """At 20 Hz the gate closes for ``1/20 - T_e`` = 40 ms between pulses, in which ``q``
    decays to ``exp(-0.04 / tau_decay)`` (26 %) of itself: the force must fall between pulses,
    a ripple. At 150 Hz the pulses are closer than ``T_e``: the gate is unbroken, ``Q`` rises
    monotonically, and so does the isometric force, up to its plateau: no ripple."""
    batch, force, _ = contractions
    m = params.muscle
    stim = np.asarray(batch.stimulation)
    on = np.flatnonzero(stim[2])
    assert np.all(stim[2, on[0] : on[-1] + 1] == 1.0)
    train = slice(on[0], on[-1] + 2)
    assert np.all(np.diff(force[2, train]) >= -1e-9 * m.F_o)
    # 20 Hz: in each of the last three inter-pulse intervals of the train, the force falls by
    # more than a tenth of its peak (q itself falls to 26 %).
    onsets = np.flatnonzero(np.diff(np.concatenate([[0.0], stim[1]])) > 0)
    assert math.exp(-(1 / 20.0 - EXCITATION_S) / m.tau_decay) < 0.3
    for k0, k1 in zip(onsets[-4:-1], onsets[-3:], strict=True):
        interval = force[1, k0:k1]
        assert interval.max() - interval[-1] > 0.1 * interval.max()


def _trapezoid_bound(loop: pp.WorkLoop, muscle, sample_dt: float) -> float:
    """Error bound of the trapezoidal work of a spring ``F = g(L)`` over one cycle: on each
    monotone leg ``|err| <= (leg) h^2 max|g''| / 12`` with ``h`` the largest length step per
    sample, ``2 pi f A sample_dt`` for a sine; the legs span ``4 A``, in metres. ``g''`` by
    central differences of the PEE law over the loop's range."""
    mean = float(optimum_mtc_length(muscle))
    lengths = np.linspace(mean - loop.amplitude_mm, mean + loop.amplitude_mm, 201)
    d = 1e-3
    g2 = (
        np.abs(
            np.asarray(pee_force(muscle, lengths + d))
            - 2 * np.asarray(pee_force(muscle, lengths))
            + np.asarray(pee_force(muscle, lengths - d))
        )
        / (d * 1e-3) ** 2
    )
    h = 2 * math.pi * loop.frequency_Hz * loop.amplitude_mm * sample_dt * 1e-3
    return 4 * loop.amplitude_mm * 1e-3 * h**2 * g2.max() / 12


def test_passive_loop_with_no_activation_does_no_work_but_the_ce_floor_loses(params):
    """With ``Q_min`` = 0 and no pulse the MTC force is the PEE's, a function of the MTC length
    alone (a non-linear spring: zero net work per cycle, here to the trapezoid error of the
    1 ms step), plus the SEE carrying the CE's floor force ``ACTIVE_FLOOR F_o F_v`` (elements.py;
    it keeps the CE length determined), a weak damper: its work is negative and at most that
    force over the ``4 A`` path of a cycle. The brief expected zero CE force; the floor is why
    the total is not zero."""
    muscle = params.muscle._replace(Q_min=0.0)
    passive = params._replace(muscle=muscle)
    loop = pp.WorkLoop(frequency_Hz=5.0, amplitude_mm=1.0, cycles=2, phase=0.25, pulses_per_cycle=0)
    protocol = pp.work_loop(loop, muscle=muscle)
    assert len(protocol.time) == len(pp.work_loop(LOOP, muscle=muscle).time)
    trace = mj.simulate("h", passive, protocol, dt=LOOP_DT)
    assert mj.solver_status(trace).converged
    assert np.all(np.asarray(trace.Q) == 0.0)
    b = pp.cycle_boundaries(loop, SAMPLE_DT)
    tolerance = _trapezoid_bound(loop, muscle, SAMPLE_DT)
    v_peak = 2 * math.pi * loop.frequency_Hz * loop.amplitude_mm / muscle.l_oce
    floor = ACTIVE_FLOOR * muscle.F_o * float(force_velocity(muscle, v_peak))
    assert np.asarray(trace.F_see).max() <= floor * (1 + 1e-6)
    for c in range(loop.cycles):
        cycle = slice(b[c], b[c + 1] + 1)
        length = protocol.l_m[cycle]
        pee = loop_work_J(length, np.asarray(trace.F_pee)[cycle])
        see = loop_work_J(length, np.asarray(trace.F_see)[cycle])
        assert abs(pee) <= tolerance
        assert -floor * 4 * loop.amplitude_mm * 1e-3 <= see < 0
        total = pp.analyze_simulated(loop, protocol, trace.F).cycles[c].work_J
        assert total == pytest.approx(pee + see, abs=1e-15)


@pytest.fixture(scope="module")
def phased(params):
    """The loop stimulated from the start of shortening (phase 0.25) and of lengthening
    (0.75), in one vmapped call."""
    loops = [LOOP, pp.WorkLoop(**{**LOOP.__dict__, "phase": 0.75})]
    return loops, pp.workloop_sweep("h", params, loops, dt=LOOP_DT)


def test_phase_turns_the_work_from_positive_to_negative(phased):
    """Josephson (1985): a muscle does positive work when its force is higher while it shortens
    than while it lengthens. Stimulated as shortening starts (a quarter cycle in, past the
    peak), its active force falls in the shortening half: positive net work every cycle;
    stimulated as lengthening starts (three quarters in), in the lengthening half: negative."""
    _, result = phased
    assert result.status.converged
    shortening, lengthening = ([c.work_J for c in a.cycles] for a in result.analyses)
    assert all(w > 0 for w in shortening) and all(w < 0 for w in lengthening)
    for a in result.analyses:
        for c in a.cycles:
            assert c.net_power_W == pytest.approx(c.work_J * LOOP.frequency_Hz)


def test_vmapped_sweep_equals_separate_simulations_and_padding_changes_no_cycle(params, phased):
    """Each loop of the batch against its own simulation; and a 10 Hz loop (401 samples),
    padded with rest to the 5 Hz loop's 601 in a batch with it, against its own unpadded
    simulation: the same force on its samples, so the same work per cycle."""
    loops, result = phased
    for i, (loop, analysis) in enumerate(zip(loops, result.analyses, strict=True)):
        protocol = pp.work_loop(loop, muscle=params.muscle)
        alone = mj.simulate("h", params, protocol, dt=LOOP_DT)
        np.testing.assert_allclose(np.asarray(result.traces.F)[i], alone.F, rtol=1e-12, atol=0)
        alone_work = [c.work_J for c in pp.analyze_simulated(loop, protocol, alone.F).cycles]
        assert [c.work_J for c in analysis.cycles] == pytest.approx(alone_work, rel=1e-12)
    fast = pp.WorkLoop(**{**LOOP.__dict__, "frequency_Hz": 10.0})
    mixed = pp.workloop_sweep("h", params, [LOOP, fast], dt=LOOP_DT)
    protocol = mixed.protocols[1]
    assert len(protocol.time) == 401 and np.asarray(mixed.traces.F).shape == (2, 601)
    # The padding is rest: the last length held, no stimulation.
    np.testing.assert_array_equal(np.asarray(mixed.traces.l_m)[1, 400:], protocol.l_m[-1])
    np.testing.assert_array_equal(np.asarray(mixed.traces.stimulation)[1, 400:], 0.0)
    alone = mj.simulate("h", params, protocol, dt=LOOP_DT)
    np.testing.assert_allclose(np.asarray(mixed.traces.F)[1, :401], alone.F, rtol=1e-12, atol=0)
    alone_work = [c.work_J for c in pp.analyze_simulated(fast, protocol, alone.F).cycles]
    assert [c.work_J for c in mixed.analyses[1].cycles] == pytest.approx(alone_work, rel=1e-12)
