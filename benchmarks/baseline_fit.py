"""Baseline for fitting: the ED model written separately in plain Python, fitted with
``scipy.optimize.least_squares`` and a finite-difference Jacobian.

The model steps the same scheme as muscle_jax (docs/model.md, choices 2, 4, 9, 10, 12 and 16) in a
Python loop, one contraction at a time: per step of ``dt`` (s) the exact activation update, then
the CE-SEE force balance at the end of the step solved for the CE length change ``dl`` (mm) by a
safeguarded Newton iteration inside the bounded step ``|dl| <= V_BOUND l_oce dt``, then the Prony
filters::

    X_k <- exp(k dt) X_k + w_k Q xi dl / l_oce,   w_k = (1 - exp(k dt)) / (-k dt),  k in {a, b, c}
    X_D <- X_D + Q xi dl / l_oce
    F_ce = Q F_i(l_ce) F_o + F_o Q (A X_a + B X_b + C X_c + D X_D)

with ``xi = xi_ec`` for ``dl > 0``, else ``xi_co``. Element laws and activation are those of
:mod:`baseline_scipy`; nothing here imports muscle_jax's model code. Units: s, mm, N.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from baseline_scipy import Constants, active_state, pee_force, rest_length, see_force
from scipy.optimize import least_squares

#: Largest CE speed of one step (``l_oce``/s), the bracket of the step's solve, as in
#: ``muscle_jax.models.base.V_BOUND``.
V_BOUND = 200.0
#: Most Newton iterations per step; a step stops earlier once ``|residual| <= 1000 eps F_o``.
MAX_ITERATIONS = 30


def _step_weight(k: float, dt: float) -> float:
    """``(1 - exp(k dt)) / (-k dt)``: weight of a length change spread evenly over one step in a
    filter of rate ``k`` (1/s)."""
    x = k * dt
    return 1.0 + 0.5 * x if abs(x) < 1e-8 else math.expm1(x) / x


def simulate_ed(
    c: Constants,
    time_s: np.ndarray,
    l_m: np.ndarray,
    stimulation: np.ndarray,
    dt: float = 1e-4,
) -> np.ndarray:
    """MTC force (N) of one ED contraction at the sample times ``time_s`` (s).

    ``l_m`` (mm) is interpolated linearly between samples and ``stimulation`` held from the left
    sample; ``dt`` (s) must divide the sample interval.
    """
    n_sub = round((time_s[1] - time_s[0]) / dt)
    F_o, l_oce, l_osee, s, u = c.F_o, c.l_oce, c.l_osee, c.see_s, c.see_u
    c0, c1, c2, c3, c4 = c.fi_c0, c.fi_c1, c.fi_c2, c.fi_c3, c.fi_c4
    decay = [math.exp(k * dt) for k in (c.a, c.b, c.c)]
    weight = [_step_weight(k, dt) for k in (c.a, c.b, c.c)]
    K = c.A * weight[0] + c.B * weight[1] + c.C * weight[2] + c.D
    fall_rise, fall_decay = math.exp(-dt / c.tau_rise), math.exp(-dt / c.tau_decay)
    bound = V_BOUND * l_oce * dt
    tolerance = 1e3 * np.finfo(float).eps * F_o

    q, dl = 0.0, 0.0
    X_a = X_b = X_c = X_D = 0.0
    l_ce = rest_length(c, float(l_m[0]), floor=0.0)
    force = np.empty(len(time_s))
    force[0] = see_force(c, l_m[0] - l_ce) + pee_force(c, l_m[0])
    for i in range(len(time_s) - 1):
        l_start, l_step, S = float(l_m[i]), float(l_m[i + 1] - l_m[i]), float(stimulation[i])
        for j in range(1, n_sub + 1):
            l_now = l_start + l_step * (j / n_sub)
            q = S + (q - S) * (fall_rise if q < S else fall_decay)
            Q = active_state(c, q)
            H0 = c.A * decay[0] * X_a + c.B * decay[1] * X_b + c.C * decay[2] * X_c + c.D * X_D
            lo, hi = -bound, bound
            x = min(max(dl, lo), hi)
            for _ in range(MAX_ITERATIONS):
                # residual r(x) = F_ce(x) - F_see(x) and its slope, x the step's length change
                xi = c.xi_ec if x > 0 else c.xi_co
                z = (l_ce + x - l_oce) / l_oce
                poly = c0 + z * (c1 + z * (c2 + z * (c3 + z * c4)))
                dpoly = (c1 + z * (2 * c2 + z * (3 * c3 + z * 4 * c4))) / l_oce
                F_i, dF_i = (poly, dpoly) if poly > 0 else (0.0, 0.0)
                stretch = l_now - l_ce - x - l_osee
                F_see, dF_see = (
                    (s * stretch**u, s * u * stretch ** (u - 1)) if stretch > 0 else (0.0, 0.0)
                )
                r = F_o * Q * (F_i + H0 + K * Q * xi * x / l_oce) - F_see
                dr = F_o * Q * (dF_i + K * Q * xi / l_oce) + dF_see
                if abs(r) <= tolerance or (x == lo and r > 0) or (x == hi and r < 0):
                    break
                if r < 0:
                    lo = x
                else:
                    hi = x
                x_newton = x - r / dr if dr > 0 else math.nan
                if lo <= x_newton <= hi:
                    x = x_newton
                elif x_newton < lo and lo == -bound:
                    x = lo
                elif x_newton > hi and hi == bound:
                    x = hi
                else:
                    x = 0.5 * (lo + hi)
            dl = x
            added = Q * (c.xi_ec if dl > 0 else c.xi_co) * dl / l_oce
            X_a = decay[0] * X_a + weight[0] * added
            X_b = decay[1] * X_b + weight[1] * added
            X_c = decay[2] * X_c + weight[2] * added
            X_D = X_D + added
            l_ce += dl
        l_end = l_start + l_step
        force[i + 1] = see_force(c, l_end - l_ce) + pee_force(c, l_end)
    return force


@dataclass(frozen=True)
class FitTrial:
    """One trial of the fit: its subject's constants (parameter-file names and units), sample
    times (s), MTC length (mm), stimulation and measured force (N)."""

    values: Mapping[str, float]
    time_s: np.ndarray
    l_m: np.ndarray
    stimulation: np.ndarray
    force: np.ndarray


def residuals(trials: Sequence[FitTrial], free: Sequence[str], x: np.ndarray) -> np.ndarray:
    """Simulated minus measured force (N) of every sample of every trial, the ``free`` constants
    set to ``x``."""
    parts = []
    for t in trials:
        c = Constants({**t.values, **dict(zip(free, x, strict=True))})
        parts.append(simulate_ed(c, t.time_s, t.l_m, t.stimulation) - t.force)
    return np.concatenate(parts)


def fit_scipy(
    trials: Sequence[FitTrial],
    free: Sequence[str],
    start: Sequence[float],
    *,
    max_nfev: int | None = None,
) -> dict:
    """``least_squares`` (trust-region reflective, 2-point finite-difference Jacobian, variables
    scaled by the start's magnitude) from ``start``.

    Returns the fitted values, the final loss (mean squared force error, N²), the number of model
    evaluations (each simulating every trial), wall time (s), and SciPy's status and message.
    """
    x0 = np.asarray(start, dtype=float)
    n_evals = 0

    def fun(x):
        nonlocal n_evals
        n_evals += 1
        return residuals(trials, free, x)

    t0 = time.perf_counter()
    result = least_squares(
        fun, x0, jac="2-point", method="trf", x_scale=np.abs(x0), max_nfev=max_nfev
    )
    seconds = time.perf_counter() - t0
    return {
        "values": dict(zip(free, (float(v) for v in result.x), strict=True)),
        "loss_N2": float(np.mean(result.fun**2)),
        "model_evaluations": n_evals,
        "seconds": seconds,
        "status": int(result.status),
        "message": str(result.message),
    }
