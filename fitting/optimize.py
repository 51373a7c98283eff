"""Optimisation: optax L-BFGS (default) or Adam on the loss, or optimistix's Levenberg-Marquardt
on its residuals (:mod:`fitting.least_squares`), in the unconstrained variables; several starts run
together with ``vmap``, the best kept.

Stopping (L-BFGS, Adam): when the gradient norm (in the unconstrained variables) falls below
``gtol``, or the loss changes by less than ``ftol`` relative to itself over ``patience`` successive
steps, or after ``steps`` steps. A trial step to a NaN or inf loss is halved until the loss is
finite; a start for which no halving helps stops at its last good point (``converged`` false, with
a message). Levenberg-Marquardt: when the gradient norm falls below ``gtol``, or optimistix's test
holds with ``rtol = atol = sqrt(ftol)`` (:func:`fitting.least_squares.lm_tolerance`), or a full
Gauss-Newton step would lower the loss by less than ``ftol`` of itself
(:func:`fitting.least_squares.gauss_newton_decrement`), or after ``steps`` trial points; a NaN
or inf loss rejects the trial point and shrinks the trust region, and a start with
:data:`~fitting.least_squares.MAX_REJECTIONS` rejections in a row stops at its last good point.
The loop state can be checkpointed after every step and resumed.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh
from tqdm.auto import tqdm

from fitting.checkpoints import Loop, fingerprint, load_checkpoint, save_checkpoint
from fitting.gradients import value_and_grad
from fitting.least_squares import MAX_REJECTIONS, LMState, lm_init, lm_step, lm_tolerance
from fitting.loss import (
    TrialBatch,
    anonymous,
    check_free_overrides,
    contractions_per_device,
    errors_of,
    weighted_loss,
)
from fitting.transforms import Transform, make_transform
from fitting.uncertainty import Uncertainty, simulate_with_jacobian, uncertainty
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Params
from muscle_jax.params import check_params, params_to_values, with_values
from muscle_jax.schemes import DEFAULT_SCHEME, check_scheme
from muscle_jax.sharding import check_mesh
from muscle_jax.simulate import DEFAULT_DT, resolve_model
from muscle_jax.status import SolverStatus

#: The optimisers :func:`fit` knows.
OPTIMIZERS = ("lbfgs", "adam", "lm")

#: Spread of the extra starts around the first, in unconstrained units (log units for rates and
#: positive constants: about +-30 %).
START_SPREAD = 0.3


class FitResult(NamedTuple):
    """What a fit returns (units: the constants' own; forces in N). ``solver`` is the solver
    status of the final simulation with the fitted constants (:func:`muscle_jax.solver_status`;
    the contraction named by trial id): where it did not converge, the loss and RMSE are those
    of forces that are not a solution of the model."""

    model: str
    free: tuple[str, ...]
    values: dict[str, float]
    params: Params
    loss: float
    rmse_N: float
    per_trial_rmse_N: dict[str, float]
    n_samples: int
    converged: bool
    steps: int
    seconds: float
    loss_history: list[float]
    start_losses: list[float]
    uncertainty: Uncertainty
    message: str
    solver: SolverStatus


def fit(
    model: str,
    params: Params,
    batches: Sequence[TrialBatch],
    free: Sequence[str],
    *,
    optimizer: str = "lbfgs",
    steps: int = 100,
    starts: int = 1,
    seed: int = 0,
    learning_rate: float | None = None,
    gtol: float = 1e-9,
    ftol: float = 1e-10,
    patience: int | None = None,
    dt: float = DEFAULT_DT,
    progress: bool | Callable[[int, float], Any] = False,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    mesh: Mesh | None = None,
    non_negative: Sequence[str] = (),
    scheme: str = DEFAULT_SCHEME,
) -> FitResult:
    """Fit the constants named in ``free`` (all others fixed at ``params``) to ``batches``.

    Args:
      model: ``"h"``, ``"mh"`` or ``"ed"``.
      params: the starting and fixed constants.
      batches: from :func:`fitting.loss.make_batches`.
      free: names of the constants to fit (element or history constants; not an element
        constant that a subject of the batches overrides, see
        :func:`fitting.loss.check_free_overrides`).
      optimizer: ``"lbfgs"`` (with a backtracking line search), ``"adam"`` (cosine-decayed
        ``learning_rate``, 0.05 unless given) or ``"lm"`` (optimistix's Levenberg-Marquardt on the
        residuals, :mod:`fitting.least_squares`; takes neither ``learning_rate`` nor
        ``patience``).
      steps: the most optimiser steps (for ``"lm"``: trial points, each one evaluation of the
        residuals and their Jacobian).
      starts: number of starts, the first at ``params``, the others spread around it
        (:data:`START_SPREAD`, drawn with ``seed``); all run together, the best is kept.
      gtol: stop where the gradient norm in the unconstrained variables falls below it.
      ftol: stop where the loss changes by less than this fraction of itself over ``patience``
        (3 unless given) successive steps; for ``"lm"``, the solver's ``rtol = atol = sqrt(ftol)``,
        and where a full Gauss-Newton step would lower the loss by less than ``ftol`` of itself.
      progress: ``True`` for a progress bar on stderr, or a callable ``(step, best_loss)``.
      checkpoint: a file to which the optimiser state is written after every step (atomically).
      resume: continue from ``checkpoint`` if it holds a checkpoint of this same fit (the same
        model, constants, data, options and code: :mod:`fitting.checkpoints`); the result is the
        same as that of an uninterrupted run. A checkpoint of another fit, or a file that is no
        checkpoint, raises :class:`~fitting.checkpoints.CheckpointError` saying which.
      mesh: a :class:`jax.sharding.Mesh` with a ``"batch"`` axis: every batch's trials are split
        across its devices (:mod:`muscle_jax.sharding`; on several hosts every process runs the
        same ``fit`` call, docs/scaling.md).
      non_negative: free constants without a sign class of their own (``A``-``D``) to keep
        positive in this fit, by ``value = exp(z)`` (:func:`fitting.transforms.make_transform`);
        each must start positive.
      scheme: the integration scheme of every simulation of the fit (:func:`muscle_jax.simulate`:
        ``"backward_euler"`` or ``"sdirk2"``, docs/numerics.md), the final evaluation's included.
    """
    m = resolve_model(model)
    check_scheme(scheme)
    free = tuple(free)
    if not free:
        raise MuscleJaxError("name at least one constant to fit")
    known = set(params_to_values(params))
    unknown = [n for n in free if n not in known]
    if unknown:
        raise MuscleJaxError(f"unknown constant(s) {unknown} for model {m.name!r}")
    if len(set(free)) != len(free):
        raise MuscleJaxError(f"a constant is named twice in {list(free)}")
    check_free_overrides(batches, free)
    if steps < 1 or starts < 1:
        raise MuscleJaxError("steps and starts must be at least 1")
    if optimizer not in OPTIMIZERS:
        raise MuscleJaxError(
            f"unknown optimizer {optimizer!r}; choose " + ", ".join(map(repr, OPTIMIZERS))
        )
    if optimizer == "lm":
        named = (("learning_rate", learning_rate), ("patience", patience))
        given = [k for k, v in named if v is not None]
        if given:
            raise MuscleJaxError(
                f"optimizer 'lm' takes no {' or '.join(given)}: Levenberg-Marquardt sets its "
                "own step (trust region) and stops by its rtol/atol test (sqrt(ftol))"
            )
    if mesh is not None:
        check_mesh(mesh)
    start_values = [params_to_values(params)[n] for n in free]
    try:
        transform = make_transform(free, start_values, tuple(non_negative))
        z0 = transform.to_z(start_values)
    except ValueError as exc:
        raise MuscleJaxError(str(exc)) from None
    rng = np.random.default_rng(seed)
    Z = np.stack([z0] + [z0 + rng.normal(0.0, START_SPREAD, len(z0)) for _ in range(starts - 1)])
    opt = (optimizer, 0.05 if learning_rate is None else learning_rate, steps)
    stops = (gtol, ftol, 3 if patience is None else patience)
    fp: dict[str, Any] = {}
    if checkpoint is not None:
        options = {"optimizer": opt[0], "learning_rate": opt[1], "steps": steps, "starts": starts}
        options |= {"gtol": gtol, "ftol": ftol, "patience": stops[2], "dt": dt, "seed": seed}
        options |= {"scheme": scheme}
        fp = fingerprint(m.name, params, batches, transform, Z, options)
    t0 = time.perf_counter()
    z_best, history, losses, converged, n_steps, message = _run(
        m.name,
        params,
        batches,
        transform,
        Z,
        opt=opt,
        stops=stops,
        dt=dt,
        progress=progress,
        checkpoint=None if checkpoint is None else (Path(checkpoint), resume, fp),
        mesh=mesh,
        scheme=scheme,
    )
    values = [float(v) for v in transform.to_values(jnp.asarray(z_best))]
    fitted = with_values(params, dict(zip(free, values, strict=True)))
    return evaluate(
        m.name,
        fitted,
        batches,
        free,
        dt=dt,
        converged=converged,
        steps=n_steps,
        seconds=time.perf_counter() - t0,
        message=message,
        loss_history=history,
        start_losses=losses,
        mesh=mesh,
        scheme=scheme,
    )


def evaluate(
    model: str,
    params: Params,
    batches: Sequence[TrialBatch],
    free: Sequence[str],
    *,
    dt: float = DEFAULT_DT,
    converged: bool = True,
    steps: int = 0,
    seconds: float = 0.0,
    message: str = "",
    loss_history: Sequence[float] = (),
    start_losses: Sequence[float] = (),
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> FitResult:
    """The :class:`FitResult` of constants ``params`` on ``batches``: loss, RMSE per trial and in
    all, the Gauss-Newton uncertainty of the ``free`` constants and the solver status of the
    simulation, from one forward-mode pass (``mesh``: split across its devices; ``scheme``: the
    integration scheme, :func:`muscle_jax.simulate`). Raises
    :class:`~muscle_jax.errors.ParameterError` where a constant lies outside its physical range
    (:data:`muscle_jax.params.PHYSICAL_RANGES`): the fit's transforms keep signs, not ranges."""
    free = tuple(free)
    check_free_overrides(batches, free)
    check_params(resolve_model(model), params, "fitted constants")
    values = {n: params_to_values(params)[n] for n in free}
    t0 = time.perf_counter()
    n_samples = sum(b.n_samples for b in batches)
    theta = list(values.values())
    # One compiled pass: the forces, the residuals and their Jacobian together.
    forces, res, J, solver = simulate_with_jacobian(
        model, params, batches, free, theta, dt=dt, mesh=mesh, scheme=check_scheme(scheme)
    )
    loss = float(res @ res) / float(sum(np.sum(b.weights) for b in batches))
    errors = errors_of(batches, forces)
    unc = uncertainty(free, theta, res, J, n_samples)
    all_err = np.concatenate(list(errors.values()))
    if not np.isfinite(loss):
        converged, message = False, "the loss is not finite at the best point found"
    return FitResult(
        model=model,
        free=free,
        values=values,
        params=params,
        loss=loss,
        rmse_N=float(np.sqrt(np.mean(all_err**2))),
        per_trial_rmse_N={k: float(np.sqrt(np.mean(e**2))) for k, e in errors.items()},
        n_samples=int(all_err.size),
        converged=bool(converged),
        steps=steps,
        seconds=seconds + time.perf_counter() - t0,
        loss_history=list(loss_history),
        start_losses=list(start_losses),
        uncertainty=unc,
        message=message,
        solver=solver,
    )


def _value_and_grad(
    Z, *, params, batches, model, transform: Transform, dt, mesh=None, scheme=DEFAULT_SCHEME
):
    """Loss and gradient at every start's ``z`` (leading axis), in the gradient mode that
    :func:`fitting.gradients.gradient_mode` chooses for the free constants and the contractions
    each device simulates (every start's, :func:`fitting.loss.contractions_per_device`),
    compiled once per model, free constants, batch shapes, ``dt``, mesh and scheme: the parameter
    values, the data and the transform's scales (which come from the start values) are arguments,
    and the trial ids (static in a :class:`~fitting.loss.TrialBatch`, unused by the loss) are
    blanked, so a second fit of the same shape, from any start and on any trials, reuses the
    compiled function."""
    scales = jnp.asarray(transform.scales, float)
    return _compiled_value_and_grad(
        Z,
        scales,
        params=params,
        batches=anonymous(batches),
        model=model,
        names=transform.names,
        kinds=transform.kinds,
        dt=dt,
        mesh=mesh,
        scheme=scheme,
    )


@partial(jax.jit, static_argnames=("model", "names", "kinds", "dt", "mesh", "scheme"))
def _compiled_value_and_grad(Z, scales, *, params, batches, model, names, kinds, dt, mesh, scheme):
    transform = Transform(names, kinds, tuple(scales))

    def loss_fn(z):
        values = dict(zip(names, transform.to_values(z), strict=True))
        return weighted_loss(model, params, batches, values, dt=dt, mesh=mesh, scheme=scheme)

    contractions = Z.shape[0] * contractions_per_device(batches, mesh)
    return jax.vmap(value_and_grad(loss_fn, contractions=contractions))(Z)


@functools.lru_cache(maxsize=16)
def _solver(optimizer: str, learning_rate: float, steps: int):
    """The optax transformation and its compiled, vmapped ``update``."""
    if optimizer == "lbfgs":
        solver = optax.scale_by_lbfgs()
    elif optimizer == "adam":
        schedule = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.01)
        solver = optax.adam(schedule)
    else:
        raise MuscleJaxError(f"unknown optimizer {optimizer!r}; choose 'lbfgs' or 'adam'")
    return solver, jax.jit(jax.vmap(solver.update))


def _run(
    model,
    params,
    batches,
    transform: Transform,
    Z,
    *,
    opt,
    stops,
    dt,
    progress,
    checkpoint,
    mesh,
    scheme=DEFAULT_SCHEME,
):
    """The optimisation loop over all starts at once; returns the best start's point.

    L-BFGS: optax's L-BFGS direction (``scale_by_lbfgs``) with a backtracking (Armijo) line search
    run here, one compiled value-and-gradient call per trial step for every start together. Adam:
    optax's Adam with a cosine-decayed learning rate. Either way a trial step to a NaN or inf loss
    is halved until the loss is finite again; a start for which no halving helps stops at its last
    good point. Levenberg-Marquardt: one compiled optimistix step per trial point for every start
    together (:mod:`fitting.least_squares`). ``checkpoint`` is ``(path, resume, fingerprint)`` or
    ``None``: the loop state is written to ``path`` after every step, and with ``resume`` a
    checkpoint there of the same fit (:func:`fitting.checkpoints.fingerprint`) is continued.
    ``mesh`` (or ``None``) splits every batch's trials across its devices; ``scheme`` is the
    integration scheme of every simulation.
    """
    optimizer, learning_rate, steps = opt
    gtol, ftol, patience = stops
    problem = {
        "params": params,
        "batches": list(batches),
        "model": model,
        "transform": transform,
        "dt": dt,
        "mesh": mesh,
        "scheme": scheme,
    }
    if optimizer == "lm":
        lm = partial(lm_step, tol=lm_tolerance(ftol), **problem)
        state0: Any = lm_init(Z, **problem)

        def first():
            out = lm(Z, state0, np.ones(len(Z), bool))
            return out.f, out.g, out.state

        def advance(loop: Loop) -> Loop:
            return _lm_step(loop, lm, gtol, ftol)

    else:
        value_and_grad = partial(_value_and_grad, **problem)
        solver, direction = _solver(optimizer, learning_rate, steps)
        # scale_by_lbfgs returns the preconditioned gradient; Adam returns the update itself.
        sign = -1.0 if optimizer == "lbfgs" else 1.0
        state0 = jax.vmap(solver.init)(jnp.asarray(Z))

        def first():
            f, g = value_and_grad(jnp.asarray(Z))
            return f, g, state0

        def advance(loop: Loop) -> Loop:
            restart = None
            if optimizer == "lbfgs":
                state, restart = _restart_lbfgs(solver, loop)
                loop = loop._replace(state=state)
            return _step(loop, value_and_grad, direction, sign, optimizer, stops, restart)

    k = Z.shape[0]
    path, resume, fp = checkpoint if checkpoint else (None, False, {})
    if path is not None and resume and path.exists():
        loop = load_checkpoint(path, state0, fp)
    else:
        f, g, state = first()
        f, g = np.asarray(f), np.asarray(g)
        finite = np.isfinite(f) & np.all(np.isfinite(g), axis=1)
        if not np.any(finite):
            raise MuscleJaxError("the loss is not finite at the starting constants")
        done = ~finite
        if optimizer == "lm":
            done |= np.asarray(state.terminated) | (np.linalg.norm(g, axis=1) < gtol)
            done |= np.asarray(state.decrement) < ftol
        loop = Loop(
            n=0,
            Z=np.asarray(Z, dtype=float),
            f=f,
            g=g,
            done=done,
            quiet=np.zeros(k, int),
            failed=~finite,
            history=[float(np.min(np.where(finite, f, np.inf)))],
            state=state,
        )
    quiet_bar = progress is not True
    bar = tqdm(total=steps, initial=loop.n, desc="fit", unit="step", leave=False, disable=quiet_bar)
    try:
        while loop.n < steps and not np.all(loop.done):
            loop = advance(loop)
            if path is not None:
                save_checkpoint(path, loop, fp)
            bar.update(1)
            bar.set_postfix(loss=f"{loop.history[-1]:.4g}")
            if callable(progress):
                progress(loop.n, loop.history[-1])
    finally:
        bar.close()
    f = np.where(np.isfinite(loop.f), loop.f, np.inf)
    i = int(np.argmin(f))
    small_grad = np.linalg.norm(loop.g[i]) < gtol
    stationary = optimizer == "lm" and bool(np.asarray(loop.state.decrement)[i] < ftol)
    if optimizer == "lm":
        stopped = bool(np.asarray(loop.state.terminated)[i])
        failure = (
            f"{MAX_REJECTIONS} trial points in a row turned the loss NaN or inf or did not "
            "decrease it enough"
        )
    else:
        stopped = loop.quiet[i] >= patience
        failure = "the loss turned NaN or inf, or stopped decreasing, and no smaller step recovered"
    if small_grad or stopped:
        converged, message = True, "converged"
    elif stationary:
        converged = True
        message = (
            f"converged: a Gauss-Newton step would lower the loss by less than ftol = {ftol:g} "
            "of itself"
        )
    elif loop.failed[i]:
        converged = False
        message = f"stopped at step {loop.n}: {failure}; the best constants so far are kept"
    else:
        converged, message = False, f"stopped after {loop.n} steps without converging"
    return loop.Z[i], loop.history, [float(x) for x in f], converged, loop.n, message


def _lm_step(loop: Loop, lm, gtol, ftol) -> Loop:
    """One Levenberg-Marquardt trial point of every start that is not done. ``quiet`` counts the
    trial points rejected since the last accepted one; a start fails after
    :data:`~fitting.least_squares.MAX_REJECTIONS` of them or a failed linear solve, and stops when
    optimistix's test holds, the gradient norm falls below ``gtol`` or the Gauss-Newton decrement
    below ``ftol``."""
    active = ~loop.done
    out = lm(loop.Z, loop.state, active)
    Z = np.where(active[:, None], np.asarray(out.Z), loop.Z)
    f = np.where(active, np.asarray(out.f), loop.f)
    g = np.where(active[:, None], np.asarray(out.g), loop.g)
    state: LMState = out.state
    rejections = np.where(active, np.asarray(out.rejections), loop.quiet)
    stuck = ~np.asarray(out.ok) | (rejections >= MAX_REJECTIONS)
    failed = loop.failed | (active & stuck)
    small_grad = np.linalg.norm(g, axis=1) < gtol
    stationary = np.asarray(state.decrement) < ftol
    done = loop.done | failed | np.asarray(state.terminated) | small_grad | stationary
    history = [*loop.history, float(np.min(np.where(np.isfinite(f), f, np.inf)))]
    return Loop(loop.n + 1, Z, f, g, done, rejections, failed, history, state)


def _restart_lbfgs(solver, loop: Loop):
    """The L-BFGS state, restarted for every start whose last step had no positive curvature.

    L-BFGS assumes ``s . y > 0`` for the step ``s`` and gradient change ``y`` it stores; where the
    loss is not convex along the last step (for example near the bound of a fraction's logistic
    transform, as when a permanent fraction is freed from 0) that pair turns the next direction
    uphill. Those starts forget their curvature memory and take a steepest-descent step of unit
    length in ``z`` (which the line search shortens where it must). Returns the state and which
    starts restarted.
    """
    state = loop.state
    s = loop.Z - np.asarray(state.params)
    y = loop.g - np.asarray(state.updates)
    restart = (np.asarray(state.count) > 0) & (np.sum(s * y, axis=1) <= 0)
    if not np.any(restart):
        return state, restart
    fresh = jax.vmap(solver.init)(jnp.asarray(loop.Z))
    return jax.tree_util.tree_map(partial(_keep, restart), fresh, state), restart


def _step(loop: Loop, value_and_grad, direction, sign, optimizer, stops, restart=None) -> Loop:
    """One optimiser step of every start that is not done; the starts in ``restart`` take a
    unit steepest-descent step (see :func:`_restart_lbfgs`)."""
    gtol, ftol, patience = stops
    d, state_next = direction(jnp.asarray(loop.g), loop.state, jnp.asarray(loop.Z))
    step = sign * np.asarray(d)
    if restart is not None and np.any(restart):
        norm = np.maximum(np.linalg.norm(loop.g, axis=1, keepdims=True), 1e-300)
        step = np.where(restart[:, None], -loop.g / norm, step)
    Z_try, f_try, g_try, accept = _backtrack(
        value_and_grad, loop.Z, loop.f, loop.g, step, armijo=optimizer == "lbfgs"
    )
    accept &= ~loop.done
    rel = np.abs(loop.f - f_try) / np.maximum(np.abs(f_try), 1e-300)
    quiet = np.where(accept & (rel < ftol), loop.quiet + 1, 0)
    Z = np.where(accept[:, None], Z_try, loop.Z)
    f = np.where(accept, f_try, loop.f)
    g = np.where(accept[:, None], g_try, loop.g)
    state = jax.tree_util.tree_map(partial(_keep, accept), state_next, loop.state)
    small_grad = np.linalg.norm(g, axis=1) < gtol
    failed = loop.failed | (~accept & ~loop.done)
    done = loop.done | failed | small_grad | (quiet >= patience)
    history = [*loop.history, float(np.min(np.where(np.isfinite(f), f, np.inf)))]
    return Loop(loop.n + 1, Z, f, g, done, quiet, failed, history, state)


#: Armijo constant and the most halvings of the line search.
_ARMIJO = 1e-4
_HALVINGS = 30


def _backtrack(value_and_grad, Z, f, g, step, *, armijo: bool):
    """Halve ``step`` for every start until the loss is finite (and, with ``armijo``, decreases by
    the Armijo condition). Returns the trial points, their losses and gradients, and which starts
    found an acceptable step."""
    k = len(f)
    alpha = np.ones(k)
    slope = np.sum(g * step, axis=1)
    accepted = np.zeros(k, bool)
    Z_new, f_new, g_new = Z.copy(), f.copy(), g.copy()
    for _ in range(_HALVINGS):
        Z_try = Z + alpha[:, None] * step
        f_try, g_try = (np.asarray(x) for x in value_and_grad(jnp.asarray(Z_try)))
        ok = ~accepted & np.isfinite(f_try) & np.all(np.isfinite(g_try), axis=1)
        if armijo:
            ok &= f_try <= f + _ARMIJO * alpha * slope
        Z_new[ok], f_new[ok], g_new[ok] = Z_try[ok], f_try[ok], g_try[ok]
        accepted |= ok
        if np.all(accepted):
            break
        alpha = np.where(accepted, alpha, 0.5 * alpha)
    return Z_new, f_new, g_new, accepted


def _keep(accept, new, old):
    """``new`` for the starts whose step was accepted, ``old`` for the others."""
    mask = np.reshape(accept, (len(accept),) + (1,) * (np.ndim(new) - 1))
    return jnp.where(mask, new, old)
