"""Exponential decay history (Ettema & Meijer, Eq 8): the Prony filters and the permanent term.

Each CE length step ``dl`` at time ``t_i`` adds ``xi_j K(t - t_i) dl`` to the CE force from then on,
with the kernel ``K(tau) = D + C exp(c tau) + B exp(b tau) + A exp(a tau)`` and ``a, b, c < 0``
(1/s). The convolution is computed exactly by one recursive filter per exponential and a running
sum for ``D``::

    X_k  <- exp(k dt) X_k + Q xi_j dl     for k in {a, b, c}
    X_D  <- X_D + Q xi_j dl
    dF_ed = Q (A X_a + B X_b + C X_c + D X_D)
    xi_j  = xi_co for dl < 0, xi_ec for dl > 0

with ``dl`` normalised by ``l_oce`` and ``dF_ed`` in units of ``F_o``. ``Q`` weights induction and
effectuation alike: without it the CE would hold force after relaxation and a passive stretch
would load the permanent term.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class EDConstants(NamedTuple):
    """Constants of the ED model (Table 2; normalised units).

    Attributes:
      A, B, C, D: kernel amplitudes (``F_o`` per ``l_oce``); ``D`` is the permanent term.
      a, b, c: kernel decay rates (1/s, negative).
      xi_co, xi_ec: gains for shortening and for stretch (dimensionless).
    """

    A: float
    B: float
    C: float
    D: float
    a: float
    b: float
    c: float
    xi_co: float
    xi_ec: float


class EDHistory(NamedTuple):
    """State of the Prony filters ``X_a, X_b, X_c`` and the running sum ``X_D`` (``l_oce``)."""

    X_a: jnp.ndarray
    X_b: jnp.ndarray
    X_c: jnp.ndarray
    X_D: jnp.ndarray


def ed_history_init(dtype=jnp.float64) -> EDHistory:
    """No contraction history: every filter empty."""
    zero = jnp.zeros((), dtype)
    return EDHistory(zero, zero, zero, zero)


def kernel(c: EDConstants, tau):
    """The Eq 8 kernel ``K(tau) = D + C exp(c tau) + B exp(b tau) + A exp(a tau)``."""
    return c.D + c.C * jnp.exp(c.c * tau) + c.B * jnp.exp(c.b * tau) + c.A * jnp.exp(c.a * tau)


def ed_gain(c: EDConstants, dl_hat):
    """``xi_j``: ``xi_co`` for shortening (``dl < 0``), ``xi_ec`` for stretch."""
    return jnp.where(dl_hat > 0, c.xi_ec, c.xi_co)


def step_weight(k, dt):
    """``(1 - exp(k dt)) / (-k dt)``: the weight of a length change spread evenly over one step in
    a filter of rate ``k`` (1 for ``k dt -> 0``)."""
    x = k * dt
    small = jnp.abs(x) < 1e-8
    x_safe = jnp.where(small, -1.0, x)
    return jnp.where(small, 1.0 + 0.5 * x, jnp.expm1(x_safe) / x_safe)


def ed_induce(c: EDConstants, h: EDHistory, Q, dl_hat, dt) -> EDHistory:
    """One step of the Prony filters: decay by ``exp(k dt)``, then add ``Q xi_j dl`` weighted by
    :func:`step_weight`, the exact convolution of Eq 8 for a CE length that changes at a constant
    rate within the step."""
    added = Q * ed_gain(c, dl_hat) * dl_hat
    return EDHistory(
        X_a=jnp.exp(c.a * dt) * h.X_a + step_weight(c.a, dt) * added,
        X_b=jnp.exp(c.b * dt) * h.X_b + step_weight(c.b, dt) * added,
        X_c=jnp.exp(c.c * dt) * h.X_c + step_weight(c.c, dt) * added,
        X_D=h.X_D + added,
    )


class EDHeld(NamedTuple):
    """The parts of Eq 8 that stay fixed over one step (``F_o`` per ``l_oce``):
    ``held = A exp(a dt) X_a + B exp(b dt) X_b + C exp(c dt) X_c + D X_D``, the filters decayed
    and weighted, and ``gain = A w_a + B w_b + C w_c + D`` with ``w_k`` the :func:`step_weight`,
    the weight of this step's induction."""

    held: jnp.ndarray
    gain: jnp.ndarray


def ed_held(c: EDConstants, h: EDHistory, dt) -> EDHeld:
    """:class:`EDHeld` of a step of ``dt`` seconds from the filter state ``h``."""
    held = (
        c.A * jnp.exp(c.a * dt) * h.X_a
        + c.B * jnp.exp(c.b * dt) * h.X_b
        + c.C * jnp.exp(c.c * dt) * h.X_c
        + c.D * h.X_D
    )
    gain = c.A * step_weight(c.a, dt) + c.B * step_weight(c.b, dt) + c.C * step_weight(c.c, dt)
    return EDHeld(held=held, gain=gain + c.D)


def ed_step_force(c: EDConstants, held: EDHeld, Q, dl_hat):
    """``dF_ed`` (``F_o``) at the end of a step of normalised length change ``dl_hat``:
    :func:`ed_force` of :func:`ed_induce`'s filters, without forming them,
    ``Q (held + gain Q xi_j dl_hat)``.

    The force balance evaluates this in every Newton iteration; what does not depend on the step's
    length change is in ``held`` (:func:`ed_held`), computed once per step.
    """
    return Q * (held.held + held.gain * (Q * ed_gain(c, dl_hat) * dl_hat))


def ed_force(c: EDConstants, h: EDHistory, Q):
    """History force of Eq 8, ``dF_ed = Q (A X_a + B X_b + C X_c + D X_D)``, in units of ``F_o``."""
    return Q * (c.A * h.X_a + c.B * h.X_b + c.C * h.X_c + c.D * h.X_D)
