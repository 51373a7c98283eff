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
    mh_held,
    mh_history_init,
    mh_induce,
    mh_step_force,
)
from muscle_jax.models.base import Model, Params, State, implicit_step, initial_state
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


MODIFIED_HILL = Model("mh", MHConstants, init, step, history_force)
