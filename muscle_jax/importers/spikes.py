"""Single-sample force spikes: the artefact of the lever's acceleration at a ramp corner.

At each corner of a length ramp the lever accelerates within one sample, and the force
transducer records one sample off the trace, which the model would read as a force the muscle
made. With the second difference ``D_i = F_{i-1} - 2 F_i + F_{i+1}`` (N) and its robust standard
deviation ``s = 1.4826 median(|D - median(D)|)`` over the trace (the standard deviation of
``D`` where that median is 0: a quantised, mostly flat trace), sample ``i`` (not the first or
last) is a spike when

    |d_i| > SPIKE_K s,   d_i = F_i - (F_{i-1} + F_{i+1}) / 2 = -D_i / 2,

it departs from its neighbours' mean by more than :data:`SPIKE_K` robust SDs, and its neighbours
agree,

    |F_{i+1} - F_{i-1}| < |d_i|,

they differ by less than it departs from them, and it departs more than either neighbour does,

    |d_i| > |d_{i-1}|  and  |d_i| >= |d_{i+1}|

(on a steep stretch of force a spike's neighbour can pass the first two tests at half its
size). A step of force (a real change at a corner) fails the second test: at its edge sample the
neighbours differ by twice the departure. A spike over
two samples or more is not one of these and is not found. The size of a spike is ``d_i`` (N);
removing it replaces ``F_i`` by its neighbours' mean, only when asked (``--remove-spikes``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from muscle_jax.importers.report import ImportReport

#: The threshold of a spike, in robust SDs of the force's second difference (module docstring).
#: For Gaussian noise of SD sigma, s = sqrt(6) sigma and |d_i| = |D_i| / 2, so a sample of noise
#: alone passes it at 2 SPIKE_K SDs of D: about once in 10^21 samples.
SPIKE_K = 5.0
#: The factor from a median absolute deviation to a standard deviation (normal distribution).
_MAD_TO_SD = 1.4826


class Spike(NamedTuple):
    """One spike: its sample (index), time (s) and size ``d_i`` (N, signed)."""

    sample: int
    time_s: float
    size_N: float


def find_spikes(time: np.ndarray, force: np.ndarray, k: float = SPIKE_K) -> list[Spike]:
    """The single-sample spikes of ``force`` (N) sampled at ``time`` (s), by the rule of the
    module docstring with threshold ``k``."""
    f = np.asarray(force, dtype=float)
    if len(f) < 3:
        return []
    second = f[:-2] - 2.0 * f[1:-1] + f[2:]
    s = _MAD_TO_SD * float(np.median(np.abs(second - np.median(second))))
    if s == 0.0:
        s = float(np.std(second))
    if s == 0.0:
        return []
    departure = -0.5 * second
    spread = np.abs(f[2:] - f[:-2])
    size = np.abs(departure)
    largest = np.ones(len(size), dtype=bool)
    largest[1:] &= size[1:] > size[:-1]
    largest[:-1] &= size[:-1] >= size[1:]
    found = np.flatnonzero((size > k * s) & (spread < size) & largest)
    return [Spike(int(j + 1), float(time[j + 1]), float(departure[j])) for j in found]


def remove_spikes(force: np.ndarray, spikes: list[Spike]) -> np.ndarray:
    """``force`` with each spike's sample replaced by its neighbours' mean."""
    f = np.array(force, dtype=float)
    for spike in spikes:
        i = spike.sample
        f[i] = 0.5 * (force[i - 1] + force[i + 1])
    return f


def handle_spikes(
    tid: str, time: np.ndarray, force: np.ndarray, report: ImportReport, *, remove: bool
) -> tuple[np.ndarray, dict[str, Any]]:
    """Find the spikes of one trial's force and report each (trial, time, size); with
    ``remove``, replace them (:func:`remove_spikes`). Returns the force and what the trial's
    manifest records: ``spikes_removed`` (each spike's ``time_s`` and ``size_N``) and the
    threshold, where spikes were removed."""
    spikes = find_spikes(time, force)
    for spike in spikes:
        text = (
            f"trial {tid}: single-sample force spike at {spike.time_s:g} s, {spike.size_N:+.3g} N "
            f"off its neighbours' mean (more than {SPIKE_K:g} robust SDs of the force's second "
            "difference; docs/importing.md)"
        )
        if remove:
            report.add("note", text + "; replaced by that mean", tid)
        else:
            report.add("warning", text + "; kept (--remove-spikes replaces it)", tid)
    if not (remove and spikes):
        return force, {}
    return remove_spikes(force, spikes), {
        "spikes_removed": [{"time_s": s.time_s, "size_N": s.size_N} for s in spikes],
        "spike_threshold_sd": SPIKE_K,
    }
