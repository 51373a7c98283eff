"""Active state ``Q`` from stimulation ``S``: first-order dynamics after Hatze (1981).

``dq/dt = (S - q) / tau`` with ``tau = tau_rise`` while ``S > q`` and ``tau_decay`` otherwise, and
``Q = Q_min + (1 - Q_min) q`` so that ``Q`` stays in ``[Q_min, 1]``. Over one step with ``S`` held,
the update is the exact solution, ``q <- S + (q - S) exp(-dt / tau)``: unconditionally stable and
exact for a gate.

Stimulation by pulses (the paper's 100 Hz train of 0.5 ms supramaximal pulses; a single pulse of a
twitch; the trains of a tetanus or a work loop) reaches these dynamics as an excitation gate
(:func:`excitation_gate`, before the scan): each pulse sample opens the gate for the excitation
time ``T_e`` (:data:`EXCITATION_S`, 10 ms), so ``S = 1`` while a pulse lies less than ``T_e``
back. One pulse gives a gate of ``T_e`` and a twitch, ``q`` peaking at ``1 - exp(-T_e /
tau_rise)``; a train faster than ``1 / T_e`` (100 Hz) an unbroken gate and a fused tetanus; a
slower one an unfused tetanus. ``docs/model.md`` (item 10) gives the reasons for this choice.
"""

from __future__ import annotations

import numpy as np
from jax import numpy as jnp

from muscle_jax.elements import Muscle


def active_state(m: Muscle, q):
    """``Q = Q_min + (1 - Q_min) q``, the active state seen by the CE (dimensionless)."""
    return m.Q_min + (1.0 - m.Q_min) * q


def activation_step(m: Muscle, q, S, dt):
    """One exact step of the first-order activation dynamics (Hatze 1981).

    Args:
      m: muscle constants (``tau_rise``, ``tau_decay`` in s).
      q: normalised activation in ``[0, 1]`` at the start of the step.
      S: stimulation held over the step, a gate in ``[0, 1]``.
      dt: step (s).
    """
    return activation_advance(q, S, activation_factors(m, dt))


def activation_factors(m: Muscle, dt):
    """``(exp(-dt / tau_rise), exp(-dt / tau_decay))``: what :func:`activation_step` needs of the
    constants and the step, for a caller that takes many steps of the same ``dt``."""
    # One factor per time constant, selected per element by activation_advance: with the
    # constants shared by the batch each exponential is a scalar, not one per contraction.
    return jnp.exp(-dt / m.tau_rise), jnp.exp(-dt / m.tau_decay)


def activation_advance(q, S, factors):
    """:func:`activation_step` from its :func:`activation_factors`."""
    rise, fall = factors
    return S + (q - S) * jnp.where(q < S, rise, fall)


#: Excitation time ``T_e`` of one pulse (s): the inter-pulse interval of the paper's 100 Hz trains,
#: so that they give the unbroken gate of a fused tetanus.
EXCITATION_S = 0.01


def excitation_gate(pulses, sample_dt: float, excitation_s: float = EXCITATION_S):
    """The excitation gate ``S`` of a pulse train sampled every ``sample_dt`` seconds.

    With the window ``n = max(1, round(T_e / sample_dt))`` samples (``T_e`` = ``excitation_s``),
    sample ``k`` is on (1.0) when one of the samples ``k - n + 1 .. k`` holds a pulse (a value
    above 0.5): each pulse sample keeps the gate open for ``T_e`` from its own start. A pulse of
    ``w`` samples opens it for ``w + n - 1``. Works on NumPy arrays, before any simulation.
    """
    pulses = np.asarray(pulses, dtype=float)
    if pulses.ndim != 1:
        raise ValueError("a pulse train must be one-dimensional")
    if not (np.isfinite(excitation_s) and excitation_s > 0):
        raise ValueError(f"the excitation time must be positive, got {excitation_s} s")
    window = max(1, round(excitation_s / sample_dt))
    hits = np.concatenate([[0.0], np.cumsum(pulses > 0.5)])
    idx = np.arange(1, len(pulses) + 1)
    recent = hits[idx] - hits[np.maximum(idx - window, 0)]
    return (recent > 0).astype(float)
