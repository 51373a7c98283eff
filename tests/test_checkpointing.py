"""Rematerialised chunks of the scan (``remat_steps``): the same values and gradients as the plain
scan, and memory that does not grow with every CE step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.simulate import REMAT_STEPS, chunk_samples

#: A coarse step (2 CE steps per 1 ms sample) and a chunk of 3 samples, so that the 0.26 s
#: protocol's 260 intervals leave a partly padded last chunk (260 = 86 * 3 + 2).
DT = 5e-4
REMAT = 6
FREE = {"h": ("fv_k", "fv_vmax"), "mh": ("T_ec", "T_co"), "ed": ("A", "C", "xi_ec")}


def _protocols():
    ramps = [mj.Ramp(-40.0, duration=0.06, after=0.0), mj.Ramp(8.0, duration=0.06, after=0.0)]
    return mj.stack([mj.isokinetic(r) for r in ramps])


def _objective(model, params, names, protocols, remat_steps):
    """A weighted sum of every force sample, as a function of the constants ``names``, with its
    gradient and the traces."""
    weights = jnp.linspace(0.5, 1.5, protocols.time.shape[1])

    def f(theta):
        values = dict(zip(names, theta, strict=True))
        muscle = params.muscle._replace(
            **{k: v for k, v in values.items() if k in params.muscle._fields}
        )
        history = params.history._replace(
            **{k: v for k, v in values.items() if k not in params.muscle._fields}
        )
        p = mj.Params(muscle, history)
        trace = mj.sweep(model, p, protocols, dt=DT, remat_steps=remat_steps)
        return jnp.sum(trace.F * weights[None, :]), trace

    return jax.jit(jax.value_and_grad(f, has_aux=True))


def test_chunk_sizes():
    assert chunk_samples(0, 10, 350) == 0
    assert chunk_samples(100, 10, 350) == 10
    assert chunk_samples(5, 10, 350) == 1
    assert chunk_samples(100, 1, 30) == 30
    assert chunk_samples(6, 2, 260) == 3


# H (no history state) and ED (the largest history state, a Newton solve per step); MH is checked
# below and through the fitting tests.
@pytest.mark.parametrize("model", ["h", "ed"])
def test_chunked_values_and_gradients_equal_the_plain_scan(model, default_params):
    params = default_params[model]
    names = FREE[model]
    start = [
        float(getattr(params.muscle if n in params.muscle._fields else params.history, n))
        for n in names
    ]
    theta = jnp.asarray(start)
    protocols = _protocols()
    (value0, plain), grad0 = _objective(model, params, names, protocols, 0)(theta)
    (value1, chunked), grad1 = _objective(model, params, names, protocols, REMAT)(theta)
    for field in ("F", "l_ce", "v_ce", "F_history"):
        np.testing.assert_allclose(
            getattr(chunked, field), getattr(plain, field), rtol=1e-12, atol=1e-12
        )
    np.testing.assert_allclose(value1, value0, rtol=1e-12)
    np.testing.assert_allclose(grad1, grad0, rtol=1e-10)
    assert np.all(np.abs(np.asarray(grad0)) > 0)


def test_default_chunks_at_the_default_dt_give_the_plain_scan(default_params):
    params = default_params["mh"]
    # 0.253 s: 253 intervals, 50 chunks of 5 samples and a padded 51st.
    protocol = mj.isokinetic(mj.Ramp(-27.0, duration=0.053, after=0.0))
    assert len(protocol.time) - 1 == 253
    plain = mj.simulate("mh", params, protocol, remat_steps=0)
    chunked = mj.simulate("mh", params, protocol)
    np.testing.assert_allclose(chunked.F, plain.F, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chunked.history, plain.history, rtol=1e-12, atol=1e-12)


def test_gradient_memory_does_not_grow_with_every_step(default_params):
    """The compiled gradient of a 1 s contraction at dt = 0.1 ms (10,000 CE steps): the plain
    scan's temporary buffers hold every step's residuals, the chunked one's a state per chunk."""
    params = default_params["mh"]
    protocol = mj.isokinetic(mj.Ramp(-27.0, after=0.7))

    def temp_bytes(remat_steps):
        def f(T_ec):
            p = params._replace(history=params.history._replace(T_ec=T_ec))
            return jnp.sum(mj.simulate("mh", p, protocol, remat_steps=remat_steps).F)

        compiled = jax.jit(jax.grad(f)).lower(params.history.T_ec).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    plain, chunked = temp_bytes(0), temp_bytes(REMAT_STEPS)
    steps = 10 * (len(protocol.time) - 1)
    # Each CE step leaves several float64 residuals in the plain scan.
    assert plain > 4 * 8 * steps
    assert chunked < plain / 5


def test_negative_remat_steps_are_refused(default_params):
    with pytest.raises(mj.ProtocolError, match="remat_steps"):
        mj.simulate("h", default_params["h"], mj.isokinetic(mj.Ramp(-27.0)), remat_steps=-1)
