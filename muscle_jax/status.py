"""The solver status of simulated contractions: did every implicit CE step solve its force balance?

A :class:`~muscle_jax.simulate.Trace` carries, per sample, the largest force residual
``|F_ce - F_see|`` (N) of the CE steps since the previous sample and their worst status code
(:data:`~muscle_jax.models.base.SOLVED`, ``UNSOLVED``, ``CLIPPED``), computed inside the compiled,
batched simulation without stopping it. :func:`solver_status` summarises a trace or a batch of
traces once the values are concrete: solved or not, and where the first failure is
(docs/numerics.md, "Solver status").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from muscle_jax.errors import MuscleJaxError, SolverError
from muscle_jax.models.base import (
    CLIPPED,
    MAX_CE_FORCE,
    OUT_OF_BOUNDS,
    SOLVED,
    STATUS_TOLERANCE,
    V_BOUND,
)
from muscle_jax.sharding import gather


class SolverStatus(NamedTuple):
    """The summary of a batch's solver status.

    Attributes:
      converged: every CE step of every contraction solved its force balance.
      failed: how many contractions have a step that did not.
      contraction: the first of those: its index in the batch's row-major order, or its label
        when labels were given (``"ramp -27 mm/s"``, ``"trial m1_ramp_-27"``); None when
        converged.
      time: the time (s) of the first failing sample of that contraction; None when converged.
      residual: the largest ``|F_ce - F_see|`` (N) of that sample's steps; None when converged.
      clipped: whether that sample's steps include one clipped at the velocity bound.
      out_of_bounds: whether that sample's steps solved but its CE (= SEE) force lies outside
        ``[0, 2.5 F_o]``, a force no muscle's CE produces.
    """

    converged: bool
    failed: int
    contraction: Any
    time: float | None
    residual: float | None
    clipped: bool
    out_of_bounds: bool = False

    def message(self) -> str:
        """One line that says where the first failure is (empty when converged)."""
        if self.converged:
            return ""
        what = (
            f"the CE velocity is clipped at its bound {V_BOUND:g} l_oce/s"
            if self.clipped
            else "the CE-SEE force balance is not solved"
        )
        others = f" ({self.failed - 1} more contraction(s) fail)" if self.failed > 1 else ""
        name = self.contraction
        name = f"contraction {name}" if isinstance(name, int) else name
        if self.out_of_bounds:
            return (
                f"{name}: the CE (= SEE) force leaves [0, {MAX_CE_FORCE:g} F_o] at t = "
                f"{self.time:.6g} s with the force balance solved{others}; no muscle's CE "
                "produces such a force: check the constants (F_o, the history amplitudes, "
                "fv_b_ec, ...)"
            )
        return (
            f"{name}: {what} at t = {self.time:.6g} s (residual "
            f"|F_ce - F_see| = {self.residual:.3g} N > {STATUS_TOLERANCE:g} F_o){others}; the "
            "forces are not a solution of the model: check the constants (see_s, F_o, ...) or "
            "use a smaller dt"
        )

    def check(self) -> SolverStatus:
        """``self``; raises :class:`~muscle_jax.errors.SolverError` with :meth:`message` unless
        converged."""
        if not self.converged:
            raise SolverError(self.message())
        return self


def solver_status(traces: Any, labels: Sequence[Any] | None = None) -> SolverStatus:
    """Summarise the solver status of a trace or a batch of traces.

    Args:
      traces: anything with per-sample ``time``, ``residual`` and ``status`` arrays of one shape
        ``(..., samples)``: a :class:`~muscle_jax.simulate.Trace` from :func:`muscle_jax.simulate`
        or :func:`muscle_jax.sweep`, or the record of :func:`fitting.loss.predict`.
      labels: names of the contractions in row-major order of the batch axes (``"ramp -27
        mm/s"``, ``"trial m1_ramp_-27"``), used for :attr:`SolverStatus.contraction` instead of
        the index.
    """
    status = gather(traces.status)
    rows = status.reshape(-1, status.shape[-1])
    residual = gather(traces.residual).reshape(rows.shape)
    time = np.broadcast_to(gather(traces.time), status.shape).reshape(rows.shape)
    if labels is not None and len(labels) != len(rows):
        raise MuscleJaxError(f"{len(labels)} labels for a batch of {len(rows)} contractions")
    bad = np.any(rows != SOLVED, axis=1)
    if not np.any(bad):
        return SolverStatus(True, 0, None, None, None, False)
    i = int(np.argmax(bad))
    k = int(np.argmax(rows[i] != SOLVED))
    return SolverStatus(
        converged=False,
        failed=int(np.sum(bad)),
        contraction=i if labels is None else labels[i],
        time=float(time[i, k]),
        residual=float(residual[i, k]),
        clipped=bool(rows[i, k] == CLIPPED),
        out_of_bounds=bool(rows[i, k] == OUT_OF_BOUNDS),
    )


def first_failure(statuses: Sequence[SolverStatus]) -> SolverStatus:
    """One :class:`SolverStatus` of several batches' (in order): the first failure of the first
    batch that has one, with every batch's failures counted."""
    failed = sum(s.failed for s in statuses)
    for s in statuses:
        if not s.converged:
            return s._replace(failed=failed)
    return SolverStatus(True, 0, None, None, None, False)
