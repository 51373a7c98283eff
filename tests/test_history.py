"""The recursive history filters against independent references on random CE length histories:
ED against the direct convolution sum of Eq 8, MH against the explicit accumulation of Eq 5."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.history.exponential_decay import ed_force, ed_history_init, ed_induce
from muscle_jax.history.modified_hill import mh_force, mh_history_init, mh_induce

DT = 1e-4


@pytest.fixture(scope="module")
def history():
    """A random CE history: length steps of both signs, active state, 400 steps."""
    rng = np.random.default_rng(7)
    n = 400
    dl = rng.normal(0.0, 2e-4, n) + np.where(np.arange(n) < 200, -1e-4, 5e-5)
    Q = np.clip(0.5 + 0.5 * np.sin(np.arange(n) / 50.0) + rng.normal(0, 0.05, n), 0.01, 1.0)
    return dl, Q


def test_ed_filters_equal_direct_convolution(history):
    dl, Q = history
    c = mj.load_params(None, model="ed").history

    def body(h, xs):
        q, d = xs
        h = ed_induce(c, h, q, d, DT)
        return h, ed_force(c, h, q)

    _, dF = jax.lax.scan(body, ed_history_init(), (jnp.asarray(Q), jnp.asarray(dl)))

    # Eq 8 summed directly: the CE length changes at a constant rate within each step, so step i
    # adds Q_i xi_i dl_i times the kernel averaged over that step, here by midpoint quadrature.
    n = len(dl)
    xi = np.where(dl > 0, c.xi_ec, c.xi_co)
    s = (np.arange(400) + 0.5) / 400 * DT

    def K(tau):
        return c.D + c.C * np.exp(c.c * tau) + c.B * np.exp(c.b * tau) + c.A * np.exp(c.a * tau)

    expected = np.empty(n)
    for k in range(n):
        lag = (k - np.arange(k + 1)) * DT
        K_step = K(lag[:, None] + s[None, :]).mean(axis=1)
        expected[k] = Q[k] * np.sum(Q[: k + 1] * xi[: k + 1] * dl[: k + 1] * K_step)
    np.testing.assert_allclose(np.asarray(dF), expected, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("p_ec, p_co", [(0.0, 0.0), (0.3, 0.6)])
def test_mh_accumulators_equal_explicit_sum(history, p_ec, p_co):
    """Eq 5a against its unrolled sum, without and with the permanent component."""
    dl, Q = history
    p = mj.load_params(None, model="mh")
    c, v_tau = p.history, p.muscle.v_tau
    c = c._replace(g_ec_in=0.2, p_ec=p_ec, p_co=p_co)  # exercise both induction weightings
    v = dl / DT
    v_ef = np.concatenate([[0.0], v[:-1]])  # effect weighted at the previous step's velocity
    l_ce_hat = 1.0 + np.cumsum(dl)

    def body(h, xs):
        q, d, vv, ve, lc = xs
        h = mh_induce(c, h, q, d, vv, v_tau, DT, ve)
        return h, (h.R_ec, h.R_co, h.P_ec, h.P_co, mh_force(c, h, q, lc, v_tau))

    xs = tuple(jnp.asarray(a) for a in (Q, dl, v, v_ef, l_ce_hat))
    _, (R_ec, R_co, P_ec, P_co, dFh) = jax.lax.scan(body, mh_history_init(), xs)

    # Eq 5a unrolled: R_j(n) = (1 - p_j) sum over steps i <= n of process j of
    # Q_i gamma_j_in(v_i) dl_i exp(T_j (n - i + 1) dt); P_j(n) the same sum times p_j, undecayed.
    n = len(dl)
    ec = v > v_tau
    exp_R, exp_P = {"ec": np.empty(n), "co": np.empty(n)}, {"ec": np.empty(n), "co": np.empty(n)}
    for k in range(n):
        i = np.arange(k + 1)
        decay = k - i + 1
        for j, mine, g_in, T, frac in (
            ("ec", ec[i], c.g_ec_in, c.T_ec, p_ec),
            ("co", ~ec[i], c.g_co_in, c.T_co, p_co),
        ):
            induced = np.where(mine, Q[i] * np.exp(g_in * v[i]) * dl[i], 0.0)
            exp_R[j][k] = (1.0 - frac) * np.sum(induced * np.exp(T * decay * DT))
            exp_P[j][k] = frac * np.sum(induced)
    for got, want in ((R_ec, exp_R["ec"]), (R_co, exp_R["co"])):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-10, atol=1e-15)
    for got, want in ((P_ec, exp_P["ec"]), (P_co, exp_P["co"])):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-10, atol=1e-15)

    x = l_ce_hat - c.x_offset
    expected_dF = Q * (
        (c.f_ec * x + c.h_ec) * np.exp(c.g_ec_ef * v_ef) * (exp_R["ec"] + exp_P["ec"])
        + (c.f_co * x + c.h_co)
        * np.exp(c.g_co_ef * np.minimum(v_ef, v_tau))
        * (exp_R["co"] + exp_P["co"])
    )
    np.testing.assert_allclose(np.asarray(dFh), expected_dF, rtol=1e-10, atol=1e-15)
    assert np.any(exp_R["ec"] != 0) and np.any(exp_R["co"] != 0)
    assert np.any(exp_P["ec"] != 0) == (p_ec > 0) and np.any(exp_P["co"] != 0) == (p_co > 0)
