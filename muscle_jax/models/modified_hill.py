"""Modified Hill model (MH): the H model plus the history force of Eqs 5–7.

``F_ce = Q F_i(l_ce) F_v(v_ce) + F_o dFh``. The accumulators take up the length change being solved
for, so the history force sits inside the implicit step; its effect weighting ``gamma_ef`` uses the
previous step's velocity (see :mod:`muscle_jax.history.modified_hill` for why).
"""

from __future__ import annotations

import jax.numpy as jnp

from muscle_jax.elements import force_velocity
from muscle_jax.history.modified_hill import (
    MHConstants,
    MHHistory,
    gamma,
    mh_force,
    mh_held,
    mh_history_init,
    mh_induce,
    mh_step_force,
)
from muscle_jax.models.base import (
    Dynamics,
    Model,
    Params,
    State,
    implicit_step,
    initial_state,
)
from muscle_jax.models.hill import hill_active_force


def init(p: Params, l_m) -> State:
    """Passive, isometric at MTC length ``l_m`` (mm), both accumulators empty."""
    return initial_state(
        p, l_m, lambda Q, l_ce: hill_active_force(p, Q, l_ce), mh_history_init(l_m.dtype)
    )


def step(p: Params, state: State, l_m, S, dt, iterations: int, square=None) -> State:
    """One step of the MH model to MTC length ``l_m`` (mm) under stimulation ``S``."""
    m, c = p.muscle, p.history
    # Normalising by l_oce multiplies by its inverse: the force balance below is evaluated in
    # every Newton iteration, where a division per use would cost as much as the history law.
    per_l_oce = 1.0 / m.l_oce
    per_step = per_l_oce / dt
    v_ef = state.dl * per_step
    held = mh_held(c, state.history, v_ef, m.v_tau, dt)

    def ce_force(Q, dl):
        v_hat = dl * per_step
        l_ce = state.l_ce + dl
        hill = hill_active_force(p, Q, l_ce) * force_velocity(m, v_hat)
        history = mh_step_force(c, held, Q, dl * per_l_oce, v_hat, l_ce * per_l_oce, m.v_tau)
        return hill + m.F_o * history

    q, Q, dl, residual = implicit_step(p, state, l_m, S, dt, iterations, ce_force, square)
    history = mh_induce(c, state.history, Q, dl * per_l_oce, dl * per_step, m.v_tau, dt, v_ef)
    return State(q=q, l_ce=state.l_ce + dl, dl=dl, history=history, residual=residual)


def history_force(p: Params, state: State, Q, v_hat):
    """``dFh`` of Eq 5 (``F_o``), as the last step's force balance used it."""
    m = p.muscle
    return mh_force(p.history, state.history, Q, state.l_ce / m.l_oce, m.v_tau)


def ce_force(p: Params, Q, l_ce, v_ce, history: MHHistory, v_ef):
    """``F_ce = Q F_i F_v F_o + F_o dFh`` (N), Eq 5 on the accumulators ``history`` with the
    effect weighting (Eq 7) at ``v_ef`` (``l_oce``/s)."""
    m = p.muscle
    hill = hill_active_force(p, Q, l_ce) * force_velocity(m, v_ce / m.l_oce)
    dFh = mh_force(p.history, history._replace(v_ef=v_ef), Q, l_ce / m.l_oce, m.v_tau)
    return hill + m.F_o * dFh


def rates(p: Params, Q, v_hat) -> MHHistory:
    """Eq 5a in continuous time: the process ``j`` of the velocity ``v_hat`` (``l_oce``/s) takes
    up ``I_j = Q gamma_j_in(v_hat) v_hat``, ``d R_j / dt = T_j R_j + (1 - p_j) I_j`` and
    ``d P_j / dt = p_j I_j`` (``l_oce``/s); ``v_ef`` does not evolve."""
    c, v_tau = p.history, p.muscle.v_tau
    eccentric = v_hat > v_tau
    induced = Q * gamma(jnp.where(eccentric, c.g_ec_in, c.g_co_in), v_hat) * v_hat
    ec = jnp.where(eccentric, induced, 0.0)
    co = jnp.where(eccentric, 0.0, induced)
    return MHHistory(
        R_ec=(1.0 - c.p_ec) * ec,
        R_co=(1.0 - c.p_co) * co,
        P_ec=c.p_ec * ec,
        P_co=c.p_co * co,
        v_ef=0.0 * v_hat,
    )


def decays(p: Params) -> MHHistory:
    """Decay rates ``T_ec, T_co`` (1/s) of the transient accumulators, 0 for the rest."""
    c = p.history
    zero = 0.0 * c.T_ec
    return MHHistory(R_ec=c.T_ec, R_co=c.T_co, P_ec=zero, P_co=zero, v_ef=zero)


DYNAMICS = Dynamics(
    force=ce_force,
    rates=rates,
    decays=decays,
    with_effect=lambda history, v_ef: history._replace(v_ef=v_ef),
    effect=True,
)

MODIFIED_HILL = Model("mh", MHConstants, init, step, history_force, DYNAMICS)
