"""The fitting loss: simulated against measured force over a batch of trials of different lengths.

Trials are grouped into buckets of similar length; inside a bucket each trial is padded to the
bucket's longest (length and stimulation held at their last values) and masked, and the bucket is
simulated in one ``vmap``-ped call. The simulation is causal, so padding changes neither the loss
nor its gradient.

The loss is the weighted mean squared force error (N², or squared fractions of each trial's peak
measured force when ``normalise=True``, as the paper did when fitting time constants)::

    loss = sum_i,k w_ik (F_sim,ik - F_meas,ik)**2 / s_i**2  /  sum_i,k w_ik

with ``w_ik`` the product of the trial's weight, the weight of the time window sample ``k`` falls
in, and the mask; ``s_i`` is 1 N, or the trial's peak measured force when normalised.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from muscle_jax.datasets import Dataset, model_protocol, subject_muscle
from muscle_jax.elements import Muscle
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Model, Params
from muscle_jax.models.base import known_square_see
from muscle_jax.protocols import Protocol
from muscle_jax.schemes import DEFAULT_SCHEME
from muscle_jax.sharding import check_mesh, gather
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.sweep import sweep

#: A new bucket starts where a trial is longer than this factor times the bucket's shortest.
BUCKET_RATIO = 1.5


@dataclasses.dataclass(frozen=True)
class TrialBatch:
    """Trials of similar length, padded and stacked.

    Attributes:
      protocols: stacked protocols (leading axis: trial).
      force: measured force, N, ``(trials, samples)``.
      mask: 1 on real samples, 0 on padding.
      weights: per-sample weights, the mask included.
      scale: per-trial force scale, N (1, or the peak measured force when normalised).
      muscles: the trials' element constants (subject overrides applied), leaves ``(trials,)``.
      ids: trial ids (static).
      overrides: ``(subject id, element constants it overrides)`` of each subject with trials in
        the batch (static), for :func:`check_free_overrides`.
      square_see: whether every trial's SEE exponent is 2 (static; None: not known), so that a
        loss that takes the batch as an argument compiles that SEE path alone
        (:func:`muscle_jax.simulate`'s ``square_see``).
    """

    protocols: Protocol
    force: jnp.ndarray
    mask: jnp.ndarray
    weights: jnp.ndarray
    scale: jnp.ndarray
    muscles: Muscle
    ids: tuple[str, ...]
    overrides: tuple[tuple[str, tuple[str, ...]], ...] = ()
    square_see: bool | None = None

    @property
    def n_samples(self) -> int:
        """Number of real (unpadded) samples."""
        return int(np.sum(np.asarray(self.mask)))


jax.tree_util.register_dataclass(
    TrialBatch,
    data_fields=["protocols", "force", "mask", "weights", "scale", "muscles"],
    meta_fields=["ids", "overrides", "square_see"],
)


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([a, np.full(n - len(a), a[-1])])


def _window_weights(time: np.ndarray, windows) -> np.ndarray:
    w = np.ones_like(time)
    for start, end, weight in windows or ():
        w[(time >= start) & (time <= end)] *= weight
    return w


def make_batches(
    dataset: Dataset,
    params: Params,
    *,
    trial_weights: Mapping[str, float] | None = None,
    windows: Sequence[tuple[float, float, float]] | None = None,
    normalise: bool = False,
) -> list[TrialBatch]:
    """Group a dataset's trials into padded, masked buckets of the protocols the model is driven
    by (:func:`muscle_jax.datasets.model_protocol`: a trial of recorded pulses gets their
    excitation gate).

    Args:
      params: the parameter set whose element constants each trial's subject overrides.
      trial_weights: weight per trial id (default 1).
      windows: ``(t_start, t_end, weight)`` in s: samples inside a window get that weight factor
        (for instance, weight the after-period).
      normalise: divide each trial's force by its peak measured force.
    """
    trials = sorted(dataset.trials, key=lambda t: len(t.protocol.time))
    if not trials:
        raise MuscleJaxError("the dataset has no trials to fit")
    rates = {t.protocol.sample_dt for t in trials}
    if len(rates) != 1:
        raise MuscleJaxError(f"all trials must share one sample rate to be fitted; got {rates}")
    unknown = sorted(set(trial_weights or {}) - {t.id for t in trials})
    if unknown:
        raise MuscleJaxError(f"trial weights name unknown trials {unknown}")
    groups: list[list] = [[]]
    for t in trials:
        if groups[-1] and len(t.protocol.time) > BUCKET_RATIO * len(groups[-1][0].protocol.time):
            groups.append([])
        groups[-1].append(t)
    batches = []
    for group in groups:
        n = max(len(t.protocol.time) for t in group)
        dt_s = group[0].protocol.sample_dt
        time = group[0].protocol.time[0] + np.arange(n) * dt_s
        l_m = np.stack([_pad(t.protocol.l_m, n) for t in group])
        stim = np.stack([_pad(model_protocol(t).stimulation, n) for t in group])
        force = np.stack([_pad(t.force, n) for t in group])
        mask = np.stack([np.arange(n) < len(t.protocol.time) for t in group]).astype(float)
        tw = np.array([(trial_weights or {}).get(t.id, 1.0) for t in group])
        weights = mask * tw[:, None] * _window_weights(time, windows)[None, :]
        scale = np.array([np.max(np.abs(t.force)) if normalise else 1.0 for t in group])
        muscles = [subject_muscle(dataset, t, params.muscle) for t in group]
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.asarray(xs, float), *muscles)
        protocols = Protocol(np.tile(time, (len(group), 1)), l_m, stim, dt_s)
        batches.append(
            TrialBatch(
                protocols=protocols,
                force=jnp.asarray(force),
                mask=jnp.asarray(mask),
                weights=jnp.asarray(weights),
                scale=jnp.asarray(scale),
                muscles=stacked,
                ids=tuple(t.id for t in group),
                square_see=known_square_see(stacked),
                overrides=tuple(
                    (sid, tuple(sorted(dataset.subjects[sid])))
                    for sid in sorted({t.subject for t in group if t.subject is not None})
                ),
            )
        )
    return batches


def anonymous(batches: Sequence[TrialBatch]) -> list[TrialBatch]:
    """The batches with their static trial ids and subjects blanked (the loss and residuals do
    not use them), so that fits on other trials of the same shape reuse compiled functions."""
    return [dataclasses.replace(b, ids=("",) * len(b.ids), overrides=()) for b in batches]


def check_free_overrides(batches: Sequence[TrialBatch], free: Sequence[str]) -> None:
    """Refuse free element constants that a subject of the batches overrides.

    A fitted constant is one value shared by every trial (:func:`batch_params`), while
    ``predict`` on the fit's constants applies each subject's overrides again
    (:func:`muscle_jax.datasets.subject_muscle`): the two would simulate different muscles.
    """
    setters: dict[str, set[str]] = {}
    for b in batches:
        for subject, names in b.overrides:
            for name in set(names) & set(free):
                setters.setdefault(name, set()).add(subject)
    if setters:
        name = sorted(setters)[0]
        subjects = ", ".join(repr(s) for s in sorted(setters[name]))
        raise MuscleJaxError(
            f"cannot fit {name}: subject(s) {subjects} of the dataset set it, and a subject's "
            f"value would replace the fitted one when its constants are used; remove {name} "
            "from those subjects in the manifest, or fit only trials of subjects that do not "
            "set it (--trials)"
        )


def batch_params(params: Params, batch: TrialBatch, values: Mapping[str, jnp.ndarray]) -> Params:
    """Per-trial parameter sets: the batch's element constants and ``params``' history constants,
    with the named free ``values`` (shared by every trial) put in."""
    n = len(batch.ids)
    shared: dict[str, Any] = {
        k: jnp.broadcast_to(v, (n,)) for k, v in values.items() if k in Muscle._fields
    }
    muscle = batch.muscles._replace(**shared)
    history = params.history._replace(
        **{k: v for k, v in values.items() if k in params.history._fields}
    )
    history = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(jnp.asarray(x, float), (n,)), history
    )
    return Params(muscle, history)


class SolveRecord(NamedTuple):
    """The solver status of a batch's simulation, ``(trials, samples)`` (what
    :func:`muscle_jax.solver_status` summarises): time (s), the largest force residual of each
    sample's CE steps (N) and their worst status code, both zero on padding."""

    time: jnp.ndarray
    residual: jnp.ndarray
    status: jnp.ndarray


def predict(
    model: Model | str,
    params: Params,
    batch: TrialBatch,
    values,
    *,
    dt=DEFAULT_DT,
    mesh: Mesh | None = None,
    with_status: bool = False,
    scheme: str = DEFAULT_SCHEME,
):
    """Simulated total force of every trial of a batch, N, ``(trials, samples)``; with
    ``with_status``, the force and its :class:`SolveRecord`
    (``muscle_jax.solver_status(record, labels)`` names the first trial whose solve failed).

    ``mesh``: a :class:`jax.sharding.Mesh` with a ``"batch"`` axis; the trials are split across
    its devices (:func:`muscle_jax.sweep`). ``scheme``: the integration scheme
    (:func:`muscle_jax.simulate`).
    """
    p = batch_params(params, batch, values)
    square = None if "see_u" in values else batch.square_see
    trace = sweep(
        model, p, batch.protocols, over="both", dt=dt, mesh=mesh, scheme=scheme, square_see=square
    )
    if not with_status:
        return trace.F
    real = batch.mask > 0
    record = SolveRecord(
        time=jnp.asarray(batch.protocols.time),
        residual=jnp.where(real, trace.residual, 0.0),
        status=jnp.where(real, trace.status, 0).astype(trace.status.dtype),
    )
    return trace.F, record


def contractions_per_device(batches: Sequence[TrialBatch], mesh: Mesh | None = None) -> int:
    """The most contractions one device simulates at a time in a loss over ``batches``: the
    largest batch's trials, split across ``mesh``'s devices (padded to a multiple of their number,
    as :func:`muscle_jax.sweep` pads them); what :func:`fitting.gradients.value_and_grad` takes
    as ``contractions``."""
    devices = 1 if mesh is None else check_mesh(mesh)
    return max(-(-int(b.force.shape[0]) // devices) for b in batches)


def residuals(
    model,
    params,
    batches,
    values,
    *,
    dt=DEFAULT_DT,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
):
    """All weighted residuals ``sqrt(w) (F_sim - F_meas) / s`` as one vector (0 on padding)."""
    forces = [predict(model, params, b, values, dt=dt, mesh=mesh, scheme=scheme) for b in batches]
    return residuals_of(batches, forces)


def residuals_of(batches, forces):
    """:func:`residuals` of the simulated force of each batch, N, ``(trials, samples)``."""
    parts = [
        (jnp.sqrt(b.weights) * ((F - b.force) / b.scale[:, None])).ravel()
        for b, F in zip(batches, forces, strict=True)
    ]
    return jnp.concatenate(parts)


def weighted_loss(
    model,
    params,
    batches,
    values,
    *,
    dt=DEFAULT_DT,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
):
    """The weighted mean squared error over all batches (N², or normalised)."""
    r = residuals(model, params, batches, values, dt=dt, mesh=mesh, scheme=scheme)
    total_weight = sum(jnp.sum(b.weights) for b in batches)
    return jnp.sum(r**2) / total_weight


def force_errors(
    model,
    params,
    batches,
    values,
    *,
    dt=DEFAULT_DT,
    mesh: Mesh | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> dict[str, np.ndarray]:
    """Simulated minus measured force of each trial over its real samples, N."""
    forces = [predict(model, params, b, values, dt=dt, mesh=mesh, scheme=scheme) for b in batches]
    return errors_of(batches, forces)


def errors_of(batches, forces) -> dict[str, np.ndarray]:
    """:func:`force_errors` of the simulated force of each batch, N, ``(trials, samples)``."""
    out = {}
    for b, F in zip(batches, forces, strict=True):
        err = gather(F) - np.asarray(b.force)
        mask = np.asarray(b.mask) > 0
        for i, trial_id in enumerate(b.ids):
            out[trial_id] = err[i][mask[i]]
    return out
