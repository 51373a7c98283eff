"""What the three models share: parameters, state, the implicit CE step and the observed outputs.

A model is a pair of pure functions, ``init(params, l_m, S) -> state`` and
``step(params, state, l_m, S, dt, iterations, square=None) -> state``, over immutable pytrees, plus
``history_force`` for the outputs (``square``: see :func:`implicit_step`). Each step:

1. advances the active state ``Q`` (:mod:`muscle_jax.activation`);
2. solves the force balance of CE and SEE at the end of the step for the CE length change ``dl``
   (backward Euler): ``F_ce(dl) = F_see(l_m - l_ce - dl)``. The explicit update is unstable
   wherever the CE is stiff against the SEE (low ``Q`` in H and MH, always in ED), so every model
   takes the implicit step, solved by :func:`muscle_jax.numerics.solve_increasing`;
3. updates the model's history state with the solved ``dl``.

Each step also keeps the force residual its solve ended with (``State.residual``), from which
:func:`solve_status` tells a solved step from an unsolved or a clipped one (docs/numerics.md,
"Solver status").
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from muscle_jax.activation import activation_step, active_state
from muscle_jax.elements import SQUARE_EXPONENT, Muscle, pee_force, see_force, see_length
from muscle_jax.numerics import batch_all, solve_increasing_residual

#: Largest CE speed one step may take (``l_oce``/s): the bracket of the implicit step. Far above
#: any physiological speed (``fv_vmax`` is 5-15 ``l_oce``/s); reached where the CE is pulled out
#: of a relaxing muscle, or where no force balance exists at all. At 50 ``l_oce``/s the ED CE,
#: which has no force-velocity curve, hit it in the first millisecond of stimulation in 24 of the
#: paper's 28 contractions, leaving up to 1e-3 ``F_o`` of the force balance unsolved; at 200 none
#: does (docs/numerics.md, "Solver status").
V_BOUND = 200.0

#: Largest ``|F_ce - F_see|`` (fraction of ``F_o``) at which a step's force balance counts as
#: solved in the solver status: 1e-4 ``F_o``, 15 times below the scheme's accuracy (0.15 %
#: ``F_o``, docs/numerics.md) and 90 times above the largest residual of the paper's protocols
#: and the reference dataset in float64 (:func:`status_tolerance`; docs/numerics.md, "Solver
#: status").
STATUS_TOLERANCE = 1e-4

#: Solver status codes of a step, or of a sample (the worst of its steps): the force balance
#: solved; not solved (the residual above :func:`status_tolerance` after the Newton iterations);
#: the step clipped at the velocity bound :data:`V_BOUND` with the balance not holding; and, for a
#: sample, a CE (= SEE) force outside ``[0, MAX_CE_FORCE F_o]`` (:func:`force_status`).
SOLVED, UNSOLVED, CLIPPED, OUT_OF_BOUNDS = 0, 1, 2, 3
#: Largest CE force a result may report, in ``F_o``: above the eccentric plateau of any muscle
#: (1.5-1.8 ``F_o``) with the largest force enhancement after stretch added (tens of % ``F_o``).
#: A larger force is no muscle's, solved or not: constants outside the model's domain.
MAX_CE_FORCE = 2.5


class Params(NamedTuple):
    """A model's full parameter set: the element and activation constants, and its history ones."""

    muscle: Muscle
    history: Any


class State(NamedTuple):
    """The state carried from step to step.

    Attributes:
      q: normalised activation in ``[0, 1]`` (``Q = Q_min + (1 - Q_min) q``).
      l_ce: CE length (mm).
      dl: CE length change over the last step (mm); ``dl / dt`` is the CE velocity.
      history: the model's history state (empty for H).
      residual: ``|F_ce - F_see|`` that the last step's solve ended with (N;
        :func:`muscle_jax.numerics.solve_increasing_residual`).
      v_stage: the CE velocity of the last step's first stage (mm/s; SDIRK, the start of the
        next step's first solve), None for backward Euler.
    """

    q: jnp.ndarray
    l_ce: jnp.ndarray
    dl: jnp.ndarray
    history: Any
    residual: jnp.ndarray
    v_stage: Any = None


class Outputs(NamedTuple):
    """What one sample of a trace holds, in lab units (see :class:`muscle_jax.simulate.Trace`)."""

    Q: jnp.ndarray
    l_ce: jnp.ndarray
    v_ce: jnp.ndarray
    F_see: jnp.ndarray
    F_pee: jnp.ndarray
    F: jnp.ndarray
    F_history: jnp.ndarray
    history: Any


class Dynamics(NamedTuple):
    """A model's CE force and history written in continuous time, for the schemes other than its
    own backward Euler ``step`` (:mod:`muscle_jax.schemes`).

    Attributes:
      force: ``(p, Q, l_ce, v_ce, history, v_ef) -> F_ce`` (N): the CE force at CE length
        ``l_ce`` (mm), velocity ``v_ce`` (mm/s) and history state ``history``, the effect
        weighting of MH's Eq 7 evaluated at ``v_ef`` (``l_oce``/s; ignored by H and ED).
      rates: ``(p, Q, v_hat) -> history``: the induction rate of every history filter
        (``d X / dt = k X + rate``, ``l_oce``/s) at active state ``Q`` and CE velocity ``v_hat``
        (``l_oce``/s), with the structure of the history state.
      decays: ``p -> history``: every filter's decay rate ``k`` (1/s, 0 for a running sum).
      with_effect: ``(history, v_ef) -> history``: the history state that records ``v_ef`` as
        the velocity of its effect weighting (MH; the identity for H and ED).
      gain: ``(p, v_hat) -> xi`` or None: for a model whose every filter's rate is ``Q xi(v_hat)
        v_hat`` with one gain ``xi`` that changes only at ``v_hat = 0`` (ED's ``xi_co, xi_ec``),
        that gain; the SDIRK scheme then advances the filters by collocation (F2c of
        :mod:`muscle_jax.schemes`). None: rates of any other form (MH), or no filters (H).
      amplitudes: ``p -> history`` or None: for a model whose force depends on its filters only
        through their weighted sum ``s = sum_f a_f X_f`` (ED's ``A, B, C, D``), the weights
        ``a_f``; the SDIRK scheme then folds the filters into that sum before a stage's Newton
        iterations, as backward Euler's held forces do. None: any other dependence.
      summed_force: ``(p, Q, l_ce, v_ce, s, v_ef) -> F_ce`` (N), with ``amplitudes``: ``force``
        of filters whose weighted sum is ``s``.
      effect: whether ``force`` depends on ``v_ef`` (MH): the SDIRK scheme then solves its second
        stage once more with the effect weighting at that stage's own velocity (C2).
    """

    force: Callable[..., jnp.ndarray]
    rates: Callable[..., Any]
    decays: Callable[..., Any]
    with_effect: Callable[..., Any]
    gain: Callable[..., Any] | None = None
    amplitudes: Callable[..., Any] | None = None
    summed_force: Callable[..., jnp.ndarray] | None = None
    effect: bool = False


class Model(NamedTuple):
    """A model: its name, its pure functions, the type of its history constants and its
    continuous-time :class:`Dynamics` (None: backward Euler only)."""

    name: str
    constants: type[Any]
    init: Callable[..., State]
    step: Callable[..., State]
    history_force: Callable[..., jnp.ndarray]
    dynamics: Dynamics | None = None


def force_tolerance(m: Muscle, like):
    """Force residual (N) at which the CE–SEE balance counts as solved: ``1000 eps F_o``, with
    ``eps`` the machine epsilon of the working dtype (about 3e-12 N in float64, 1.4 mN in
    float32)."""
    return 1e3 * jnp.finfo(jnp.result_type(like)).eps * m.F_o


def status_tolerance(m: Muscle, like):
    """Force residual (N) up to which a step counts as solved in the solver status: the larger of
    :data:`STATUS_TOLERANCE` ``F_o`` and the Newton loop's stopping tolerance
    :func:`force_tolerance` (the larger in float32, 1.2e-4 ``F_o``: every step the loop stopped
    on counts as solved)."""
    return jnp.maximum(STATUS_TOLERANCE * m.F_o, force_tolerance(m, like))


def force_status(m: Muscle, F_see):
    """:data:`OUT_OF_BOUNDS` where the CE (= SEE) force ``F_see`` (N) of a sample lies outside
    ``[0, MAX_CE_FORCE F_o]`` (NaN included), else :data:`SOLVED` (int8). The passive PEE force,
    in parallel, is not bounded: it may exceed it at extreme lengths."""
    inside = (F_see >= 0) & (F_see <= MAX_CE_FORCE * m.F_o)
    return jnp.where(inside, SOLVED, OUT_OF_BOUNDS).astype(jnp.int8)


def solve_status(m: Muscle, residual, dl, dt):
    """The status code of a step (:data:`SOLVED`, :data:`UNSOLVED` or :data:`CLIPPED`) from the
    residual its solve ended with (N) and its CE length change ``dl`` (mm): unsolved where the
    residual exceeds :func:`status_tolerance`, clipped where moreover ``|dl|`` is at the bound
    ``V_BOUND l_oce dt`` (the balance holds at no speed up to the bound)."""
    unsolved = ~(residual <= status_tolerance(m, residual))  # NaN is not solved
    clipped = jnp.abs(dl) >= V_BOUND * m.l_oce * dt
    return jnp.where(unsolved, jnp.where(clipped, CLIPPED, UNSOLVED), SOLVED).astype(jnp.int8)


def rest_length(p: Params, l_m, Q, active_force):
    """CE length of a muscle held isometric at MTC length ``l_m`` with active state ``Q`` and no
    history: ``active_force(Q, l_ce) = F_see(l_m - l_ce)``, the consistent initial state (mm),
    and ``|F_ce - F_see|`` there (N)."""
    m = p.muscle
    hi = l_m - m.l_osee
    lo = l_m - see_length(m, 2.0 * m.F_o)

    def residual(l_ce):
        return active_force(Q, l_ce) - see_force(m, l_m - l_ce)

    tolerance = force_tolerance(m, l_m)
    l_ce, r = solve_increasing_residual(
        residual, hi, lo, hi, 60, tolerance, status_tolerance(m, l_m)
    )
    return l_ce, jnp.abs(r)


def initial_state(p: Params, l_m, active_force, history) -> State:
    """Passive (``Q = Q_min``), isometric, no history: activation starts from rest at t = 0."""
    m = p.muscle
    q = jnp.zeros_like(l_m)
    Q = active_state(m, q)
    l_ce, residual = rest_length(p, l_m, Q, active_force)
    return State(q=q, l_ce=l_ce, dl=jnp.zeros_like(l_ce), history=history, residual=residual)


def square_see(m: Muscle):
    """Whether the SEE exponent is :data:`~muscle_jax.elements.SQUARE_EXPONENT` for every
    contraction of the batch: one unbatched boolean (:func:`muscle_jax.numerics.batch_all`)."""
    return batch_all(lax.stop_gradient(m.see_u) == SQUARE_EXPONENT)


def known_square_see(m: Muscle) -> bool | None:
    """:func:`square_see` decided before tracing: whether every SEE exponent of ``m`` (one set or
    a batch) is :data:`~muscle_jax.elements.SQUARE_EXPONENT` where they are concrete values;
    None where they are traced (the choice is then made in the compiled program)."""
    if isinstance(m.see_u, jax.core.Tracer):
        return None
    return bool(np.all(np.asarray(m.see_u) == SQUARE_EXPONENT))


def implicit_step(p: Params, state: State, l_m, S, dt, iterations, ce_force, square=None):
    """Steps 1 and 2 above: the new ``q``, ``Q``, the solved CE length change ``dl`` (mm) and
    the ``|F_ce - F_see|`` (N) its solve ended with.

    ``ce_force(Q, dl)`` is the model's CE force (N) at the end of a step of length change ``dl``.
    Where every contraction of the batch has a quadratic SEE (:func:`square_see`), the force
    balance is solved with ``see_force(..., square=True)``: the same values and derivatives, with
    no ``log`` or ``exp`` in the Newton iterations. With ``square=None`` that choice is a
    ``lax.cond`` in every step; a caller that has made it once for a whole simulation, with
    :func:`square_see` or :func:`known_square_see`, passes ``square=True`` or ``False`` and saves
    the ``cond`` (about 6 % of a step at batch 1024, 15 % at batch 16: XLA does not hoist the
    step's constant scalar work out of a ``cond``'s branches). :func:`muscle_jax.simulate` keeps
    the ``cond`` for backward Euler (docs/numerics.md, "The SEE path, chosen before tracing").
    """
    m = p.muscle
    q = activation_step(m, state.q, S, dt)
    Q = active_state(m, q)
    bound = V_BOUND * m.l_oce * dt

    def solve(square: bool):
        return solve_stage(
            m, l_m, state.l_ce, state.dl, -bound, bound, iterations, partial(ce_force, Q), square
        )

    if square is None:
        dl, r = lax.cond(square_see(m), lambda: solve(True), lambda: solve(False))
    else:
        dl, r = solve(bool(square))
    return q, Q, dl, r


def solve_stage(m: Muscle, l_m, l_ce, x0, lo, hi, iterations, ce_force, square: bool):
    """The CE length change ``dl`` in ``[lo, hi]`` (mm) that balances the CE and the SEE at MTC
    length ``l_m`` from CE length ``l_ce``, ``ce_force(dl) = F_see(l_m - l_ce - dl)``, warm
    started at ``x0``, and ``|F_ce - F_see|`` (N) its solve ended with: the scalar implicit solve
    of every step and stage (:func:`muscle_jax.numerics.solve_increasing_residual`)."""

    def residual(dl):
        return ce_force(dl) - see_force(m, l_m - l_ce - dl, square=square)

    dl, r = solve_increasing_residual(
        residual, x0, lo, hi, iterations, force_tolerance(m, l_m), status_tolerance(m, l_m)
    )
    return dl, jnp.abs(r)


def observe(model: Model, p: Params, state: State, l_m, dt) -> Outputs:
    """The outputs of a state: forces (N), CE velocity (mm/s), active state, history force (N)."""
    m = p.muscle
    Q = active_state(m, state.q)
    F_see = see_force(m, l_m - state.l_ce)
    F_pee = pee_force(m, l_m)
    v_ce = state.dl / dt
    F_history = m.F_o * model.history_force(p, state, Q, v_ce / m.l_oce)
    return Outputs(
        Q=Q,
        l_ce=state.l_ce,
        v_ce=v_ce,
        F_see=F_see,
        F_pee=F_pee,
        F=F_see + F_pee,
        F_history=F_history,
        history=state.history,
    )
