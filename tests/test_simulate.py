"""The scanned simulator: dt convergence, vmap, compilation reuse, gradients, and no NaN."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.history.modified_hill import MHConstants
from muscle_jax.params import with_values
from muscle_jax.simulate import DEFAULT_DT, _simulate

PAPER = [
    r for fig in ("fig2", "fig3", "fig4", "fig5a", "fig5b") for r in mj.paper_ramps(fig).values()
]


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
def test_halving_dt_moves_no_force_sample_by_more_than_half_percent(model, default_params):
    p = default_params[model]
    coarse = mj.isokinetic_sweep(model, p, PAPER, dt=DEFAULT_DT)
    fine = mj.isokinetic_sweep(model, p, PAPER, dt=DEFAULT_DT / 2)
    worst = max(
        float(np.max(np.abs(np.asarray(a.F) - np.asarray(b.F))))
        for a, b in ((coarse.traces, fine.traces), (coarse.references, fine.references))
    )
    assert worst < 0.005 * p.muscle.F_o, f"{model}: {worst:.4f} N"


def _batch(default_params):
    ramps = [mj.Ramp(-27.0), mj.Ramp(8.0), mj.Ramp(-8.0, duration=0.05)]
    t_end = max(r.t_end for r in ramps)
    return [mj.isokinetic(r, t_end=t_end) for r in ramps]


@pytest.mark.parametrize("model", ["mh", "ed"])
def test_vmap_over_protocols_equals_python_loop(model, default_params):
    p = default_params[model]
    protocols = _batch(default_params)
    batched = mj.sweep(model, p, mj.stack(protocols))
    for i, proto in enumerate(protocols):
        single = mj.simulate(model, p, proto)
        np.testing.assert_allclose(batched.F[i], single.F, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batched.l_ce[i], single.l_ce, rtol=1e-12, atol=1e-12)


def test_vmap_over_parameter_sets_equals_python_loop(default_params):
    p = default_params["mh"]
    T_ec = np.array([-6.23, -3.0, -12.0])
    batch = p._replace(
        history=p.history._replace(T_ec=jnp.asarray(T_ec)),
        muscle=jax.tree_util.tree_map(lambda x: jnp.full(3, x), p.muscle),
    )
    batch = batch._replace(
        history=jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (3,)), batch.history)
    )
    proto = mj.isokinetic(mj.Ramp(8.0))
    batched = mj.sweep("mh", batch, proto, over="params")
    for i, t in enumerate(T_ec):
        single = mj.simulate("mh", p._replace(history=p.history._replace(T_ec=float(t))), proto)
        np.testing.assert_allclose(batched.F[i], single.F, rtol=1e-12, atol=1e-12)


def test_second_call_with_new_values_does_not_recompile(default_params):
    p = default_params["mh"]
    proto = mj.isokinetic(mj.Ramp(-27.0))
    mj.simulate("mh", p, proto)
    size = _simulate._cache_size()
    p2 = p._replace(history=p.history._replace(T_ec=-4.0, T_co=-1.0))
    proto2 = mj.isokinetic(mj.Ramp(-15.0))
    trace = mj.simulate("mh", p2, proto2)
    assert _simulate._cache_size() == size
    assert float(trace.F[150]) != float(mj.simulate("mh", p, proto).F[150])


# Gradients through a whole contraction, against central finite differences.
HISTORY_CONSTANTS = {
    "mh": list(MHConstants._fields),
    "ed": ["A", "B", "C", "D", "xi_ec", "xi_co", "a", "b", "c"],
}


def _loss_fn(model, p, names, protocols):
    stacked = mj.stack(protocols)

    @jax.jit
    def loss(theta):
        hist = p.history._replace(**{n: theta[i] for i, n in enumerate(names)})
        trace = mj.sweep(model, p._replace(history=hist), stacked)
        return jnp.mean(trace.F**2) / p.muscle.F_o**2

    return loss


@pytest.mark.parametrize("model", ["mh", "ed"])
def test_gradients_wrt_history_constants_match_finite_differences(model, default_params):
    p = default_params[model]
    if model == "ed":
        # ed_default's B is 0 (its kernel fit keeps the amplitudes non-negative), where the
        # decay rate b has no effect; a non-zero B lets every constant show.
        p = with_values(p, {"B": 30.0})
    names = HISTORY_CONSTANTS[model]
    protocols = [mj.isokinetic(mj.Ramp(-27.0)), mj.isokinetic(mj.Ramp(8.0))]
    loss = _loss_fn(model, p, names, protocols)
    theta = jnp.asarray([float(getattr(p.history, n)) for n in names])
    grad = np.asarray(jax.grad(loss)(theta))
    assert np.all(np.isfinite(grad))
    for i, name in enumerate(names):
        h = 1e-5 * max(abs(float(theta[i])), 1.0)
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (float(loss(theta + e)) - float(loss(theta - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=2e-4, abs=1e-9), name
        assert abs(fd) > 1e-7, f"{name} has no effect on the loss: the test would prove nothing"


def test_gradients_wrt_element_constants_match_finite_differences(default_params):
    p = default_params["h"]
    names = ["fv_k", "fv_vmax", "fv_b_ec", "see_s", "tau_rise", "tau_decay"]
    proto = mj.isokinetic(mj.Ramp(-27.0))

    @jax.jit
    def loss(theta):
        m = p.muscle._replace(**{n: theta[i] for i, n in enumerate(names)})
        return jnp.mean(mj.simulate("h", p._replace(muscle=m), proto).F ** 2)

    theta = jnp.asarray([float(getattr(p.muscle, n)) for n in names])
    grad = np.asarray(jax.grad(loss)(theta))
    for i, name in enumerate(names):
        h = 1e-5 * abs(float(theta[i]))
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (float(loss(theta + e)) - float(loss(theta - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=2e-4), name


def _all_finite(tree):
    return all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(tree))


def _hard_protocols(m):
    """Protocols that probe each singular corner of the element laws."""
    mid = float(mj.elements.optimum_mtc_length(m))
    fast = mj.Ramp(-500.0, duration=0.02)  # far past v_max: SEE goes slack
    stretch_at_release = mj.Ramp(300.0, duration=0.02, start=0.23, after=0.0)  # ratio past c_ec
    passive_shortening = mj.Ramp(-100.0, duration=0.05, stim_on=0.0, start=0.0)
    t = np.arange(351) * 1e-3
    quiet = mj.make_protocol(t, np.full_like(t, mid), np.zeros_like(t))  # never stimulated
    protocols = [mj.isokinetic(r, t_end=0.35) for r in (fast, stretch_at_release)]
    short = mj.isokinetic(passive_shortening, t_end=0.35)
    short = mj.Protocol(short.time, short.l_m, np.zeros_like(short.l_m), short.sample_dt)
    return [*protocols, short, quiet]


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
def test_no_nan_in_values_or_gradients_at_the_corners(model, default_params):
    p = default_params[model]
    p = p._replace(muscle=p.muscle._replace(Q_min=1e-6))  # activation near zero
    protocols = _hard_protocols(p.muscle)
    stacked = mj.stack(protocols)

    def loss(params):
        return jnp.sum(mj.sweep(model, params, stacked).F)

    trace = mj.sweep(model, p, stacked)
    assert _all_finite(trace)
    assert float(jnp.min(trace.F_see)) >= 0.0
    assert float(jnp.min(trace.F_see[0])) == 0.0, "the fast ramp must slacken the SEE"
    grads = jax.grad(loss)(p)
    assert _all_finite(grads)


def test_relaxation_passes_the_eccentric_asymptote(default_params):
    # A fast stretch at the end of stimulation: the SEE carries more than c_ec Q F_i F_o, where
    # the inverse force-velocity curve would not exist.
    p = default_params["h"]
    m = p.muscle
    proto = mj.isokinetic(mj.Ramp(300.0, duration=0.02, start=0.23, after=0.0), t_end=0.35)
    trace = mj.simulate("h", p, proto)
    fi = np.asarray(mj.elements.length_force(m, trace.l_ce))
    ratio = np.asarray(trace.F_see) / (np.asarray(trace.Q) * fi * m.F_o)
    assert np.max(ratio) > m.fv_c_ec
    assert _all_finite(trace)


def test_float32_runs_close_to_float64(default_params):
    p = default_params["mh"]
    proto = mj.isokinetic(mj.Ramp(-27.0))
    f64 = mj.simulate("mh", p, proto)
    f32 = mj.simulate("mh", p, proto, dtype=jnp.float32)
    assert f32.F.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(f32.F - f64.F))) < 0.005 * p.muscle.F_o


@pytest.mark.parametrize(
    "change, message",
    [
        ({"T_ec": 1.0}, "'T_ec' is a decay rate"),
        ({"F_o": float("nan")}, "'F_o' must be finite"),
        ({"fv_c_ec": 0.9}, "eccentric asymptote"),
        ({"Q_min": 1.0}, "'Q_min' must lie"),
    ],
)
def test_simulate_rejects_invalid_parameters(change, message, default_params):
    p = mj.params.with_values(default_params["mh"], change)
    with pytest.raises(mj.ParameterError, match=message):
        mj.simulate("mh", p, mj.isokinetic(mj.Ramp(-27.0)))


def test_simulate_rejects_parameters_of_another_model_and_bad_protocols(default_params):
    proto = mj.isokinetic(mj.Ramp(-27.0))
    with pytest.raises(mj.ParameterError, match="do not belong to model 'mh'"):
        mj.simulate("mh", default_params["ed"], proto)
    nan = mj.Protocol(proto.time, proto.l_m * np.nan, proto.stimulation, proto.sample_dt)
    with pytest.raises(mj.ProtocolError, match="l_m holds NaN"):
        mj.simulate("mh", default_params["mh"], nan)
    short = mj.Protocol(proto.time, proto.l_m[:-1], proto.stimulation, proto.sample_dt)
    with pytest.raises(mj.ProtocolError, match="differ in shape"):
        mj.sweep("mh", default_params["mh"], short)
    with pytest.raises(mj.ProtocolError, match="unknown model"):
        mj.simulate("xx", default_params["mh"], proto)


def test_mh_permanent_component_keeps_part_of_the_enhancement():
    """MH's permanent fraction ``p_ec``: 1.5 s (9 decay times of ``T_ec``) after a stretch, the
    published model's force is back at the isometric one (within 0.5 % ``F_o``: what is left is
    shortening history of the after-period's creep), while with ``p_ec = 0.5`` a large part of the
    enhancement remains, carried by the permanent accumulator alone."""
    p = mj.load_params(None, model="mh")
    ramp = mj.Ramp(8.0, duration=0.25, after=1.5, relaxation=0.0)
    protocol = mj.isokinetic(ramp)
    reference = mj.isometric_reference(ramp, protocol)
    published, permanent = (
        mj.simulate("mh", p._replace(history=p.history._replace(p_ec=f)), protocol)
        for f in (0.0, 0.5)
    )
    iso = mj.simulate("mh", p, reference)
    end = round(ramp.stim_off / 1e-3)
    assert abs(float(published.F[end] - iso.F[end])) < 5e-3 * p.muscle.F_o
    enhancement = float(permanent.F[end] - iso.F[end])
    assert enhancement > 0.1 * p.muscle.F_o
    hist = permanent.history
    assert float(hist.R_ec[end]) < 1e-3 * float(hist.P_ec[end])
    assert float(published.history.P_ec[end]) == 0.0
