"""What a trial is, from its recorded columns (:func:`trial_kind`): the kinds that the default
pipeline (:func:`fitting.compare.default_pipeline`), the comparison's history measure and the
starting constants from the data (:mod:`fitting.start`) go by."""

from __future__ import annotations

import numpy as np

from muscle_jax.datasets import Trial, model_protocol

#: Length change (mm) over the stimulated samples below which a trial is isometric, and the
#: largest difference (mm) between a trial's final length and an isometric trial's length for
#: that to be its reference: the imported cat soleus isometric trials vary by 0.06 mm.
LENGTH_TOLERANCE_MM = 0.2


def stimulated(trial: Trial) -> np.ndarray:
    """Which samples of ``trial`` are stimulated (the model protocol's gate > 0)."""
    return np.asarray(model_protocol(trial).stimulation) > 0


def trial_kind(trial: Trial) -> str:
    """What a trial is for the comparison, from its recorded columns: ``"workloop"`` (its
    protocol's ``kind``), ``"passive"`` (never stimulated), ``"isometric"`` (length within
    :data:`LENGTH_TOLERANCE_MM` while stimulated), ``"stretch"`` or ``"shortening"`` (longer or
    shorter at the end of stimulation than at its start by more than that), else ``"other"``."""
    if trial.info.get("kind") == "workloop":
        return "workloop"
    on = stimulated(trial)
    if not on.any():
        return "passive"
    length = np.asarray(trial.protocol.l_m)[on]
    if float(np.ptp(length)) <= LENGTH_TOLERANCE_MM:
        return "isometric"
    change = float(length[-1] - length[0])
    if change > LENGTH_TOLERANCE_MM:
        return "stretch"
    if change < -LENGTH_TOLERANCE_MM:
        return "shortening"
    return "other"
