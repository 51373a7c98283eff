"""Analyses of measured recordings and simulated traces alike (NumPy, no JAX):
:mod:`muscle_jax.analysis.workloop` (work-loop cycles, net work and power, instantaneous power),
:mod:`muscle_jax.analysis.timing` (twitch and tetanus timing) and
:mod:`muscle_jax.analysis.plots` (loop plots in the force-length plane)."""
