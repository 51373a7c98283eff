"""Analyses of measured recordings and simulated traces alike (NumPy, no JAX):
:mod:`muscle_jax.analysis.workloop` (work-loop cycles, net work and power, instantaneous power),
:mod:`muscle_jax.analysis.timing` (twitch and tetanus timing),
:mod:`muscle_jax.analysis.recording` (a ``.ddf`` recording analysed by its kind),
:mod:`muscle_jax.analysis.trials` (a dataset's trial analysed by its kind; imported on its own, as
it reads datasets), :mod:`muscle_jax.analysis.predicted` (a trial's measured and predicted force
analysed side by side; imported on its own likewise) and :mod:`muscle_jax.analysis.plots` (loop
plots in the force-length plane, timed force traces; imported on its own, so that the analyses
need no matplotlib)."""

from muscle_jax.analysis.recording import (
    RecordingAnalysis,
    analyze_recording,
    recording_kind,
    sine_frequency_Hz,
)
from muscle_jax.analysis.timing import (
    DEFAULT_RELAXING,
    DEFAULT_RISING,
    IsometricTiming,
    SetPoint,
    isometric_timing,
)
from muscle_jax.analysis.workloop import (
    CONVENTIONS,
    CYCLE_DEFINITIONS,
    Cycle,
    WorkLoop,
    analyze_workloop,
    cycle_boundaries,
    cycle_work_J,
    instantaneous_power_W,
    loop_work_J,
    shortening_velocity_m_per_s,
)

__all__ = [
    "CONVENTIONS",
    "CYCLE_DEFINITIONS",
    "DEFAULT_RELAXING",
    "DEFAULT_RISING",
    "Cycle",
    "IsometricTiming",
    "RecordingAnalysis",
    "SetPoint",
    "WorkLoop",
    "analyze_recording",
    "analyze_workloop",
    "cycle_boundaries",
    "cycle_work_J",
    "instantaneous_power_W",
    "isometric_timing",
    "loop_work_J",
    "recording_kind",
    "shortening_velocity_m_per_s",
    "sine_frequency_Hz",
]
