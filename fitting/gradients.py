"""Value and gradient of a loss of a few free constants, in forward or reverse mode.

For a loss ``L(z)`` of ``p`` free variables, reverse mode (``jax.value_and_grad``) runs the
simulation forward, then backward through the scan: the backward pass recomputes every
rematerialised chunk of CE steps and transposes it, so the gradient costs several forward passes
whatever ``p`` is. Forward mode carries the ``p`` tangents ``dz = e_1 ... e_p`` along with the
simulation (``jax.jvp``, mapped over the unit vectors): one pass, no backward sweep and nothing
stored, each tangent adding a fraction of a forward pass. The gradient is the same,
``dL/dz_i = jvp(L, z, e_i)``.

With few free constants forward mode is the cheaper: on 16 isokinetic contractions, value and
gradient cost 1.3-2.1 loss evaluations in forward mode against 3.8-6.9 in reverse mode for H (4
free constants) and MH (2); for ED's 5 constants forward mode cost 6-10 loss evaluations, no
less than reverse mode (docs/numerics.md, "Gradient modes"; ``python benchmarks/run.py``). So
``mode="auto"`` takes forward mode up to :data:`FORWARD_MODE_MAX_FREE` free variables and reverse
mode beyond.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from muscle_jax.errors import MuscleJaxError

#: Most free variables for which ``mode="auto"`` differentiates in forward mode. With 5 or more
#: (the ED fit's A, B, C, D, xi_ec) forward mode cost 6-10 forward passes here, no less than
#: reverse mode.
FORWARD_MODE_MAX_FREE = 4
#: The modes :func:`value_and_grad` accepts.
MODES = ("auto", "forward", "reverse")


def gradient_mode(mode: str, n_free: int) -> str:
    """``"forward"`` or ``"reverse"``: ``mode`` itself, or for ``"auto"`` the cheaper one for
    ``n_free`` free variables."""
    if mode not in MODES:
        raise MuscleJaxError(f"unknown gradient mode {mode!r}; choose one of {list(MODES)}")
    if mode == "auto":
        return "forward" if n_free <= FORWARD_MODE_MAX_FREE else "reverse"
    return mode


def value_and_grad(
    f: Callable[[jnp.ndarray], jnp.ndarray], mode: str = "auto"
) -> Callable[[jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]:
    """``z -> (f(z), grad f(z))`` for a scalar ``f`` of a vector ``z``.

    ``mode``: ``"reverse"`` (``jax.value_and_grad``), ``"forward"`` (one ``jax.jvp`` per unit
    vector, all in one mapped pass) or ``"auto"`` (:func:`gradient_mode` for the length of
    ``z``, known when it is traced). Both give the same gradient to rounding.
    """
    gradient_mode(mode, 0)  # an unknown mode is refused here, not at the first call

    def both(z):
        n_free = z.shape[-1]
        if gradient_mode(mode, n_free) == "reverse":
            return jax.value_and_grad(f)(z)
        basis = jnp.eye(n_free, dtype=jnp.result_type(z))
        values, slopes = jax.vmap(lambda dz: jax.jvp(f, (z,), (dz,)))(basis)
        return values[0], slopes

    return both
