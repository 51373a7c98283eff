"""Modified Hill history terms (Ettema & Meijer, Eqs 5–7): two decaying accumulators of CE length
change, one induced by stretch (``ec``) and one by shortening (``co``).

The two processes are separate (the paper insists they are not one process reversed). Each step,
the process that the CE velocity belongs to takes up the length change; both decay::

    j      = ec if v_ce > v_tau else co
    R_j   <- (Q gamma_j_in(v_hat) dl + R_j) exp(T_j dt)        Eq 5a
    R_j'  <- R_j' exp(T_j' dt)                                 (the other process only decays)
    dFh    = Q (H_ec(x) gamma_ec_ef(v) R_ec + H_co(x) gamma_co_ef(min(v, v_tau)) R_co)   Eq 5
    H_j(x) = f_j x + h_j                                       Eq 6
    gamma_j_k(v_hat) = exp(g_j_k v_hat),  k in {in, ef}        Eq 7

with ``dl`` the CE length change normalised by ``l_oce``, ``v_hat = v_ce / l_oce`` (1/s) and
``dFh`` in units of ``F_o``.

Induction (Eq 5a) uses the velocity of the step being solved. Effectuation (Eq 5) uses the
velocity of the previous step (a one-step lag, which the dt study shows converges): Eq 7's
``gamma_co_ef`` grows exponentially with stretch velocity, and evaluated at the velocity being
solved for it would make the CE force fall with lengthening speed wherever depression is stored
(``dFh`` slope of order ``g R / dt``), so that the force balance of the step has several roots or
none. Lagged, the balance stays monotone in ``dl``.

The effect weighting of the shortening process is evaluated at ``min(v_hat, v_tau)``: it weakens
depression during shortening, as fitted, but never amplifies it during stretch. Read literally,
``exp(g_co_ef v_hat)`` grows without bound with lengthening speed, so a depressed muscle pulled out
during relaxation would lose force faster the faster it lengthens, and run away (the CE force
collapses to zero within a few steps). Stretch abolishes force depression in real muscle rather
than amplifying it; the shortening process was fitted on shortening velocities only.

The length ``x`` in Eq 6 is ``l_ce / l_oce - x_offset``: with the default ``x_offset = 1`` it is
the length relative to optimum (see :class:`MHConstants`).

**Permanent component** (an option, off by default). As published, MH's history is transient: both
accumulators decay to zero, whereas the force enhancement after stretch (and the depression after
shortening) of real muscle persists for as long as the muscle stays active. The paper notes that
MH "could be improved quite easily" with a permanent component. Here a fraction ``p_j`` of each
step's induction goes into a second, non-decaying accumulator ``P_j``::

    R_j   <- ((1 - p_j) Q gamma_j_in(v_hat) dl + R_j) exp(T_j dt)      Eq 5a, transient part
    P_j   <-       p_j  Q gamma_j_in(v_hat) dl + P_j                   permanent part
    dFh    = Q (H_ec gamma_ec_ef (R_ec + P_ec) + H_co gamma_co_ef (R_co + P_co))

so right after the length change the history force is that of the published model, and it then
decays to the fraction ``p_j`` of its induced size instead of to zero. With ``p_ec = p_co = 0``
(Table 1, the default) ``P_j`` stays zero and the model is exactly the published one. Like the
transient part, the permanent one acts through ``Q``: it vanishes from the force when the muscle
relaxes (each contraction is simulated from rest, so it never carries into the next one).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class MHConstants(NamedTuple):
    """History constants of the MH model (Table 1; normalised units).

    Attributes:
      f_ec, h_ec, f_co, h_co: slopes and offsets of ``H_j(x)``, Eq 6 (``F_o`` per ``l_oce``).
      g_ec_ef, g_ec_in, g_co_ef, g_co_in: velocity exponents of Eq 7 (s).
      T_ec, T_co: decay rates of the two processes (1/s, negative).
      x_offset: origin of the length ``x`` in Eq 6, ``x = l_ce / l_oce - x_offset``. The default 1
        measures ``x`` from optimum length, which gives the enhancement and depression of
        5–20 % ``F_o`` the paper reports; 0 reads ``x`` as plain normalised length (``H_ec`` near
        29 ``F_o`` per ``l_oce``: a 1 mm stretch of the rat GM would add about 2 ``F_o``).
      p_ec, p_co: permanent fractions (dimensionless, in ``[0, 1]``): the part of each step's
        induction that does not decay (the optional permanent component; 0, the published model,
        by default).
    """

    f_ec: float
    h_ec: float
    f_co: float
    h_co: float
    g_ec_ef: float
    g_ec_in: float
    g_co_ef: float
    g_co_in: float
    T_ec: float
    T_co: float
    x_offset: float
    p_ec: float
    p_co: float


class MHHistory(NamedTuple):
    """State of the two decaying accumulators, ``R_ec`` and ``R_co``, and of their permanent parts,
    ``P_ec`` and ``P_co`` (all ``l_oce``), and ``v_ef``, the CE velocity (``l_oce``/s) at which
    the last step evaluated the effect weighting of Eq 7."""

    R_ec: jnp.ndarray
    R_co: jnp.ndarray
    P_ec: jnp.ndarray
    P_co: jnp.ndarray
    v_ef: jnp.ndarray


def mh_history_init(dtype=jnp.float64) -> MHHistory:
    """No contraction history: all accumulators empty, at rest."""
    zero = jnp.zeros((), dtype)
    return MHHistory(zero, zero, zero, zero, zero)


def gamma(g, v_hat):
    """Velocity weighting, Eq 7: ``gamma(v_hat) = exp(g v_hat)``."""
    return jnp.exp(g * v_hat)


def mh_induce(c: MHConstants, h: MHHistory, Q, dl_hat, v_hat, v_tau, dt, v_ef) -> MHHistory:
    """One step of Eq 5a: the process of this step's velocity takes up ``Q gamma_in dl``, the
    fraction ``p_j`` of it into the permanent ``P_j``, the rest into ``R_j``; both ``R_j`` decay by
    ``exp(T_j dt)``.

    Args:
      dl_hat: CE length change over the step, normalised by ``l_oce``.
      v_hat: CE velocity over the step (``l_oce``/s); ``v_tau`` splits the processes.
      v_ef: the velocity at which this step's effect weighting is evaluated (kept in the state).
    """
    eccentric = v_hat > v_tau
    # One exp, of the process this step belongs to (this runs in every Newton iteration).
    induced = Q * gamma(jnp.where(eccentric, c.g_ec_in, c.g_co_in), v_hat) * dl_hat
    induced_ec = jnp.where(eccentric, induced, 0.0)
    induced_co = jnp.where(eccentric, 0.0, induced)
    return MHHistory(
        R_ec=(h.R_ec + (1.0 - c.p_ec) * induced_ec) * jnp.exp(c.T_ec * dt),
        R_co=(h.R_co + (1.0 - c.p_co) * induced_co) * jnp.exp(c.T_co * dt),
        P_ec=h.P_ec + c.p_ec * induced_ec,
        P_co=h.P_co + c.p_co * induced_co,
        v_ef=v_ef,
    )


class MHHeld(NamedTuple):
    """The parts of Eq 5 that stay fixed over one step (``F_o`` per ``l_oce``, per process
    ``j``): ``held_j = gamma_j_ef (R_j exp(T_j dt) + P_j)``, the old accumulators decayed and
    weighted, and ``gain_j = gamma_j_ef ((1 - p_j) exp(T_j dt) + p_j)``, the weight of this step's
    induction."""

    held_ec: jnp.ndarray
    held_co: jnp.ndarray
    gain_ec: jnp.ndarray
    gain_co: jnp.ndarray


def mh_held(c: MHConstants, h: MHHistory, v_ef, v_tau, dt) -> MHHeld:
    """:class:`MHHeld` of a step whose effect weighting is evaluated at ``v_ef`` (``l_oce``/s)."""
    weight_ec = gamma(c.g_ec_ef, v_ef)
    weight_co = gamma(c.g_co_ef, jnp.minimum(v_ef, v_tau))
    decay_ec, decay_co = jnp.exp(c.T_ec * dt), jnp.exp(c.T_co * dt)
    return MHHeld(
        held_ec=weight_ec * (h.R_ec * decay_ec + h.P_ec),
        held_co=weight_co * (h.R_co * decay_co + h.P_co),
        gain_ec=weight_ec * ((1.0 - c.p_ec) * decay_ec + c.p_ec),
        gain_co=weight_co * ((1.0 - c.p_co) * decay_co + c.p_co),
    )


def mh_step_force(c: MHConstants, held: MHHeld, Q, dl_hat, v_hat, l_ce_hat, v_tau):
    """``dFh`` (``F_o``) at the end of a step of length change ``dl_hat`` at velocity ``v_hat``:
    :func:`mh_force` of :func:`mh_induce`'s accumulators, without forming them,
    ``Q (H_ec (held_ec + gain_ec I_ec) + H_co (held_co + gain_co I_co))`` with ``I_j`` this step's
    induction ``Q gamma_j_in(v_hat) dl_hat`` (zero for the other process).

    The force balance evaluates this in every Newton iteration; what does not depend on the step's
    length change is in ``held`` (:func:`mh_held`), computed once per step.
    """
    eccentric = v_hat > v_tau
    induced = Q * gamma(jnp.where(eccentric, c.g_ec_in, c.g_co_in), v_hat) * dl_hat
    x = l_ce_hat - c.x_offset
    H_ec = c.f_ec * x + c.h_ec
    H_co = c.f_co * x + c.h_co
    ec = H_ec * (held.held_ec + jnp.where(eccentric, held.gain_ec * induced, 0.0))
    co = H_co * (held.held_co + jnp.where(eccentric, 0.0, held.gain_co * induced))
    return Q * (ec + co)


def mh_force(c: MHConstants, h: MHHistory, Q, l_ce_hat, v_tau):
    """History force, Eq 5 with Eq 6: ``dFh`` in units of ``F_o``, effect weighted at ``h.v_ef``
    (the shortening process at ``min(h.v_ef, v_tau)``), on the transient and permanent parts
    together (``R_j + P_j``).

    Args:
      l_ce_hat: CE length normalised by ``l_oce``; Eq 6 uses ``x = l_ce_hat - x_offset``.
      v_tau: the velocity splitting the two processes (``l_oce``/s).
    """
    x = l_ce_hat - c.x_offset
    H_ec = c.f_ec * x + c.h_ec
    H_co = c.f_co * x + c.h_co
    ec = H_ec * gamma(c.g_ec_ef, h.v_ef) * (h.R_ec + h.P_ec)
    co = H_co * gamma(c.g_co_ef, jnp.minimum(h.v_ef, v_tau)) * (h.R_co + h.P_co)
    return Q * (ec + co)
