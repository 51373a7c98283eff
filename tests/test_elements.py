"""Element laws (Eqs 1-4) against independent formulas, and finite gradients at their boundaries."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax import elements as el


@pytest.fixture(scope="module")
def m():
    return mj.load_params("rat_gm", model="h").muscle


def test_concentric_branch_is_hills_equation(m):
    # Hill (1938): (F + a)(v + b) = (F_o + a) b with shortening speed v > 0, a = k F_o,
    # b = k v_max; written independently of Eq 4's a_j, b_j, c_j.
    speed = np.linspace(0.0, m.fv_vmax, 41)
    k = m.fv_k
    hill = ((1 + k) * k * m.fv_vmax / (speed + k * m.fv_vmax)) - k
    np.testing.assert_allclose(el.force_velocity(m, -speed), hill, rtol=1e-12, atol=1e-12)
    assert float(el.force_velocity(m, -m.fv_vmax)) == pytest.approx(0.0, abs=1e-12)


def test_force_velocity_is_one_at_v_tau_from_both_sides(m):
    m2 = m._replace(v_tau=0.3)
    for mm in (m, m2):
        for side in (-1e-9, 1e-9):
            assert float(el.force_velocity(mm, mm.v_tau + side)) == pytest.approx(1.0, abs=1e-8)


def test_eccentric_branch_slope_asymptote_and_knee(m):
    slope0 = float(jax.grad(lambda v: el.force_velocity(m, v))(1e-9))
    assert slope0 == pytest.approx((m.fv_c_ec - 1) / m.fv_b_ec, rel=1e-6)
    v = np.linspace(0.0, 200.0, 4001)
    f = np.asarray(el.force_velocity(m, v))
    assert np.all(np.diff(f) > 0), "the curve must keep rising past the knee"
    u_knee = m.fv_b_ec * el.ECCENTRIC_KNEE / (1 - el.ECCENTRIC_KNEE)
    f_knee = 1 + el.ECCENTRIC_KNEE * (m.fv_c_ec - 1)
    assert float(el.force_velocity(m, u_knee)) == pytest.approx(f_knee, rel=1e-12)
    left = jax.grad(lambda x: el.force_velocity(m, x))(u_knee - 1e-7)
    right = jax.grad(lambda x: el.force_velocity(m, x))(u_knee + 1e-7)
    assert float(left) == pytest.approx(float(right), rel=1e-4), "C1 at the knee"


@pytest.mark.parametrize(
    "fn, x",
    [
        (lambda m, x: el.see_force(m, x), "l_osee"),
        (lambda m, x: el.force_velocity(m, x), 0.0),
        (lambda m, x: el.force_velocity(m, x), 1e6),
        (lambda m, x: el.force_velocity(m, x), -1e6),
        (lambda m, x: el.length_force(m, x), 0.0),
        (lambda m, x: el.pee_force(m, x), 0.0),
        (lambda m, x: el.see_length(m, x), 0.0),
    ],
)
def test_gradients_finite_at_boundaries(m, fn, x):
    x = m.l_osee if x == "l_osee" else x
    value, grads = jax.value_and_grad(lambda mm, xx: fn(mm, xx), argnums=(0, 1))(m, x)
    leaves = [value, grads[1], *jax.tree_util.tree_leaves(grads[0])]
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in leaves)


def test_see_force_and_its_inverse(m):
    forces = np.linspace(0.0, 2 * m.F_o, 9)
    lengths = el.see_length(m, forces)
    np.testing.assert_allclose(el.see_force(m, lengths), forces, rtol=1e-12, atol=1e-12)
    strain_at_Fo = (float(el.see_length(m, m.F_o)) - m.l_osee) / m.l_osee
    assert 0.04 <= strain_at_Fo <= 0.06, "SEE elongation at F_o: 4-6 % of l_osee (spec)"
    assert float(el.see_force(m, m.l_osee - 1.0)) == 0.0


def test_rat_gm_constants_meet_the_specification(m):
    assert float(el.pee_force(m, el.optimum_mtc_length(m))) <= 0.03 * m.F_o
    assert 0.25 <= m.fv_k <= 0.4 and 8 <= m.fv_vmax <= 12
    assert 1.5 <= m.fv_c_ec <= 1.8
    assert 0.005 <= m.tau_rise <= 0.015 and 0.020 <= m.tau_decay <= 0.050
    assert float(el.length_force(m, m.l_oce)) == pytest.approx(1.0)
    x = np.linspace(-0.3, 0.3, 61) * m.l_oce + m.l_oce
    assert int(np.argmax(el.length_force(m, x))) == 30, "maximum at optimum length"


def test_pee_never_negative(m):
    m2 = m._replace(pee_p2=-1.0, pee_w=1.0)
    assert float(jnp.min(el.pee_force(m2, jnp.linspace(1.0, 100.0, 50)))) >= 0.0
