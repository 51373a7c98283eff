"""Element laws of the muscle–tendon complex (Ettema & Meijer, Eqs 1–4).

The MTC is a contractile element (CE) in series with a series elastic element (SEE); the parallel
elastic element (PEE) depends on the MTC length alone and is added outside the CE–SEE solution:
``F_m = F_see(l_m - l_ce) + F_pee(l_m)``.

Units at every interface: s, mm, N, mm/s (shortening negative). The force–velocity curve works in
normalised velocity ``v_hat = v_ce / l_oce`` (1/s).

Every piecewise law below goes through a double ``where``: the argument of the branch that is not
taken is replaced by a harmless value, so that neither the value nor the gradient of the untaken
branch can be NaN or inf (``jnp.where`` differentiates both branches).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

#: Knee of the eccentric branch, as a fraction of the way from 1 to the asymptote ``c_ec``.
#: Past the knee the hyperbola is continued linearly with its slope there, so that the curve keeps
#: rising and every CE force has a velocity (relaxation with force still high, ratios past the
#: asymptote).
ECCENTRIC_KNEE = 0.9

#: Floor on ``Q F_i`` (fraction of ``F_o``) in the H and MH CE force. With no active force the CE
#: force would be zero at every velocity and the CE length undetermined; the floor keeps one
#: solution (the CE shortens at most at ``v_max`` onto a slack SEE).
ACTIVE_FLOOR = 1e-3


class Muscle(NamedTuple):
    """Constants of Eqs 1–4 and of the activation dynamics, in lab units.

    Attributes:
      F_o: maximal isometric CE force at optimum length (N).
      l_oce: CE optimum length (mm).
      l_osee: SEE slack length (mm).
      see_s: SEE stiffness coefficient ``s`` of Eq 1 (N / mm**u).
      see_u: SEE exponent ``u`` of Eq 1 (dimensionless).
      pee_p: PEE coefficient ``p`` of Eq 2 (N).
      pee_r: PEE exponential rate ``r`` of Eq 2 (1/mm), on the MTC length.
      pee_p2: PEE power-law coefficient of Eq 2 (the paper's second ``v``; N / mm**w).
      pee_w: PEE power-law exponent ``w`` of Eq 2.
      fi_c0 … fi_c4: coefficients of the 4th-order CE length–force polynomial of Eq 3, in the
        relative length ``x = (l_ce - l_oce) / l_oce``; ``F_i = max(0, sum_n c_n x**n)``.
      fv_k: Hill curvature ``k = a / F_o`` of the concentric branch of Eq 4.
      fv_vmax: maximal shortening velocity (``l_oce``/s, positive).
      fv_c_ec: eccentric asymptote ``c_ec`` (multiples of the isometric force).
      fv_b_ec: eccentric ``b_ec`` (``l_oce``/s); the slope at ``v_tau`` is ``(c_ec - 1) / b_ec``.
      v_tau: velocity at which the branches meet, ``F_v(v_tau) = 1`` (``l_oce``/s).
      tau_rise: activation rise time constant (s).
      tau_decay: activation decay time constant (s).
      Q_min: resting active state, the floor of ``Q`` (dimensionless).
    """

    F_o: float
    l_oce: float
    l_osee: float
    see_s: float
    see_u: float
    pee_p: float
    pee_r: float
    pee_p2: float
    pee_w: float
    fi_c0: float
    fi_c1: float
    fi_c2: float
    fi_c3: float
    fi_c4: float
    fv_k: float
    fv_vmax: float
    fv_c_ec: float
    fv_b_ec: float
    v_tau: float
    tau_rise: float
    tau_decay: float
    Q_min: float


def see_force(m: Muscle, l_see):
    """SEE force, Eq 1: ``F_see = s (l_see - l_osee)**u`` for ``l_see > l_osee``, else 0 (N).

    The double ``where`` keeps ``d/du`` (``x**u log x``) finite at and below slack length.
    """
    x = l_see - m.l_osee
    taut = x > 0
    x_safe = jnp.where(taut, x, 1.0)
    return jnp.where(taut, m.see_s * x_safe**m.see_u, 0.0)


def see_length(m: Muscle, force):
    """Inverse of Eq 1: the SEE length that carries ``force`` (mm); slack length at zero force."""
    loaded = force > 0
    f_safe = jnp.where(loaded, force, 1.0)
    return m.l_osee + jnp.where(loaded, (f_safe / m.see_s) ** (1.0 / m.see_u), 0.0)


def pee_force(m: Muscle, l_m):
    """PEE force, Eq 2: ``F_pee = p exp(r l_m) + p2 l_m**w``, never negative (N).

    ``l_m`` is the MTC length (mm). The power-law term is taken as zero for ``l_m <= 0``.
    """
    positive = l_m > 0
    l_safe = jnp.where(positive, l_m, 1.0)
    power = jnp.where(positive, m.pee_p2 * l_safe**m.pee_w, 0.0)
    return jnp.maximum(m.pee_p * jnp.exp(m.pee_r * l_m) + power, 0.0)


def relative_length(m: Muscle, l_ce):
    """CE length relative to optimum, ``x = (l_ce - l_oce) / l_oce`` (dimensionless)."""
    return (l_ce - m.l_oce) / m.l_oce


def length_force(m: Muscle, l_ce):
    """CE isometric length–force relation, Eq 3: a 4th-order polynomial in ``x``, clipped at 0.

    Returns ``F_i`` as a fraction of ``F_o``.
    """
    x = relative_length(m, l_ce)
    poly = m.fi_c0 + x * (m.fi_c1 + x * (m.fi_c2 + x * (m.fi_c3 + x * m.fi_c4)))
    return jnp.maximum(poly, 0.0)


def force_velocity(m: Muscle, v_hat):
    """CE force–velocity relation, Eq 4: ``F_v = a_j / (b_j + u) + c_j`` with ``u = v_hat - v_tau``.

    Concentric branch (``u <= 0``): Hill's hyperbola with curvature ``k`` and ``v_max``,
    ``a_co = -(1+k) k v_max``, ``b_co = -k v_max``, ``c_co = -k``; zero at ``u = -v_max``.
    Eccentric branch (``u > 0``): ``a_ec = (1 - c_ec) b_ec``, rising towards ``c_ec``, continued
    linearly past the knee ``F_v = 1 + ECCENTRIC_KNEE (c_ec - 1)`` with its slope there.
    Both branches give ``F_v(v_tau) = 1``. ``v_hat`` in ``l_oce``/s; returns a multiple of the
    isometric force.

    The concentric hyperbola has its pole at ``u = k v_max > 0`` and the eccentric one at
    ``u = -b_ec < 0``: each branch is evaluated on its own half-line only, so neither pole is ever
    reached, in the value or in the gradient.
    """
    u = v_hat - m.v_tau
    k, vmax = m.fv_k, m.fv_vmax
    u_co = jnp.minimum(u, 0.0)
    a_co, b_co, c_co = -(1.0 + k) * k * vmax, -k * vmax, -k
    f_co = a_co / (b_co + u_co) + c_co

    c_ec, b_ec = m.fv_c_ec, m.fv_b_ec
    a_ec = (1.0 - c_ec) * b_ec
    u_knee = b_ec * ECCENTRIC_KNEE / (1.0 - ECCENTRIC_KNEE)
    u_ec = jnp.clip(u, 0.0, u_knee)
    f_ec = a_ec / (b_ec + u_ec) + c_ec
    slope_knee = -a_ec / (b_ec + u_knee) ** 2
    f_ec = f_ec + slope_knee * jnp.maximum(u - u_knee, 0.0)
    return jnp.where(u > 0, f_ec, f_co)


def optimum_mtc_length(m: Muscle):
    """MTC length at which a fully active, isometric CE sits at optimum length (mm).

    ``l_oce`` plus the SEE length that carries ``F_o`` (inverse of Eq 1).
    """
    return m.l_oce + see_length(m, m.F_o)
