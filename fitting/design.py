"""Experiment design by Fisher information: which trials pin the history constants down.

For a trial ``k`` with sampled force ``F_k(theta)`` (N, at the protocol's sample times) and
independent Gaussian force noise of SD ``sigma`` (N), the Fisher information of the free constants
``theta`` (their natural units, as :mod:`fitting.uncertainty` reports them) is::

    I_k = J_k^T J_k / sigma**2,      J_k = d F_k / d theta        (samples x p)
    I   = sum_k I_k                                                  (a design: a set of trials)
    C   = I^-1,   SE_i = sqrt(C_ii),   rho_ij = C_ij / (SE_i SE_j)

the Cramér-Rao bound, which is the Gauss-Newton covariance of a least-squares fit
(:func:`fitting.uncertainty.uncertainty`, ``C = s**2 (J^T J)^-1``) with ``s = sigma``. ``J``
comes from forward mode (one tangent per free constant) through the whole contraction, for a
batch of candidate protocols in one ``vmap``-ped call (split across devices with ``mesh``, as
:func:`muscle_jax.sweep`).

Criteria, on the information in relative units ``I_rel = D I D`` with ``D = diag(|theta|)``
(a relative change of each constant, so that constants of different units are comparable):

- ``"D"`` (default): maximise ``log det I_rel`` (the volume of the confidence ellipsoid; the
  choice of trials does not depend on the units, since ``log det I_rel = log det I + const``);
- ``"A"``: minimise ``trace(I_rel^-1) = sum_i (SE_i / theta_i)**2``;
- ``"se"``: minimise ``sum_{i in targets} (SE_i / theta_i)**2``, the named constants only.

Bayesian design (a prior of a mean and SD per free constant): the criterion is averaged over
``S`` draws of the constants from the prior, each with its own information.

Search: greedy (each step adds the candidate that improves the criterion most; a ridge
``epsilon I`` keeps the first picks, before ``I`` has full rank, well defined), then exchange
(Fedorov): swap a chosen trial for a candidate while that improves the criterion.

What it assumes: the model is right, the noise is white and Gaussian with a known SD, and the
force is close to linear in the constants over their standard errors (local linearisation, at
the current best guess or at each prior draw). ``docs/design.md`` shows how far that holds
(:func:`fitting.design_check.check`).

The candidate space and the protocol objects are in :mod:`fitting.design_space`.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from fitting.design_space import (
    LONGEST_S,
    candidate_grid,
    duration_s,
    protocol_of,
    random_candidates,
)
from fitting.loss import TrialBatch, predict
from muscle_jax.budget import Budget, estimate, sample_count
from muscle_jax.datasets import Dataset, model_protocol, subject_muscle
from muscle_jax.elements import Muscle
from muscle_jax.errors import MuscleJaxError
from muscle_jax.models import Params
from muscle_jax.models.base import known_square_see
from muscle_jax.params import (
    FRACTION,
    NEGATIVE,
    NON_NEGATIVE,
    POSITIVE,
    params_to_values,
    with_values,
)
from muscle_jax.protocols import SAMPLE_DT, Protocol
from muscle_jax.sharding import gather
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.status import SOLVED

__all__ = [
    "CHUNK",
    "CRITERIA",
    "DEFAULT_NOISE_N",
    "RIDGE",
    "SCREEN_DT",
    "DesignResult",
    "Errors",
    "Information",
    "Reference",
    "Selection",
    "candidate_grid",
    "criterion_values",
    "design",
    "duration_s",
    "final_budget",
    "manifest",
    "max_correlation",
    "predicted_errors",
    "prior_draws",
    "protocol_of",
    "random_candidates",
    "reference_design",
    "relative",
    "screening_budget",
    "select",
    "trial_ids",
    "trial_information",
    "validate_request",
]

#: The criteria :func:`select` knows.
CRITERIA = ("D", "A", "se")
#: Force noise SD (N) when none is given: the noise of the reference dataset data/rat_gm.
DEFAULT_NOISE_N = 0.02
#: Candidates simulated per compiled call.
CHUNK = 256
#: Ridge of the greedy search, relative to the mean diagonal of a candidate's relative information.
RIDGE = 1e-6
#: Time step (s) at which candidates are screened: on 256 MH ramps the square root of each
#: diagonal element of a trial's information differed from that at 0.1 ms by at most 1.4 %
#: (docs/design.md, "Two time steps").
SCREEN_DT = 5e-4
#: Memory a candidate's protocol object takes (bytes): 545 measured (``tracemalloc``, 2000
#: random candidates).
SPEC_BYTES = 600
#: Memory per sample of a candidate's traces (time, length, stimulation as float64: 24.7 bytes
#: measured the same way).
TRACE_BYTES = 25
# --- Fisher information ------------------------------------------------------------------------


def _batch(protocols: Sequence[Protocol], muscles: Sequence[Muscle], n: int) -> TrialBatch:
    """The protocols padded to ``n`` samples (length and stimulation held), masked, stacked:
    the simulation is causal, so the padding changes nothing on the real samples."""
    dt_s = protocols[0].sample_dt
    time_ = protocols[0].time[0] + np.arange(n) * dt_s

    def pad(a):
        return np.concatenate([a, np.full(n - len(a), a[-1])])

    l_m = np.stack([pad(np.asarray(p.l_m, float)) for p in protocols])
    stim = np.stack([pad(np.asarray(p.stimulation, float)) for p in protocols])
    mask = np.stack([np.arange(n) < len(p.time) for p in protocols]).astype(float)
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.asarray(xs, float), *muscles)
    return TrialBatch(
        protocols=Protocol(np.tile(time_, (len(protocols), 1)), l_m, stim, dt_s),
        force=jnp.zeros_like(jnp.asarray(mask)),
        mask=jnp.asarray(mask),
        weights=jnp.asarray(mask),
        scale=jnp.ones(len(protocols)),
        muscles=stacked,
        ids=("",) * len(protocols),
        square_see=known_square_see(stacked),
    )


@partial(jax.jit, static_argnames=("model", "names", "dt", "mesh"))
def _information(theta, params, batch, *, model, names, dt, mesh):
    """Per trial ``J^T J`` (``(trials, p, p)``, N² per unit of each constant) with
    ``J = d F / d theta`` over the trial's real samples, and each trial's worst solver status."""

    def force(th):
        values = dict(zip(names, th, strict=True))
        return predict(model, params, batch, values, dt=dt, mesh=mesh, with_status=True)

    def along(tangent):
        (_, record), (dF, _) = jax.jvp(force, (theta,), (tangent,))
        return dF, record.status

    columns, status = jax.vmap(along)(jnp.eye(len(names), dtype=theta.dtype))
    columns = columns * batch.mask[None]
    return jnp.einsum("itk,jtk->tij", columns, columns), jnp.max(status[0], axis=1)


def _buckets(lengths: Sequence[int], *, one: bool = False) -> dict[int, list[int]]:
    """Protocol indices by padded length: the first rung of the ladder ``110 * 2**k + 1``
    samples at or above each length (or, with ``one``, above the longest), so that candidate sets
    of any size share a few compiled shapes (each compile of the information takes tens of
    seconds, more than the padding costs)."""
    groups: dict[int, list[int]] = {}
    top = max(lengths)
    for i, n in enumerate(lengths):
        groups.setdefault(_rung(top if one else n), []).append(i)
    return dict(sorted(groups.items()))


def _rung(n: int) -> int:
    """The first rung of the ladder ``110 * 2**k + 1`` (``k >= 1``) at or above ``n`` samples."""
    return next(L for L in (110 * 2**k + 1 for k in itertools.count(1)) if n <= L)


def _chunk(n: int, chunk: int) -> int:
    """Trials per compiled call for a group of ``n``: ``chunk``, or the power of two at or
    above ``n`` where that is smaller (fewer distinct shapes to compile)."""
    return min(chunk, 1 << max(n - 1, 0).bit_length())


def screening_budget(
    candidates: int | Sequence[Mapping[str, Any]],
    free: int,
    *,
    draws: int = 1,
    dt: float = DEFAULT_DT,
    screen_dt: float | None = SCREEN_DT,
    chunk: int = CHUNK,
) -> Budget:
    """The :class:`~muscle_jax.budget.Budget` of :func:`design`'s screening pass: every
    candidate simulated in forward mode with ``free`` tangents at ``max(screen_dt, dt)`` (or
    ``dt``), padded to its rung of the ladder and its group filled to whole chunks as
    :func:`trial_information` runs them, once per point (``draws`` of a prior, or 1).

    ``candidates``: the protocol objects, or their number before they are drawn from the space of
    :mod:`fitting.design_space` (each counted at the rung of its longest recording,
    :data:`~fitting.design_space.LONGEST_S`). CE steps: the padded samples of all the calls times
    the steps per sample. Memory: the largest call's traces (force and its tangents, and the
    primal force each tangent carries: ``1 + 2 free`` fields), the candidates' protocol objects and
    traces (:data:`SPEC_BYTES` each, :data:`TRACE_BYTES` per sample) and their information
    matrices (``draws x candidates x free**2`` floats, twice: natural and relative units).
    """
    if isinstance(candidates, int):
        n, lengths = candidates, None
    else:
        lengths = [sample_count(duration_s(s)) for s in candidates]
        n = len(lengths)
    if n < 1:
        raise MuscleJaxError("no candidates to screen")
    if lengths is None:
        top = _rung(sample_count(LONGEST_S))
        size = _chunk(n, chunk)
        padded, widest, held = -(-n // size) * size * top, size * top, n * sample_count(LONGEST_S)
    else:
        padded = widest = 0
        for rung, group in _buckets(lengths).items():
            size = _chunk(len(group), chunk)
            padded += -(-len(group) // size) * size * rung
            widest = max(widest, size * rung)
        held = sum(lengths)
    step = dt if screen_dt is None else max(screen_dt, dt)
    one = estimate(
        "", contractions=1, samples=widest, sample_dt=SAMPLE_DT, dt=step, fields=1 + 2 * free
    )
    memory = one.memory_bytes + n * SPEC_BYTES + held * TRACE_BYTES + 2 * draws * n * free**2 * 8
    what = f"design: screening {n:,} candidates" + (
        f" at {draws:,} prior draws" if draws > 1 else ""
    )
    return Budget(
        what, draws * n, draws * padded, one.substeps, draws * padded * one.substeps, memory
    )


def final_budget(
    trials: int, reference: Sequence[int], free: int, *, dt: float, chunk: int = CHUNK
) -> Budget:
    """The :class:`~muscle_jax.budget.Budget` of :func:`design`'s second pass: ``trials`` chosen
    trials (at most; each counted at the longest recording of the candidate space,
    :data:`~fitting.design_space.LONGEST_S`) and the reference's trials of ``reference`` samples
    each, simulated at ``dt`` in forward mode with ``free`` tangents, all padded to one rung of
    the ladder and filled to whole chunks as :func:`trial_information` runs them (``one``)."""
    n = trials + len(reference)
    size = _chunk(n, chunk)
    padded = -(-n // size) * size
    rung = _rung(max([sample_count(LONGEST_S), *reference]))
    return estimate(
        f"design: the {trials:,} chosen and {len(reference):,} reference trials at dt {dt:g} s",
        contractions=padded,
        samples=padded * rung,
        sample_dt=SAMPLE_DT,
        dt=dt,
        fields=1 + 2 * free,
    )


class Information(NamedTuple):
    """The Fisher information of each trial, ``(trials, p, p)`` (per unit of each constant,
    squared), and which trials' simulations did not solve (their information is zero)."""

    per_trial: np.ndarray
    failed: np.ndarray


def trial_information(
    model: str,
    params: Params,
    protocols: Sequence[Protocol],
    names: Sequence[str],
    *,
    noise_N: float = DEFAULT_NOISE_N,
    muscles: Sequence[Muscle] | None = None,
    dt: float = DEFAULT_DT,
    mesh: Mesh | None = None,
    chunk: int = CHUNK,
    one: bool = False,
) -> Information:
    """The Fisher information ``I_k = J_k^T J_k / noise_N**2`` of each protocol about the
    constants ``names`` at their values in ``params`` (module docstring), ``J_k`` the forward-mode
    Jacobian of the force sampled at the protocol's times (N per unit of each constant).

    Protocols are grouped by length and padded to the group's rung of a fixed ladder of lengths
    (:func:`_buckets`; ``one``: all in one group), then simulated ``chunk`` at a time (the last
    chunk of a group filled with repeats, so every chunk of a group has one shape and one
    compiled program). ``muscles``: each
    protocol's element constants (default ``params.muscle``); ``mesh`` splits each chunk across
    its devices.
    """
    names = tuple(names)
    if not noise_N > 0:
        raise MuscleJaxError(f"the force noise SD must be positive, got {noise_N} N")
    if not protocols:
        raise MuscleJaxError("no protocols to evaluate")
    values = params_to_values(params)
    unknown = [n for n in names if n not in values]
    if unknown:
        raise MuscleJaxError(f"unknown constant(s) {unknown} for these parameters")
    theta = jnp.asarray([values[n] for n in names], float)
    muscles = [params.muscle] * len(protocols) if muscles is None else list(muscles)
    p = len(names)
    out = np.zeros((len(protocols), p, p))
    failed = np.zeros(len(protocols), bool)
    for longest, group in _buckets([len(pr.time) for pr in protocols], one=one).items():
        size = _chunk(len(group), chunk)
        for start in range(0, len(group), size):
            idx = group[start : start + size]
            filled = idx + [idx[-1]] * (size - len(idx))
            batch = _batch([protocols[i] for i in filled], [muscles[i] for i in filled], longest)
            info, status = _information(
                theta, params, batch, model=model, names=names, dt=dt, mesh=mesh
            )
            info, status = gather(info)[: len(idx)], gather(status)[: len(idx)]
            bad = (status != SOLVED) | ~np.all(np.isfinite(info), axis=(1, 2))
            out[idx] = np.where(bad[:, None, None], 0.0, info) / noise_N**2
            failed[idx] = bad
    return Information(out, failed)


# --- criteria and search -----------------------------------------------------------------------


def relative(info: np.ndarray, values: Sequence[float]) -> np.ndarray:
    """The information per relative change of each constant, ``D I D``, ``D = diag(|theta|)``
    (a zero value counts as 1), for one matrix or a stack of them."""
    v = np.asarray(values, float)
    d = np.where(v != 0, np.abs(v), 1.0)
    return info * d[:, None] * d[None, :]


def criterion_values(
    M: np.ndarray, criterion: str = "D", targets: Sequence[int] | None = None
) -> np.ndarray:
    """The criterion of relative information matrices ``M`` (``(..., p, p)``), larger better:
    ``log det M`` (``"D"``; ``-inf`` where ``M`` is not positive definite), ``-trace(M^-1)``
    (``"A"``) or ``-sum_{i in targets} (M^-1)_ii`` (``"se"``)."""
    if criterion == "D":
        sign, logdet = np.linalg.slogdet(M)
        return np.where(sign > 0, logdet, -np.inf)
    if criterion not in CRITERIA:
        raise MuscleJaxError(f"unknown design criterion {criterion!r}; choose one of {CRITERIA}")
    p = M.shape[-1]
    idx = list(range(p)) if criterion == "A" or targets is None else list(targets)
    # Singular matrices are replaced by the identity before inverting (one singular member
    # would make numpy refuse the whole stack) and scored -inf below.
    sign, _ = np.linalg.slogdet(M)
    singular = sign <= 0
    safe = np.where(singular[..., None, None], np.eye(p), M)
    with np.errstate(invalid="ignore", over="ignore"):
        inv = np.linalg.inv(safe)
    diag = np.where(singular[..., None], np.nan, np.diagonal(inv, axis1=-2, axis2=-1))[..., idx]
    ok = np.all(diag > 0, axis=-1) & np.all(np.isfinite(diag), axis=-1)
    return np.where(ok, -np.sum(diag, axis=-1), -np.inf)


class Selection(NamedTuple):
    """The trials a search chose (candidate indices, in the order they were added, exchanges in
    place), the criterion after each greedy addition (with the ridge), the criterion of the final
    design (no ridge; averaged over the prior draws in a Bayesian design) and the exchanges made."""

    chosen: list[int]
    greedy_path: list[float]
    value: float
    exchanges: int


def select(
    candidates: np.ndarray,
    k: int | None = None,
    *,
    criterion: str = "D",
    targets: Sequence[int] | None = None,
    cost: Sequence[float] | None = None,
    budget: float | None = None,
    exchange: bool = True,
    base: np.ndarray | None = None,
) -> Selection:
    """Choose trials from ``candidates`` (relative information, ``(n, p, p)``, or
    ``(draws, n, p, p)`` for a Bayesian design, the criterion then averaged over the draws) that
    maximise :func:`criterion_values` of their sum: ``k`` of them, or as many as fit in
    ``budget`` (the sum of their ``cost``, e.g. recording seconds). Each candidate is used at most
    once. ``base``: information of trials already made (``(p, p)`` or ``(draws, p, p)``).

    Greedy: each step adds the candidate that gives the best criterion of ``base + ridge I +
    chosen + candidate`` (ridge :data:`RIDGE` times the mean diagonal of a candidate). Then,
    with ``exchange``, Fedorov's exchange: swap a chosen trial for an unchosen candidate where that
    improves the criterion (without the ridge), best swap first, until no swap does.
    """
    F = np.asarray(candidates, float)
    if F.ndim == 3:
        F = F[None]
    draws, n, p, _ = F.shape
    if (k is None) == (budget is None):
        raise MuscleJaxError("give the number of trials or the recording-time budget, not both")
    if k is not None:
        if not 1 <= k <= n:
            raise MuscleJaxError(f"cannot choose {k} trials from {n} candidates")
        cost_, limit = np.ones(n), float(k)
    else:
        cost_ = np.ones(n) if cost is None else np.asarray(cost, float)
        limit = float(budget)  # type: ignore[arg-type]
    B = np.zeros((draws, p, p)) if base is None else np.broadcast_to(base, (draws, p, p))
    ridge = RIDGE * float(np.mean(np.diagonal(F, axis1=-2, axis2=-1)))
    eye = np.eye(p) * max(ridge, 1e-300)

    def score(M, extra):
        return np.mean(criterion_values(M[:, None] + extra, criterion, targets), axis=0)

    chosen: list[int] = []
    path: list[float] = []
    M = B + eye
    spent = 0.0
    free = np.ones(n, bool)
    while True:
        fits = free & (spent + cost_ <= limit + 1e-9)
        if not np.any(fits):
            break
        s = np.where(fits, score(M, F), -np.inf)
        best = int(np.argmax(s))
        if not np.isfinite(s[best]) and criterion == "D" and chosen:
            break
        chosen.append(best)
        free[best] = False
        spent += cost_[best]
        M = M + F[:, best]
        path.append(float(s[best]))
    swaps = 0
    if exchange and chosen:
        M = B + F[:, chosen].sum(axis=1)
        current = float(np.mean(criterion_values(M, criterion, targets)))
        improved = True
        while improved and swaps < 10 * len(chosen):
            improved = False
            best_gain, best_swap = 0.0, None
            for j, c in enumerate(chosen):
                without = M - F[:, c]
                room = limit - (spent - cost_[c])
                fits = free & (cost_ <= room + 1e-9)
                s = np.where(fits, score(without, F), -np.inf)
                cand = int(np.argmax(s))
                gain = s[cand] - current
                if np.isfinite(s[cand]) and gain > 1e-10 * max(1.0, abs(current)) + best_gain:
                    best_gain, best_swap = gain, (j, cand)
                elif not np.isfinite(current) and np.isfinite(s[cand]):
                    best_gain, best_swap = np.inf, (j, cand)
            if best_swap is not None:
                j, cand = best_swap
                old = chosen[j]
                M = M - F[:, old] + F[:, cand]
                spent += cost_[cand] - cost_[old]
                free[old], free[cand] = True, False
                chosen[j] = cand
                current = float(np.mean(criterion_values(M, criterion, targets)))
                swaps += 1
                improved = True
    M = B + F[:, chosen].sum(axis=1)
    return Selection(chosen, path, float(np.mean(criterion_values(M, criterion, targets))), swaps)


class Errors(NamedTuple):
    """Predicted standard errors (the constants' units) and correlations of a design."""

    stderr: dict[str, float]
    correlation: list[list[float]]


def predicted_errors(info: np.ndarray, names: Sequence[str]) -> Errors:
    """``SE_i = sqrt((I^-1)_ii)`` and ``rho_ij`` from the information ``I`` (infinite standard
    errors where ``I`` is singular)."""
    names = tuple(names)
    try:
        C = np.linalg.inv(info)
        se = np.sqrt(np.diag(C))
        ok = bool(np.all(np.isfinite(se)) and np.all(np.diag(C) > 0))
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        p = len(names)
        return Errors({n: math.inf for n in names}, np.eye(p).tolist())
    corr = C / np.outer(se, se)
    return Errors({n: float(s) for n, s in zip(names, se, strict=True)}, corr.tolist())


def max_correlation(correlation: Sequence[Sequence[float]]) -> float:
    """The largest ``|rho_ij|``, ``i != j``."""
    R = np.abs(np.asarray(correlation, float))
    np.fill_diagonal(R, 0.0)
    return float(np.max(R)) if R.size else 0.0


# --- designs -----------------------------------------------------------------------------------


class Reference(NamedTuple):
    """A reference design: its protocol objects and traces, the subject it was recorded from,
    that subject's element overrides and the muscle they make."""

    specs: list[dict[str, Any]]
    protocols: list[Protocol]
    subject: str | None
    overrides: dict[str, float]
    muscle: Muscle


def reference_design(dataset: Dataset, base: Muscle, subject: str | None = None) -> Reference:
    """The trials of one subject of ``dataset`` (default: the first subject that has trials), as
    a reference design: for data/rat_gm, the paper's 14 protocols of one muscle."""
    subjects = [t.subject for t in dataset.trials]
    subject = subject if subject is not None else subjects[0]
    trials = [t for t in dataset.trials if t.subject == subject]
    if not trials:
        raise MuscleJaxError(f"the dataset has no trials of subject {subject!r}")
    overrides = dict(dataset.subjects.get(subject, {})) if subject is not None else {}
    return Reference(
        specs=[{k: v for k, v in t.info.items() if k != "role"} for t in trials],
        protocols=[model_protocol(t) for t in trials],
        subject=subject,
        overrides=overrides,
        muscle=subject_muscle(dataset, trials[0], base),
    )


def prior_draws(
    params: Params, prior: Mapping[str, tuple[float, float]], draws: int, *, seed: int = 0
) -> list[Params]:
    """``draws`` parameter sets with the constants of ``prior`` (name: ``(mean, sd)``, their
    units) drawn from independent normal distributions, each draw of the wrong sign for its
    constant (a decay rate positive, a fraction outside [0, 1]) drawn again."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        values = {}
        for name, (mean, sd) in prior.items():
            if not (math.isfinite(mean) and math.isfinite(sd) and sd >= 0):
                raise MuscleJaxError(f"prior of {name}: mean and SD must be finite, SD >= 0")
            for _ in range(1000):
                v = float(rng.normal(mean, sd))
                if _admissible(name, v):
                    break
            else:
                raise MuscleJaxError(f"prior of {name}: no draw of the admissible sign")
            values[name] = v
        out.append(with_values(params, values))
    return out


def _admissible(name: str, v: float) -> bool:
    if name in NEGATIVE:
        return v < 0
    if name in POSITIVE:
        return v > 0
    if name in NON_NEGATIVE:
        return v >= 0
    if name in FRACTION:
        return 0 <= v <= 1
    return True


def validate_request(
    model: str,
    params: Params,
    free: Sequence[str],
    criterion: str = "D",
    targets: Sequence[str] | None = None,
    prior: Mapping[str, tuple[float, float]] | None = None,
) -> list[int] | None:
    """Refuse a design request that cannot be made (:class:`~muscle_jax.errors.MuscleJaxError`,
    one line): no free constant, one named twice or unknown to ``params``, an unknown
    ``criterion``, ``"se"`` without ``targets`` among ``free``, a ``prior`` naming a constant that
    is not free or with a mean or SD that is not finite or an SD below 0. Returns the indices of
    the targets in ``free`` (``"se"``) or ``None``. :func:`design` calls it first; the command
    calls it before anything is built."""
    free = tuple(free)
    if not free:
        raise MuscleJaxError("name at least one constant to design for")
    if len(set(free)) != len(free):
        raise MuscleJaxError(f"a constant is named twice in {list(free)}")
    known = params_to_values(params)
    unknown = [n for n in free if n not in known]
    if unknown:
        raise MuscleJaxError(f"unknown constant(s) {unknown} for model {model!r}")
    if criterion not in CRITERIA:
        raise MuscleJaxError(f"unknown design criterion {criterion!r}; choose one of {CRITERIA}")
    if prior is not None:
        extra = [n for n in prior if n not in free]
        if extra:
            raise MuscleJaxError(f"the prior names constants that are not free: {extra}")
        for name, (mean, sd) in prior.items():
            if not (math.isfinite(mean) and math.isfinite(sd) and sd >= 0):
                raise MuscleJaxError(f"prior of {name}: mean and SD must be finite, SD >= 0")
    if criterion != "se":
        return None
    missing = [n for n in targets or () if n not in free]
    if not targets or missing:
        raise MuscleJaxError("criterion 'se' needs target constants among the free ones")
    return [free.index(n) for n in targets]


class DesignResult(NamedTuple):
    """A chosen design and the reference it is compared with (units: the constants' own;
    information per unit squared; ``gains``: the criterion's increase as each chosen trial is
    added in order, with the greedy ridge, so the first ``p - 1`` gains mostly measure the ridge).
    """

    model: str
    free: tuple[str, ...]
    values: dict[str, float]
    noise_N: float
    criterion: str
    chosen: list[dict[str, Any]]
    chosen_protocols: list[Protocol]
    gains: list[float]
    information: np.ndarray
    predicted: Errors
    reference: Errors | None
    reference_information: np.ndarray | None
    candidates: int
    failed: int
    exchanges: int
    seconds: float


def design(
    model: str,
    params: Params,
    free: Sequence[str],
    *,
    trials: int | None = None,
    seconds: float | None = None,
    noise_N: float = DEFAULT_NOISE_N,
    candidates: Sequence[Mapping[str, Any]] | None = None,
    reference: Reference | None = None,
    criterion: str = "D",
    targets: Sequence[str] | None = None,
    prior: Mapping[str, tuple[float, float]] | None = None,
    draws: int = 8,
    seed: int = 0,
    dt: float = DEFAULT_DT,
    screen_dt: float | None = SCREEN_DT,
    mesh: Mesh | None = None,
) -> DesignResult:
    """Choose ``trials`` protocols (or as many as ``seconds`` of recording hold) from
    ``candidates`` (default :func:`candidate_grid` of ``params.muscle``) that maximise the
    ``criterion`` (:data:`CRITERIA`; ``targets`` name the constants of ``"se"``) of the Fisher
    information about ``free`` at their values in ``params``, for force noise of SD ``noise_N``
    (N); with a ``prior`` (name: ``(mean, sd)``), the criterion averaged over ``draws`` draws
    from it.

    The candidates are screened at the time step ``screen_dt`` (s; ``None``: at ``dt``), the
    chosen trials and the reference simulated again at ``dt``: their predicted standard errors
    and correlations (at ``params``) and the ``gains`` come from that second pass.
    """
    t0 = time.perf_counter()
    free = tuple(free)
    target_idx = validate_request(model, params, free, criterion, targets, prior)
    specs = [dict(s) for s in (candidate_grid(params.muscle) if candidates is None else candidates)]
    protocols = [protocol_of(s) for s in specs]
    known = params_to_values(params)
    values = [known[n] for n in free]
    points = [params] if prior is None else prior_draws(params, prior, draws, seed=seed)
    screen = dt if screen_dt is None else max(screen_dt, dt)
    stack_, failed = [], np.zeros(len(specs), bool)
    for point in points:
        info = trial_information(
            model, point, protocols, free, noise_N=noise_N, dt=screen, mesh=mesh
        )
        stack_.append(relative(info.per_trial, values))
        failed |= info.failed
    F = np.stack(stack_)
    cost = [duration_s(s) for s in specs]
    # The chosen trials are simulated again at dt, with the reference in the same compiled
    # call; a chosen trial that does not solve there is dropped and the search repeated.
    ref_protocols = [] if reference is None else list(reference.protocols)
    ref_muscles = [] if reference is None else [reference.muscle] * len(ref_protocols)
    for _ in range(len(specs)):
        F[:, failed] = 0.0
        sel = select(F, trials, criterion=criterion, targets=target_idx, cost=cost, budget=seconds)
        k = len(sel.chosen)
        fine = trial_information(
            model,
            params,
            [protocols[i] for i in sel.chosen] + ref_protocols,
            free,
            noise_N=noise_N,
            muscles=[params.muscle] * k + ref_muscles,
            dt=dt,
            mesh=mesh,
            one=True,
        )
        if not np.any(fine.failed[:k]):
            break
        failed[np.asarray(sel.chosen)[fine.failed[:k]]] = True
    if np.any(fine.failed[k:]):
        raise MuscleJaxError("a trial of the reference design does not solve its force balance")
    chosen_info = fine.per_trial[:k].sum(axis=0)
    ridge = RIDGE * float(np.mean(np.diagonal(F, axis1=-2, axis2=-1))) * np.eye(len(free))
    steps = np.cumsum(relative(fine.per_trial[:k], values), axis=0) + ridge
    path = criterion_values(steps, criterion, target_idx)
    gains = [float(path[0])] + [float(y - x) for x, y in itertools.pairwise(path)]
    ref_info = fine.per_trial[k:].sum(axis=0) if reference is not None else None
    ref_errors = predicted_errors(ref_info, free) if ref_info is not None else None
    return DesignResult(
        model=model,
        free=free,
        values=dict(zip(free, values, strict=True)),
        noise_N=noise_N,
        criterion=criterion,
        chosen=[specs[i] for i in sel.chosen],
        chosen_protocols=[protocols[i] for i in sel.chosen],
        gains=gains,
        information=chosen_info,
        predicted=predicted_errors(chosen_info, free),
        reference=ref_errors,
        reference_information=ref_info,
        candidates=len(specs),
        failed=int(np.sum(failed)),
        exchanges=sel.exchanges,
        seconds=time.perf_counter() - t0,
    )


# --- the design as a dataset, and its check by simulation ---------------------------------------


def trial_ids(specs: Sequence[Mapping[str, Any]]) -> list[str]:
    """Ids of a design's trials: ``d01_isokinetic`` and so on, in order."""
    width = max(2, len(str(len(specs))))
    return [f"d{i + 1:0{width}d}_{s['kind']}" for i, s in enumerate(specs)]


def manifest(
    result: DesignResult,
    *,
    muscle: str,
    subject: str | None = None,
    overrides: Mapping[str, float] | None = None,
    command: str = "",
) -> dict[str, Any]:
    """The chosen design as a dataset manifest (docs/datasets.md): one trial per chosen protocol,
    its ``protocol`` object describing it in lab units (:func:`protocol_of`), its ``file`` the
    CSV to be recorded, or simulated by :func:`fitting.design_check.fill`."""
    subjects = {subject: dict(overrides or {})} if subject is not None else {}
    trials = []
    for trial_id, spec in zip(trial_ids(result.chosen), result.chosen, strict=True):
        entry: dict[str, Any] = {"id": trial_id, "file": f"{trial_id}.csv"}
        if subject is not None:
            entry["subject"] = subject
        entry["protocol"] = dict(spec)
        entry["role"] = "design"
        trials.append(entry)
    return {
        "format": "muscle-jax-dataset/1",
        "muscle": muscle,
        "temperature_C": None,
        "provenance": "An experiment design: protocols chosen by Fisher information for the "
        f"{result.model.upper()} constants {', '.join(result.free)}. The force is yet to be "
        "recorded (or simulated: fitting.design_check.fill).",
        "synthetic": True,
        "subjects": subjects,
        "generator": {
            "design": {
                "model": result.model,
                "free": list(result.free),
                "values": result.values,
                "noise_N": result.noise_N,
                "criterion": result.criterion,
                "command": command,
            }
        },
        "trials": trials,
    }
