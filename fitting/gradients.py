"""Value and gradient of a loss of a few free constants, in forward or reverse mode.

For a loss ``L(z)`` of ``p`` free variables, reverse mode (``jax.value_and_grad``) runs the
simulation forward, then backward through the scan: the backward pass recomputes every
rematerialised chunk of CE steps and transposes it, so the gradient costs several forward passes
whatever ``p`` is. Forward mode carries the ``p`` tangents ``dz = e_1 ... e_p`` along with the
simulation (``jax.jvp``, mapped over the unit vectors): no backward sweep and nothing stored, each
tangent adding a fraction of a forward pass. The gradient is the same, ``dL/dz_i = jvp(L, z,
e_i)``.

``mode="auto"`` takes forward mode for up to :data:`FORWARD_MODE_MAX_FREE` free variables, and
for more where each device simulates at most :data:`FORWARD_MODE_MAX_CONTRACTIONS` contractions
at a time; reverse mode beyond. On the CPU, forward mode with more free variables than fit in one
pass of :data:`TANGENT_VALUES_PER_PASS` carries the tangents in two passes where two suffice
(:func:`tangent_group`). The measurements behind each constant are in docs/numerics.md,
"Gradient modes" (``python benchmarks/run.py``, ``python benchmarks/ed_gradient.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from muscle_jax.errors import MuscleJaxError

#: Most free variables for which ``mode="auto"`` takes forward mode at any batch size (H's 4
#: force-velocity constants, MH's 2 history constants: 1.3-2.1 loss evaluations against 3.8-6.9
#: in reverse mode at batch 16).
FORWARD_MODE_MAX_FREE = 4
#: Most contractions simulated at a time on one device (a batch's trials on that device, times the
#: starts mapped over) for which ``mode="auto"`` takes forward mode with more free variables. ED's
#: 5 constants on the 2-core development machine: forward mode faster from 8 to 256 contractions
#: per device, both alike at 512 (docs/numerics.md, "Gradient modes").
FORWARD_MODE_MAX_CONTRACTIONS = 256
#: Most tangent values one device carries per simulated quantity in one forward-mode pass on the
#: CPU before a pass costs about 2.5 times as much (measured for every model: ED's value and
#: gradient over 16 contractions 0.006 s with 4 tangents, 0.015 s with 5; over 12 with 5, 0.006
#: s; 8 with 8, 0.006 s, with 9, 0.012 s). The compiled programs differ only in their shapes; the
#: cause, somewhere in XLA's CPU code generation, was not found.
TANGENT_VALUES_PER_PASS = 64
#: The modes :func:`value_and_grad` accepts.
MODES = ("auto", "forward", "reverse")


def gradient_mode(mode: str, n_free: int, contractions: int | None = None) -> str:
    """``"forward"`` or ``"reverse"``: ``mode`` itself, or for ``"auto"`` the cheaper one for
    ``n_free`` free variables and ``contractions`` contractions simulated at a time per device
    (None: not known, as for a loss of many contractions)."""
    if mode not in MODES:
        raise MuscleJaxError(f"unknown gradient mode {mode!r}; choose one of {list(MODES)}")
    if mode != "auto":
        return mode
    if n_free <= FORWARD_MODE_MAX_FREE:
        return "forward"
    if contractions is not None and contractions <= FORWARD_MODE_MAX_CONTRACTIONS:
        return "forward"
    return "reverse"


def tangent_group(n_free: int, contractions: int | None, platform: str) -> int:
    """How many of ``n_free`` tangents one forward-mode pass carries.

    All of them, except on the CPU with more than :data:`FORWARD_MODE_MAX_FREE` free variables,
    where ``contractions`` per device times ``n_free`` exceed :data:`TANGENT_VALUES_PER_PASS`
    and two passes of at most that many values carry them all: a pass within it costs about 0.4
    of one past it, so two cost less than one and three more (ED over 16 contractions: 2.3-3.3
    loss evaluations in two passes of 4 and 1 tangents against 3.8-4.7 in one; over 32, where
    three would be needed, 7.6 against 3.5).
    """
    if platform != "cpu" or n_free <= FORWARD_MODE_MAX_FREE or not contractions:
        return n_free
    group = max(1, TANGENT_VALUES_PER_PASS // contractions)
    return group if group < n_free and math.ceil(n_free / group) == 2 else n_free


def value_and_grad(
    f: Callable[[jnp.ndarray], jnp.ndarray],
    mode: str = "auto",
    contractions: int | None = None,
) -> Callable[[jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]:
    """``z -> (f(z), grad f(z))`` for a scalar ``f`` of a vector ``z``.

    ``mode``: ``"reverse"`` (``jax.value_and_grad``), ``"forward"`` (one ``jax.jvp`` per unit
    vector, mapped, in one pass or two, :func:`tangent_group`) or ``"auto"``
    (:func:`gradient_mode` for the length of ``z``, known when it is traced, and
    ``contractions``, the most contractions ``f`` simulates at a time on one device; None: not
    known). Every mode gives the same gradient to rounding.
    """
    gradient_mode(mode, 0)  # an unknown mode is refused here, not at the first call
    platform = jax.default_backend()

    def both(z):
        n_free = z.shape[-1]
        if gradient_mode(mode, n_free, contractions) == "reverse":
            return jax.value_and_grad(f)(z)
        basis = jnp.eye(n_free, dtype=jnp.result_type(z))
        group = tangent_group(n_free, contractions, platform)
        passes = [
            jax.vmap(lambda dz: jax.jvp(f, (z,), (dz,)))(basis[start : start + group])
            for start in range(0, n_free, group)
        ]
        return passes[0][0][0], jnp.concatenate([slopes for _, slopes in passes])

    return both
