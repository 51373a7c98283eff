"""The implicit CE step says when it failed (solver status), and parameter sets are checked against
physical ranges.

Regression tests: a stiff tendon (``see_s`` = 1e10 from Python, 1e30 in a parameter file) gave
forces of 3 ``F_o`` or more with no error; now it is refused before simulating, and where it gets
through (traced inside ``jit``, or stiff yet in range) the trace's status flags it and the command
writes nothing.

Property test: across random parameter sets from the edges of ``TESTED_RANGES`` and beyond and
random short protocols, every sample whose status says solved satisfies the force balance, as
evaluated here with a separate NumPy implementation of Eqs 1, 3 and 4, and, where every constant
lies in its tested range, carries an SEE force in ``[0, 2.5 F_o]``. Beyond those ranges the
models' own forces may exceed that bound with the balance solved (ED's history term on a fast
stretch, the eccentric continuation with a small ``fv_b_ec``: the ED default set reached 2.51
``F_o`` on a 20 ms stretch at +69 mm/s); such a sample is flagged ``OUT_OF_BOUNDS``, so that no
unflagged CE force leaves ``[0, 2.5 F_o]``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from fitting.loss import make_batches, predict
from fitting.optimize import evaluate
from muscle_jax.cli import main
from muscle_jax.elements import ACTIVE_FLOOR, ECCENTRIC_KNEE, Muscle, optimum_mtc_length
from muscle_jax.models.base import (
    CLIPPED,
    OUT_OF_BOUNDS,
    SOLVED,
    STATUS_TOLERANCE,
    UNSOLVED,
)
from muscle_jax.params import (
    PHYSICAL_RANGES,
    SEE_STRAIN_AT_F_O,
    TESTED_RANGES,
    check_params,
    params_from_values,
    params_to_values,
    with_values,
)

#: A tendon far stiffer than any (SEE strain at F_o 3e-8 for rat_gm), and one at the stiff end
#: of the physical range, which dt = 1 ms does not solve on the fastest ramp (the default dt
#: does, with up to ``NEWTON_ITERATIONS`` = 8 per step; with 4 it did not).
RIGID_SEE_S = 1e10
STIFF_SEE_S = 1.2e6
#: The step (s) at which ``STIFF_SEE_S`` is not solved on the -60 mm/s ramp.
COARSE_DT = 1e-3


def _simulate_traced(model, params, protocol, **options):
    """``simulate`` with the constants traced (``jit``): no concrete check sees them."""
    return jax.jit(lambda p: mj.simulate(model, p, protocol, **options))(params)


# --- regression: a stiff tendon -----------------------------------------------------------------


def test_rigid_tendon_from_python_is_refused(default_params):
    p = with_values(default_params["h"], {"see_s": RIGID_SEE_S})
    protocol = mj.isokinetic(mj.Ramp(-27.0), muscle=p.muscle)
    with pytest.raises(mj.ParameterError, match=r"'see_s' = 1e\+10 N/mm\^2 is outside its physi"):
        mj.simulate("h", p, protocol)


def test_rigid_tendon_in_a_parameter_file_is_refused(tmp_path):
    path = tmp_path / "rigid.json"
    path.write_text(json.dumps({"base": "rat_gm", "values": {"see_s": 1e30}}))
    with pytest.raises(mj.ParameterError) as info:
        mj.load_params(path, model="h")
    message = str(info.value)
    assert message.startswith(f"{path}: key 'see_s' = 1e+30 N/mm^2 is outside its physical range")
    assert "[0.0121, 1.21e+06] N/mm^2" in message and "\n" not in message


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
def test_rigid_tendon_traced_is_flagged(model, default_params):
    p = with_values(default_params[model], {"see_s": RIGID_SEE_S})
    ramp = mj.Ramp(-27.0)
    trace = _simulate_traced(model, p, mj.isokinetic(ramp, muscle=p.muscle))
    status = mj.solver_status(trace)
    assert not status.converged and status.contraction == 0 and status.failed == 1
    # The first failure is where the CE must follow the MTC's velocity: in the ramp or at its
    # end, one sample after it at most (before the ramp the CE is still: the rigid SEE holds),
    # with a residual above the tolerance; the forces there are what the issue reported.
    assert ramp.start <= status.time <= ramp.end + 1e-3 + 1e-9
    assert status.residual > STATUS_TOLERANCE * p.muscle.F_o
    with pytest.raises(mj.SolverError, match=r"^contraction 0: .* at t = 0\.(1\d*|20\d*) s"):
        status.check()


def test_stiff_tendon_in_range_is_flagged(default_params):
    p = with_values(default_params["h"], {"see_s": STIFF_SEE_S})
    check_params(mj.MODELS["h"], p)  # in its physical range: the status must say it
    ramps = [mj.Ramp(-27.0), mj.Ramp(-60.0)]
    result = mj.isokinetic_sweep("h", p, ramps, dt=COARSE_DT)
    assert not result.status.converged
    assert result.status.contraction == "ramp -60 mm/s" and not result.status.clipped
    assert result.status.residual > STATUS_TOLERANCE * p.muscle.F_o
    assert np.all(np.asarray(result.traces.status)[0] == SOLVED)


def test_stiff_tendon_in_range_is_solved_at_the_default_dt(default_params):
    """The fastest ramp that 4 Newton iterations per step left unsolved at the default dt: 8
    solve it."""
    p = with_values(default_params["h"], {"see_s": STIFF_SEE_S})
    ramps = [mj.Ramp(-60.0)]
    assert not mj.isokinetic_sweep("h", p, ramps, iterations=4).status.converged
    result = mj.isokinetic_sweep("h", p, ramps)
    assert result.status.converged
    assert np.all(np.asarray(result.traces.residual) <= STATUS_TOLERANCE * p.muscle.F_o)


def test_sweep_names_the_failing_member_of_a_batch(default_params):
    base = default_params["mh"]
    stiff = [5.0, 5.0, RIGID_SEE_S, 5.0]
    batch = jax.tree_util.tree_map(lambda x: np.full(len(stiff), x), base)
    batch = batch._replace(muscle=batch.muscle._replace(see_s=np.asarray(stiff)))
    protocol = mj.isokinetic(mj.Ramp(-27.0), muscle=base.muscle)
    with pytest.raises(mj.ParameterError, match="'see_s'"):
        mj.sweep("mh", batch, protocol, over="params")
    traces = jax.jit(lambda b: mj.sweep("mh", b, protocol, over="params"))(batch)
    status = mj.solver_status(traces, labels=["a", "b", "c", "d"])
    assert (status.converged, status.failed, status.contraction) == (False, 1, "c")
    assert np.all(np.asarray(traces.status)[[0, 1, 3]] == SOLVED)


def test_predict_and_a_fits_final_evaluation_carry_the_status(default_params):
    dataset = mj.load_dataset("data/rat_gm")
    dataset = mj.select_trials(dataset, ["m1_ramp_-60", "m2_ramp_-60"])
    # The subjects' own see_s taken out, so that it may be fitted (a free constant a subject sets
    # is refused: tests/test_fit_reproduces.py).
    subjects = {
        k: {n: v for n, v in c.items() if n != "see_s"} for k, c in dataset.subjects.items()
    }
    dataset = dataclasses.replace(dataset, subjects=subjects)
    p = default_params["h"]
    (batch,) = make_batches(dataset, p)
    force, record = predict("h", p, batch, {}, with_status=True)
    assert mj.solver_status(record).converged
    np.testing.assert_array_equal(force, predict("h", p, batch, {}))
    stiff = jax.jit(lambda s: predict("h", p, batch, {"see_s": s}, with_status=True)[1])(
        RIGID_SEE_S
    )
    status = mj.solver_status(stiff, [f"trial {i}" for i in batch.ids])
    assert not status.converged and status.contraction == f"trial {batch.ids[0]}"
    assert status.failed == 2
    # Padding never fails: the record is zero there.
    assert np.all(np.asarray(stiff.status)[np.asarray(batch.mask) == 0] == SOLVED)
    assert evaluate("h", p, [batch], ["see_s"]).solver.converged
    # The free constant's value is simulated in every trial: solved at dt = 1 ms with the
    # dataset's constants, not with a stiff tendon.
    assert evaluate("h", p, [batch], ["see_s"], dt=COARSE_DT).solver.converged
    stiff_p = with_values(p, {"see_s": STIFF_SEE_S})
    stiff_fit = evaluate("h", stiff_p, [batch], ["see_s"], dt=COARSE_DT)
    assert not stiff_fit.solver.converged
    assert stiff_fit.solver.contraction == f"trial {batch.ids[0]}"
    with pytest.raises(mj.ParameterError, match="fitted constants: key 'see_s'"):
        evaluate("h", with_values(p, {"see_s": RIGID_SEE_S}), [batch], ["see_s"])


def test_float32_and_gradients_keep_the_status(default_params):
    p = default_params["mh"]
    protocol = mj.isometric(float(optimum_mtc_length(p.muscle)), t_end=0.08, stim_off=0.06)
    trace = mj.simulate("mh", p, protocol, dtype=jnp.float32)
    assert trace.residual.dtype == jnp.float32 and trace.status.dtype == jnp.int8
    assert mj.solver_status(trace).converged

    def loss(s):
        return jnp.sum(mj.simulate("mh", with_values(p, {"see_s": s}), protocol).F ** 2)

    g = jax.grad(loss)(5.0)
    fd = (loss(5.0 + 1e-5) - loss(5.0 - 1e-5)) / 2e-5
    assert g == pytest.approx(float(fd), rel=1e-6)
    assert jax.jvp(loss, (5.0,), (1.0,))[1] == pytest.approx(float(g), rel=1e-12)


# --- physical ranges ----------------------------------------------------------------------------


def test_every_builtin_set_lies_in_the_physical_ranges():
    for name in mj.builtin_names():
        for model in mj.MODELS:
            try:
                p = mj.load_params(name, model=model)
            except mj.ParameterError as exc:
                assert "physical range" not in str(exc), (name, model, exc)
                continue
            check_params(mj.MODELS[model], p)


def test_tested_ranges_lie_inside_the_physical_ranges():
    for name, (lo, hi, _, _) in PHYSICAL_RANGES.items():
        t_lo, t_hi = TESTED_RANGES.get(name, (lo, hi))
        assert lo <= t_lo <= t_hi <= hi, name
    r = TESTED_RANGES
    corners = np.array(np.meshgrid(r["F_o"], r["see_s"], r["see_u"], r["l_osee"])).reshape(4, -1)
    F_o, see_s, see_u, l_osee = corners
    strain = (F_o / see_s) ** (1.0 / see_u) / l_osee
    assert np.all((SEE_STRAIN_AT_F_O[0] < strain) & (strain < SEE_STRAIN_AT_F_O[1]))


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("F_o", 1e6, "key 'F_o' = 1e+06 N is outside its physical range [0.001, 100000] N"),
        ("tau_rise", 20.0, "key 'tau_rise' = 20 s is outside its physical range [0.0001, 10] s"),
        ("see_u", 8.0, "key 'see_u' = 8 is outside its physical range [1, 4] ("),
        ("see_s", 1e-3, "it stretches the SEE by 348 % of l_osee at F_o, a tendon by 0.01 % to"),
    ],
)
def test_a_value_outside_its_physical_range_is_named(tmp_path, key, value, message):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"base": "rat_gm", "values": {key: value}}))
    with pytest.raises(mj.ParameterError, match="physical range") as info:
        mj.load_params(path, model="h")
    assert message in str(info.value) and "\n" not in str(info.value)


# --- the command line ---------------------------------------------------------------------------


COARSE = ["--dt", f"{COARSE_DT:g}"]
ON_DATA = ["--trials", "m1_ramp_-60", *COARSE]


def _dataset_without_see_s(folder):
    """A copy of data/rat_gm whose subjects do not set ``see_s`` (each sets its own, which would
    override the parameter file's), at ``folder``."""
    shutil.copytree("data/rat_gm", folder)
    manifest = folder / "manifest.json"
    info = json.loads(manifest.read_text())
    for constants in info["subjects"].values():
        del constants["see_s"]
    manifest.write_text(json.dumps(info))
    return folder


@pytest.mark.parametrize(
    ("command", "on_data"),
    [
        (["simulate", "--model", "h", "--velocity", "-60", *COARSE], False),
        (["sweep", "--model", "h", "--velocities", "-60,-27", *COARSE], False),
        (["predict", "--model", "h", *ON_DATA], True),
        (["fit", "--model", "h", *ON_DATA, "--free", "fv_k", "--steps", "1"], True),
    ],
    ids=["simulate", "sweep", "predict", "fit"],
)
def test_command_refuses_an_unsolved_result(tmp_path, capsys, command, on_data):
    params = tmp_path / "stiff.json"
    params.write_text(json.dumps({"base": "rat_gm", "values": {"see_s": STIFF_SEE_S}}))
    if on_data:
        command = [*command, "--data", str(_dataset_without_see_s(tmp_path / "data"))]
    out = tmp_path / "out"
    status = main([*command, "--params", str(params), "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("muscle-jax: error: nothing written: ")
    assert "-60" in lines[0] and "force balance is not solved at t = 0." in lines[0]
    assert not out.exists() or list(out.iterdir()) == []


def test_reproduce_refuses_an_unsolved_result(tmp_path, capsys, monkeypatch):
    import muscle_jax.paper.build as build

    stiff = build.load_params
    monkeypatch.setattr(
        build,
        "load_params",
        lambda source, *, model: with_values(stiff(source, model=model), {"see_s": STIFF_SEE_S}),
    )
    out = tmp_path / "out"
    assert main(["reproduce", *COARSE, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "force balance is not solved" in err[0]
    assert not out.exists()


# --- property: solved means the force balance holds ---------------------------------------------

#: Every random protocol: 60 ms at one CE step per sample, so that every step is observed.
DT = 5e-4
N_SAMPLES = 121
BATCH = 3


def _f_see(m, l_see):
    x = l_see - m["l_osee"]
    return np.where(x > 0, m["see_s"] * np.abs(x) ** m["see_u"], 0.0)


def _f_i(m, l_ce):
    x = (l_ce - m["l_oce"]) / m["l_oce"]
    poly = sum(m[f"fi_c{n}"] * x**n for n in range(5))
    return np.maximum(poly, 0.0)


def _f_v(m, v_hat):
    """Eq 4 with the linear continuation past the eccentric knee, written afresh."""
    u = v_hat - m["v_tau"]
    k, vmax, c_ec, b_ec = m["fv_k"], m["fv_vmax"], m["fv_c_ec"], m["fv_b_ec"]
    concentric = -(1 + k) * k * vmax / (-k * vmax + np.minimum(u, 0.0)) - k
    u_knee = b_ec * ECCENTRIC_KNEE / (1 - ECCENTRIC_KNEE)
    hyperbola = (1 - c_ec) * b_ec / (b_ec + np.clip(u, 0.0, u_knee)) + c_ec
    slope = (c_ec - 1) * b_ec / (b_ec + u_knee) ** 2
    eccentric = hyperbola + slope * np.maximum(u - u_knee, 0.0)
    return np.where(u > 0, eccentric, concentric)


def _independent_residual(model: str, m: dict, trace) -> np.ndarray:
    """``F_ce - F_see`` at every sample (one CE step each), from the trace's state alone."""
    Q, l_ce, v_ce, F_h = (np.asarray(getattr(trace, k)) for k in ("Q", "l_ce", "v_ce", "F_history"))
    active = Q * _f_i(m, l_ce)
    if model != "ed":
        active = np.maximum(active, ACTIVE_FLOOR)
        # The first sample is the isometric rest state (no force-velocity factor).
        f_v = _f_v(m, v_ce / m["l_oce"])
        active = active * np.concatenate([np.ones_like(f_v[..., :1]), f_v[..., 1:]], axis=-1)
    return active * m["F_o"] + F_h - _f_see(m, np.asarray(trace.l_m) - l_ce)


@functools.cache
def _batched(model: str):
    """One compiled batch simulation per model (every example has the same shapes)."""
    return jax.jit(lambda p, proto: mj.sweep(model, p, proto, over="both", dt=DT))


def _edge(name: str):
    """A value at an end of the constant's tested range times 1e-2 to 1e2, or inside it."""
    lo, hi = TESTED_RANGES[name]
    inside = st.floats(lo, hi)
    factor = st.floats(-2.0, 2.0).map(lambda e: 10.0**e)
    beyond = st.tuples(st.sampled_from([lo, hi]), factor).map(lambda t: t[0] * t[1])
    return st.one_of(inside, beyond)


@st.composite
def _contraction(draw, model: str):
    """Constants (some pushed past their tested range), a random ramp-and-stimulus, and whether
    every constant lies in its tested range."""
    base = params_to_values(mj.load_params(None, model=model))
    fields = (*Muscle._fields, *mj.MODELS[model].constants._fields)
    values = dict(base)
    for name in draw(st.lists(st.sampled_from([f for f in fields if f in TESTED_RANGES]))):
        values[name] = draw(_edge(name))
    tested = all(lo <= values[k] <= hi for k, (lo, hi) in TESTED_RANGES.items() if k in values)
    try:
        p = params_from_values(mj.MODELS[model], values)
    except mj.ParameterError:
        assume(False)
    time = np.arange(N_SAMPLES) * DT
    on, off = draw(st.floats(0.0, 0.02)), draw(st.floats(0.03, 0.06))
    t0, velocity = draw(st.floats(0.0, 0.04)), draw(st.floats(-100.0, 50.0))
    l_start = float(optimum_mtc_length(p.muscle)) + draw(st.floats(-3.0, 3.0))
    l_m = l_start + velocity * np.clip(time - t0, 0.0, 0.02)
    stim = ((time >= on) & (time < off)).astype(float)
    return p, mj.make_protocol(time, l_m, stim), tested


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
@settings(max_examples=8, deadline=None, derandomize=True)
@given(data=st.data())
def test_solved_means_the_force_balance_holds(model, data):
    drawn = [data.draw(_contraction(model)) for _ in range(BATCH)]
    params = jax.tree_util.tree_map(lambda *x: np.stack(x), *(p for p, _, _ in drawn))
    trace = _batched(model)(params, mj.stack([proto for _, proto, _ in drawn]))
    status = np.asarray(trace.status)
    assert set(np.unique(status)) <= {SOLVED, UNSOLVED, CLIPPED, OUT_OF_BOUNDS}
    for i, (p, _, tested) in enumerate(drawn):
        m = {**p.muscle._asdict(), **p.history._asdict()}
        one = jax.tree_util.tree_map(lambda x, i=i: np.asarray(x)[i], trace)
        r = _independent_residual(model, m, one)
        solved = status[i] == SOLVED
        tolerance = STATUS_TOLERANCE * m["F_o"]
        assert np.all(np.abs(r[solved]) <= tolerance), (m, np.max(np.abs(r[solved])))
        # No unflagged CE (= SEE) force outside [0, 2.5 F_o], whatever the constants; within
        # their tested ranges, none at all.
        F_see = np.asarray(one.F_see)
        assert np.all((F_see[solved] >= 0) & (F_see[solved] <= 2.5 * m["F_o"])), m
        flagged = status[i] == OUT_OF_BOUNDS
        assert np.all((F_see[flagged] < 0) | (F_see[flagged] > 2.5 * m["F_o"])), m
        if tested:
            assert not np.any(flagged), (m, np.max(F_see))
        # Where the status is worst, the reported residual is that of the balance there.
        if not np.all(solved) and np.all(np.isfinite(r)):
            k = int(np.argmax(np.asarray(one.residual)))
            assert float(one.residual[k]) == pytest.approx(abs(r[k]), rel=1e-6, abs=tolerance)


def test_a_solved_force_no_muscle_produces_is_flagged(default_params, tmp_path, capfd):
    """ED's default constants on a +50 mm/s stretch (six times the paper's fastest) solve their
    force balance but reach 3.4 F_o: flagged OUT_OF_BOUNDS, and the command writes nothing."""
    p = default_params["ed"]
    trace = mj.simulate("ed", p, mj.isokinetic(mj.Ramp(50.0)))
    F_see = np.asarray(trace.F_see)
    assert np.max(F_see) > 2.5 * p.muscle.F_o
    flagged = np.asarray(trace.status) == OUT_OF_BOUNDS
    np.testing.assert_array_equal(flagged, F_see > 2.5 * p.muscle.F_o)
    status = mj.solver_status(trace)
    assert status.out_of_bounds and not status.converged
    assert "the CE (= SEE) force leaves [0, 2.5 F_o]" in status.message()
    out = tmp_path / "o"
    assert main(["simulate", "--model", "ed", "--velocity", "50", "--out", str(out)]) == 2
    err = capfd.readouterr().err
    assert "ramp 50 mm/s: the CE (= SEE) force leaves [0, 2.5 F_o] at t = " in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
