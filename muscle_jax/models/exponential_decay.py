"""Exponential decay model (ED): ``F_ce = Q F_i(l_ce) + F_o dF_ed``, Eq 8, with no force–velocity
curve at all.

The instantaneous stiffness of the history term, ``Q**2 xi K(0) F_o / l_oce``, makes an explicit
update unstable; the implicit step solves ``Q F_i(l_ce + dl) + F_o dF_ed(dl) = F_see(l_m - l_ce -
dl)``, monotone in ``dl``, and is differentiated implicitly.
"""

from __future__ import annotations

from muscle_jax.elements import length_force
from muscle_jax.history.exponential_decay import (
    EDConstants,
    EDHistory,
    ed_force,
    ed_gain,
    ed_held,
    ed_history_init,
    ed_induce,
    ed_step_force,
)
from muscle_jax.models.base import (
    Dynamics,
    Model,
    Params,
    State,
    implicit_step,
    initial_state,
)


def ed_active_force(p: Params, Q, l_ce):
    """Isometric active CE force ``Q F_i F_o`` (N)."""
    m = p.muscle
    return Q * length_force(m, l_ce) * m.F_o


def init(p: Params, l_m) -> State:
    """Passive, isometric at MTC length ``l_m`` (mm), every filter empty."""
    return initial_state(
        p, l_m, lambda Q, l_ce: ed_active_force(p, Q, l_ce), ed_history_init(l_m.dtype)
    )


def step(p: Params, state: State, l_m, S, dt, iterations: int, square=None) -> State:
    """One step of the ED model to MTC length ``l_m`` (mm) under stimulation ``S``."""
    m, c = p.muscle, p.history
    per_l_oce = 1.0 / m.l_oce
    held = ed_held(c, state.history, dt)

    def ce_force(Q, dl):
        history = ed_step_force(c, held, Q, dl * per_l_oce)
        return ed_active_force(p, Q, state.l_ce + dl) + m.F_o * history

    q, Q, dl, residual = implicit_step(p, state, l_m, S, dt, iterations, ce_force, square)
    history = ed_induce(c, state.history, Q, dl * per_l_oce, dt)
    return State(q=q, l_ce=state.l_ce + dl, dl=dl, history=history, residual=residual)


def history_force(p: Params, state: State, Q, v_hat):
    """``dF_ed`` of Eq 8 (``F_o``)."""
    return ed_force(p.history, state.history, Q)


def summed_force(p: Params, Q, l_ce, v_ce, s, v_ef):
    """``F_ce = Q F_i(l_ce) F_o + F_o Q s`` (N), Eq 8, from the filters' weighted sum ``s = A X_a
    + B X_b + C X_c + D X_D`` (``F_o``)."""
    return ed_active_force(p, Q, l_ce) + p.muscle.F_o * Q * s


def ce_force(p: Params, Q, l_ce, v_ce, history, v_ef):
    """``F_ce = Q F_i(l_ce) F_o + F_o dF_ed`` (N), Eq 8, from the filter state ``history``."""
    return ed_active_force(p, Q, l_ce) + p.muscle.F_o * ed_force(p.history, history, Q)


def rates(p: Params, Q, v_hat) -> EDHistory:
    """Induction rate of every filter, ``Q xi_j v_hat`` (``l_oce``/s): Eq 8's recursion in
    continuous time, ``d X_k / dt = k X_k + Q xi_j v_hat`` and ``d X_D / dt = Q xi_j v_hat``."""
    added = Q * ed_gain(p.history, v_hat) * v_hat
    return EDHistory(added, added, added, added)


def decays(p: Params) -> EDHistory:
    """The filters' decay rates ``a, b, c`` (1/s) and 0 for the running sum ``X_D``."""
    c = p.history
    return EDHistory(c.a, c.b, c.c, 0.0 * c.D)


def amplitudes(p: Params) -> EDHistory:
    """The kernel amplitudes ``A, B, C, D`` (``F_o`` per ``l_oce``) that weight the filters in
    ``dF_ed`` (Eq 8): the force depends on them only through that sum."""
    c = p.history
    return EDHistory(c.A, c.B, c.C, c.D)


DYNAMICS = Dynamics(
    force=ce_force,
    rates=rates,
    decays=decays,
    with_effect=lambda history, v_ef: history,
    gain=lambda p, v_hat: ed_gain(p.history, v_hat),
    amplitudes=amplitudes,
    summed_force=summed_force,
)

EXPONENTIAL_DECAY = Model("ed", EDConstants, init, step, history_force, DYNAMICS)
