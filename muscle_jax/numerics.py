"""Numerical building blocks: the safeguarded scalar root finder of the implicit CE step.

Each step of every model solves one scalar equation for the CE length change ``dl``:
``residual(dl) = F_ce(dl) - F_see(l_m - l_ce - dl) = 0``. The residual rises with ``dl`` (the CE
pulls harder the faster it lengthens; the SEE pulls less the more the CE lengthens), so a
bracketed Newton iteration with a bisection fallback always lands in the bracket. The bracket is
the bounded step ``|dl| <= v_bound dt``: where the root lies outside, the step is clipped there.

Gradients do not flow through the iterations: :func:`solve_increasing` differentiates the solved
root implicitly (implicit function theorem, a ``jax.custom_jvp`` rule),
``d dl / d theta = -(d r / d theta) / (d r / d dl)``: exact at convergence and as cheap as one
extra residual evaluation. Reverse mode transposes the same linear rule.

:func:`solve_increasing_residual` also returns the residual of the root, from which the solver
status of a step is judged (docs/numerics.md, "Solver status"): the loop's last one, evaluated
again at the root only where it exceeds the status tolerance.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

#: Smallest slope accepted in a Newton or tangent division; below it the step bisects.
_TINY_SLOPE = 1e-12


def safe_divide(numerator, denominator):
    """``numerator / denominator`` with ``|denominator|`` kept above a tiny floor (sign kept).

    Avoids the inf (and the NaN of ``0 / 0``) of a vanishing slope, in value and gradient.
    """
    sign = jnp.where(denominator < 0, -1.0, 1.0)
    return numerator / (sign * jnp.maximum(jnp.abs(denominator), _TINY_SLOPE))


@custom_vmap
def batch_all(predicate):
    """``predicate`` (a boolean scalar) held by every member of the batch, as one unbatched value.

    Outside ``vmap`` this is ``predicate`` itself; under ``vmap`` it is ``jnp.all`` over the batch
    and stays unbatched, so that a ``lax.cond`` on it runs one branch for the whole batch (a
    batched predicate would turn the ``cond`` into a ``select`` of both).
    """
    return predicate


@batch_all.def_vmap
def _batch_all_vmap(axis_size, in_batched, predicate):
    return jnp.all(predicate), False


@custom_vmap
def batch_any(predicate):
    """``predicate`` (a boolean scalar) held by some member of the batch, as one unbatched value
    (the counterpart of :func:`batch_all`)."""
    return predicate


@batch_any.def_vmap
def _batch_any_vmap(axis_size, in_batched, predicate):
    return jnp.any(predicate), False


def solve_increasing(residual, x0, lo, hi, iterations: int, tolerance):
    """Root of an increasing scalar ``residual`` in ``[lo, hi]``, differentiated implicitly.

    Args:
      residual: ``x -> r``; may close over traced values, whose derivatives come out by implicit
        differentiation.
      x0: starting point (a warm start: the previous step's root), clipped into the bracket. No
        derivative flows through it.
      lo, hi: the bracket. If ``residual(lo) > 0`` the result is ``lo``; if ``residual(hi) < 0``,
        ``hi`` (the bounded step). A clipped root follows the bound in its derivative, not the
        implicit function theorem, whose slope there would be meaningless (and, where the
        residual is flat, enormous).
      iterations: most safeguarded Newton iterations; the loop ends sooner once every element of
        a batch is within ``tolerance`` (jit- and vmap-friendly).
      tolerance: ``|residual|`` below which an iterate is final. Without it, rounding noise in
        the residual at the root can reorder the bracket and send the next iterate to a bisection
        point far from the root.
    """
    x, _ = solve_increasing_residual(residual, x0, lo, hi, iterations, tolerance, jnp.inf)
    return x


def solve_increasing_residual(residual, x0, lo, hi, iterations: int, tolerance, recheck):
    """:func:`solve_increasing`'s root ``x`` and a residual ``r`` for it, with no derivative.

    The loop's last iterate is the root where the loop stopped on it (``|r| <= tolerance``) or
    at a bound (a clipped root); otherwise the root is one safeguarded Newton update past it,
    whose residual the loop did not evaluate. ``r`` is the loop's last residual where that is at
    most ``recheck`` (an upper estimate of the root's own in the loop's quadratic convergence),
    and the residual evaluated at the root where some member of the batch exceeds ``recheck``
    (one ``lax.cond`` for the whole batch, :func:`batch_any`). With ``recheck`` the tolerance a
    caller judges ``|r|`` by, the extra evaluation is made only where a step may fail: an
    accepted ``r`` is never the estimate of a failure, and a failure is never a stale estimate.
    """
    f, consts = jax.closure_convert(residual, x0)
    x, r = _solve(f, iterations, x0, lo, hi, tolerance, recheck, *consts)
    return x, lax.stop_gradient(r)


def _newton(f, iterations, x0, lo, hi, tolerance, recheck, consts):
    """``iterations`` safeguarded Newton updates from ``x0``, each from the residual and slope at
    the current iterate. Returns the root and its residual as
    :func:`solve_increasing_residual` describes (``recheck``).

    The loop carries the residual and slope of the current iterate, evaluated at the end of the
    previous pass, packed as one complex number ``r + i dr``: XLA's CPU backend has no
    multi-output fusion, so a residual and a slope carried (or consumed) as two arrays are each
    computed by a kernel of their own, the second repeating the first's work, and the bracket
    updates would repeat it again. Packed, one kernel per iteration evaluates both, and the update
    reads them (docs/numerics.md, "Speed"). The iterates are those of evaluating and updating in
    turn.
    """

    def evaluate(x):
        r, dr = jax.jvp(lambda y: f(y, *consts), (x,), (jnp.ones_like(x),))
        return lax.complex(r, dr)

    def update(x, a, b, rd):
        r, dr = jnp.real(rd), jnp.imag(rd)
        done = jnp.abs(r) <= tolerance
        below = r < 0
        a = jnp.where(below & ~done, x, a)
        b = jnp.where(below | done, b, x)
        # Where dr <= 0 the Newton point is not used (the step bisects).
        x_newton = x - r / jnp.maximum(dr, _TINY_SLOPE)
        x_clip = jnp.clip(x_newton, a, b)
        # A Newton step past an end of the bracket that is still the original bound goes to
        # that bound: the root may lie beyond it (a clipped step), and bisecting towards it
        # would only halve the distance each iteration.
        take = (dr > 0) & ((x_clip == x_newton) | (x_clip == lo) | (x_clip == hi))
        x_next = jnp.where(take, x_clip, 0.5 * (a + b))
        return jnp.where(done, x, x_next), a, b

    def unfinished(carry):
        k, _, _, _, rd = carry
        return (k < iterations - 1) & batch_any(jnp.abs(jnp.real(rd)) > tolerance)

    def body(carry):
        k, x, a, b, rd = carry
        x, a, b = update(x, a, b, rd)
        return k + 1, x, a, b, evaluate(x)

    start = jnp.clip(lax.stop_gradient(x0), lo, hi)
    if iterations < 1:
        return start, f(start, *consts)
    carry = lax.while_loop(unfinished, body, (0, start, lo, hi, evaluate(start)))
    _, x, a, b, rd = carry
    x, _, _ = update(x, a, b, rd)
    r = jnp.real(rd)
    suspect = batch_any(jnp.abs(r) > recheck)
    return x, lax.cond(suspect, lambda: f(x, *consts), lambda: r)


@partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _solve(f, iterations, x0, lo, hi, tolerance, recheck, *consts):
    return _newton(f, iterations, x0, lo, hi, tolerance, recheck, consts)


@_solve.defjvp
def _solve_jvp(f, iterations, primals, tangents):
    x0, lo, hi, tolerance, recheck, *consts = primals
    _, dlo, dhi, _, _, *dconsts = tangents
    x, r_loop = _newton(f, iterations, x0, lo, hi, tolerance, recheck, consts)
    r, dr_dx = jax.jvp(lambda y: f(y, *consts), (x,), (jnp.ones_like(x),))
    # Rematerialised: reverse mode keeps the root and the constants, not every intermediate of
    # the residual in every step (about 7 % of a gradient's time at batch 16 to 256).
    at_root = jax.checkpoint(lambda *c: f(x, *c))
    _, dr_dtheta = jax.jvp(at_root, tuple(consts), tuple(dconsts))
    dx = -safe_divide(dr_dtheta, dr_dx)
    clipped = jnp.abs(r) > tolerance
    dx = jnp.where(clipped & (x <= lo), dlo, jnp.where(clipped & (x >= hi), dhi, dx))
    return (x, r_loop), (dx, jnp.zeros_like(r_loop))
