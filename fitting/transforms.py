"""Constraint transforms: the optimiser works on unconstrained, well-scaled variables ``z``.

Per constant, by the sign its name requires (:mod:`muscle_jax.params`):

- decay rates (``T_ec``, ``T_co``, ``a``, ``b``, ``c``): ``value = -exp(z)``, always negative;
- positive or non-negative constants (``xi_ec``, ``F_o``, ``fv_vmax``, ...): ``value = exp(z)``;
- fractions (MH's permanent ``p_ec``, ``p_co``): ``value = 1 / (1 + exp(-z))``, inside ``(0, 1)``;
  a fraction that starts at a bound (0, the published model) starts the fit at
  :data:`FRACTION_MARGIN` from it;
- any other constant (amplitudes such as ``A``-``D``, slopes of Eq 6): ``value = scale z`` with
  ``scale`` the magnitude of its starting value (1 if that is zero), so that ``z`` is of order 1;
  unless the fit names it in ``non_negative`` (as the paper recipe does ED's kernel amplitudes,
  :mod:`fitting.recipes`): then ``value = exp(z)``, kept positive like the constants above.

The logarithmic maps make a relative change of a constant one unit of ``z`` whatever its size.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from muscle_jax.params import FRACTION, NEGATIVE, NON_NEGATIVE, POSITIVE

#: How far inside ``(0, 1)`` a fraction starting at a bound starts its fit.
FRACTION_MARGIN = 0.01


class Transform(NamedTuple):
    """The map between unconstrained ``z`` (a vector) and the named free constants."""

    names: tuple[str, ...]
    kinds: tuple[str, ...]  # "negative", "positive", "fraction" or "linear", per name
    scales: tuple[float, ...]

    def to_values(self, z):
        """Constrained values (a vector, in the constants' own units) from ``z``."""
        out = []
        for i, (kind, scale) in enumerate(zip(self.kinds, self.scales, strict=True)):
            if kind == "negative":
                out.append(-jnp.exp(z[i]))
            elif kind == "positive":
                out.append(jnp.exp(z[i]))
            elif kind == "fraction":
                out.append(1.0 / (1.0 + jnp.exp(-z[i])))
            else:
                out.append(scale * z[i])
        return jnp.stack(out)

    def to_z(self, values) -> np.ndarray:
        """Unconstrained ``z`` from values; raises ``ValueError`` for a value of the wrong sign."""
        z = []
        for name, kind, scale, v in zip(self.names, self.kinds, self.scales, values, strict=True):
            v = float(v)
            if kind == "negative":
                if not v < 0:
                    raise ValueError(f"{name} must be negative to be fitted, got {v}")
                z.append(np.log(-v))
            elif kind == "positive":
                if not v > 0:
                    raise ValueError(f"{name} must be positive to be fitted, got {v}")
                z.append(np.log(v))
            elif kind == "fraction":
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"{name} is a fraction and must lie in [0, 1], got {v}")
                v = min(max(v, FRACTION_MARGIN), 1.0 - FRACTION_MARGIN)
                z.append(np.log(v / (1.0 - v)))
            else:
                z.append(v / scale)
        return np.asarray(z, dtype=float)

    def dvalue_dz(self, z) -> np.ndarray:
        """Diagonal Jacobian ``d value / d z`` (for standard errors in the constants' units)."""
        v = np.asarray(self.to_values(jnp.asarray(z)))
        return np.array(
            [_slope(kind, vi, s) for vi, kind, s in zip(v, self.kinds, self.scales, strict=True)]
        )


def _slope(kind: str, value: float, scale: float) -> float:
    """``d value / d z`` of one constant: ``value`` for the exponential maps, ``value (1 - value)``
    for the logistic one, ``scale`` for the linear one."""
    if kind == "fraction":
        return value * (1.0 - value)
    if kind == "linear":
        return scale
    return value


def make_transform(names, start_values, non_negative=()) -> Transform:
    """The transform for free constants ``names`` starting at ``start_values``; the names in
    ``non_negative`` (which must be free and of no other sign class) are mapped by ``exp`` too,
    whatever their kind."""
    stray = [n for n in non_negative if n not in names]
    if stray:
        raise ValueError(f"non_negative names {stray}, which are not free constants")
    signed = [n for n in non_negative if n in NEGATIVE or n in FRACTION]
    if signed:
        raise ValueError(f"non_negative names {signed}, which have a sign class of their own")
    kinds, scales = [], []
    for name, v in zip(names, start_values, strict=True):
        if name in NEGATIVE:
            kinds.append("negative")
        elif name in POSITIVE or name in NON_NEGATIVE or name in non_negative:
            kinds.append("positive")
        elif name in FRACTION:
            kinds.append("fraction")
        else:
            kinds.append("linear")
        scales.append(abs(float(v)) if float(v) != 0 else 1.0)
    return Transform(tuple(names), tuple(kinds), tuple(scales))
