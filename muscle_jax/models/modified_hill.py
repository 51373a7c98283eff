"""Modified Hill model (MH): the H model plus the history force of Eqs 5–7.

``F_ce = Q F_i(l_ce) F_v(v_ce) + F_o dFh``. The accumulators take up the length change being solved
for, so the history force sits inside the implicit step; its effect weighting ``gamma_ef`` uses the
previous step's velocity (see :mod:`muscle_jax.history.modified_hill` for why).
"""

from __future__ import annotations

from muscle_jax.elements import force_velocity
from muscle_jax.history.modified_hill import (
    MHConstants,
    mh_force,
    mh_history_init,
    mh_induce,
)
from muscle_jax.models.base import Model, Params, State, implicit_step, initial_state
from muscle_jax.models.hill import hill_active_force


def init(p: Params, l_m) -> State:
    """Passive, isometric at MTC length ``l_m`` (mm), both accumulators empty."""
    return initial_state(
        p, l_m, lambda Q, l_ce: hill_active_force(p, Q, l_ce), mh_history_init(l_m.dtype)
    )


def step(p: Params, state: State, l_m, S, dt, iterations: int) -> State:
    """One step of the MH model to MTC length ``l_m`` (mm) under stimulation ``S``."""
    m, c = p.muscle, p.history

    v_ef = state.dl / (dt * m.l_oce)

    def advance(Q, dl):
        v_hat = dl / (dt * m.l_oce)
        history = mh_induce(c, state.history, Q, dl / m.l_oce, v_hat, m.v_tau, dt, v_ef)
        return v_hat, history

    def ce_force(Q, dl):
        v_hat, history = advance(Q, dl)
        l_ce = state.l_ce + dl
        hill = hill_active_force(p, Q, l_ce) * force_velocity(m, v_hat)
        return hill + m.F_o * mh_force(c, history, Q, l_ce / m.l_oce, m.v_tau)

    q, Q, dl = implicit_step(p, state, l_m, S, dt, iterations, ce_force)
    _, history = advance(Q, dl)
    return State(q=q, l_ce=state.l_ce + dl, dl=dl, history=history)


def history_force(p: Params, state: State, Q, v_hat):
    """``dFh`` of Eq 5 (``F_o``), as the last step's force balance used it."""
    m = p.muscle
    return mh_force(p.history, state.history, Q, state.l_ce / m.l_oce, m.v_tau)


MODIFIED_HILL = Model("mh", MHConstants, init, step, history_force)
