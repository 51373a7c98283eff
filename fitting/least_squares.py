"""Levenberg-Marquardt on the weighted force residuals: optimistix's solver, stepped one trial
point at a time for every start together, so that :func:`fitting.optimize.fit`'s loop keeps its
progress, step cap, checkpoints and several starts.

The fit minimises ``loss = sum(r**2) / W`` over the weighted residuals ``r(z)``
(:func:`fitting.loss.residuals`, ``W`` the total weight) in the unconstrained variables ``z``
(:mod:`fitting.transforms`). ``optimistix.LevenbergMarquardt`` takes the damped Gauss-Newton step
``dz = -(J^T J + lambda I)^-1 J^T r``, ``J = d r / d z``, with ``lambda`` set by its classical trust
region (accepting a trial point when the loss falls by at least 1 % of the reduction the linear
model ``r + J dz`` predicts, shrinking the region by 4 where it does not, a NaN or inf loss
included), and stops when both ``z`` and ``r`` change little over an accepted step::

    max_i |dz_i| < atol + rtol |z_i|   and   max_k |dr_k| < atol + rtol |r_k|

That test needs an accepted step, and near the minimum of a fit to noisy data none may come: the
loss is only piecewise smooth (the force balance's bounded Newton iterations), so a trial point
whose predicted reduction is below that roughness is rejected as often as not (on MH fits of 14
trials, trial points predicting 3e-12 to 2e-11 of the loss: docs/design.md), and the start gives up
after :data:`MAX_REJECTIONS` of them at a point that is the minimum for all the loss can tell. So
the fit also stops where the full Gauss-Newton step from the last accepted point would lower the
loss by less than ``ftol`` of itself (MINPACK's ``ftol`` test, on the predicted reduction)::

    decrement = |Q^T r|^2 / |r|^2 < ftol,      J = Q R   (the reduced QR factorisation)

``|Q^T r|^2`` is the reduction ``r^T J (J^T J)^-1 J^T r`` of the sum of squares that the step
``dz = -(J^T J)^-1 J^T r`` predicts (for a rank-deficient ``J``, ``Q`` spans more than its
columns, so the test is if anything harder to pass). With ``n`` residuals of SD ``s`` it says
the point is ``sqrt(n ftol)`` standard errors (``s^2 (J^T J)^-1``) or less from the linearised
minimum: 0.0013 for 18,000 samples at the default ``ftol`` = 1e-10. A fit whose residuals vanish
at the minimum (noise-free data) does not pass it (``r`` lies in the span of ``J`` there) and
stops by the step test.

``J`` is formed once per trial point by forward-mode differentiation (one pass through the
contractions carrying one tangent per free constant) and kept as a matrix, so that the solver's
linear solves and predicted reductions are products with it rather than further passes through
the simulator.

Each step is compiled once per model, free constants, batch shapes, ``dt``, mesh and scheme, as the
loss and gradient of the other optimisers are: the data, the parameter values, the transform's
scales and the tolerance are arguments and the trial ids are blanked.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from fitting.loss import anonymous, residuals
from fitting.transforms import Transform
from muscle_jax.schemes import DEFAULT_SCHEME

#: Consecutive rejected trial points (each shrinking the trust region by 4, so by 4**15 = 2**30,
#: as the 30 halvings of the other optimisers' line search) after which a start is given up.
MAX_REJECTIONS = 15


def lm_tolerance(ftol: float) -> float:
    """The solver's ``rtol`` and ``atol`` for the fit's ``ftol``: ``sqrt(ftol)``.

    ``ftol`` bounds a relative change of the loss, a sum of squares; near the minimum the loss
    changes with the square of a change of ``z`` or ``r``, so changes of relative size
    ``sqrt(ftol)`` in them move the loss by about ``ftol`` of itself."""
    return math.sqrt(ftol)


class LMState(NamedTuple):
    """What the loop carries per start (leading axis: start).

    Attributes:
      solver: the array leaves of optimistix's solver state, in its own order.
      terminated: optimistix's stopping test held at the last accepted step.
      decrement: the relative reduction of the loss a full Gauss-Newton step from the last
        accepted point predicts (module docstring; ``inf`` before the first evaluation).
    """

    solver: list[Any]
    terminated: Any
    decrement: Any


class LMStep(NamedTuple):
    """One solver step of every start (leading axis: start).

    Attributes:
      Z: the last accepted point, unconstrained.
      state: the state after the step.
      f: the loss at ``Z`` (N², or normalised).
      g: its gradient ``2 J^T r / W`` in ``z``.
      rejections: trial points rejected since the last accepted one.
      ok: the damped linear solve succeeded.
    """

    Z: Any
    state: LMState
    f: Any
    g: Any
    rejections: Any
    ok: Any


def lm_init(
    Z,
    *,
    params,
    batches,
    model,
    transform: Transform,
    dt,
    mesh=None,
    scheme=DEFAULT_SCHEME,
) -> LMState:
    """The solver state of every start at ``Z`` (nothing evaluated yet: the first
    :func:`lm_step` evaluates the residuals and Jacobian at ``Z`` and accepts it)."""
    scales = jnp.asarray(transform.scales, float)
    static = _static(model, transform, dt, mesh, scheme)
    leaves = _compiled_init(jnp.asarray(Z), scales, params, anonymous(batches), **static)
    return LMState(leaves, jnp.zeros(Z.shape[0], bool), jnp.full(Z.shape[0], jnp.inf))


def lm_step(
    Z,
    state: LMState,
    active,
    *,
    tol,
    params,
    batches,
    model,
    transform: Transform,
    dt,
    mesh=None,
    scheme=DEFAULT_SCHEME,
) -> LMStep:
    """One Levenberg-Marquardt step of every start: evaluate the residuals and Jacobian at the
    trial point, accept it or shrink the trust region, and propose the next trial point. The
    starts not ``active`` (done) keep their state."""
    out = _compiled_step(
        jnp.asarray(Z),
        list(state.solver),
        state.terminated,
        state.decrement,
        jnp.asarray(active, bool),
        jnp.asarray(transform.scales, float),
        jnp.asarray(tol, float),
        params,
        anonymous(batches),
        **_static(model, transform, dt, mesh, scheme),
    )
    Z_new, leaves, terminated, decrement, f, g, rejections, ok = out
    return LMStep(Z_new, LMState(leaves, terminated, decrement), f, g, rejections, ok)


def _static(model, transform: Transform, dt, mesh, scheme) -> dict[str, Any]:
    return {
        "model": model,
        "names": transform.names,
        "kinds": transform.kinds,
        "dt": dt,
        "mesh": mesh,
        "scheme": scheme,
    }


def _problem(scales, tol, params, batches, *, model, names, kinds, dt, mesh, scheme):
    """The solver and its residual function ``fn(z, None) -> (r, None)`` with ``J`` kept as a
    matrix (:func:`_with_jacobian_matrix`)."""
    transform = Transform(names, kinds, tuple(scales))

    def r(z):
        values = dict(zip(names, transform.to_values(z), strict=True))
        return residuals(model, params, batches, values, dt=dt, mesh=mesh, scheme=scheme)

    fn = _with_jacobian_matrix(r)
    return optx.LevenbergMarquardt(rtol=tol, atol=tol), lambda z, _: (fn(z), None)


def _with_jacobian_matrix(r):
    """``r`` with a forward-mode rule that forms ``J = d r / d z`` in one pass (all tangents of the
    identity basis together) and applies it as ``J t``: linearising it (as optimistix does) keeps
    ``J`` itself, so that every product with the Jacobian is a matrix product."""

    @jax.custom_jvp
    def fn(z):
        return r(z)

    @fn.defjvp
    def fn_jvp(primals, tangents):
        (z,), (t,) = primals, tangents
        basis = jnp.eye(z.shape[0], dtype=z.dtype)
        value, J = jax.vmap(lambda e: jax.jvp(r, (z,), (e,)), out_axes=(None, 1))(basis)
        return value, J @ t

    return fn


def _template(solver, fn, z):
    """A solver state at ``z``, for its structure and its non-array parts (the linearisation's
    jaxpr), which are rebuilt in every trace rather than carried between steps."""
    f_struct = jax.eval_shape(lambda y: fn(y, None)[0], z)
    return solver.init(fn, z, None, {}, f_struct, None, frozenset())


_STATIC = ("model", "names", "kinds", "dt", "mesh", "scheme")


@partial(jax.jit, static_argnames=_STATIC)
def _compiled_init(Z, scales, params, batches, **static):
    solver, fn = _problem(scales, 0.0, params, batches, **static)

    def one(z):
        return jax.tree_util.tree_leaves(eqx.filter(_template(solver, fn, z), eqx.is_array))

    return jax.vmap(one)(Z)


@partial(jax.jit, static_argnames=_STATIC)
def _compiled_step(
    Z, leaves, terminated, decrement, active, scales, tol, params, batches, **static
):
    """``solver.step`` and ``solver.terminate`` of every start. The loss, its gradient, the
    Gauss-Newton decrement (:func:`gauss_newton_decrement`) and the rejections are read from the
    Gauss-Newton state's ``f_info`` (residuals and Jacobian at the last accepted point) and
    ``num_steps_since_acceptance``, fields of optimistix 0.1."""
    solver, fn = _problem(scales, tol, params, batches, **static)
    total_weight = sum(jnp.sum(b.weights) for b in batches)

    def one(z, state_leaves):
        dynamic, static_part = eqx.partition(_template(solver, fn, z), eqx.is_array)
        treedef = jax.tree_util.tree_structure(dynamic)
        state = eqx.combine(jax.tree_util.tree_unflatten(treedef, state_leaves), static_part)
        z, state, _ = solver.step(fn, z, None, {}, state, frozenset())
        terminated, result = solver.terminate(fn, z, None, {}, state, frozenset())
        r = state.f_info.residual
        J = state.f_info.jac.as_matrix()
        return (
            z,
            jax.tree_util.tree_leaves(eqx.filter(state, eqx.is_array)),
            terminated,
            gauss_newton_decrement(r, J),
            jnp.sum(r**2) / total_weight,
            2.0 * (J.T @ r) / total_weight,
            state.num_steps_since_acceptance,
            result == optx.RESULTS.successful,
        )

    Z_new, new_leaves, new_terminated, new_decrement, *rest = jax.vmap(one)(Z, leaves)

    def keep(new, old):
        return jnp.where(jnp.reshape(active, active.shape + (1,) * (new.ndim - 1)), new, old)

    kept = [keep(new, old) for new, old in zip(new_leaves, leaves, strict=True)]
    return (
        Z_new,
        kept,
        keep(new_terminated, terminated),
        keep(new_decrement, decrement),
        *rest,
    )


def gauss_newton_decrement(r, J):
    """``|Q^T r|^2 / |r|^2`` with ``J = Q R`` (reduced QR): the fraction of the sum of squares
    ``|r|^2`` that the full Gauss-Newton step ``-(J^T J)^-1 J^T r`` predicts to remove (module
    docstring); 0 where ``r`` is zero."""
    q, _ = jnp.linalg.qr(J)
    total = jnp.sum(r**2)
    projected = jnp.sum((q.T @ r) ** 2)
    return jnp.where(total > 0, projected / jnp.where(total > 0, total, 1.0), 0.0)
