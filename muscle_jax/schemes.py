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
state: a step that starts at a stimulation or ramp edge sees the input after the edge only. (Its
first stage's velocity, ``State.v_stage``, only starts the next step's first Newton solve.)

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
exact in its decay however stiff ``k``. A model whose rates are ``Q xi(v) v`` with one gain,
shared by every filter, that changes only at ``v = 0`` (ED; ``Dynamics.gain``) has its filters
advanced in stage 2 by collocation instead, F2c (:func:`collocation_history`): the convolution
of ``Q(s) xi(u'(s)) u'(s)`` with ``Q`` and the CE length change ``u`` the quadratics through the
stage times, split between the gains where ``u'`` changes sign within the step.

MH's effect weighting (Eq 7) is lagged, as backward Euler lags it by one step: stage 1 evaluates
it at the previous step's end velocity, stage 2 at ``v_1``, and stage 2 is then solved once more
with it at the ``v_2`` found (C2; ``Dynamics.effect``). What a step takes of the constants and
``dt`` alone is computed once per simulation (:func:`sdirk2_constants`). Where the force depends
on the filters only through their weighted sum (ED; ``Dynamics.amplitudes``), every update above
is folded into that sum before the Newton iterations, and the filters are formed at the step's
end. docs/numerics.md, "The SDIRK scheme", has the reasons and the measurements.

The state after a step records ``dl = v_2 h``, so that ``dl / dt`` is the CE velocity at the
sample time; its residual is the larger of the two stages' (a stage that fails marks the step).
"""

from __future__ import annotations

import functools
import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from muscle_jax.activation import activation_advance, activation_factors, active_state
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


#: Below this ``|z|``, :func:`psi` sums its power series; at and above it, its recurrence (whose
#: error grows as ``p! / |z|^p`` eps, at most 48 eps here).
SERIES_BELOW = 0.5
#: Terms of that series (the first left out is below ``0.5^12 / 12!``, 5e-13).
SERIES_TERMS = 12


def psi(z, top: int = 3):
    """``(psi_0(z), ..., psi_top(z))`` with ``psi_p(z) = int_0^1 exp(z x) x^p dx`` for ``z <= 0``,
    so that ``int_0^L exp(k r) r^p dr = L^(p+1) psi_p(k L)``: the power series ``sum_i z^i / (i!
    (i + p + 1))`` where ``|z| <`` :data:`SERIES_BELOW`, else the recurrence ``psi_0 = expm1(z) /
    z``, ``psi_p = (exp(z) - p psi_(p-1)) / z``. Each branch sees only its own arguments, so
    neither its values nor its gradient can be inf or NaN."""
    near = jnp.abs(z) < SERIES_BELOW
    zs = jnp.where(near, z, 0.0)
    zr = jnp.where(near, -SERIES_BELOW, z)
    powers = [jnp.ones_like(zs)]
    for i in range(1, SERIES_TERMS):
        powers.append(powers[-1] * zs / i)
    series = [sum(c / (i + p + 1) for i, c in enumerate(powers)) for p in range(top + 1)]
    e = jnp.exp(zr)
    recurrence = [jnp.expm1(zr) / zr]
    for p in range(1, top + 1):
        recurrence.append((e - p * recurrence[-1]) / zr)
    return tuple(jnp.where(near, a, b) for a, b in zip(series, recurrence, strict=True))


def moments(k, L):
    """``(M_0, ..., M_3)``, ``M_p = int_0^L exp(k r) r^p dr`` (s^(p+1)), for a decay rate
    ``k <= 0`` (1/s) and ``L >= 0`` (s)."""
    return tuple(L ** (p + 1) * value for p, value in enumerate(psi(k * L)))


def collocation_polynomial(Q_n, Q_1, Q_2, v_1, u, dt):
    """F2c's interpolants, in ``r`` (s before the step's end): the coefficients of ``Q(r)``,
    the quadratic through ``Q_2`` at ``r = 0``, ``Q_1`` at ``(1 - g) h`` and ``Q_n`` at ``h``;
    and of ``u'(r)`` (mm/s per ``s^p``), ``u`` the CE length change (mm) from ``t_n``, the
    quadratic through ``u(t_n) = 0``, ``u(t_n + g h) = g h v_1`` and ``u(t_n + h) = u``."""
    g = GAMMA
    rho = (1.0 - g) * dt
    d1 = (Q_1 - Q_2) / rho
    d2 = ((Q_n - Q_1) / (dt - rho) - d1) / dt
    beta = (u / dt - v_1) / rho
    v_end = v_1 + beta * (2.0 - g) * dt
    return (Q_2, d1 - d2 * rho, d2), (v_end, -2.0 * beta)


def collocation_weights(k, dt):
    """What F2c needs of one filter of decay rate ``k`` (1/s) over a step of ``dt`` seconds,
    outside the Newton iterations: its :func:`moments` ``M_0 .. M_3``, and the line ``E_0 + E_1
    r`` with the same integral and first moment as ``exp(k r)`` over the step, the exponential of
    the part of a step that turns (:func:`collocation_history`); the line is ``exp(k r)`` itself
    for ``k = 0``."""
    M = moments(k, dt)
    E1 = 12.0 * (M[1] - 0.5 * dt * M[0]) / dt**3
    return M, M[0] / dt - 0.5 * dt * E1, E1


def collocation_history(gain, p: Params, decayed, weights, Qs, v_1, u, dt):
    """F2c: every filter at the step's end, ``exp(k h) X_n`` (``decayed``) plus the convolution
    ``int_0^h exp(k r) Q(r) xi(u'(r)) u'(r) dr / l_oce`` of :func:`collocation_polynomial`'s
    interpolants (``weights``: every filter's :func:`collocation_weights`; ``gain``: ``(p,
    v_hat) -> xi``, shared by every filter, ``Dynamics.gain``). Linear in ``decayed`` and
    ``weights`` together: given the filters' weighted sums of both, it gives theirs.

    ``Q(r) u'(r) = sum_p c_p r^p`` is a cubic, so where the velocity keeps its sign over the step
    this is ``xi_end sum_p c_p M_p``, exact. Where it turns, at ``r_c`` (``u'(r_c) = 0``), the
    part ``[0, r_c]`` nearest the step's end has the end's gain and the rest the start's:
    ``xi_start T + (xi_end - xi_start) N``, ``T`` the whole step's integral and ``N`` the near
    part's, taken with the line ``E_0 + E_1 r`` for ``exp(k r)``: a polynomial in ``r_c`` (no
    exponential in the Newton iterations), plus what the line misses of ``T``, in proportion to
    ``r_c / h``. Exact for the running sum (``k = 0``, where the line is ``exp(k r)``), within
    ``O((k h)^2)`` of the step's induction for the others; ``N`` is 0 at ``r_c = 0`` and ``T`` at
    ``r_c = h``, so the history is continuous in ``u`` where a turn enters or leaves the step."""
    per_l_oce = 1.0 / p.muscle.l_oce
    Q_n, Q_1, Q_2 = Qs
    (q0, q1, q2), (w0, w1) = collocation_polynomial(Q_n, Q_1, Q_2, v_1, u, dt)
    c = (q0 * w0, q0 * w1 + q1 * w0, q1 * w1 + q2 * w0, q2 * w1)
    v_end, v_start = w0, w0 + w1 * dt
    turns = (v_start > 0) != (v_end > 0)
    safe = jnp.where(turns, w1, -1.0)
    r_c = jnp.where(turns, jnp.clip(-w0 / safe, 0.0, dt), 0.0)

    def moments_to(r):
        # int_0^r of c(r') and of r' c(r'): the line's integral is E_0 A + E_1 B for every filter.
        A = sum(ci * r ** (i + 1) / (i + 1) for i, ci in enumerate(c))
        B = sum(ci * r ** (i + 2) / (i + 2) for i, ci in enumerate(c))
        return A, B

    (A, B), (A_h, B_h) = moments_to(r_c), moments_to(dt)
    xi_end, xi_start = gain(p, v_end * per_l_oce), gain(p, v_start * per_l_oce)

    def one(x, weight):
        M, E0, E1 = weight
        total = sum(ci * mi for ci, mi in zip(c, M, strict=True))
        line = E0 * A + E1 * B
        # What the line misses of the whole step, shared in proportion to r_c: N = T at r_c = h.
        near = line + (total - E0 * A_h - E1 * B_h) * (r_c / dt)
        return x + per_l_oce * (
            xi_start * total + (xi_end - xi_start) * jnp.where(turns, near, total)
        )

    return jax.tree_util.tree_map(one, decayed, weights)


def _apply(folded: bool, weights, values):
    """``w_f x_f`` for every filter ``f``; with ``folded``, their sum (the weights of
    :attr:`Constants.folded`, which carry the amplitudes)."""
    products = jax.tree_util.tree_map(lambda w, x: w * x, weights, values)
    return sum(jax.tree_util.tree_leaves(products)) if folded else products


def _plus(a, b):
    """``a + b`` filter by filter (or of two sums)."""
    return jax.tree_util.tree_map(jnp.add, a, b)


def _fold(amplitudes, per_filter):
    """``sum_f a_f W_f``: the weighted sum over the filters of what a filter's update takes
    (``W_f`` a number or a tuple of them), for a model whose force depends on its filters only
    through ``sum_f a_f X_f`` (``Dynamics.amplitudes``); the updates are linear in ``W_f``."""
    parts = jax.tree_util.tree_structure(amplitudes).flatten_up_to(per_filter)
    scaled = [
        jax.tree_util.tree_map(lambda w, a=a: a * w, part)
        for a, part in zip(jax.tree_util.tree_leaves(amplitudes), parts, strict=True)
    ]
    return functools.reduce(_plus, scaled)


class Filters(NamedTuple):
    """What the filters' updates F1, F2 and F2c take of the constants and ``dt``, per filter; in
    :attr:`Constants.folded`, each times the filter's amplitude, and F2c's weights summed over
    the filters (:func:`_fold`)."""

    decay_h1: Any  # exp(k g h)
    weight: Any  # w(k, g h): the last piece of both stages
    decay_h: Any  # exp(k h)
    piece: Any  # exp(k g h) w(k, (1 - g) h): F2's first piece
    collocation: Any  # collocation_weights per filter (models with a gain), else None


class Constants(NamedTuple):
    """What an SDIRK step takes of the constants and ``dt`` alone, computed once per simulation
    (:func:`sdirk2_constants`) rather than in every step: inside the step's ``lax.cond`` on the
    SEE path XLA would compute them again in every step, for every contraction where the batch
    has constants of its own."""

    activation: tuple  # activation_factors over g h and over (1 - g) h
    filters: Filters  # per filter
    folded: Filters | None  # weighted by the amplitudes and summed (Dynamics.amplitudes), or None
    square: Any  # the SEE path: a Python bool, or square_see's unbatched boolean


def sdirk2_constants(dynamics: Dynamics, p: Params, dt, square: bool | None = None) -> Constants:
    """The :class:`Constants` of SDIRK steps of ``dt`` seconds with the constants ``p``;
    ``square``: the SEE path where it is known before tracing (None: :func:`square_see`, a
    ``lax.cond`` in every step)."""
    m = p.muscle
    g = GAMMA
    h1, h2 = g * dt, (1.0 - g) * dt
    decays = dynamics.decays(p)

    def per_filter(f):
        return jax.tree_util.tree_map(f, decays)

    filters = Filters(
        decay_h1=per_filter(lambda k: jnp.exp(k * h1)),
        weight=per_filter(lambda k: exact_weight(k, h1)),
        decay_h=per_filter(lambda k: jnp.exp(k * dt)),
        piece=per_filter(lambda k: jnp.exp(k * h1) * exact_weight(k, h2)),
        collocation=None
        if dynamics.gain is None
        else per_filter(lambda k: collocation_weights(k, dt)),
    )
    folded = None
    if dynamics.amplitudes is not None:
        amplitudes = dynamics.amplitudes(p)

        def scaled(per_filter):
            return jax.tree_util.tree_map(jnp.multiply, amplitudes, per_filter)

        folded = Filters(
            decay_h1=scaled(filters.decay_h1),
            weight=scaled(filters.weight),
            decay_h=scaled(filters.decay_h),
            piece=scaled(filters.piece),
            collocation=None
            if filters.collocation is None
            else _fold(amplitudes, filters.collocation),
        )
    return Constants(
        activation=(activation_factors(m, h1), activation_factors(m, h2)),
        filters=filters,
        folded=folded,
        square=square_see(m) if square is None else square,
    )


def sdirk2_start(state: State, dt) -> State:
    """The state a simulation's first SDIRK step starts from: ``state`` with ``v_stage``, where
    the first stage's solve of the next step starts, set to the CE velocity of its last step
    (``state.dl / dt``; zero for a muscle at rest)."""
    return state._replace(v_stage=state.dl / dt)


def sdirk2_step(
    dynamics: Dynamics,
    p: Params,
    c: Constants,
    state: State,
    l_start,
    l_end,
    S,
    dt,
    iterations: int,
) -> State:
    """One SDIRK step (S1, S2, F1, F2 or F2c, C2 above) of ``dt`` seconds from MTC length
    ``l_start`` to ``l_end`` (mm, linear in between) under stimulation ``S``, with the
    :class:`Constants` ``c`` of :func:`sdirk2_constants`. Where the model's force depends on its
    filters only through their weighted sum (``Dynamics.amplitudes``), the stages' Newton
    iterations see that sum alone (:attr:`Constants.folded`), and the filters themselves are
    formed once, at the step's end."""
    m = p.muscle
    g = GAMMA
    h1, h2 = g * dt, (1.0 - g) * dt
    q1 = activation_advance(state.q, S, c.activation[0])
    q2 = activation_advance(q1, S, c.activation[1])
    Q1, Q2 = active_state(m, q1), active_state(m, q2)
    l_m1 = l_start + g * (l_end - l_start)
    v_bound = V_BOUND * m.l_oce
    per_l_oce = 1.0 / m.l_oce
    v_n = state.dl / dt
    v_ef1 = v_n * per_l_oce
    folded = c.folded is not None
    f = c.filters if c.folded is None else c.folded
    force = dynamics.summed_force if folded else dynamics.force

    def clamp(u, lo, hi, v):
        return jnp.where(u >= hi, v_bound, jnp.where(u <= lo, -v_bound, v))

    def stage2_history(f: Filters, folded: bool, v1):
        # F2 or F2c at the whole step's length change u, per filter or folded.
        start = h2 * v1
        decayed = _apply(folded, f.decay_h, state.history)
        if f.collocation is None:
            held2 = _plus(decayed, _apply(folded, f.piece, dynamics.rates(p, Q1, v1 * per_l_oce)))

            def history2(u):
                v = (u - start) / h1
                return _plus(held2, _apply(folded, f.weight, dynamics.rates(p, Q2, v * per_l_oce)))

            return history2
        Qs = (active_state(m, state.q), Q1, Q2)
        return lambda u: collocation_history(
            dynamics.gain, p, decayed, f.collocation, Qs, v1, u, dt
        )

    def stages(square: bool):
        # Stage 1 (S1, F1): a backward Euler step of g h.
        lo1, hi1 = -v_bound * h1, v_bound * h1
        held1 = _apply(folded, f.decay_h1, state.history)

        def force1(u):
            v = u / h1
            history = _plus(held1, _apply(folded, f.weight, dynamics.rates(p, Q1, v * per_l_oce)))
            return force(p, Q1, state.l_ce + u, v, history, v_ef1)

        # Start: the velocity linear through the last step's v_1 (at g h before t_n) and v_n.
        x0 = h1 * (v_n + (v_n - state.v_stage) * (g / (1.0 - g)))
        u1, r1 = solve_stage(m, l_m1, state.l_ce, x0, lo1, hi1, iterations, force1, square)
        v1 = clamp(u1, lo1, hi1, u1 / h1)
        v_ef2 = v1 * per_l_oce

        # Stage 2 (S2, F2): the whole step's length change u, v_2 = (u - (1 - g) h v_1) / (g h).
        start = h2 * v1
        lo2, hi2 = start - v_bound * h1, start + v_bound * h1
        history2 = stage2_history(f, folded, v1)

        def force2(u, v_ef=v_ef2):
            v = (u - start) / h1
            return force(p, Q2, state.l_ce + u, v, history2(u), v_ef)

        # Warm start: the velocity linear through v_n and v_1 (at g h) over the step.
        x0 = dt * (v_n + (v1 - v_n) / (2.0 * g))
        u2, r2 = solve_stage(m, l_end, state.l_ce, x0, lo2, hi2, iterations, force2, square)
        v2 = clamp(u2, lo2, hi2, (u2 - start) / h1)
        if dynamics.effect:
            # The corrector pass (C2): once more, the effect weighting at the v_2 just found.
            v_ef2 = v2 * per_l_oce
            force_c2 = partial(force2, v_ef=v_ef2)
            u2, r2 = solve_stage(m, l_end, state.l_ce, u2, lo2, hi2, iterations, force_c2, square)
            v2 = clamp(u2, lo2, hi2, (u2 - start) / h1)
        filters = stage2_history(c.filters, False, v1)(start + v2 * h1)
        return u2, v2, dynamics.with_effect(filters, v_ef2), jnp.maximum(r1, r2), v1

    if isinstance(c.square, bool):
        u, v, history, residual, v1 = stages(c.square)
    else:
        u, v, history, residual, v1 = lax.cond(
            c.square, lambda: stages(True), lambda: stages(False)
        )
    return State(
        q=q2, l_ce=state.l_ce + u, dl=v * dt, history=history, residual=residual, v_stage=v1
    )
