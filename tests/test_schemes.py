"""The SDIRK2 scheme (muscle_jax/schemes.py) beside backward Euler: its order, an independent
reference, its exact filters, its implicit gradient, its solver status and ``--scheme``."""

from __future__ import annotations

import importlib.util
import itertools
import math
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import muscle_jax as mj
import muscle_jax.cli.simulate as cli_simulate
from muscle_jax.cli import main
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import EXPONENTIAL_DECAY
from muscle_jax.models.base import CLIPPED, SOLVED
from muscle_jax.params import params_to_values
from muscle_jax.schemes import (
    GAMMA,
    SERIES_BELOW,
    collocation_history,
    collocation_weights,
    exact_weight,
    psi,
    sdirk2_constants,
    sdirk2_start,
    sdirk2_step,
)

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "baseline_scipy.py"
_SPEC = importlib.util.spec_from_file_location("baseline_scipy", _PATH)
baseline_scipy = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(baseline_scipy)

#: Steps (s) of the order study, each half the one before, and the fine reference's.
STEPS = (1e-3, 5e-4, 2.5e-4)
FINE_DT = 1e-3 / 64


def _onset() -> mj.Protocol:
    """60 ms at 1 kHz, isometric at the start length of the paper's Fig. 2 ramps, stimulated from
    t = 0: the force rises with the CE shortening throughout, so no step crosses the kink of
    the force-velocity curve at rest, and there is no edge after the start."""
    muscle = mj.load_params(None, model="h").muscle
    ramp = next(iter(mj.paper_ramps("fig2").values()))
    l_0 = float(mj.isokinetic(ramp, muscle=muscle).l_m[0])
    t = np.arange(61) * 1e-3
    return mj.Protocol(t, np.full_like(t, l_0), np.ones_like(t), 1e-3)


@pytest.fixture(scope="module")
def onset():
    return _onset()


def _force(model, protocol, dt, scheme="sdirk2", params=None):
    p = mj.load_params(None, model=model) if params is None else params
    return np.asarray(mj.simulate(model, p, protocol, dt=dt, scheme=scheme).F)


def _ratios(errors):
    return [a / b for a, b in itertools.pairwise(errors)]


def test_sdirk2_is_second_order_against_its_fine_reference(onset):
    """ED (its CE velocity follows Q's rise): the largest force error falls more than 4 times per
    halving of dt (F2c's quadrature is third order: 5.1 and 5.5 here), within the documented
    0.15 % ``F_o`` already at 1 ms (the piecewise-constant rates of F2 gave 0.94 %, ratios 4.7
    and 4.9); backward Euler's about 2 times."""
    fine = _force("ed", onset, FINE_DT)
    errors = [np.max(np.abs(_force("ed", onset, dt) - fine)) for dt in STEPS]
    assert all(4.5 < r < 8.5 for r in _ratios(errors)), _ratios(errors)
    F_o = mj.load_params(None, model="ed").muscle.F_o
    assert errors[0] < 0.0015 * F_o
    be_fine = _force("ed", onset, FINE_DT / 4, "backward_euler")
    be = [np.max(np.abs(_force("ed", onset, dt, "backward_euler") - be_fine)) for dt in STEPS]
    assert all(1.7 < r < 2.5 for r in _ratios(be)), _ratios(be)
    assert errors[-1] < be[-1] / 5


def test_sdirk2_converges_on_an_independent_reference(onset):
    """H against the SciPy baseline (the model rewritten in NumPy, LSODA at rtol 1e-6): at
    0.25 ms SDIRK2 is far closer than backward Euler at 0.1 ms."""
    p = mj.load_params(None, model="h")
    c = baseline_scipy.Constants(params_to_values(p))
    reference = baseline_scipy.simulate("h", c, onset.time, onset.l_m, onset.stimulation)
    sdirk = np.max(np.abs(_force("h", onset, 2.5e-4) - reference)) / p.muscle.F_o
    euler = np.max(np.abs(_force("h", onset, 1e-4, "backward_euler") - reference)) / p.muscle.F_o
    assert sdirk < 1e-4 < euler / 5


def test_filters_are_exact_for_the_stages_piecewise_constant_rates():
    """F2: ``exp(k h) X + exp(k g h) w(k, (1-g) h) r_1 + w(k, g h) r_2`` is the convolution of
    ``d X / dt = k X + r(t)`` with ``r = r_1`` on the first ``(1 - g) h``, ``r_2`` after."""
    h, x0, r1, r2 = 2e-3, 0.3, -1.7, 2.9
    p = mj.load_params(None, model="mh")
    for k in (-2.0, -345.0, -4e4, 0.0):
        dynamics = SimpleNamespace(decays=lambda p, k=k: jnp.float64(k), gain=None, amplitudes=None)
        c = sdirk2_constants(dynamics, p, h)
        f = c.filters
        got = float(f.decay_h * x0 + f.piece * r1 + f.weight * r2)
        split = (1 - GAMMA) * h
        conv = sum(
            r * quad(lambda s, k=k: math.exp(k * (h - s)), a, b)[0]
            for r, a, b in ((r1, 0.0, split), (r2, split, h))
        )
        assert got == pytest.approx(math.exp(k * h) * x0 + conv, rel=1e-10, abs=1e-15)
        weight = quad(lambda s, k=k: math.exp(k * s), 0, h)[0]
        assert float(exact_weight(k, h)) == pytest.approx(weight, rel=1e-10)


def _onset_then_stretch(onset) -> mj.Protocol:
    """The onset's first 10 ms, then a stretch at 40 mm/s for 10 ms: the CE turns from shortening
    to lengthening within a step, where F2c splits the step between the gains."""
    t = onset.time[:21]
    l_m = onset.l_m[:21] + 40.0 * np.clip(t - 0.01, 0.0, None)
    return mj.Protocol(t, l_m, onset.stimulation[:21], 1e-3)


def test_the_stretch_turns_the_ce_within_a_step(onset):
    p = mj.load_params(None, model="ed")
    v = np.asarray(mj.simulate("ed", p, _onset_then_stretch(onset), dt=5e-4, scheme="sdirk2").v_ce)
    assert v[10] < 0 < v[-1]


@pytest.mark.parametrize(
    "z", [0.0, -1e-9, -1e-4, -0.3, -SERIES_BELOW, -0.9, -3.0, -30.0, -3000.0, -SERIES_BELOW / 2]
)
def test_psi_is_its_integral_on_both_branches(z):
    """``psi_p(z) = int_0^1 exp(z x) x^p dx`` from the series and from the recurrence, against
    quadrature, and a finite gradient at the branches' boundary and at 0."""
    for p, value in enumerate(psi(jnp.float64(z))):
        ref = quad(lambda x, p=p: math.exp(z * x) * x**p, 0, 1, epsabs=0, epsrel=1e-13)[0]
        assert float(value) == pytest.approx(ref, rel=1e-12)
    slope = jax.grad(lambda z: sum(psi(z)))(jnp.float64(z))
    assert np.isfinite(float(slope))


#: Gains for shortening and stretch of the single filter of the F2c checks below.
XI = (0.6, 1.7)


def _f2c_reference(k, x, Qs, v_1, u, h, l_oce):
    """F2c written out: ``exp(k h) x + int_0^h exp(k (h - s)) Q(s) xi(u'(s)) u'(s) ds / l_oce``
    with ``Q`` and ``u`` the quadratics through the stage times (NumPy's polyfit), the gain by
    the sign of ``u'`` at each point, by adaptive quadrature split at the roots of ``u'``."""
    g = GAMMA
    Q = np.polyfit([0.0, g * h, h], list(Qs), 2)
    du = np.polyder(np.polyfit([0.0, g * h, h], [0.0, g * h * v_1, u], 2))

    def integrand(s):
        v = np.polyval(du, s)
        return math.exp(k * (h - s)) * np.polyval(Q, s) * (XI[1] if v > 0 else XI[0]) * v

    roots = sorted(r.real for r in np.roots(du) if abs(r.imag) < 1e-12 and 0 < r.real < h)
    edges = [0.0, *roots, h]
    value = sum(
        quad(integrand, a, b, epsabs=0, epsrel=1e-12)[0] for a, b in itertools.pairwise(edges)
    )
    return math.exp(k * h) * x + value / l_oce


def _gain(p, v):
    return jnp.where(v > 0, XI[1], XI[0])


def _f2c(k, x, Qs, v_1, u, h, l_oce):
    p = SimpleNamespace(muscle=SimpleNamespace(l_oce=l_oce))
    weights = collocation_weights(jnp.float64(k), h)
    return float(collocation_history(_gain, p, math.exp(k * h) * x, weights, Qs, v_1, u, h))


#: A step at stimulation onset: ``Q`` rises sevenfold within it (``Q_n, Q_1, Q_2``).
ONSET_Q = (0.05, 0.2, 0.35)


@pytest.mark.parametrize("k", [0.0, -2.0, -526.0, -4e4])
@pytest.mark.parametrize("v_1, u", [(30.0, 40e-3), (-30.0, -20e-3)])
def test_f2c_is_exact_where_the_velocity_keeps_its_sign(k, v_1, u):
    """Without a turn F2c is the convolution of its interpolants, however stiff the filter."""
    got = _f2c(k, 0.3, ONSET_Q, v_1, u, 1e-3, 13.0)
    assert got == pytest.approx(_f2c_reference(k, 0.3, ONSET_Q, v_1, u, 1e-3, 13.0), rel=1e-12)


@pytest.mark.parametrize("v_1, u", [(-30.0, 25e-3), (30.0, -5e-3)])
def test_f2c_splits_a_turning_step_between_the_gains(v_1, u):
    """A turn within the step: exact for the running sum (``k = 0``, ED's permanent term, which
    keeps an error for good); for ED's fastest filter at 1 ms (``k h = -0.53``) within 2 % of
    the step's own induction (the line for ``exp(k r)`` on the near part)."""
    h, x = 1e-3, 0.3
    for k, rel in ((0.0, 1e-12), (-2.0, 1e-6), (-526.0, 0.02)):
        induced = _f2c_reference(k, x, ONSET_Q, v_1, u, h, 13.0) - math.exp(k * h) * x
        error = _f2c(k, x, ONSET_Q, v_1, u, h, 13.0) - math.exp(k * h) * x - induced
        assert abs(error) <= rel * abs(induced)


@pytest.mark.parametrize("k", [0.0, -526.0, -4e4])
def test_f2c_is_continuous_where_a_turn_enters_or_leaves_the_step(k):
    """``u'(h) = 0`` at ``u = h v_1 / (2 - g)`` and ``u'(0) = 0`` at ``u = h v_1 / g``: there the
    turn reaches the step's end or start, and the history does not jump."""
    h, v_1, eps = 1e-3, 30.0, 1e-10
    for u in (h * v_1 / (2 - GAMMA), h * v_1 / GAMMA):
        left, right = (_f2c(k, 0.3, ONSET_Q, v_1, u + d, h, 13.0) for d in (-eps, eps))
        slope = abs(_f2c(k, 0.3, ONSET_Q, v_1, u + 1e-6, h, 13.0) - right) / 1e-6
        assert abs(left - right) <= 4 * eps * slope + 1e-15


def test_folded_stages_give_the_per_filter_step(onset):
    """ED's stages solve on the amplitude-weighted sum of its filters alone (``Constants.folded``,
    formed before the Newton iterations): every step of the onset and a stretch that turns the CE
    within a step equals the step that forms every filter in every iteration, to rounding."""
    p = mj.load_params(None, model="ed")
    protocol = _onset_then_stretch(onset)
    dynamics, dt = EXPONENTIAL_DECAY.dynamics, 1e-3
    l_m = jnp.asarray(protocol.l_m)
    xs = (l_m[:-1], l_m[1:], jnp.asarray(protocol.stimulation[:-1]))

    def run(constants):
        def one(state, x):
            state = sdirk2_step(dynamics, p, constants, state, *x, dt, 8)
            return state, state

        start = sdirk2_start(EXPONENTIAL_DECAY.init(p, l_m[0]), dt)
        return jax.lax.scan(one, start, xs)[1]

    folded = sdirk2_constants(dynamics, p, dt)
    assert folded.folded is not None
    got, want = run(folded), run(folded._replace(folded=None))
    assert np.ptp(np.asarray(want.l_ce)) > 0.1  # the CE moves (mm)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)


def test_gradient_matches_central_differences(onset):
    """The implicit gradient through both stages and a turning step, against central
    differences."""
    base = mj.load_params(None, model="ed")
    protocol = _onset_then_stretch(onset)

    def loss(tau_rise, xi_ec, xi_co):
        p = base._replace(
            muscle=base.muscle._replace(tau_rise=tau_rise),
            history=base.history._replace(xi_ec=xi_ec, xi_co=xi_co),
        )
        return jnp.sum(mj.simulate("ed", p, protocol, dt=5e-4, scheme="sdirk2").F)

    x = (base.muscle.tau_rise, base.history.xi_ec, base.history.xi_co)
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))
    _, grad = value_and_grad(*x)
    for i, g in enumerate(grad):
        step = 1e-6 * abs(x[i])
        up = [*x]
        down = [*x]
        up[i] += step
        down[i] -= step
        fd = (value_and_grad(*up)[0] - value_and_grad(*down)[0]) / (2 * step)
        assert float(g) == pytest.approx(float(fd), rel=1e-5)


def _fig3_fastest_ramp() -> mj.Protocol:
    """The -60 mm/s ramp of Fig. 3 up to 0.26 s: 150 ms of shortening, its end at 0.2 s and the
    force's recovery, where MH's effect weighting changes fastest."""
    muscle = mj.load_params(None, model="mh").muscle
    full = mj.isokinetic(mj.paper_ramps("fig3")["-60 mm/s"], muscle=muscle)
    n = int(np.searchsorted(np.asarray(full.time), 0.26))
    return mj.Protocol(
        np.asarray(full.time)[:n], np.asarray(full.l_m)[:n], np.asarray(full.stimulation)[:n], 1e-3
    )


def test_mh_corrector_reaches_the_documented_accuracy_at_1_ms():
    """MH with C2 (stage 2 solved again with the effect weighting at its own velocity): within
    0.15 % ``F_o`` of SDIRK2 at 1/32 ms at 1 ms (0.10 %; with the weighting lagged to ``v_1``
    alone, 0.20 %), and first order (the error about halves with the step)."""
    protocol = _fig3_fastest_ramp()
    F_o = mj.load_params(None, model="mh").muscle.F_o
    fine = _force("mh", protocol, 1e-3 / 32)
    errors = [np.max(np.abs(_force("mh", protocol, dt) - fine)) for dt in (1e-3, 5e-4)]
    assert errors[0] < 0.0015 * F_o
    assert 1.7 < errors[0] / errors[1] < 2.6


def test_mh_gradient_through_the_corrector_matches_central_differences():
    """Through both solves of stage 2 (the second's weighting depends on the first's root). The
    difference step is 1e-3 of each constant (truncation about 1e-6 of the slope): below 1e-4 the
    solves' tolerance shows in the quotient, the slopes being small (3e-4 N s and 9e-7 N s)."""
    base = mj.load_params(None, model="mh")
    full = _fig3_fastest_ramp()
    protocol = mj.Protocol(full.time[:41], full.l_m[150:191], full.stimulation[:41], 1e-3)

    def loss(g_co_ef, T_co):
        p = base._replace(history=base.history._replace(g_co_ef=g_co_ef, T_co=T_co))
        return jnp.sum(mj.simulate("mh", p, protocol, dt=1e-3, scheme="sdirk2").F)

    x = (base.history.g_co_ef, base.history.T_co)
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    _, grad = value_and_grad(*x)
    for i, g in enumerate(grad):
        step = 1e-3 * abs(x[i])
        up, down = [*x], [*x]
        up[i] += step
        down[i] -= step
        fd = (value_and_grad(*up)[0] - value_and_grad(*down)[0]) / (2 * step)
        assert float(g) == pytest.approx(float(fd), rel=1e-5)


def test_a_clipped_stage_is_flagged_and_its_gradient_is_finite():
    """A rigid tendon stretched at 5000 mm/s for 1 ms in a passive muscle: no force balance within
    the velocity bound; the step is clipped, the forces and gradient stay finite."""
    base = mj.load_params(None, model="h")
    t = np.arange(6) * 1e-3
    l_0 = float(_onset().l_m[0])
    l_m = l_0 + np.array([0.0, 0.0, 5.0, 5.0, 5.0, 5.0])
    protocol = mj.Protocol(t, l_m, np.zeros_like(t), 1e-3)

    def trace(see_s):
        p = base._replace(muscle=base.muscle._replace(see_s=see_s))
        return mj.simulate("h", p, protocol, dt=5e-4, scheme="sdirk2")

    run = jax.jit(trace)
    status = np.asarray(run(1e10).status)
    assert status[1] == SOLVED and status[2] == CLIPPED
    grad = jax.jit(jax.grad(lambda s: jnp.sum(trace(s).F)))(1e10)
    assert np.isfinite(float(grad))
    assert np.all(np.isfinite(np.asarray(run(1e10).F)))


def test_an_unsolved_stage_marks_the_step(onset):
    """One Newton iteration per stage leaves the onset's steps unsolved: the status says so."""
    p = mj.load_params(None, model="ed")
    trace = mj.simulate("ed", p, onset, dt=1e-3, scheme="sdirk2", iterations=1)
    assert not mj.solver_status(trace).converged


def test_an_unknown_scheme_is_refused_in_one_line(onset):
    p = mj.load_params(None, model="h")
    with pytest.raises(mj.ProtocolError, match=r"^unknown scheme 'rk4'; choose one of \[.*\]$"):
        mj.simulate("h", p, onset, scheme="rk4")


def test_scheme_reaches_the_simulation_through_the_cli(monkeypatch, capsys, tmp_path):
    reached = []

    def stop(*args, **kwargs):
        reached.append(kwargs["scheme"])
        raise MuscleJaxError("stopped before simulating")

    monkeypatch.setattr(cli_simulate, "isokinetic_sweep", stop)
    argv = ["simulate", "--model", "h", "--out", str(tmp_path / "o")]
    assert main([*argv, "--scheme", "sdirk2"]) == 2
    assert main(argv) == 2
    assert reached == ["sdirk2", "backward_euler"]
    assert main([*argv, "--scheme", "rk4"]) == 2
    assert "invalid choice: 'rk4'" in capsys.readouterr().err
