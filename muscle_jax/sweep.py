"""Batches of contractions in one compiled call: ``vmap`` over protocols, parameter sets or both."""

from __future__ import annotations

import functools
from collections.abc import Hashable
from typing import Any, Literal, NamedTuple, cast

import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from muscle_jax.errors import ProtocolError
from muscle_jax.models import Model, Params
from muscle_jax.params import check_params
from muscle_jax.protocols import (
    Protocol,
    Ramp,
    check_protocol,
    isokinetic,
    isometric_reference,
    stack,
)
from muscle_jax.schemes import DEFAULT_SCHEME, check_scheme
from muscle_jax.sharding import gather, sharded_vmap
from muscle_jax.simulate import (
    DEFAULT_DT,
    NEWTON_ITERATIONS,
    REMAT_STEPS,
    Trace,
    resolve_model,
    see_path,
    simulate,
)
from muscle_jax.status import SolverStatus, solver_status


def sweep(
    model: str | Model,
    params: Params,
    protocols: Protocol,
    *,
    over: Literal["protocols", "params", "both"] = "protocols",
    dt: float = DEFAULT_DT,
    iterations: int = NEWTON_ITERATIONS,
    dtype: Any = jnp.float64,
    remat_steps: int = REMAT_STEPS,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
    square_see: bool | None = None,
) -> Trace:
    """Simulate a batch with ``jax.vmap``: every leaf of the batched argument(s) has a leading axis.

    Args:
      over: ``"protocols"`` (a stacked :class:`Protocol`, one parameter set), ``"params"`` (a
        parameter set whose leaves are arrays, one protocol) or ``"both"`` (zipped, equal batch).
      remat_steps: CE steps per rematerialised chunk (:func:`muscle_jax.simulate`).
      scheme: the integration scheme (:func:`muscle_jax.simulate`).
      square_see: whether every contraction's SEE exponent is 2 (:func:`muscle_jax.simulate`),
        read from ``params`` before they are batched where it is None and they are concrete.
      mesh: a :class:`jax.sharding.Mesh` with an axis named ``"batch"``
        (:func:`muscle_jax.batch_mesh`): the batch is padded to a multiple of that axis's device
        count, split across the devices, and the padding dropped from the result
        (:mod:`muscle_jax.sharding`). Without one, the batch runs on the default device.

    The batched trace carries each contraction's solver status (``residual``, ``status``):
    ``muscle_jax.solver_status(traces)`` names the first whose force balance was not solved.
    """
    if over not in ("protocols", "params", "both"):
        raise ProtocolError(f"over must be 'protocols', 'params' or 'both', got {over!r}")
    check_params(resolve_model(model), params)
    check_protocol(protocols)
    check_scheme(scheme)
    axes = {"protocols": (None, 0), "params": (0, None), "both": (0, 0)}[over]
    # A Model is a NamedTuple of a name, a type and functions, all hashable, as lru_cache needs;
    # mypy cannot tell that of its Callable fields.
    key = cast(Hashable, model)
    square = see_path(params, square_see)
    one = _one_contraction(key, dt, iterations, jnp.dtype(dtype), remat_steps, scheme, square)
    if mesh is None:
        return jax.vmap(one, in_axes=axes)(params, protocols)
    return sharded_vmap(one, axes, mesh, params, protocols)


@functools.lru_cache(maxsize=64)
def _one_contraction(model, dt, iterations, dtype, remat_steps, scheme, square):
    """``(params, protocol) -> Trace`` with these options: one function object per set of
    options, so that a sharded sweep reuses its compiled program (:func:`sharded_vmap`)."""

    def one(p, proto):
        return simulate(
            model,
            p,
            proto,
            dt=dt,
            iterations=iterations,
            dtype=dtype,
            remat_steps=remat_steps,
            scheme=scheme,
            square_see=square,
        )

    return one


class SweepRow(NamedTuple):
    """The summary of one isokinetic contraction (lab units).

    Attributes:
      velocity_mm_s, amplitude_mm: the ramp.
      force_mid_ramp_N: MTC force at mid-ramp.
      force_after_N: force just before stimulation ends.
      force_isometric_after_N: force at the same time in a purely isometric contraction at the
        same final MTC length.
    """

    velocity_mm_s: float
    amplitude_mm: float
    force_mid_ramp_N: float
    force_after_N: float
    force_isometric_after_N: float


class IsokineticSweep(NamedTuple):
    """Rows, the ramp traces and their isometric references (batched :class:`Trace`), and the
    solver status of them all (:func:`muscle_jax.solver_status`; a contraction is named
    ``"ramp -27 mm/s"`` or ``"isometric reference of ramp -27 mm/s"``)."""

    rows: list[SweepRow]
    traces: Trace
    references: Trace
    status: SolverStatus


def isokinetic_sweep(
    model: str | Model,
    params: Params,
    ramps: list[Ramp],
    *,
    l_m_mid: float | None = None,
    dt: float = DEFAULT_DT,
    iterations: int = NEWTON_ITERATIONS,
    dtype: Any = jnp.float64,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> IsokineticSweep:
    """Isokinetic ramps and their isometric references, simulated together in one compiled call.

    Every protocol is padded to the longest recording so that they stack. ``mesh``: as for
    :func:`sweep`; ``scheme``: the integration scheme (:func:`muscle_jax.simulate`).
    """
    t_end = max(r.t_end for r in ramps)
    protocols = [isokinetic(r, l_m_mid=l_m_mid, muscle=params.muscle, t_end=t_end) for r in ramps]
    references = [isometric_reference(r, p) for r, p in zip(ramps, protocols, strict=True)]
    batch = stack(protocols + references)
    traces = sweep(
        model, params, batch, dt=dt, iterations=iterations, dtype=dtype, mesh=mesh, scheme=scheme
    )
    force = gather(traces.F)
    sample_dt = protocols[0].sample_dt
    n = len(ramps)
    rows = []
    for i, r in enumerate(ramps):
        mid, off = round(r.mid / sample_dt), round(r.stim_off / sample_dt)
        rows.append(
            SweepRow(
                velocity_mm_s=float(r.velocity),
                amplitude_mm=float(r.amplitude),
                force_mid_ramp_N=float(force[i, mid]),
                force_after_N=float(force[i, off]),
                force_isometric_after_N=float(force[n + i, off]),
            )
        )
    labels = [f"ramp {r.velocity:g} mm/s" for r in ramps]
    status = solver_status(traces, labels + [f"isometric reference of {v}" for v in labels])
    split = jax.tree_util.tree_map
    ramp_traces, reference_traces = split(lambda a: a[:n], traces), split(lambda a: a[n:], traces)
    return IsokineticSweep(rows, ramp_traces, reference_traces, status)
