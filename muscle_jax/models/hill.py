"""Classic Hill model (H): ``F_ce = Q F_i(l_ce) F_v(v_ce)``, no contraction history.

Each step solves ``Q F_i(l_ce + dl) F_v(dl / (dt l_oce)) = F_see(l_m - l_ce - dl)`` for ``dl``
(backward Euler). This replaces the explicit inversion ``v_ce = F_v^-1(F_see / (Q F_i))``, which
has no solution where ``Q F_i -> 0`` or where the ratio passes the eccentric asymptote; here the
forward curve, continued past its knee (:func:`muscle_jax.elements.force_velocity`), is all that is
needed, and ``Q F_i`` is floored at :data:`muscle_jax.elements.ACTIVE_FLOOR`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from muscle_jax.elements import ACTIVE_FLOOR, force_velocity, length_force
from muscle_jax.models.base import (
    Dynamics,
    Model,
    Params,
    State,
    implicit_step,
    initial_state,
)


class HillConstants(NamedTuple):
    """The H model has no history constants."""


def hill_active_force(p: Params, Q, l_ce):
    """Isometric active CE force ``max(Q F_i, ACTIVE_FLOOR) F_o`` (N)."""
    m = p.muscle
    active = Q * length_force(m, l_ce)
    return jnp.where(active > ACTIVE_FLOOR, active, ACTIVE_FLOOR) * m.F_o


def init(p: Params, l_m) -> State:
    """Passive, isometric at MTC length ``l_m`` (mm)."""
    return initial_state(p, l_m, lambda Q, l_ce: hill_active_force(p, Q, l_ce), ())


def step(p: Params, state: State, l_m, S, dt, iterations: int, square=None) -> State:
    """One step of the H model to MTC length ``l_m`` (mm) under stimulation ``S``."""
    m = p.muscle

    def ce_force(Q, dl):
        v_hat = dl / (dt * m.l_oce)
        return hill_active_force(p, Q, state.l_ce + dl) * force_velocity(m, v_hat)

    q, _, dl, residual = implicit_step(p, state, l_m, S, dt, iterations, ce_force, square)
    return State(q=q, l_ce=state.l_ce + dl, dl=dl, history=(), residual=residual)


def history_force(p: Params, state: State, Q, v_hat):
    """No history: zero."""
    return jnp.zeros_like(state.l_ce)


def ce_force(p: Params, Q, l_ce, v_ce, history, v_ef):
    """``F_ce = max(Q F_i(l_ce), ACTIVE_FLOOR) F_o F_v(v_ce / l_oce)`` (N)."""
    return hill_active_force(p, Q, l_ce) * force_velocity(p.muscle, v_ce / p.muscle.l_oce)


DYNAMICS = Dynamics(
    force=ce_force,
    rates=lambda p, Q, v_hat: (),
    decays=lambda p: (),
    with_effect=lambda history, v_ef: history,
)

HILL = Model("h", HillConstants, init, step, history_force, DYNAMICS)
