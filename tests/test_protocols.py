"""Protocols: ramps, the built-in length and stimulation traces, validation, and batching."""

import math

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.activation import EXCITATION_S, excitation_gate
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.protocols import PULSE_RATE_HZ


@pytest.fixture(scope="module")
def optimum():
    """The default mid-ramp MTC length: the optimum MTC length of the rat GM set (mm)."""
    return float(optimum_mtc_length(mj.load_params("rat_gm", model="h").muscle))


def _good():
    t = np.arange(5) * 1e-3
    return t, np.full(5, 45.0), np.array([0.0, 1.0, 1.0, 0.5, 0.0])


# --- Ramp --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("velocity", "amplitude"), [(-40.0, 4.0), (-20.0, 4.0), (8.0, 2.0)])
def test_ramp_of_amplitude_gives_duration(velocity, amplitude):
    ramp = mj.Ramp.of(velocity, amplitude=amplitude)
    assert ramp.velocity == velocity
    assert ramp.duration == pytest.approx(amplitude / abs(velocity), rel=1e-12)
    assert ramp.amplitude == pytest.approx(amplitude, rel=1e-12)


def test_ramp_of_duration_and_options():
    ramp = mj.Ramp.of(-27.0, duration=0.2, after=0.3)
    assert (ramp.duration, ramp.after, ramp.start) == (0.2, 0.3, 0.1)
    assert mj.Ramp.of(-27.0).duration == 0.1


def test_ramp_times():
    ramp = mj.Ramp(-27.0)
    assert ramp.end == pytest.approx(0.2)
    assert ramp.mid == pytest.approx(0.15)
    assert ramp.stim_off == pytest.approx(0.25)
    assert ramp.t_end == pytest.approx(0.35)
    assert ramp.amplitude == pytest.approx(2.7)


def test_ramp_of_both_duration_and_amplitude():
    with pytest.raises(mj.ProtocolError, match="not both"):
        mj.Ramp.of(-27.0, duration=0.1, amplitude=2.7)


def test_ramp_of_amplitude_with_zero_velocity():
    with pytest.raises(mj.ProtocolError, match="non-zero velocity"):
        mj.Ramp.of(0.0, amplitude=2.0)


@pytest.mark.parametrize("amplitude", [0.0, -1.0, math.nan])
def test_ramp_of_bad_amplitude(amplitude):
    with pytest.raises(mj.ProtocolError, match="amplitude must be positive"):
        mj.Ramp.of(-27.0, amplitude=amplitude)


@pytest.mark.parametrize("duration", [-0.1, 0.0])
def test_ramp_non_positive_duration(duration):
    with pytest.raises(mj.ProtocolError, match="duration must be positive"):
        mj.Ramp(-27.0, duration=duration)


@pytest.mark.parametrize("velocity", [math.nan, math.inf])
def test_ramp_non_finite_velocity(velocity):
    with pytest.raises(mj.ProtocolError, match="velocity must be a finite number"):
        mj.Ramp(velocity)


def test_ramp_negative_after_period():
    with pytest.raises(mj.ProtocolError, match="after-period"):
        mj.Ramp(-27.0, after=-0.01)


def test_ramp_stimulation_after_ramp_start():
    with pytest.raises(mj.ProtocolError, match="stimulation onset"):
        mj.Ramp(-27.0, stim_on=0.12)


# --- isokinetic --------------------------------------------------------------------------------


def test_isokinetic_shortening_ramp(optimum):
    ramp = mj.Ramp(-27.0)
    p = mj.isokinetic(ramp)
    t, l_m = p.time, p.l_m
    assert p.sample_dt == 1e-3
    assert len(t) == len(l_m) == len(p.stimulation) == 351
    assert t[0] == 0.0
    assert t[-1] == pytest.approx(0.35)

    k = np.arange(351)  # sample k is at k ms
    before, during, after = k <= 100, (k > 100) & (k < 200), k >= 200
    np.testing.assert_array_equal(l_m[before], l_m[0])
    np.testing.assert_array_equal(l_m[after], l_m[-1])
    assert l_m[0] - l_m[-1] == pytest.approx(2.7, rel=1e-9)

    slope = np.diff(l_m) / p.sample_dt  # slope[j] over [t_j, t_j+1]
    np.testing.assert_allclose(slope[100:200], -27.0, rtol=1e-9)
    np.testing.assert_allclose(slope[:100], 0.0, atol=1e-9)
    np.testing.assert_allclose(slope[200:], 0.0, atol=1e-9)
    assert during.sum() == 99

    assert l_m[150] == pytest.approx(optimum, abs=1e-9)
    assert l_m[0] == pytest.approx(optimum + 1.35, abs=1e-9)

    expected = ((k >= 50) & (k < 250)).astype(float)
    np.testing.assert_array_equal(p.stimulation, expected)


def test_isokinetic_stretch_ramp_and_own_centre():
    p = mj.isokinetic(mj.Ramp(8.0), l_m_mid=40.0)
    assert p.l_m[150] == pytest.approx(40.0)
    assert p.l_m[-1] - p.l_m[0] == pytest.approx(0.8)
    np.testing.assert_allclose(np.diff(p.l_m)[100:200] / p.sample_dt, 8.0, rtol=1e-9)


def test_isokinetic_padding():
    p = mj.isokinetic(mj.Ramp(-27.0), t_end=0.5)
    assert len(p.time) == 501
    np.testing.assert_array_equal(p.stimulation[250:], 0.0)
    with pytest.raises(mj.ProtocolError, match="before the ramp"):
        mj.isokinetic(mj.Ramp(-27.0), t_end=0.3)


def test_isokinetic_to_non_positive_length():
    with pytest.raises(mj.ProtocolError, match="non-positive length"):
        mj.isokinetic(mj.Ramp(-27.0), l_m_mid=1.0)


def test_pulse_train_gate_matches_plain_gate():
    ramp = mj.Ramp(-27.0)
    dt = 1e-4
    pulsed = mj.isokinetic(ramp, pulses=True, sample_dt=dt)
    plain = mj.isokinetic(ramp, sample_dt=dt)
    assert len(pulsed.time) == len(plain.time) == 3501
    np.testing.assert_array_equal(pulsed.l_m, plain.l_m)
    assert set(np.unique(pulsed.stimulation)) <= {0.0, 1.0}

    interval = 1.0 / PULSE_RATE_HZ
    differ = pulsed.time[pulsed.stimulation != plain.stimulation]
    assert np.all(np.abs(differ - ramp.stim_off) <= interval + 1e-9), differ

    # At onset the two agree exactly: off before 0.05 s, on from its first sample.
    onset = round(ramp.stim_on / dt)
    assert pulsed.stimulation[onset - 1] == 0.0
    assert pulsed.stimulation[onset] == 1.0
    np.testing.assert_array_equal(
        pulsed.stimulation[: onset + 200], plain.stimulation[: onset + 200]
    )
    # On through the whole stimulation but its last inter-pulse interval, off after its end.
    last = round((ramp.stim_off - interval) / dt)
    np.testing.assert_array_equal(pulsed.stimulation[onset:last], 1.0)
    np.testing.assert_array_equal(pulsed.stimulation[round((ramp.stim_off + interval) / dt) :], 0.0)


def test_pulse_train_needs_fine_sampling():
    with pytest.raises(mj.ProtocolError, match=r"0\.5 ms"):
        mj.isokinetic(mj.Ramp(-27.0), pulses=True, sample_dt=1e-3)


def test_excitation_gate_by_hand():
    # 1 ms samples, 4 ms excitation: a 4-sample window; each pulse keeps the gate on for 4 samples.
    pulses = np.array([0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.4, 0.6, 0])
    gate = excitation_gate(pulses, 1e-3, 4e-3)
    expected = [0, 1, 1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0, 1, 1]
    np.testing.assert_array_equal(gate, np.array(expected, dtype=float))
    # Pulses at the window's spacing give an unbroken gate.
    train = np.zeros(20)
    train[2::4] = 1.0
    gate = excitation_gate(train, 1e-3, 4e-3)
    np.testing.assert_array_equal(gate, np.r_[np.zeros(2), np.ones(18)])
    # A pulse of three samples keeps it on for 3 + 4 - 1 samples.
    gate = excitation_gate(np.r_[0.0, 1, 1, 1, np.zeros(8)], 1e-3, 4e-3)
    np.testing.assert_array_equal(gate, np.r_[0.0, np.ones(6), np.zeros(5)])
    with pytest.raises(ValueError, match="one-dimensional"):
        excitation_gate(np.zeros((2, 3)), 1e-3, 4e-3)
    with pytest.raises(ValueError, match="excitation time must be positive"):
        excitation_gate(np.zeros(3), 1e-3, 0.0)


def test_one_pulse_opens_the_gate_for_the_excitation_time():
    """A twitch's single pulse at 0.1 ms sampling gives a gate of T_e = 10 ms exactly; a 300 Hz
    train of four pulses one from its first pulse to T_e after its last."""
    dt = 1e-4
    single = np.zeros(400)
    single[50:52] = 1.0
    gate = excitation_gate(single, dt)
    assert gate.sum() * dt == pytest.approx(EXCITATION_S + dt)
    assert np.flatnonzero(gate)[0] == 50
    train = np.zeros(800)
    onsets = 50 + np.round(np.arange(4) / 300.0 / dt).astype(int)
    train[onsets] = 1.0
    gate = excitation_gate(train, dt)
    on = np.flatnonzero(gate)
    assert on[0] == onsets[0] and on[-1] == onsets[-1] + round(EXCITATION_S / dt) - 1
    assert gate[on[0] : on[-1] + 1].all()


# --- other builders ----------------------------------------------------------------------------


def test_isometric_reference_holds_final_length():
    ramp = mj.Ramp(-27.0)
    p = mj.isokinetic(ramp)
    ref = mj.isometric_reference(ramp, p)
    np.testing.assert_array_equal(ref.l_m, np.full(351, p.l_m[-1]))
    np.testing.assert_array_equal(ref.stimulation, p.stimulation)
    np.testing.assert_array_equal(ref.time, p.time)
    assert ref.sample_dt == p.sample_dt
    assert ref.l_m[0] != p.l_m[0]


def test_isometric():
    p = mj.isometric(46.0)
    np.testing.assert_array_equal(p.l_m, 46.0)
    assert len(p.time) == 351
    np.testing.assert_array_equal(p.stimulation, ((np.arange(351) >= 50) & (np.arange(351) < 250)))
    with pytest.raises(mj.ProtocolError, match="must be positive"):
        mj.isometric(-1.0)
    with pytest.raises(mj.ProtocolError, match="stimulation window"):
        mj.isometric(46.0, stim_on=0.3, stim_off=0.2)


def test_stretch_shortening(optimum):
    p = mj.stretch_shortening(20.0, 2.0)
    l_m = p.l_m
    start = l_m[0]
    assert start == pytest.approx(optimum - 1.0, abs=1e-9)
    assert l_m.max() - start == pytest.approx(2.0, abs=1e-9)
    assert l_m[-1] == pytest.approx(start, abs=1e-9)
    # Up over 0.1-0.2 s at 20 mm/s, straight back down over 0.2-0.3 s.
    k_top = int(np.argmax(l_m))
    assert k_top == 200
    slope = np.diff(l_m) / p.sample_dt
    np.testing.assert_allclose(slope[100:200], 20.0, rtol=1e-9)
    np.testing.assert_allclose(slope[200:300], -20.0, rtol=1e-9)
    np.testing.assert_allclose(slope[300:], 0.0, atol=1e-9)
    # Stimulation from 0.05 s to the end of the 0.05 s after-period (0.35 s).
    k = np.arange(len(l_m))
    assert len(l_m) == 451
    np.testing.assert_array_equal(p.stimulation, ((k >= 50) & (k < 350)).astype(float))


@pytest.mark.parametrize(("velocity", "amplitude"), [(0.0, 2.0), (20.0, 0.0), (math.nan, 2.0)])
def test_stretch_shortening_bad_input(velocity, amplitude):
    with pytest.raises(mj.ProtocolError, match="stretch-shortening"):
        mj.stretch_shortening(velocity, amplitude)


# --- make_protocol -----------------------------------------------------------------------------


def test_make_protocol_accepts_good_traces():
    t, l_m, s = _good()
    p = mj.make_protocol(list(t), list(l_m), list(s))
    np.testing.assert_array_equal(p.time, t)
    np.testing.assert_array_equal(p.l_m, l_m)
    np.testing.assert_array_equal(p.stimulation, s)
    assert p.sample_dt == 1e-3
    assert mj.make_protocol(t * 0.5, l_m, s).sample_dt == 5e-4


def test_make_protocol_mismatched_lengths():
    t, l_m, s = _good()
    with pytest.raises(mj.ProtocolError, match="differ in length"):
        mj.make_protocol(t, l_m[:4], s)


def test_make_protocol_nan_length():
    t, l_m, s = _good()
    l_m[2] = np.nan
    with pytest.raises(mj.ProtocolError, match="l_m: NaN or inf at sample 2"):
        mj.make_protocol(t, l_m, s)


def test_make_protocol_inf_stimulation():
    t, l_m, s = _good()
    s[1] = np.inf
    with pytest.raises(mj.ProtocolError, match="stimulation: NaN or inf at sample 1"):
        mj.make_protocol(t, l_m, s)


def test_make_protocol_non_increasing_time():
    t, l_m, s = _good()
    t[3] = t[2]
    with pytest.raises(mj.ProtocolError, match="time: not increasing at sample 3"):
        mj.make_protocol(t, l_m, s)
    with pytest.raises(mj.ProtocolError, match="not increasing"):
        mj.make_protocol(t[::-1], l_m, s)


def test_make_protocol_non_uniform_time():
    t, l_m, s = _good()
    t[4] += 0.5e-3
    with pytest.raises(mj.ProtocolError, match="not uniformly sampled at sample 4"):
        mj.make_protocol(t, l_m, s)


@pytest.mark.parametrize("value", [1.5, -0.1])
def test_make_protocol_stimulation_outside_unit_interval(value):
    t, l_m, s = _good()
    s[2] = value
    with pytest.raises(mj.ProtocolError, match=r"stimulation.*outside \[0, 1\]"):
        mj.make_protocol(t, l_m, s)


@pytest.mark.parametrize("value", [-45.0, 0.0])
def test_make_protocol_non_positive_length(value):
    t, l_m, s = _good()
    l_m[1] = value
    with pytest.raises(mj.ProtocolError, match="non-positive MTC length at sample 1"):
        mj.make_protocol(t, l_m, s)


def test_make_protocol_single_sample():
    with pytest.raises(mj.ProtocolError, match="at least two samples"):
        mj.make_protocol([0.0], [45.0], [0.0])


def test_make_protocol_two_dimensional():
    t, l_m, s = _good()
    with pytest.raises(mj.ProtocolError, match="l_m: must be one-dimensional"):
        mj.make_protocol(t, np.stack([l_m, l_m]), s)


def test_make_protocol_not_numeric():
    t, l_m, _ = _good()
    with pytest.raises(mj.ProtocolError, match="stimulation: not numeric"):
        mj.make_protocol(t, l_m, ["on"] * 5)


# --- batches and the paper's protocols ---------------------------------------------------------


def test_stack_equal_protocols():
    ps = [mj.isokinetic(mj.Ramp(v)) for v in (-27.0, 8.0)]
    batch = mj.stack(ps)
    assert batch.l_m.shape == (2, 351)
    np.testing.assert_array_equal(batch.l_m[1], ps[1].l_m)
    assert batch.sample_dt == 1e-3


def test_stack_different_lengths():
    short = mj.isokinetic(mj.Ramp(-27.0))
    long = mj.isokinetic(mj.Ramp(-27.0, after=0.1))
    assert len(short.time) != len(long.time)
    with pytest.raises(mj.ProtocolError, match="same sample rate and length"):
        mj.stack([short, long])
    with pytest.raises(mj.ProtocolError, match="nothing to stack"):
        mj.stack([])


def test_unknown_paper_protocol():
    with pytest.raises(mj.ProtocolError, match="unknown paper protocol 'fig9'"):
        mj.paper_ramps("fig9")


@pytest.mark.parametrize("figure", ["fig2", "fig3", "fig4", "fig5a", "fig5b"])
def test_every_paper_ramp_builds(figure, optimum):
    ramps = mj.paper_ramps(figure)
    assert ramps
    for label, ramp in ramps.items():
        p = mj.isokinetic(ramp)
        assert len(p.time) == round(ramp.t_end / 1e-3) + 1, label
        assert p.l_m[-1] - p.l_m[0] == pytest.approx(ramp.velocity * ramp.duration), label
        assert p.l_m[round(ramp.mid / 1e-3)] == pytest.approx(optimum, abs=1e-9), label
        ref = mj.isometric_reference(ramp, p)
        np.testing.assert_array_equal(ref.l_m, p.l_m[-1])


def test_paper_fig4_ramps_cover_4_mm():
    durations = sorted(r.duration for r in mj.paper_ramps("fig4").values())
    assert durations == pytest.approx([0.1, 0.2])
    for r in mj.paper_ramps("fig4").values():
        assert r.amplitude == pytest.approx(4.0)


def test_simulate_dt_must_divide_sample_interval(default_params):
    p = mj.isokinetic(mj.Ramp(-27.0))
    with pytest.raises(mj.ProtocolError, match="must divide the protocol's sample interval"):
        mj.simulate("h", default_params["h"], p, dt=3e-4)
    with pytest.raises(mj.ProtocolError, match="dt must be positive"):
        mj.simulate("h", default_params["h"], p, dt=0.0)


def test_isokinetic_from_a_given_start_length():
    proto = mj.isokinetic(mj.Ramp(-20.0), l_m_start=48.0)
    assert proto.l_m[0] == pytest.approx(48.0)
    assert proto.l_m[-1] == pytest.approx(48.0 - 2.0)
    with pytest.raises(mj.ProtocolError, match="not both"):
        mj.isokinetic(mj.Ramp(-20.0), l_m_start=48.0, l_m_mid=47.0)
