"""How much work a request is, and the limits it must stay within: counted before any protocol is
built or any array allocated, so that a request that would run for hours or exhaust the memory
is refused in one line instead.

A request is ``contractions`` simulated together, with ``samples`` protocol samples in all (the
sum over the contractions), each sample interval integrated in ``substeps`` CE steps of ``dt``:

- CE steps: ``samples x substeps`` (one forward pass; a fit repeats it every optimiser step).
- memory: the traces held, ``samples x fields x 8 bytes x`` :data:`FORWARD_COPIES`, and for a
  fit the gradient's stored chunk states, ``samples x`` :data:`GRADIENT_BYTES_PER_SAMPLE`, plus
  one rematerialised chunk per contraction recomputed at a time, ``contractions x chunk steps x``
  :data:`STEP_BYTES`.

The limits (:func:`default_limits`): :data:`DEFAULT_MAX_STEPS` CE steps, and
:data:`MEMORY_FRACTION` of the machine's physical memory (``os.sysconf``). ``muscle-jax``'s
``--max-steps`` and ``--max-memory`` raise them (docs/errors.md, "Resource limits").
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import NamedTuple

from muscle_jax.datasets import Dataset
from muscle_jax.errors import ResourceError
from muscle_jax.protocols import PAPER_RAMPS, SAMPLE_DT, Ramp
from muscle_jax.simulate import REMAT_STEPS, Trace, substeps_per_sample

#: Output fields of a :class:`~muscle_jax.simulate.Trace`: ten traces, the solver's residual and
#: status, and the largest history state (ED's four Prony filters).
TRACE_FIELDS = len(Trace._fields) - 1 + 4
#: Bytes a float64 takes.
FLOAT_BYTES = 8
#: Copies of the traces a simulation holds at its peak (the scan's outputs, their concatenation
#: with the first sample, the host copy): sweeps of 1000 ED contractions of 0.35 s and of 128 of
#: 2.35 s at dt 0.1 ms raised the peak resident memory by 320 and 460 bytes per contraction-sample,
#: 2.9 and 4.1 x 14 x 8 bytes.
FORWARD_COPIES = 4
#: The fitting gradient's memory per contraction-sample with checkpointing (REMAT_STEPS = 50):
#: 54-58 MB of XLA buffers for 64 contractions of 10,001 samples (91 bytes each;
#: benchmarks/memory.json, "long").
GRADIENT_BYTES_PER_SAMPLE = 100
#: Memory per CE step of a gradient through a plain scan: 1300 MB for the MH gradient over
#: 64 x 100,000 steps (203 bytes; benchmarks/memory.json); a rematerialised chunk costs this per
#: step while it is recomputed.
STEP_BYTES = 210
#: Default most CE steps of one request: 1-1.5 minutes of a batch (0.6-0.8 million steps/s,
#: compilation included, for those two sweeps on 2 shared cores), 2.5-5.5 minutes of a single
#: ramp and its reference (0.15-0.36 million steps/s, compiled), and 7.8 times the largest
#: request of the README, docs and benchmarks (value and gradient over 64 contractions of 10 s at
#: dt 0.1 ms: 6.4 million).
DEFAULT_MAX_STEPS = 50_000_000
#: Default most memory: this fraction of the physical memory.
MEMORY_FRACTION = 0.5
#: The memory limit where ``os.sysconf`` cannot tell the physical memory (bytes).
FALLBACK_MAX_MEMORY = 4_000_000_000
GB = 1e9


class Budget(NamedTuple):
    """The size of one request (:func:`estimate`).

    Attributes:
      what: the request, in words ("sweep of 7 ramps").
      contractions: contractions simulated together.
      samples: protocol samples, summed over the contractions.
      substeps: CE steps per sample interval.
      ce_steps: CE steps of one pass, ``samples x substeps``.
      memory_bytes: estimated memory the request holds at its peak.
    """

    what: str
    contractions: int
    samples: int
    substeps: int
    ce_steps: int
    memory_bytes: int


class Limits(NamedTuple):
    """The most CE steps and bytes of memory a request may take, and the names of the settings
    that raise each (quoted in the refusal)."""

    max_steps: int
    max_memory_bytes: int
    steps_setting: str = "max_steps"
    memory_setting: str = "max_memory_bytes"


def physical_memory() -> int | None:
    """The machine's physical memory (bytes), or None where ``os.sysconf`` cannot tell."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None
    return total if total > 0 else None


def default_limits() -> Limits:
    """:data:`DEFAULT_MAX_STEPS` and :data:`MEMORY_FRACTION` of :func:`physical_memory`."""
    total = physical_memory()
    memory = FALLBACK_MAX_MEMORY if total is None else int(MEMORY_FRACTION * total)
    return Limits(DEFAULT_MAX_STEPS, memory)


def sample_count(t_end: float, sample_dt: float = SAMPLE_DT) -> int:
    """Samples of a recording from 0 to ``t_end`` (s): ``round(t_end / sample_dt) + 1``, as the
    protocol builders' grid, without building it. A recording too long for a float's range
    (``t_end`` = 1e308 s at 1 kHz) raises :class:`~muscle_jax.errors.ResourceError`."""
    ratio = t_end / sample_dt
    if not math.isfinite(ratio):
        raise ResourceError(f"a recording of {t_end:g} s at {sample_dt:g} s has too many samples")
    return round(ratio) + 1


def _count(n: int) -> str:
    """``n`` with thousands separators, or to 3 digits once it is past a quadrillion."""
    if n < 10**15:
        return f"{n:,}"
    digits = str(n)
    return f"{digits[0]}.{digits[1:3]}e+{len(digits) - 1}"


def estimate(
    what: str,
    *,
    contractions: int,
    samples: int,
    sample_dt: float,
    dt: float,
    gradient: bool = False,
    fields: int = TRACE_FIELDS,
) -> Budget:
    """The :class:`Budget` of ``contractions`` simulated together with ``samples`` protocol
    samples in all, at sample interval ``sample_dt`` and step ``dt`` (s).

    ``fields``: the traces each sample keeps (a full :class:`~muscle_jax.simulate.Trace`: 16;
    a fit's forces and its Jacobian's columns: 1 + free constants). ``gradient``: add the
    reverse-mode gradient's checkpointed chunks (module docstring). Raises
    :class:`~muscle_jax.errors.ProtocolError` for a ``dt`` that is not positive and finite or does
    not divide ``sample_dt``.
    """
    n_sub = substeps_per_sample(sample_dt, dt)
    memory = samples * fields * FLOAT_BYTES * FORWARD_COPIES
    if gradient:
        memory += samples * GRADIENT_BYTES_PER_SAMPLE
        memory += contractions * max(REMAT_STEPS, n_sub) * STEP_BYTES
    return Budget(what, contractions, samples, n_sub, samples * n_sub, memory)


def check_budget(budget: Budget, limits: Limits | None = None) -> Budget:
    """``budget`` if it is within ``limits`` (default :func:`default_limits`); otherwise raise
    :class:`~muscle_jax.errors.ResourceError` naming the estimate, the limit and the setting that
    raises it."""
    limits = default_limits() if limits is None else limits
    if budget.ce_steps > limits.max_steps:
        raise ResourceError(
            f"{budget.what}: {_count(budget.samples)} samples x {_count(budget.substeps)} CE "
            f"steps per sample = {_count(budget.ce_steps)} CE steps, over the limit of "
            f"{_count(limits.max_steps)}; raise it with {limits.steps_setting}"
        )
    if budget.memory_bytes > limits.max_memory_bytes:
        raise ResourceError(
            f"{budget.what}: about {budget.memory_bytes / GB:.3g} GB of memory for "
            f"{_count(budget.contractions)} contractions of {_count(budget.samples)} samples in "
            f"all, over the limit of {limits.max_memory_bytes / GB:.3g} GB; raise it with "
            f"{limits.memory_setting}"
        )
    return budget


def ramps_budget(
    ramps: Sequence[Ramp], *, dt: float, sample_dt: float = SAMPLE_DT, what: str | None = None
) -> Budget:
    """The :class:`Budget` of :func:`muscle_jax.isokinetic_sweep` of ``ramps``: each ramp and its
    isometric reference, padded to the longest recording."""
    if not ramps:
        raise ResourceError("no ramps to simulate")
    longest = max(r.t_end for r in ramps)
    contractions = 2 * len(ramps)
    n = sample_count(longest, sample_dt)
    what = what or f"{contractions // 2:,} ramp(s) and their isometric references"
    return estimate(
        what, contractions=contractions, samples=contractions * n, sample_dt=sample_dt, dt=dt
    )


def dataset_budget(
    dataset: Dataset,
    *,
    dt: float,
    what: str,
    gradient: bool = False,
    starts: int = 1,
    free: int = 0,
) -> Budget:
    """The :class:`Budget` of simulating every trial of ``dataset`` (``predict``), or of fitting
    ``free`` constants to them from ``starts`` starts together (``gradient``).

    ``samples`` is the trials' own sample count; padding a batch to its longest trial adds at most
    ``fitting.loss.BUCKET_RATIO - 1`` (50 %) to it.
    """
    trials = dataset.trials
    if not trials:
        raise ResourceError(f"{what}: the dataset has no trials")
    sample_dt = min(t.protocol.sample_dt for t in trials)
    samples = sum(len(t.protocol.time) for t in trials) * starts
    return estimate(
        what,
        contractions=len(trials) * starts,
        samples=samples,
        sample_dt=sample_dt,
        dt=dt,
        gradient=gradient,
        fields=1 + free,
    )


def reproduce_budget(dataset: Dataset, *, dt: float, models: int = 3) -> Budget:
    """The :class:`Budget` of ``muscle-jax reproduce``: the paper's figures' ramps and isometric
    references, and every trial of ``dataset`` with its reference, for each of ``models``."""
    samples = sum(
        2 * len(ramps) * sample_count(max(r.t_end for r in ramps.values()))
        for ramps in PAPER_RAMPS.values()
    )
    samples += 2 * sum(len(t.protocol.time) for t in dataset.trials)
    contractions = 2 * (sum(len(r) for r in PAPER_RAMPS.values()) + len(dataset.trials))
    sample_dt = min([SAMPLE_DT, *(t.protocol.sample_dt for t in dataset.trials)])
    return estimate(
        "reproduce",
        contractions=models * contractions,
        samples=models * samples,
        sample_dt=sample_dt,
        dt=dt,
    )
