"""The seven findings of the paper (model spec §7), each on the default parameter sets, the
point at which the paper reads the isokinetic force (the CE at ``l_oce``), and each finding's
criterion at the paper's own number."""

from types import SimpleNamespace

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.paper import findings
from muscle_jax.paper.runs import RampRun, ce_length_from_force, optimum_crossing

FIG3 = list(mj.paper_ramps("fig3").values())
FIG4 = list(mj.paper_ramps("fig4").values())


def _fo(params):
    return params.muscle.F_o


@pytest.fixture(scope="module")
def fig3(default_params):
    return {m: mj.isokinetic_sweep(m, default_params[m], FIG3).rows for m in ("h", "mh", "ed")}


H_RAMPS = [mj.Ramp(-60.0, after=0.3), mj.Ramp(-27.0, after=0.3), mj.Ramp(8.0, after=0.3)]


@pytest.fixture(scope="module")
def hill_ramps(default_params):
    res = mj.isokinetic_sweep("h", default_params["h"], H_RAMPS)
    return [np.asarray(res.traces.F[i] - res.references.F[i]) for i in range(len(H_RAMPS))]


def test_1_hill_settles_on_the_isometric_force_and_stays(hill_ramps, default_params):
    """H: from 150 ms after a ramp to the end of stimulation, force is within 1 % F_o of the
    isometric force at the new length."""
    for r, diff in zip(H_RAMPS, hill_ramps, strict=True):
        settled = slice(round((r.end + 0.15) / 1e-3), round(r.stim_off / 1e-3) + 1)
        assert np.max(np.abs(diff[settled])) < 0.01 * _fo(default_params["h"]), r


@pytest.mark.xfail(
    strict=True,
    reason="not reproduced with the rat GM elements: H's return time constant (CE force-velocity "
    "slope against SEE stiffness) is 23 ms after shortening and 45 ms after stretch "
    "(findings.return_time_constants; docs/reproduce.md)",
)
def test_1_hill_returns_within_50_ms(hill_ramps, default_params):
    """The paper's claim: within about 50 ms of the ramp, H's force is back at the isometric force
    (within 1 % F_o) and stays there."""
    for r, diff in zip(H_RAMPS, hill_ramps, strict=True):
        after = slice(round((r.end + 0.05) / 1e-3), round(r.stim_off / 1e-3) + 1)
        assert np.max(np.abs(diff[after])) < 0.01 * _fo(default_params["h"]), r


def test_1_return_time_constant_is_the_force_velocity_slope_against_the_see(default_params):
    """Eqs 1 and 4 by hand: concentric slope of Hill's curve at v = 0, (1 + k) / (k v_max) F_o
    per l_oce/s; eccentric slope (c_ec - 1) / b_ec; SEE stiffness u s (l_see - l_osee)^(u - 1)
    at F_o."""
    p = default_params["h"]
    m = p.muscle
    stretch = (m.F_o / m.see_s) ** (1 / m.see_u)
    stiffness = m.see_u * m.see_s * stretch ** (m.see_u - 1)
    co = (1 + m.fv_k) / (m.fv_k * m.fv_vmax) * m.F_o / m.l_oce / stiffness
    ec = (m.fv_c_ec - 1) / m.fv_b_ec * m.F_o / m.l_oce / stiffness
    tau = findings.return_time_constants(p)
    assert tau["co"] == pytest.approx(co, rel=1e-6)
    assert tau["ec"] == pytest.approx(ec, rel=1e-6)


@pytest.mark.parametrize("model", ["mh", "ed"])
def test_2_shortening_depresses_and_stretch_enhances(model, fig3, default_params):
    fo = _fo(default_params[model])
    for row in fig3[model]:
        change = row.force_after_N - row.force_isometric_after_N
        if row.velocity_mm_s < 0:
            assert change < -0.03 * fo, row
        else:
            assert change > 0.03 * fo, row


def test_2_hill_shows_neither(default_params):
    p = default_params["h"]
    rows = mj.isokinetic_sweep("h", p, [mj.Ramp(v, after=0.3) for v in (-27.0, 8.0)]).rows
    for row in rows:
        assert abs(row.force_after_N - row.force_isometric_after_N) < 0.01 * _fo(p)


@pytest.mark.parametrize("model", ["mh", "ed"])
def test_3_history_grows_with_amplitude(model, default_params):
    p = default_params[model]
    shortening = [mj.Ramp.of(-27.0, amplitude=a) for a in (1.0, 2.0, 3.0)]
    stretch = [mj.Ramp.of(8.0, amplitude=a) for a in (0.4, 0.8, 1.2)]
    rows = mj.isokinetic_sweep(model, p, shortening + stretch).rows
    change = [r.force_after_N - r.force_isometric_after_N for r in rows]
    depression, enhancement = -np.array(change[:3]), np.array(change[3:])
    assert np.all(np.diff(depression) > 0.005 * _fo(p)), depression
    assert np.all(np.diff(enhancement) > 0.005 * _fo(p)), enhancement


def _fig4_depression(model, params):
    rows = mj.isokinetic_sweep(model, params, FIG4).rows
    return [r.force_isometric_after_N - r.force_after_N for r in rows]  # fast (40), slow (20)


def test_4_mh_depresses_less_after_fast_short_shortening(default_params):
    fast, slow = _fig4_depression("mh", default_params["mh"])
    assert 0 < fast < slow, (fast, slow)


def test_4_ed_depresses_more_after_fast_short_shortening(default_params):
    fast, slow = _fig4_depression("ed", default_params["ed"])
    assert fast > slow > 0, (fast, slow)


@pytest.fixture(scope="module")
def fig5a(default_params):
    (ramp,) = mj.paper_ramps("fig5a").values()
    out = {}
    for model in ("mh", "ed"):
        res = mj.isokinetic_sweep(model, default_params[model], [ramp])
        out[model] = (res.traces, res.references)
    return ramp, out


def test_5_mh_depression_is_transient(fig5a):
    ramp, out = fig5a
    tr, ref = out["mh"]
    diff = np.asarray(tr.F[0] - ref.F[0])
    early = diff[round((ramp.end + 0.05) / 1e-3)]
    late = diff[round(ramp.stim_off / 1e-3)]
    assert early < 0 and abs(late) < 0.25 * abs(early), (early, late)


def test_5_ed_depression_turns_permanent_set_by_D(fig5a, default_params):
    ramp, out = fig5a
    tr, ref = out["ed"]
    p = default_params["ed"]
    diff = np.asarray(tr.F[0] - ref.F[0])
    end = round(ramp.stim_off / 1e-3)
    # Over the last 300 ms the depression decays at a rate far below MH's T_co: it has become
    # permanent rather than transient.
    rate = np.log(diff[end - 300] / diff[end]) / 0.3
    assert diff[end] < -0.02 * p.muscle.F_o
    assert abs(rate) < 0.25 * abs(default_params["mh"].history.T_co), rate
    # What the permanent term alone predicts: F_o Q D (X_D - X_D of the isometric reference).
    Q = float(tr.Q[0, end])
    dX_D = float(tr.history.X_D[0, end] - ref.history.X_D[0, end])
    assert diff[end] == pytest.approx(p.muscle.F_o * Q * p.history.D * dX_D, rel=0.1)


def _at_optimum(trace, i, l_oce, ramp):
    """Force (N) where the CE of contraction ``i`` reaches ``l_oce`` during ``ramp``."""
    time = np.asarray(trace.time[i])
    t = optimum_crossing(time, np.asarray(trace.l_ce[i]), l_oce, ramp.start, ramp.end)
    return float(np.interp(t, time, np.asarray(trace.F[i])))


@pytest.fixture(scope="module")
def fig3_at_optimum(default_params):
    out = {}
    for m in ("mh", "ed"):
        res = mj.isokinetic_sweep(m, default_params[m], FIG3)
        l_oce = default_params[m].muscle.l_oce
        out[m] = {r.velocity: _at_optimum(res.traces, i, l_oce, r) for i, r in enumerate(FIG3)}
    return out


def test_6_ed_traces_a_force_velocity_curve(fig3_at_optimum, default_params):
    """ED's force with the CE at l_oce rises with velocity, below the isometric force at l_oce
    (F_o plus the PEE's force at the optimum MTC length) in every shortening, above in every
    stretch."""
    m = default_params["ed"].muscle
    iso = m.F_o + float(mj.elements.pee_force(m, mj.elements.optimum_mtc_length(m)))
    velocity = sorted(fig3_at_optimum["ed"])
    force = np.array([fig3_at_optimum["ed"][v] for v in velocity])
    assert np.all(np.diff(force) > 0), "force at l_oce rises with velocity"
    assert np.all(np.where(np.array(velocity) < 0, force < iso, force > iso))
    assert force[0] < 0.3 * iso, "fast shortening: far below isometric"
    assert force[-1] > 1.1 * iso, "stretch: above isometric"


def test_7_ed_overestimates_depression_beyond_30_mm_s(fig3, fig3_at_optimum, default_params):
    """The paper: ED overestimates depression at shortening faster than 30 mm/s. Against MH (the
    model that follows the data there): ED's force at l_oce lower by more than 5 % F_o beyond
    30 mm/s and not below it; after-period depression more than twice MH's after the fastest,
    under 1.25 times after the slowest."""
    fo = _fo(default_params["ed"])
    for v in (v for v in fig3_at_optimum["ed"] if v < 0):
        gap = fig3_at_optimum["mh"][v] - fig3_at_optimum["ed"][v]
        assert gap > 0.05 * fo if abs(v) > 30 else gap <= 0.05 * fo, (v, gap)
    ed = {r.velocity_mm_s: r for r in fig3["ed"]}
    mh = {r.velocity_mm_s: r for r in fig3["mh"]}

    def depression(row):
        return row.force_isometric_after_N - row.force_after_N

    assert depression(ed[-60.0]) > 2 * depression(mh[-60.0])
    assert depression(ed[-8.0]) < 1.25 * depression(mh[-8.0])


def test_optimum_crossing_of_hand_made_traces():
    """Linear CE length traces with crossings between samples, found to rounding error."""
    time = np.arange(0.0, 0.3 + 1e-9, 1e-3)
    l_oce = 14.2
    falling = l_oce - 20.0 * (time - 0.1637)  # crosses at 0.1637 s
    assert optimum_crossing(time, falling, l_oce, 0.1, 0.2) == pytest.approx(0.1637, abs=1e-12)
    vee = l_oce + 2.0 * (np.abs(time - 0.15) - 0.0247)  # crosses at 0.1253 and 0.1747 s
    assert optimum_crossing(time, vee, l_oce, 0.1, 0.2) == pytest.approx(0.1253, abs=1e-12)
    assert optimum_crossing(time, vee, l_oce, 0.15, 0.2) == pytest.approx(0.1747, abs=1e-12)
    on_sample = l_oce + 5.0 * (time - 0.12)
    assert optimum_crossing(time, on_sample, l_oce, 0.1, 0.2) == pytest.approx(0.12, abs=1e-12)
    with pytest.raises(
        ValueError, match=r"does not reach l_oce = 14\.2 mm between 0\.2 and 0\.3 s"
    ):
        optimum_crossing(time, falling, l_oce, 0.2, 0.3)


def test_ce_length_from_force_is_the_models_own(default_params):
    """Through the SEE and PEE, a simulated MTC force gives back the simulated CE length."""
    p = default_params["h"]
    ramp = mj.Ramp(-27.0)
    tr = mj.simulate("h", p, mj.isokinetic(ramp, muscle=p.muscle))
    active = slice(round(ramp.start / 1e-3), round(ramp.stim_off / 1e-3))
    l_ce = ce_length_from_force(p.muscle, tr.l_m, tr.F)
    np.testing.assert_allclose(l_ce[active], np.asarray(tr.l_ce)[active], atol=1e-9)


def _gap_run(ramp, gap, l_oce=14.2):
    """A RampRun whose force minus isometric reference is ``gap(t)`` (N), the CE crossing
    ``l_oce`` at mid-ramp; the row carries what finding 7 reads."""
    time = np.arange(0.0, ramp.t_end + 1e-9, 1e-3)
    reference = np.full_like(time, 10.0)
    trace = SimpleNamespace(time=time, F=reference + gap(time), l_ce=l_oce - (time - ramp.mid))
    row = mj.SweepRow(ramp.velocity, ramp.amplitude, 0.0, 10.0 + gap(ramp.stim_off), 10.0)
    return RampRun(ramp, row, trace, SimpleNamespace(time=time, F=reference), l_oce)


@pytest.mark.parametrize("left", [0.009, 0.011])
def test_finding_1_criterion_is_within_1_percent_50_ms_after_the_ramp(left, default_params):
    """At the paper's 50 ms: a gap decaying to 0.9 % F_o there holds, to 1.1 % does not."""
    assert findings.H_RETURN_S == 0.05 and findings.H_SETTLED == 0.01
    p = default_params["h"]
    ramp = mj.Ramp(-35.0, after=0.6)
    fo = _fo(p)
    rate = np.log(0.3 / left) / 0.05  # 30 % F_o at ramp end, ``left`` F_o 50 ms later

    def gap(t):
        return -fo * np.where(t < ramp.end, 0.3, 0.3 * np.exp(-rate * (t - ramp.end)))

    result = findings.finding_1({"one": _gap_run(ramp, gap)}, p)
    assert result.holds is (left < 0.01)
    assert result.values["-35 mm/s largest from 50 ms on"] == pytest.approx(left * fo, rel=1e-9)
    assert (result.reason == "") is result.holds


@pytest.mark.parametrize("onset", [25.0, 35.0])
def test_finding_7_criterion_has_the_papers_onset_of_30_mm_s(onset, default_params):
    """ED's force at l_oce 2 N (17 % F_o) below MH's at every shortening (of -45, -27 and
    -8 mm/s) faster than ``onset``: with the paper's 30 mm/s, a gap that starts at 25 mm/s (also
    at -27 mm/s) fails the criterion, one that starts at 35 mm/s (-45 only) meets it."""
    assert findings.ED_ONSET_MM_S == 30.0
    fo = 11.5
    runs = {"mh": {}, "ed": {}}
    for v in (-45.0, -27.0, -8.0):
        ramp = mj.Ramp(v)
        below = abs(v) > onset
        runs["mh"][v] = _gap_run(ramp, lambda t: -1.0 + 0.0 * t)
        runs["ed"][v] = _gap_run(ramp, lambda t, b=below: (-3.0 if b else -1.0) + 0.0 * t)
    fig3 = {m: {f"{v:+g}": r for v, r in runs[m].items()} for m in runs}
    result = findings.finding_7(fig3, fo)
    assert result.holds is (onset > 27.0)
