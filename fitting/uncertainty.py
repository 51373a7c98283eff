"""Uncertainty at the optimum: Gauss-Newton covariance from the residual Jacobian.

With residuals ``r(theta)`` (weighted, in N or normalised), ``n`` samples and ``p`` free constants::

    s**2 = sum(r**2) / (n - p)          (residual variance)
    C    = s**2 (J^T J)^-1               (covariance of the constants, their own units)
    SE_i = sqrt(C_ii),   rho_ij = C_ij / (SE_i SE_j)

``J = d r / d theta`` comes from forward-mode differentiation through the whole contractions (one
pass per free constant). A constant is reported as not identifiable from the data given when
``J^T J`` is ill-conditioned (condition number of its correlation form above
:data:`MAX_CONDITION`), when its column of ``J`` vanishes, or when it correlates with another at
``|rho| >`` :data:`MAX_CORRELATION`. Where ``J^T J`` is singular (or a column vanishes) the
standard error is infinite: the value found is not a result.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fitting.loss import anonymous, predict, residuals_of
from muscle_jax.schemes import DEFAULT_SCHEME
from muscle_jax.sharding import gather
from muscle_jax.status import first_failure, solver_status

MAX_CONDITION = 1e10
MAX_CORRELATION = 0.99


class Uncertainty(NamedTuple):
    """Standard errors and correlations of the fitted constants, and what cannot be identified."""

    names: tuple[str, ...]
    stderr: dict[str, float]
    correlation: list[list[float]]
    condition: float
    residual_sd: float
    unidentifiable: dict[str, str]

    @property
    def identifiable(self) -> bool:
        """True when every free constant is determined by the data."""
        return not self.unidentifiable


def gauss_newton(
    model, params, batches, names, values, *, dt, scheme=DEFAULT_SCHEME
) -> Uncertainty:
    """Standard errors, correlations and identifiability of ``names`` at ``values``."""
    names = tuple(names)
    _, res, J, _ = simulate_with_jacobian(
        model, params, batches, names, values, dt=dt, scheme=scheme
    )
    return uncertainty(names, values, res, J, sum(b.n_samples for b in batches))


def simulate_with_jacobian(
    model, params, batches, names, values, *, dt, mesh=None, scheme=DEFAULT_SCHEME
):
    """The simulated force of each batch (N, ``(trials, samples)``), the residual vector ``r``
    (:func:`fitting.loss.residuals`), its Jacobian ``J = d r / d theta`` with respect to the
    constants ``names`` at ``values``, and the solver status of the simulation (a
    :class:`muscle_jax.status.SolverStatus` naming the first failing trial by id), from one
    compiled forward-mode pass (one tangent per constant), compiled once per model, constants
    named, batch shapes, ``dt``, ``mesh`` (which splits every batch's trials across its
    devices, as for the loss) and ``scheme`` (the integration scheme,
    :func:`muscle_jax.simulate`)."""
    theta = jnp.asarray(values, float)
    forces, res, J, records = _simulate_with_jacobian(
        theta,
        params,
        anonymous(batches),
        model=model,
        names=tuple(names),
        dt=dt,
        mesh=mesh,
        scheme=scheme,
    )
    labels = [[f"trial {i}" for i in b.ids] for b in batches]
    status = first_failure([solver_status(r, ids) for r, ids in zip(records, labels, strict=True)])
    return forces, np.asarray(gather(res)), np.asarray(gather(J)), status


@partial(jax.jit, static_argnames=("model", "names", "dt", "mesh", "scheme"))
def _simulate_with_jacobian(theta, params, batches, *, model, names, dt, mesh, scheme):
    def outputs(th):
        values = dict(zip(names, th, strict=True))
        simulated = [
            predict(model, params, b, values, dt=dt, mesh=mesh, with_status=True, scheme=scheme)
            for b in batches
        ]
        forces = [F for F, _ in simulated]
        return (forces, residuals_of(batches, forces)), [record for _, record in simulated]

    def along(dtheta):
        return jax.jvp(outputs, (theta,), (dtheta,), has_aux=True)

    (forces, res), (_, columns), records = jax.vmap(along)(jnp.eye(len(names), dtype=theta.dtype))
    first = partial(jax.tree_util.tree_map, lambda x: x[0])
    return [F[0] for F in forces], res[0], columns.T, first(records)


def uncertainty(names, values, res, J, n: int) -> Uncertainty:
    """Standard errors, correlations and identifiability of the constants ``names`` at
    ``values`` from the residuals ``res`` of ``n`` samples and their Jacobian ``J``."""
    names = tuple(names)
    theta = np.asarray(values, float)
    p = len(names)
    dof = max(n - p, 1)
    s2 = float(res @ res) / dof
    JtJ = J.T @ J
    col = np.sqrt(np.diag(JtJ))
    # Vanishing sensitivity is judged per relative change of each constant (|theta| times its
    # column), so that constants of very different magnitude (pee_p near 1e-13 N beside F_o
    # near 20 N) are compared on one scale.
    magnitude = np.where(np.asarray(theta) != 0, np.abs(np.asarray(theta)), 1.0)
    relative = col * magnitude
    unidentifiable: dict[str, str] = {}
    for i, name in enumerate(names):
        if not relative[i] > 1e-12 * max(float(np.max(relative)), 1e-300):
            unidentifiable[name] = "the force does not depend on it (zero sensitivity)"
    safe = np.where(col > 0, col, 1.0)
    R = JtJ / np.outer(safe, safe)
    condition = float(np.linalg.cond(R))
    # The covariance is the inverse of J^T J scaled by the residual variance; where J^T J is
    # singular the pseudo-inverse keeps the numbers finite, and the constants concerned are
    # flagged below with an infinite standard error.
    invert = np.linalg.inv if condition < MAX_CONDITION else np.linalg.pinv
    C = s2 * invert(JtJ)
    se = np.sqrt(np.clip(np.diag(C), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(C / np.outer(se, se), nan=0.0)
    for i in range(p):
        for j in range(p):
            if i != j and abs(corr[i, j]) > MAX_CORRELATION:
                unidentifiable.setdefault(
                    names[i],
                    f"correlation {corr[i, j]:+.4f} with {names[j]}: the data fix only a "
                    "combination of the two",
                )
    singular = condition > MAX_CONDITION
    if singular:
        for name in names:
            unidentifiable.setdefault(name, f"ill-conditioned: condition number {condition:.3g}")
    zero = [n in unidentifiable and "zero sensitivity" in unidentifiable[n] for n in names]
    se = np.where(np.asarray(zero) | singular, np.inf, se)
    return Uncertainty(
        names=names,
        stderr={nm: float(se[i]) for i, nm in enumerate(names)},
        correlation=[[float(x) for x in row] for row in corr],
        condition=condition,
        residual_sd=float(np.sqrt(s2)),
        unidentifiable=unidentifiable,
    )
