"""A dataset's trials analysed by their kind (``docs/analysis.md``): a work loop's cycles, a
twitch's or tetanus's timing, from the trial's columns (time, MTC length, force, stimulation)
and its manifest ``protocol`` (``kind``; ``frequency_Hz``, the length cycle's frequency, for a
work loop), as :func:`muscle_jax.importers.ddf_dataset.ddf_dataset` writes them. Other kinds
get neither."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

from muscle_jax.analysis.recording import RecordingAnalysis, analyze_kind
from muscle_jax.datasets import Trial
from muscle_jax.errors import AnalysisError


def analyze_trial(
    trial: Trial,
    *,
    cycles: Iterable[int] | None = None,
    definition: str = "lo",
    convention: str = "closed",
) -> RecordingAnalysis:
    """Trial ``trial`` analysed by its ``kind``: ``"workloop"`` by
    :func:`~muscle_jax.analysis.workloop.analyze_workloop` at its protocol's ``frequency_Hz``
    (``cycles``, ``definition``, ``convention`` as there), ``"twitch"`` and ``"tetanus"`` by
    :func:`~muscle_jax.analysis.timing.isometric_timing` with workloopR's set points; any other
    kind gets neither. Refusals are :class:`~muscle_jax.errors.AnalysisError` naming the trial."""
    kind = str(trial.info.get("kind"))
    p = trial.protocol
    try:
        frequency = None
        if kind == "workloop":
            f = trial.info.get("frequency_Hz")
            if (
                isinstance(f, bool)
                or not isinstance(f, numbers.Real)
                or not math.isfinite(f)
                or f <= 0
            ):
                raise AnalysisError(
                    f"its protocol's 'frequency_Hz' must be the length cycle's frequency, a "
                    f"number > 0 Hz, got {f!r}"
                )
            frequency = float(f)
        return analyze_kind(
            kind,
            p.time,
            p.l_m,
            trial.force,
            p.stimulation,
            frequency_Hz=frequency,
            cycles=cycles,
            definition=definition,
            convention=convention,
        )
    except AnalysisError as error:
        raise AnalysisError(f"trial {trial.id!r} ({kind}): {error}") from None
