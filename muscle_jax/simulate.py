"""The ``lax.scan`` driver: one compiled function that simulates, vmaps and differentiates through
a whole contraction.

The outer scan runs over the protocol's sample intervals, the inner one over the ``dt`` steps
inside each; the outputs are observed once per sample, at the protocol's own times.

Reverse mode through a plain scan stores every step's intermediate values (1.5 GB for the MH
fitting loss over 64 contractions of 10 s at ``dt`` = 0.1 ms). The sample intervals
are therefore scanned in chunks of about :data:`REMAT_STEPS` CE steps whose body is
rematerialised (``jax.checkpoint``): the backward pass stores only the state at each chunk's
start and recomputes the chunk's steps, so memory grows with the number of chunks, not of steps
(docs/numerics.md, "Checkpointing"; ``python benchmarks/memory.py``).

Every sample also records how the implicit CE steps since the previous one were solved: the
largest force residual and the worst status code of those steps (the way diffrax returns a result
code rather than raising inside a compiled, batched solve); :func:`muscle_jax.solver_status`
summarises them.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from muscle_jax.errors import ParameterError, ProtocolError
from muscle_jax.models import MODELS, Model, Params
from muscle_jax.models.base import (
    SOLVED,
    UNSOLVED,
    force_status,
    known_square_see,
    observe,
    solve_status,
    square_see,
)
from muscle_jax.params import check_params
from muscle_jax.protocols import Protocol, check_protocol
from muscle_jax.schemes import (
    DEFAULT_SCHEME,
    check_scheme,
    sdirk2_constants,
    sdirk2_start,
    sdirk2_step,
)

#: Default integration step (s). Halving it moves no force sample of the paper's protocols by more
#: than 0.5 % F_o for any model (docs/numerics.md; ``python benchmarks/convergence.py``).
DEFAULT_DT = 1e-4
#: Most safeguarded Newton iterations per step, warm-started from the previous step's root; the
#: loop ends once every contraction of the batch has converged (docs/numerics.md).
NEWTON_ITERATIONS = 8
#: CE steps per rematerialised chunk of the scan (a whole number of samples, at least one): 5
#: samples at the default ``dt`` and 1 kHz sampling. Of 10-200 steps, 20-100 made value and
#: gradient cheapest at batches 16 to 1024 (docs/numerics.md, "Checkpointing").
REMAT_STEPS = 50


class Trace(NamedTuple):
    """A simulated contraction, one value per protocol sample (lab units).

    Attributes:
      time: s.  l_m: MTC length, mm.  stimulation: gate in [0, 1].  Q: active state.
      l_ce: CE length, mm.  v_ce: CE velocity, mm/s (backward Euler: the mean over the last
        step; SDIRK2: at the sample time).
      F_see: SEE force, N.  F_pee: PEE force, N.  F: total MTC force ``F_see + F_pee``, N.
      F_history: history force, N (``F_o dFh`` for MH, ``F_o dF_ed`` for ED, zero for H).
      history: the model's history state (MH: ``R_ec, R_co``; ED: ``X_a, X_b, X_c, X_D``; in
        ``l_oce``).
      residual: the largest ``|F_ce - F_see|`` of the CE steps since the previous sample (N; at
        the first sample, that of the initial state's solve).
      status: the worst solver status code of those steps (int8): 0 solved, 1 not solved, 2
        clipped at the velocity bound, or, where they solved, 3 for a CE (= SEE) force outside
        ``[0, 2.5 F_o]`` (:data:`muscle_jax.models.base.SOLVED`, ``UNSOLVED``, ``CLIPPED``,
        ``OUT_OF_BOUNDS``; docs/numerics.md, "Solver status").
    """

    time: jnp.ndarray
    l_m: jnp.ndarray
    stimulation: jnp.ndarray
    Q: jnp.ndarray
    l_ce: jnp.ndarray
    v_ce: jnp.ndarray
    F_see: jnp.ndarray
    F_pee: jnp.ndarray
    F: jnp.ndarray
    F_history: jnp.ndarray
    history: Any
    residual: jnp.ndarray
    status: jnp.ndarray


def resolve_model(model: str | Model) -> Model:
    """A :class:`~muscle_jax.models.Model` from itself or its short name."""
    if isinstance(model, Model):
        return model
    if model not in MODELS:
        raise ProtocolError(f"unknown model {model!r}; choose one of {sorted(MODELS)}")
    return MODELS[model]


def substeps(protocol: Protocol, dt: float) -> int:
    """Integration steps per protocol sample; ``dt`` must divide the sample interval."""
    return substeps_per_sample(protocol.sample_dt, dt)


def substeps_per_sample(sample_dt: float, dt: float) -> int:
    """Integration steps per sample interval ``sample_dt`` (s), ``round(sample_dt / dt)``;
    ``dt`` must be a positive finite number that divides ``sample_dt``.

    The count may be astronomically large (``dt`` = 1e-300 s gives 1e297 steps per 1 ms sample):
    :func:`muscle_jax.budget.check_budget` refuses such requests before they are simulated.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ProtocolError(f"dt must be positive and finite, got {dt}")
    ratio = sample_dt / dt
    if not math.isfinite(ratio):
        raise ProtocolError(f"dt = {dt} s is too small for the sample interval {sample_dt} s")
    n = round(ratio)
    if n < 1 or abs(n * dt - sample_dt) > 1e-9 * sample_dt:
        raise ProtocolError(f"dt = {dt} s must divide the protocol's sample interval {sample_dt} s")
    return n


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)


def chunk_samples(remat_steps: int, n_sub: int, n_intervals: int) -> int:
    """Sample intervals per rematerialised chunk: ``max(1, remat_steps // n_sub)``, at most
    ``n_intervals``; 0 (a plain scan) when ``remat_steps`` is 0."""
    if remat_steps < 0:
        raise ProtocolError(
            f"remat_steps must be 0 (off) or a positive step count, got {remat_steps}"
        )
    if remat_steps == 0:
        return 0
    return min(max(1, remat_steps // n_sub), n_intervals)


def _remat_scan(interval, state, xs, chunk: int):
    """``lax.scan(interval, state, xs)`` in rematerialised chunks of ``chunk`` intervals.

    The intervals are padded to a whole number of chunks by repeating the last one; a padded
    interval leaves the state as it was (``jnp.where``) and its outputs are dropped, so the
    result is that of the plain scan.
    """
    n = xs[0].shape[0]
    chunks = -(-n // chunk)
    pad = chunks * chunk - n

    def masked(state, xs_real):
        xs, is_real = xs_real
        new, out = interval(state, xs)
        return jax.tree_util.tree_map(partial(jnp.where, is_real), new, state), out

    if pad:
        xs = tuple(jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) for x in xs)
        xs, step = (xs, jnp.arange(chunks * chunk) < n), masked
    else:
        step = interval

    def run_chunk(state, chunk_xs):
        return lax.scan(step, state, chunk_xs)

    body = jax.checkpoint(run_chunk, prevent_cse=False)
    grouped = jax.tree_util.tree_map(lambda x: x.reshape((chunks, chunk, *x.shape[1:])), xs)
    state, outs = lax.scan(body, state, grouped)
    return state, jax.tree_util.tree_map(
        lambda x: x.reshape((chunks * chunk, *x.shape[2:]))[:n], outs
    )


def _stepper(model: Model, scheme: str, params: Params, dt: float, square: bool | None):
    """``(state, l_start, l_end, S, iterations) -> state``: one CE step of ``scheme`` from MTC
    length ``l_start`` to ``l_end`` (mm) with the constants ``params``, what the step takes of
    them and ``dt`` alone computed here, once; ``square``: the SEE path of the SDIRK step, where
    it is known before tracing (None: a ``lax.cond`` in every step). Backward Euler keeps its
    per-step ``cond`` whatever ``square`` says: with its path fixed before tracing, MH's
    forward-mode gradient ran 2.5 to 3 times slower (docs/numerics.md, "The SEE path, chosen
    before tracing")."""
    if scheme == "backward_euler":
        return lambda state, l_start, l_end, S, iterations: model.step(
            params, state, l_end, S, dt, iterations
        )
    if model.dynamics is None:
        raise ProtocolError(f"model {model.name!r} has no dynamics for the scheme {scheme!r}")
    constants = sdirk2_constants(model.dynamics, params, dt, square)
    return lambda state, l_start, l_end, S, iterations: sdirk2_step(
        model.dynamics, params, constants, state, l_start, l_end, S, dt, iterations
    )


@partial(
    jax.jit,
    static_argnames=("model", "dt", "iterations", "dtype", "remat_steps", "scheme", "square"),
)
def _simulate(
    model: Model,
    params: Params,
    protocol: Protocol,
    dt,
    iterations,
    dtype,
    remat_steps,
    scheme=DEFAULT_SCHEME,
    square=None,
) -> Trace:
    params = _cast(params, dtype)
    time, l_m, stim = (
        jnp.asarray(x, dtype) for x in (protocol.time, protocol.l_m, protocol.stimulation)
    )
    n_sub = substeps(protocol, dt)
    steps = jnp.arange(n_sub + 1, dtype=dtype) / n_sub
    fractions = (steps[:-1], steps[1:])
    step = _stepper(model, scheme, params, dt, square)
    # A quadratic SEE declared where a contraction has another: every sample unsolved.
    misdeclared = bool(square) & ~square_see(params.muscle)

    def solved(state):
        return state.residual, solve_status(params.muscle, state.residual, state.dl, dt)

    def observed(state, l_now, worst, code):
        outs = observe(model, params, state, l_now, dt)
        code = jnp.where(code == SOLVED, force_status(params.muscle, outs.F_see), code)
        return outs, worst, jnp.where(misdeclared, UNSOLVED, code).astype(code.dtype)

    def interval(state, xs):
        l_start, l_end, S = xs

        def one_step(carry, fraction):
            state, worst, code = carry
            l_before, l_now = (l_start + (l_end - l_start) * f for f in fraction)
            state = step(state, l_before, l_now, S, iterations)
            residual, status = solved(state)
            return (state, jnp.maximum(worst, residual), jnp.maximum(code, status)), None

        zero = jnp.zeros_like(state.residual)
        carry = (state, zero, jnp.zeros(zero.shape, jnp.int8))
        (state, worst, code), _ = lax.scan(one_step, carry, fractions)
        return state, observed(state, l_end, worst, code)

    state0 = model.init(params, l_m[0])
    if scheme != "backward_euler":
        state0 = sdirk2_start(state0, dt)
    xs = (l_m[:-1], l_m[1:], stim[:-1])
    chunk = chunk_samples(remat_steps, n_sub, l_m.shape[0] - 1)
    if chunk:
        _, outs = _remat_scan(interval, state0, xs, chunk)
    else:
        _, outs = lax.scan(interval, state0, xs)
    first = observed(state0, l_m[0], *solved(state0))
    (outs, residual, status) = jax.tree_util.tree_map(
        lambda a, b: jnp.concatenate([a[None], b]), first, outs
    )
    return Trace(
        time=time, l_m=l_m, stimulation=stim, **outs._asdict(), residual=residual, status=status
    )


def simulate(
    model: str | Model,
    params: Params,
    protocol: Protocol,
    *,
    dt: float = DEFAULT_DT,
    iterations: int = NEWTON_ITERATIONS,
    dtype: Any = jnp.float64,
    remat_steps: int = REMAT_STEPS,
    scheme: str = DEFAULT_SCHEME,
    square_see: bool | None = None,
) -> Trace:
    """Simulate one contraction of ``model`` with ``params`` driven by ``protocol``.

    Pure and compiled once per (model, protocol length, ``dt``, dtype, scheme): new parameter or
    protocol values reuse the compiled function. Works under ``jax.vmap`` and ``jax.grad``.

    Args:
      model: ``"h"``, ``"mh"``, ``"ed"`` or a :class:`~muscle_jax.models.Model`.
      params: the model's :class:`~muscle_jax.models.Params` (:func:`muscle_jax.load_params`).
      protocol: MTC length and stimulation (:mod:`muscle_jax.protocols`).
      dt: integration step (s); must divide the protocol's sample interval.
      iterations: most Newton iterations per step of the implicit CE solve (fewer where the
        batch converges sooner).
      dtype: ``jnp.float64`` (default) or ``jnp.float32`` (docs/numerics.md gives its accuracy).
      remat_steps: CE steps per rematerialised chunk of the scan (rounded down to whole samples,
        at least one); 0 turns checkpointing off. Only the gradient's memory and time depend on
        it: the values are those of the plain scan.
      scheme: ``"backward_euler"`` (default; first order) or ``"sdirk2"`` (two-stage SDIRK,
        second order, two scalar solves per step; :mod:`muscle_jax.schemes`, docs/numerics.md,
        "The SDIRK scheme").
      square_see: whether the SEE exponent is 2 (the quadratic SEE, solved without ``log`` or
        ``exp``), for a caller that knows it where ``params`` are traced (the fitting loss);
        None (default): read from ``params`` where they are concrete, else decided in the
        compiled program in every step. A ``True`` that ``params`` contradict raises where they
        are concrete and marks every sample unsolved where they are traced.

    Raises :class:`~muscle_jax.errors.ParameterError` or
    :class:`~muscle_jax.errors.ProtocolError` for invalid inputs (checked where they are concrete,
    before tracing). A force balance that the implicit step does not solve raises nothing: the
    trace's ``residual`` and ``status`` say where (:func:`muscle_jax.solver_status`).
    """
    m = resolve_model(model)
    check_params(m, params)
    check_protocol(protocol)
    n_sub = substeps(protocol, dt)
    chunk_samples(int(remat_steps), n_sub, 1)
    check_scheme(scheme)
    return _simulate(
        m,
        params,
        protocol,
        float(dt),
        int(iterations),
        jnp.dtype(dtype),
        int(remat_steps),
        scheme,
        see_path(params, square_see),
    )


def see_path(params: Params, square_see: bool | None) -> bool | None:
    """The SEE path a simulation compiles (:func:`simulate`'s ``square_see``): the caller's where
    given, else :func:`~muscle_jax.models.base.known_square_see`; a ``True`` that concrete
    ``params`` contradict raises :class:`~muscle_jax.errors.ParameterError`."""
    if not (square_see is None or isinstance(square_see, bool)):
        raise ParameterError(f"square_see must be True, False or None, got {square_see!r}")
    known = known_square_see(params.muscle)
    if square_see is None:
        return known
    if square_see and known is False:
        raise ParameterError("square_see=True, but the SEE exponent see_u is not 2")
    return bool(square_see)
