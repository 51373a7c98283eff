"""The seven findings of the paper (model spec §7), each on the default parameter sets."""

import numpy as np
import pytest

import muscle_jax as mj

FIG3 = list(mj.paper_ramps("fig3").values())
FIG4 = list(mj.paper_ramps("fig4").values())


def _fo(params):
    return params.muscle.F_o


@pytest.fixture(scope="module")
def fig3(default_params):
    return {m: mj.isokinetic_sweep(m, default_params[m], FIG3).rows for m in ("h", "mh", "ed")}


def test_1_hill_has_no_history(default_params):
    """H: after a ramp, force returns to the isometric force at the new length and stays there.

    The return after stretch has the time constant of the eccentric slope against the SEE
    stiffness (about 45 ms with these constants), so "settled" is taken from 150 ms on.
    """
    p = default_params["h"]
    ramps = [mj.Ramp(-60.0, after=0.3), mj.Ramp(-27.0, after=0.3), mj.Ramp(8.0, after=0.3)]
    res = mj.isokinetic_sweep("h", p, ramps)
    for i, r in enumerate(ramps):
        diff = np.asarray(res.traces.F[i] - res.references.F[i])
        settled = slice(round((r.end + 0.15) / 1e-3), round(r.stim_off / 1e-3) + 1)
        assert np.max(np.abs(diff[settled])) < 0.01 * _fo(p), r
        at_end = abs(diff[round(r.end / 1e-3)])
        after_50ms = abs(diff[round((r.end + 0.05) / 1e-3)])
        assert after_50ms < 0.5 * at_end, "the difference decays within about 50 ms"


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


def test_6_ed_traces_a_force_velocity_curve(fig3, default_params):
    rows = sorted(fig3["ed"], key=lambda r: r.velocity_mm_s)
    mid = np.array([r.force_mid_ramp_N for r in rows])
    iso = np.array([r.force_isometric_after_N for r in rows])
    assert np.all(np.diff(mid) > 0), "mid-ramp force rises with velocity"
    assert mid[0] < 0.3 * iso[0], "fast shortening: far below isometric"
    assert mid[-1] > 1.1 * iso[-1], "stretch: above isometric"


def test_7_ed_overestimates_depression_at_high_shortening_velocity(fig3, default_params):
    fo = _fo(default_params["ed"])
    ed = {r.velocity_mm_s: r for r in fig3["ed"]}
    mh = {r.velocity_mm_s: r for r in fig3["mh"]}

    def depression(row):
        return row.force_isometric_after_N - row.force_after_N

    assert ed[-60.0].force_mid_ramp_N < mh[-60.0].force_mid_ramp_N - 0.05 * fo
    assert depression(ed[-60.0]) > 2 * depression(mh[-60.0])
    assert depression(ed[-8.0]) < 1.25 * depression(mh[-8.0])
