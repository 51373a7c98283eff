"""The integration schemes of the CE step: backward Euler (each model's own ``step``) and the
two-stage, L-stable, stiffly accurate SDIRK of Alexander (1977), second order.

With ``g = 1 - 1/sqrt(2)`` and ``h`` the step (s), one ``"sdirk2"`` step from ``t_n`` is

    stage 1, at t_n + g h:  l_1 = l_n + g h v_1                                   (S1)
    stage 2, at t_n + h:    l_{n+1} = l_n + (1 - g) h v_1 + g h v_2                (S2)

the Butcher tableau ``[[g, 0], [1 - g, g]]`` with ``b`` its last row, each stage the force
balance ``F_ce(Q, l, v, history) = F_see(l_m - l)`` at its own time solved for one scalar, the
stage's CE length change, by the backward Euler step's root finder
(:func:`muscle_jax.models.base.solve_stage`): the same bracket (``|v| <= V_BOUND l_oce``), NaN
safety and implicit gradient. Stage 1 is a backward Euler step of ``g h``; stage 2 one of ``g h``
from the point ``l_n + (1 - g) h v_1``. The stages use nothing of the previous step but its end
state: a step that starts at a stimulation or ramp edge sees the input after the edge only.

The active state is advanced exactly to each stage's time (:func:`muscle_jax.activation.
activation_step` over ``g h``, then over ``(1 - g) h``: ``S`` is held over a sample interval).
Every history filter ``d X / dt = k X + rate(Q, v)`` (:class:`muscle_jax.models.base.Dynamics`)
is advanced exactly for the CE velocity the stages give, held piecewise constant: ``v_1`` over
``[t_n, t_n + g h]`` for stage 1, and ``v_1`` over ``[t_n, t_n + (1 - g) h]``, then ``v_2``,
for stage 2 (the two pieces of (S2)):

    X_1     = exp(k g h) X_n + w(k, g h) rate(Q_1, v_1)                                  (F1)
    X_{n+1} = exp(k h) X_n + exp(k g h) w(k, (1 - g) h) rate(Q_1, v_1)
              + w(k, g h) rate(Q_2, v_2)                                                 (F2)

with ``w(k, tau) = (exp(k tau) - 1) / k`` (``tau`` for ``k = 0``): the exact convolution for that
velocity, a quadrature with the scheme's nodes ``g, 1`` and weights ``1 - g, g``, second order and
exact in its decay however stiff ``k``. MH's effect weighting (Eq 7) is lagged by one stage, as
backward Euler lags it by one step: stage 1 evaluates it at the previous step's end velocity,
stage 2 at ``v_1``.

The state after a step records ``dl = v_2 h``, so that ``dl / dt`` is the CE velocity at the
sample time; its residual is the larger of the two stages' (a stage that fails marks the step).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

from muscle_jax.activation import activation_step, active_state
from muscle_jax.errors import ProtocolError
from muscle_jax.models.base import V_BOUND, Dynamics, Params, State, solve_stage, square_see

#: The schemes :func:`muscle_jax.simulate` takes (``scheme=``).
SCHEMES = ("backward_euler", "sdirk2")
#: The scheme of every call that names none.
DEFAULT_SCHEME = "backward_euler"
#: ``g = 1 - 1/sqrt(2)``: the diagonal of the two-stage SDIRK, L-stable and second order.
GAMMA = 1.0 - 1.0 / math.sqrt(2.0)


def check_scheme(scheme: str) -> str:
    """``scheme`` if it is one of :data:`SCHEMES`, else a one-line :class:`ProtocolError`."""
    if scheme not in SCHEMES:
        raise ProtocolError(f"unknown scheme {scheme!r}; choose one of {list(SCHEMES)}")
    return scheme


def exact_weight(k, tau):
    """``w(k, tau) = (exp(k tau) - 1) / k`` (s): the weight of a rate held constant over ``tau``
    seconds in a filter of decay rate ``k`` (1/s), ``tau`` for ``k tau -> 0``."""
    x = k * tau
    small = jnp.abs(x) < 1e-8
    x_safe = jnp.where(small, -1.0, x)
    return tau * jnp.where(small, 1.0 + 0.5 * x, jnp.expm1(x_safe) / x_safe)


def _advance(decays, history, pieces):
    """``exp(k T) X + sum_i exp(k s_i) w(k, tau_i) rate_i`` per filter, for the pieces
    ``(rate, tau_i, s_i)`` (``s_i``: the time from a piece's end to the end of all, ``T`` the
    pieces' total length)."""
    total = sum(tau for _, tau, _ in pieces)

    def one(k, x, *rates):
        out = jnp.exp(k * total) * x
        for rate, (_, tau, after) in zip(rates, pieces, strict=True):
            out = out + jnp.exp(k * after) * exact_weight(k, tau) * rate
        return out

    return jax.tree_util.tree_map(one, decays, history, *(r for r, _, _ in pieces))


def _held(decays, history, pieces, tau):
    """:func:`_advance` of ``pieces`` followed by a last piece of ``tau`` seconds at zero rate:
    what of F1 or F2 does not depend on the stage's unknown (computed once per stage)."""
    zero = jax.tree_util.tree_map(jnp.zeros_like, history)
    return _advance(decays, history, [*pieces, (zero, tau, 0.0)])


def _with(held, weight, rate):
    """``held + weight rate`` per filter: F1 or F2 at the stage's own rate."""
    return jax.tree_util.tree_map(lambda a, w, r: a + w * r, held, weight, rate)


def sdirk2_step(
    dynamics: Dynamics,
    p: Params,
    state: State,
    l_start,
    l_end,
    S,
    dt,
    iterations: int,
    square: bool | None = None,
) -> State:
    """One SDIRK step (S1, S2, F1, F2 above) of ``dt`` seconds from MTC length ``l_start`` to
    ``l_end`` (mm, linear in between) under stimulation ``S``; ``square`` as in
    :func:`muscle_jax.models.base.implicit_step` (None: one ``lax.cond`` per step)."""
    m = p.muscle
    g = GAMMA
    h1, h2 = g * dt, (1.0 - g) * dt
    q1 = activation_step(m, state.q, S, h1)
    q2 = activation_step(m, q1, S, h2)
    Q1, Q2 = active_state(m, q1), active_state(m, q2)
    l_m1 = l_start + g * (l_end - l_start)
    v_bound = V_BOUND * m.l_oce
    decays = dynamics.decays(p)
    # Both stages end with a piece of g h: one weight per filter, outside the Newton iterations.
    weight = jax.tree_util.tree_map(lambda k: exact_weight(k, h1), decays)
    per_l_oce = 1.0 / m.l_oce
    v_n = state.dl / dt
    v_ef1 = v_n * per_l_oce

    def clamp(u, lo, hi, v):
        return jnp.where(u >= hi, v_bound, jnp.where(u <= lo, -v_bound, v))

    def stages(square: bool):
        # Stage 1 (S1, F1): a backward Euler step of g h.
        lo1, hi1 = -v_bound * h1, v_bound * h1

        held1 = _held(decays, state.history, [], h1)

        def force1(u):
            v = u / h1
            history = _with(held1, weight, dynamics.rates(p, Q1, v * per_l_oce))
            return dynamics.force(p, Q1, state.l_ce + u, v, history, v_ef1)

        u1, r1 = solve_stage(m, l_m1, state.l_ce, v_n * h1, lo1, hi1, iterations, force1, square)
        v1 = clamp(u1, lo1, hi1, u1 / h1)
        rate1 = dynamics.rates(p, Q1, v1 * per_l_oce)
        v_ef2 = v1 * per_l_oce

        # Stage 2 (S2, F2): the whole step's length change u, v_2 = (u - (1 - g) h v_1) / (g h).
        start = h2 * v1
        lo2, hi2 = start - v_bound * h1, start + v_bound * h1

        held2 = _held(decays, state.history, [(rate1, h2, h1)], h1)

        def history2(v):
            return _with(held2, weight, dynamics.rates(p, Q2, v * per_l_oce))

        def force2(u):
            v = (u - start) / h1
            return dynamics.force(p, Q2, state.l_ce + u, v, history2(v), v_ef2)

        u2, r2 = solve_stage(m, l_end, state.l_ce, v1 * dt, lo2, hi2, iterations, force2, square)
        v2 = clamp(u2, lo2, hi2, (u2 - start) / h1)
        history = dynamics.with_effect(history2(v2), v_ef2)
        return u2, v2, history, jnp.maximum(r1, r2)

    if square is None:
        u, v, history, residual = lax.cond(
            square_see(m), lambda: stages(True), lambda: stages(False)
        )
    else:
        u, v, history, residual = stages(bool(square))
    return State(q=q2, l_ce=state.l_ce + u, dl=v * dt, history=history, residual=residual)
