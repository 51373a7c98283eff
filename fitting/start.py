"""Starting constants for a calibration from the recordings themselves (the default of
``muscle-jax compare`` without ``--params``, docs/compare.md).

A fit of the element constants converges only from a start of the muscle's own scale: from the
rat medial gastrocnemius set, a cat soleus (twice as long, twice as strong) drives ``F_o`` to
thousands of newtons before the SEE check refuses it. :func:`starting_constants` gives, in order
of preference:

1. the built-in set that the dataset's ``muscle`` names (:data:`muscle_jax.plausibility.MUSCLES`:
   ``"cat soleus"`` is ``cat_soleus``), where there is one;
2. else the reference set :data:`REFERENCE` (``rat_gm``) scaled to the recordings, each value
   from the trials as follows (forces in N, lengths in mm, times in s):

   - ``F_o``: the largest active force of an isometric trial, ``F_act = F_plateau - F_rest``,
     with ``F_plateau`` the :data:`PLATEAU_PERCENTILE` th percentile of the force while stimulated
     and ``F_rest`` the mean force before stimulation (the PEE's share at that length); that trial's
     MTC length ``L*`` is taken as the optimum MTC length (without isometric trials: the
     stimulated trial with the largest active force, at its median stimulated length);
   - lengths: ``l_oce`` and ``l_osee`` of the reference times ``s = L* / L_ref``, with ``L_ref =
     l_oce + l_osee + ((F_o / s_see)**(1/u))`` the reference's optimum MTC length
     (:func:`muscle_jax.elements.optimum_mtc_length`); ``see_s`` such that the SEE stretches by
     the same fraction of ``l_osee`` at ``F_o`` as in the reference, ``see_s = F_o / (s
     d_ref)**u`` with ``d_ref`` the reference's SEE stretch at its ``F_o`` (Eq 1);
   - PEE (Eq 2, ``F_pee = p exp(r l_m)``): from the force at rest (every trial's samples before
     stimulation, every sample of a passive trial) above :data:`PASSIVE_FLOOR_F_O` ``F_o``, by a
     least-squares line through ``ln F`` against ``l_m`` where those samples span at least
     :data:`PASSIVE_SPAN_MM`; else ``r`` of the reference over ``s`` and ``p`` through the mean
     rest force at its mean length (else the reference's ``p`` times ``F_o / F_o,ref``);
   - ``tau_rise``: the time from stimulation onset to 63 % of ``F_act`` in that isometric trial
     (the activation of :mod:`muscle_jax.activation` reaches 63 % in ``tau_rise``; the force lags
     it by the SEE's stretch, so this is an upper estimate); ``tau_decay`` likewise from the end of
     stimulation to 37 % of ``F_act``, both within :data:`TAU_RANGE_S`;
   - every dimensionless constant and every velocity (in ``l_oce/s``) as in the reference.

These are starting values: the pipeline's first stage refits ``F_o``, ``l_osee``, the PEE and
the activation constants; ``l_oce`` and ``see_s`` stay at their start unless a stage frees them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fitting.kinds import stimulated, trial_kind
from fitting.pipeline import PipelineError
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.params import load_params
from muscle_jax.plausibility import ANY_MUSCLE, named_set

#: The built-in set scaled to the recordings where the dataset names no known muscle.
REFERENCE = "rat_gm"
#: Percentile of the stimulated force taken as an isometric trial's plateau: the top of a
#: tetanus less its noise spikes.
PLATEAU_PERCENTILE = 95.0
#: Rest forces below this fraction of ``F_o`` are noise about zero (no PEE force to fit).
PASSIVE_FLOOR_F_O = 0.01
#: Least span of MTC length (mm) over the rest samples for fitting the PEE's ``r``.
PASSIVE_SPAN_MM = 1.0
#: Bounds of the activation time constants estimated from the force (s).
TAU_RANGE_S = (1e-3, 1.0)
#: The unit of each constant :func:`starting_constants` estimates (``see_s`` in N/mm^2: the
#: scaled set keeps ``rat_gm``'s quadratic SEE, ``see_u`` = 2).
UNITS = {
    "F_o": "N",
    "l_oce": "mm",
    "l_osee": "mm",
    "see_s": "N/mm^2",
    "pee_p": "N",
    "pee_r": "1/mm",
    "tau_rise": "s",
    "tau_decay": "s",
}


@dataclass(frozen=True)
class Start:
    """Where a calibration starts: the parameter set ``params`` (a built-in name), the constants
    ``values`` that replace that set's, each with its ``sources`` (how it was estimated), and
    one line ``summary``."""

    params: str
    values: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    summary: str = ""


def _rest(trial: Trial) -> tuple[np.ndarray, np.ndarray]:
    """MTC length (mm) and force (N) of ``trial``'s samples at rest: all of a passive trial's,
    a stimulated trial's before its first stimulated sample."""
    on = stimulated(trial)
    first = int(np.argmax(on)) if on.any() else len(on)
    return np.asarray(trial.protocol.l_m)[:first], np.asarray(trial.force)[:first]


@dataclass(frozen=True)
class _Active:
    trial: Trial
    force_N: float
    length_mm: float
    rest_N: float


def _active(trial: Trial) -> _Active | None:
    """The active force of a stimulated trial (plateau less rest), or ``None`` without rest
    samples before stimulation or with no stimulated sample."""
    on = stimulated(trial)
    _, rest = _rest(trial)
    if not on.any() or rest.size == 0:
        return None
    force = np.asarray(trial.force)
    rest_N = float(np.mean(rest))
    plateau = float(np.percentile(force[on], PLATEAU_PERCENTILE))
    length = float(np.median(np.asarray(trial.protocol.l_m)[on]))
    return _Active(trial, plateau - rest_N, length, rest_N)


def _crossing(time: np.ndarray, force: np.ndarray, start: int, level: float, rising: bool):
    """The first time from sample ``start`` at which ``force`` reaches ``level`` (s after
    ``time[start]``), or ``None``."""
    after = force[start:]
    hit = after >= level if rising else after <= level
    if not hit.any():
        return None
    return float(time[start + int(np.argmax(hit))] - time[start])


def _time_constants(best: _Active) -> dict[str, tuple[float, str]]:
    """``tau_rise`` and ``tau_decay`` from the force of the trial with the largest active
    force: 63 % of the rise after stimulation onset, 37 % of the fall after its end."""
    trial, out = best.trial, {}
    on = stimulated(trial)
    time, force = np.asarray(trial.protocol.time), np.asarray(trial.force) - best.rest_N
    onset = int(np.argmax(on))
    end = len(on) - int(np.argmax(on[::-1]))
    rise = _crossing(time, force, onset, 0.63 * best.force_N, rising=True)
    lo, hi = TAU_RANGE_S
    if rise is not None:
        out["tau_rise"] = (
            min(max(rise, lo), hi),
            f"trial {trial.id!r}: force at 63 % of its active {best.force_N:.4g} N "
            f"{rise * 1e3:.0f} ms after stimulation onset",
        )
    decay = None
    if end < len(on):
        decay = _crossing(time, force, end, 0.37 * best.force_N, rising=False)
    if decay is not None:
        out["tau_decay"] = (
            min(max(decay, lo), hi),
            f"trial {trial.id!r}: force down to 37 % of its active force "
            f"{decay * 1e3:.0f} ms after stimulation ended",
        )
    return out


def _pee(
    dataset: Dataset, F_o: float, scale: float, reference: dict[str, float]
) -> dict[str, tuple[float, str]]:
    """``pee_p`` and ``pee_r`` of Eq 2 from the forces at rest (:func:`starting_constants`)."""
    pairs = [_rest(t) for t in dataset.trials]
    length = np.concatenate([p[0] for p in pairs])
    force = np.concatenate([p[1] for p in pairs])
    loaded = force > PASSIVE_FLOOR_F_O * F_o
    length, force = length[loaded], force[loaded]
    r_ref = reference["pee_r"] / scale
    if length.size >= 2 and float(np.ptp(length)) >= PASSIVE_SPAN_MM:
        r, ln_p = np.polyfit(length, np.log(force), 1)
        if r > 0:
            how = (
                f"least-squares line of ln(force at rest) against MTC length, {length.size} "
                f"samples over {length.min():.4g}-{length.max():.4g} mm"
            )
            return {"pee_r": (float(r), how), "pee_p": (float(math.exp(ln_p)), how)}
    if length.size:
        l_mean, f_mean = float(np.mean(length)), float(np.mean(force))
        return {
            "pee_r": (r_ref, f"{REFERENCE}'s r over the length scale {scale:.4g}"),
            "pee_p": (
                f_mean / math.exp(r_ref * l_mean),
                f"through the mean force at rest {f_mean:.4g} N at {l_mean:.4g} mm",
            ),
        }
    ratio = F_o / reference["F_o"]
    return {
        "pee_r": (r_ref, f"{REFERENCE}'s r over the length scale {scale:.4g}"),
        "pee_p": (
            reference["pee_p"] * ratio,
            f"{REFERENCE}'s p times F_o / F_o,ref (no force at rest above "
            f"{PASSIVE_FLOOR_F_O:g} F_o)",
        ),
    }


def starting_constants(dataset: Dataset) -> Start:
    """The start of a calibration on ``dataset`` (module docstring): the set its ``muscle``
    names, else :data:`REFERENCE` scaled to its trials. Raises
    :class:`~fitting.pipeline.PipelineError` where no stimulated trial has samples at rest
    before its stimulation (no active force to scale by)."""
    known = named_set(dataset.muscle)
    if known is not None:
        return Start(known, summary=f"the built-in set {known!r} that the dataset's muscle names")
    actives = [a for a in map(_active, dataset.trials) if a is not None]
    isometric = [a for a in actives if trial_kind(a.trial) == "isometric"]
    pool = isometric or actives
    if not pool or max(a.force_N for a in pool) <= 0:
        raise PipelineError(
            f"no trial of muscle {dataset.muscle!r} has an active force above its force at rest "
            "before stimulation, so no starting constants can be scaled from the data; give "
            "--params (a parameter set of this muscle)"
        )
    best = max(pool, key=lambda a: a.force_N)
    reference = load_params(REFERENCE, model="h").muscle
    ref = {k: float(v) for k, v in reference._asdict().items()}
    F_o = best.force_N
    scale = best.length_mm / float(optimum_mtc_length(reference))
    stretch_ref = (ref["F_o"] / ref["see_s"]) ** (1.0 / ref["see_u"])
    low, high = ANY_MUSCLE["l_mtc"]
    l_mtc = (ref["l_oce"] + ref["l_osee"]) * scale
    if not low <= l_mtc <= high:
        raise PipelineError(
            f"trial {best.trial.id!r} of muscle {dataset.muscle!r}: its MTC length "
            f"{best.length_mm:.4g} mm scales {REFERENCE} to l_oce + l_osee = {l_mtc:.4g} mm, "
            f"outside the span of all muscles ({low:g}-{high:g} mm); are the lengths the MTC's "
            "own (an import mapping's length_offset_mm adds the length at zero)? give --params "
            "(a parameter set of this muscle)"
        )
    kind = "isometric trial" if isometric else "stimulated trial (no isometric one)"
    where = f"{kind} {best.trial.id!r}"
    estimates: dict[str, tuple[float, str]] = {
        "F_o": (F_o, f"{where}: plateau less force at rest, {best.force_N:.4g} N"),
        "l_oce": (
            ref["l_oce"] * scale,
            f"{REFERENCE}'s times the length scale {scale:.4g} (its MTC length "
            f"{best.length_mm:.4g} mm taken as optimum)",
        ),
        "l_osee": (ref["l_osee"] * scale, f"{REFERENCE}'s times the length scale {scale:.4g}"),
        "see_s": (
            F_o / (scale * stretch_ref) ** ref["see_u"],
            f"SEE stretch at F_o the same fraction of l_osee as {REFERENCE}'s",
        ),
        **_pee(dataset, F_o, scale, ref),
        **_time_constants(best),
    }
    return Start(
        REFERENCE,
        values={k: v for k, (v, _) in estimates.items()},
        sources={k: how for k, (_, how) in estimates.items()},
        summary=f"{REFERENCE} scaled to the recordings (F_o {F_o:.4g} N from {where}, "
        f"lengths x {scale:.4g})",
    )
