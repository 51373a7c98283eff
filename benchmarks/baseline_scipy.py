"""Baseline 1: the H and MH models written separately in NumPy and integrated with SciPy.

Nothing here imports muscle_jax's model code: the element laws (Eqs 1-4), the activation dynamics
and the MH history (Eqs 5-7) are re-implemented from docs/model.md as a system of ODEs, integrated
with ``scipy.integrate.solve_ivp(method="LSODA", rtol=1e-6, atol=1e-9)`` one contraction at a
time. Units: s, mm, N, mm/s (shortening negative); history constants normalised (length by
``l_oce``, force by ``F_o``, ``v_hat = v_ce / l_oce`` in 1/s).

States (H): activation ``q`` and CE length ``l_ce`` (mm); MH adds ``R_ec`` and ``R_co``
(``l_oce``)::

    dq/dt     = (S - q) / tau,  tau = tau_rise if q < S else tau_decay
    Q         = Q_min + (1 - Q_min) q
    H:  dl_ce/dt = l_oce F_v^-1(F_see(l_m - l_ce) / (max(Q F_i, ACTIVE_FLOOR) F_o))
    MH: v_hat solves max(Q F_i, ACTIVE_FLOOR) F_o F_v(v_hat) + F_o dFh(v_hat) = F_see(l_m - l_ce),
        dFh = Q (H_ec(x) gamma_ec_ef(v_hat) R_ec + H_co(x) gamma_co_ef(min(v_hat, v_tau)) R_co),
        dR_j/dt = T_j R_j + Q gamma_j_in(v_hat) v_hat   for the process j of v_hat (ec: v > v_tau),
        dR_j'/dt = T_j' R_j'                             for the other one.

The force balance is solved with ``scipy.optimize.brentq`` in every right-hand-side call. The MTC
length is piecewise linear between the protocol's samples and the stimulation held from the left
sample; the integration is split wherever either changes its slope or value, so that LSODA never
steps across a kink, and the force is output at the protocol's own sample times.

Unlike muscle_jax, the MH effect weighting ``gamma_ef`` is evaluated at the current velocity (the
ODE has no step to lag it by) and there is no bound on the CE speed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

#: Knee of the eccentric branch of Eq 4, as a fraction of the way from 1 to ``c_ec``; the curve
#: continues linearly past it (docs/model.md, choice 5).
ECCENTRIC_KNEE = 0.9
#: Floor on ``Q F_i`` (fraction of ``F_o``) in the H and MH CE force (docs/model.md, choice 6).
ACTIVE_FLOOR = 1e-3
#: Bracket of the MH force balance (``l_oce``/s): far beyond any CE speed of the protocols.
V_BRACKET = 50.0
#: Integrator settings of the baseline.
RTOL, ATOL = 1e-6, 1e-9


class Constants:
    """Element, activation and (for MH) history constants as attributes, by the names of the
    parameter files and in their units (N, mm, s, ``l_oce``/s, normalised history constants),
    plus the knee of the eccentric branch of Eq 4: ``u_knee`` (``l_oce``/s), ``f_knee`` (multiple
    of the isometric force) and ``knee_slope`` (per ``l_oce``/s)."""

    def __init__(self, values: Mapping[str, float]):
        self.__dict__.update({k: float(v) for k, v in values.items()})
        b_ec = self.fv_b_ec
        a_ec = (1.0 - self.fv_c_ec) * b_ec
        self.u_knee = b_ec * ECCENTRIC_KNEE / (1.0 - ECCENTRIC_KNEE)
        self.f_knee = a_ec / (b_ec + self.u_knee) + self.fv_c_ec
        self.knee_slope = -a_ec / (b_ec + self.u_knee) ** 2


# --- element laws (Eqs 1-4), scalar ------------------------------------------------------------


def see_force(c: Constants, l_see: float) -> float:
    """Eq 1: ``s (l_see - l_osee)**u`` above slack length, else 0 (N)."""
    x = l_see - c.l_osee
    return c.see_s * x**c.see_u if x > 0 else 0.0


def see_length(c: Constants, force: float) -> float:
    """Inverse of Eq 1: the SEE length carrying ``force`` (mm)."""
    return c.l_osee + (force / c.see_s) ** (1.0 / c.see_u) if force > 0 else c.l_osee


def pee_force(c: Constants, l_m: float) -> float:
    """Eq 2: ``p exp(r l_m) + p2 l_m**w``, never negative (N)."""
    power = c.pee_p2 * l_m**c.pee_w if l_m > 0 else 0.0
    return max(c.pee_p * math.exp(c.pee_r * l_m) + power, 0.0)


def length_force(c: Constants, l_ce: float) -> float:
    """Eq 3: ``max(0, c0 + c1 x + ... + c4 x**4)``, ``x = (l_ce - l_oce) / l_oce`` (``F_o``)."""
    x = (l_ce - c.l_oce) / c.l_oce
    return max(c.fi_c0 + x * (c.fi_c1 + x * (c.fi_c2 + x * (c.fi_c3 + x * c.fi_c4))), 0.0)


def force_velocity(c: Constants, v_hat: float) -> float:
    """Eq 4 with the knee continuation: multiple of the isometric force at ``v_hat`` (1/s)."""
    u = v_hat - c.v_tau
    if u <= 0:
        k, vmax = c.fv_k, c.fv_vmax
        return -(1.0 + k) * k * vmax / (-k * vmax + u) - k
    if u > c.u_knee:
        return c.f_knee + c.knee_slope * (u - c.u_knee)
    b_ec = c.fv_b_ec
    return (1.0 - c.fv_c_ec) * b_ec / (b_ec + u) + c.fv_c_ec


def inverse_force_velocity(c: Constants, f: float) -> float:
    """``F_v^-1``: the normalised CE velocity (1/s) at which Eq 4 gives ``f`` (``f >= 0``)."""
    if f <= 1.0:
        k, vmax = c.fv_k, c.fv_vmax
        u = -(1.0 + k) * k * vmax / (f + k) + k * vmax
    else:
        if f > c.f_knee:
            u = c.u_knee + (f - c.f_knee) / c.knee_slope
        else:
            b_ec = c.fv_b_ec
            u = (1.0 - c.fv_c_ec) * b_ec / (f - c.fv_c_ec) - b_ec
    return u + c.v_tau


def active_state(c: Constants, q: float) -> float:
    """``Q = Q_min + (1 - Q_min) q``."""
    return c.Q_min + (1.0 - c.Q_min) * q


def activation_rate(c: Constants, q: float, S: float) -> float:
    """``dq/dt = (S - q) / tau`` (1/s), ``tau_rise`` while ``q < S``, else ``tau_decay``."""
    return (S - q) / (c.tau_rise if q < S else c.tau_decay)


# --- the MH history terms (Eqs 5-7) -------------------------------------------------------------


def mh_history_force(c: Constants, Q: float, l_ce: float, v_hat: float, R_ec, R_co) -> float:
    """``dFh`` of Eq 5 with Eqs 6-7 at velocity ``v_hat`` (``F_o``)."""
    x = l_ce / c.l_oce - c.x_offset
    ec = (c.f_ec * x + c.h_ec) * math.exp(c.g_ec_ef * v_hat) * R_ec
    co = (c.f_co * x + c.h_co) * math.exp(c.g_co_ef * min(v_hat, c.v_tau)) * R_co
    return Q * (ec + co)


def mh_velocity(c: Constants, Q: float, l_ce: float, F_see: float, R_ec, R_co) -> float:
    """The CE velocity (1/s) at which the MH CE force equals ``F_see`` (N), by ``brentq``.

    Where the balance has no root inside ``[-V_BRACKET, V_BRACKET]`` the nearer end is returned.
    """
    active = max(Q * length_force(c, l_ce), ACTIVE_FLOOR) * c.F_o

    def residual(v_hat: float) -> float:
        history = c.F_o * mh_history_force(c, Q, l_ce, v_hat, R_ec, R_co)
        return active * force_velocity(c, v_hat) + history - F_see

    lo, hi = -V_BRACKET, V_BRACKET
    if residual(lo) >= 0:
        return lo
    if residual(hi) <= 0:
        return hi
    return brentq(residual, lo, hi, xtol=1e-12)


# --- right-hand sides ---------------------------------------------------------------------------


def _rhs_h(c: Constants, l_a: float, slope: float, t_a: float, S: float):
    """H's ``dy/dt`` on one piece: ``y = (q, l_ce)``, MTC length ``l_a + slope (t - t_a)`` (mm,
    mm/s, s), stimulation ``S``; returns ``(1/s, mm/s)``."""

    def rhs(t, y):
        q, l_ce = float(y[0]), float(y[1])
        l_m = l_a + slope * (t - t_a)
        Q = active_state(c, q)
        active = max(Q * length_force(c, l_ce), ACTIVE_FLOOR) * c.F_o
        v_hat = inverse_force_velocity(c, see_force(c, l_m - l_ce) / active)
        return [activation_rate(c, q, S), v_hat * c.l_oce]

    return rhs


def _rhs_mh(c: Constants, l_a: float, slope: float, t_a: float, S: float):
    """MH's ``dy/dt`` on one piece: ``y = (q, l_ce, R_ec, R_co)``, MTC length and stimulation as
    in :func:`_rhs_h`; returns ``(1/s, mm/s, l_oce/s, l_oce/s)``."""

    def rhs(t, y):
        q, l_ce, R_ec, R_co = (float(v) for v in y)
        l_m = l_a + slope * (t - t_a)
        Q = active_state(c, q)
        v_hat = mh_velocity(c, Q, l_ce, see_force(c, l_m - l_ce), R_ec, R_co)
        eccentric = v_hat > c.v_tau
        induced_ec = Q * math.exp(c.g_ec_in * v_hat) * v_hat if eccentric else 0.0
        induced_co = 0.0 if eccentric else Q * math.exp(c.g_co_in * v_hat) * v_hat
        return [
            activation_rate(c, q, S),
            v_hat * c.l_oce,
            c.T_ec * R_ec + induced_ec,
            c.T_co * R_co + induced_co,
        ]

    return rhs


_RHS = {"h": (_rhs_h, 2), "mh": (_rhs_mh, 4)}


def rest_length(c: Constants, l_m: float, floor: float = ACTIVE_FLOOR) -> float:
    """CE length (mm) of the passive (``Q = Q_min``), isometric muscle at MTC length ``l_m``
    (mm), history empty: ``max(Q F_i, floor) F_o = F_see``. ``floor`` is :data:`ACTIVE_FLOOR` for
    H and MH, 0 for ED."""
    Q = active_state(c, 0.0)

    def residual(l_ce: float) -> float:
        active = max(Q * length_force(c, l_ce), floor) * c.F_o
        return active - see_force(c, l_m - l_ce)

    return brentq(residual, l_m - see_length(c, 2.0 * c.F_o), l_m - c.l_osee, xtol=1e-13)


def breakpoints(l_m: np.ndarray, stimulation: np.ndarray) -> list[int]:
    """Sample indices that start a piece of constant MTC velocity and stimulation, with the last
    index appended: the integration is split there."""
    slope = np.diff(l_m)
    scale = max(float(np.max(np.abs(slope))), 1e-300)
    kink = np.abs(np.diff(slope)) > 1e-9 * scale
    change = stimulation[1:-1] != stimulation[:-2]
    inner = np.flatnonzero(kink | change) + 1
    return [0, *inner.tolist(), len(l_m) - 1]


def simulate(
    model: str,
    c: Constants,
    time: np.ndarray,
    l_m: np.ndarray,
    stimulation: np.ndarray,
    *,
    rtol: float = RTOL,
    atol: float = ATOL,
) -> np.ndarray:
    """MTC force ``F_see + F_pee`` (N) of one contraction at the sample times ``time`` (s).

    Args:
      model: ``"h"`` or ``"mh"``.
      c: the constants (element and activation; MH also its history constants).
      time: uniformly spaced sample times (s).
      l_m: MTC length at each sample (mm), linear in between.
      stimulation: gate in ``[0, 1]`` held from each sample to the next.
      rtol, atol: LSODA's tolerances (default :data:`RTOL`, :data:`ATOL`).
    """
    make_rhs, n_states = _RHS[model]
    time, l_m, stimulation = (np.asarray(a, dtype=float) for a in (time, l_m, stimulation))
    y = np.zeros(n_states)
    y[1] = rest_length(c, float(l_m[0]))
    l_ce = np.empty_like(time)
    l_ce[0] = y[1]
    cuts = breakpoints(l_m, stimulation)
    for a, b in itertools.pairwise(cuts):
        t_a, t_b = float(time[a]), float(time[b])
        slope = (l_m[a + 1] - l_m[a]) / (time[a + 1] - time[a])
        rhs = make_rhs(c, float(l_m[a]), float(slope), t_a, float(stimulation[a]))
        sol = solve_ivp(
            rhs,
            (t_a, t_b),
            y,
            method="LSODA",
            t_eval=time[a + 1 : b + 1],
            rtol=rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"LSODA failed on [{t_a}, {t_b}] s: {sol.message}")
        l_ce[a + 1 : b + 1] = sol.y[1]
        y = sol.y[:, -1]
    see = np.array([see_force(c, lm - lc) for lm, lc in zip(l_m, l_ce, strict=True)])
    pee = np.array([pee_force(c, lm) for lm in l_m])
    return see + pee
