"""Active state ``Q`` from stimulation ``S``: first-order dynamics after Hatze (1981).

``dq/dt = (S - q) / tau`` with ``tau = tau_rise`` while ``S > q`` and ``tau_decay`` otherwise, and
``Q = Q_min + (1 - Q_min) q`` so that ``Q`` stays in ``[Q_min, 1]``. Over one step with ``S`` held,
the update is the exact solution, ``q <- S + (q - S) exp(-dt / tau)``: unconditionally stable and
exact for a gate.

The experiments used a 100 Hz train of 0.5 ms supramaximal pulses. A pulse train is turned into the
gate it stands for by :func:`gate_from_pulse_train` (stimulation is "on" while the last pulse lies
less than one inter-pulse interval back), before the scan.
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
    # One factor per time constant, selected per element: with the constants shared by the batch
    # each exponential is a scalar, computed once per step instead of once per contraction.
    decay = jnp.where(q < S, jnp.exp(-dt / m.tau_rise), jnp.exp(-dt / m.tau_decay))
    return S + (q - S) * decay


def gate_from_pulse_train(pulses, sample_dt: float, rate_hz: float):
    """The stimulation gate of a pulse train sampled every ``sample_dt`` seconds.

    A sample is "on" (1.0) when a pulse (a sample above 0.5) lies within the last inter-pulse
    interval ``1 / rate_hz``, this sample included. Works on NumPy arrays, before any simulation.
    """
    pulses = np.asarray(pulses, dtype=float)
    if pulses.ndim != 1:
        raise ValueError("a pulse train must be one-dimensional")
    window = max(1, round(1.0 / (rate_hz * sample_dt)))
    hits = np.concatenate([[0.0], np.cumsum(pulses > 0.5)])
    n = len(pulses)
    idx = np.arange(1, n + 1)
    recent = hits[idx] - hits[np.maximum(idx - window, 0)]
    return (recent > 0).astype(float)
