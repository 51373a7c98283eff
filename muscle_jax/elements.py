"""Element laws of the muscle–tendon complex (Ettema & Meijer, Eqs 1–4).

The MTC is a contractile element (CE) in series with a series elastic element (SEE); the parallel
elastic element (PEE) depends on the MTC length alone and is added outside the CE–SEE solution:
``F_m = F_see(l_m - l_ce) + F_pee(l_m)``.

Units at every interface: s, mm, N, mm/s (shortening negative). The force–velocity curve works in
normalised velocity ``v_hat = v_ce / l_oce`` (1/s).

Every piecewise law below goes through a double ``where``: the argument of the branch that is not
taken is replaced by a harmless value, so that neither the value nor the gradient of the untaken
branch can be NaN or inf (``jnp.where`` differentiates both branches).

The laws are evaluated in every Newton iteration of every CE step, with their derivative in ``dl``
(docs/numerics.md, "Speed"): power laws go through :func:`power` (one ``log`` and one ``exp``, the
derivative reusing them), the force–velocity curve divides once (:func:`reciprocal`), and the
clipped laws select with ``where`` (at a kink the derivative is that of the side whose value is
taken; JAX's ``maximum`` would split it in half, at the cost of a division).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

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


#: The SEE exponent ``u`` for which :func:`see_force` has a multiplication-only path
#: (``square=True``): the usual quadratic tendon, and the default of every parameter set.
SQUARE_EXPONENT = 2.0


def power(x, u):
    """``x**u`` for ``x > 0``, as ``exp(u log x)``.

    One ``log`` and one ``exp``; JAX's derivative reuses both, ``d/dx = x**u u / x`` and
    ``d/du = x**u log x``. XLA's CPU ``pow`` with an exponent only known at run time costs about
    twice as much (docs/numerics.md, "Speed"); the two differ by a few units in the last place.
    """
    return jnp.exp(u * jnp.log(x))


@jax.custom_jvp
def square_power(x, u):
    """``x**u`` for ``x > 0`` where the caller guarantees ``u == 2``: ``x * x``.

    The derivative is that of :func:`power` in both arguments, ``d/dx = 2 x`` and
    ``d/du = x**2 log x``, so that gradients with respect to ``u`` are the general path's; the
    ``log`` is only evaluated where a derivative with respect to ``u`` is asked for.
    """
    return x * x


def _square_power_jvp(primals, tangents):
    x, _ = primals
    dx, du = tangents
    p = x * x
    dp = jnp.zeros_like(p)
    if not isinstance(dx, SymbolicZero):
        dp = dp + 2.0 * x * dx
    if not isinstance(du, SymbolicZero):
        dp = dp + p * jnp.log(x) * du
    return p, dp


square_power.defjvp(_square_power_jvp, symbolic_zeros=True)


@jax.custom_jvp
def reciprocal(b):
    """``1 / b``, whose derivative ``-db / b**2`` reuses the value (one division in all; JAX's own
    rule for ``a / b`` divides again)."""
    return 1.0 / b


@reciprocal.defjvp
def _reciprocal_jvp(primals, tangents):
    (b,), (db,) = primals, tangents
    inv = 1.0 / b
    return inv, -(inv * inv) * db


def see_force(m: Muscle, l_see, *, square: bool = False):
    """SEE force, Eq 1: ``F_see = s (l_see - l_osee)**u`` for ``l_see > l_osee``, else 0 (N).

    The double ``where`` keeps ``d/du`` (``x**u log x``) finite at and below slack length.
    ``square=True`` takes ``u`` to be :data:`SQUARE_EXPONENT` (:func:`square_power`; the caller
    checks that it is, see :func:`muscle_jax.models.base.implicit_step`).
    """
    x = l_see - m.l_osee
    taut = x > 0
    x_safe = jnp.where(taut, x, 1.0)
    stretch = square_power(x_safe, m.see_u) if square else power(x_safe, m.see_u)
    return jnp.where(taut, m.see_s * stretch, 0.0)


def see_length(m: Muscle, force):
    """Inverse of Eq 1: the SEE length that carries ``force`` (mm); slack length at zero force."""
    loaded = force > 0
    f_safe = jnp.where(loaded, force, 1.0)
    return m.l_osee + jnp.where(loaded, power(f_safe / m.see_s, 1.0 / m.see_u), 0.0)


def pee_force(m: Muscle, l_m):
    """PEE force, Eq 2: ``F_pee = p exp(r l_m) + p2 l_m**w``, never negative (N).

    ``l_m`` is the MTC length (mm). The power-law term is taken as zero for ``l_m <= 0``.
    """
    positive = l_m > 0
    l_safe = jnp.where(positive, l_m, 1.0)
    law = jnp.where(positive, m.pee_p2 * power(l_safe, m.pee_w), 0.0)
    return jnp.maximum(m.pee_p * jnp.exp(m.pee_r * l_m) + law, 0.0)


def relative_length(m: Muscle, l_ce):
    """CE length relative to optimum, ``x = (l_ce - l_oce) / l_oce`` (dimensionless)."""
    return (l_ce - m.l_oce) * (1.0 / m.l_oce)


def length_force(m: Muscle, l_ce):
    """CE isometric length–force relation, Eq 3: a 4th-order polynomial in ``x``, clipped at 0.

    Returns ``F_i`` as a fraction of ``F_o``.
    """
    x = relative_length(m, l_ce)
    poly = m.fi_c0 + x * (m.fi_c1 + x * (m.fi_c2 + x * (m.fi_c3 + x * m.fi_c4)))
    return jnp.where(poly > 0, poly, 0.0)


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
    reached, in the value or in the gradient. The branch's constants and argument ``u_j`` are
    selected before the one division ``a_j / (b_j + u_j)``. At ``u = 0`` exactly (a CE at rest)
    the derivative is half the concentric one, as JAX's rule for ``jnp.minimum(u, 0)`` splits a
    tie: the first Newton step of a step out of rest starts there (docs/numerics.md, "Speed").
    """
    u = v_hat - m.v_tau
    k, vmax = m.fv_k, m.fv_vmax
    a_co, b_co, c_co = -(1.0 + k) * k * vmax, -k * vmax, -k

    c_ec, b_ec = m.fv_c_ec, m.fv_b_ec
    a_ec = (1.0 - c_ec) * b_ec
    u_knee = b_ec * ECCENTRIC_KNEE / (1.0 - ECCENTRIC_KNEE)
    slope_knee = -a_ec / (b_ec + u_knee) ** 2

    eccentric = u > 0
    beyond_knee = u > u_knee
    u_j = jnp.where(beyond_knee, u_knee, jnp.where(u == 0, 0.5 * u, u))
    a = jnp.where(eccentric, a_ec, a_co)
    b = jnp.where(eccentric, b_ec, b_co)
    c = jnp.where(eccentric, c_ec, c_co)
    linear = jnp.where(beyond_knee, slope_knee * (u - u_knee), 0.0)
    return a * reciprocal(b + u_j) + c + linear


def optimum_mtc_length(m: Muscle):
    """MTC length at which a fully active, isometric CE sits at optimum length (mm).

    ``l_oce`` plus the SEE length that carries ``F_o`` (inverse of Eq 1).
    """
    return m.l_oce + see_length(m, m.F_o)
