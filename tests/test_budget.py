"""The resource budget (``muscle_jax.budget``): estimates against the sizes of the protocols the
simulator would really be given, refusals of the requests that would eat the machine, before
anything is allocated, and the importer's smoothing window.

- Sweeps: the estimate's samples and substeps equal those of the stacked protocols that
  ``isokinetic_sweep`` builds (factor 1); datasets: the trials' samples, which the fitting
  batches pad by at most ``BUCKET_RATIO`` (factor 1.5).
- Refusals (``dt`` = 1e-9 s, a 1e6 s after-period, 60,000 velocities, ``dt`` = 1e-300 s) raise
  ``ResourceError`` while ``tracemalloc`` sees less than 64 kB allocated.
"""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from fitting.loss import BUCKET_RATIO, make_batches
from muscle_jax import budget
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import ResourceError
from muscle_jax.importers.mapping import load_mapping
from muscle_jax.importers.wide import import_wide
from muscle_jax.protocols import isokinetic, stack
from muscle_jax.simulate import substeps

ROOT = Path(__file__).resolve().parents[1]
#: The Herzog & Leonard exports, beside the checkout (or beside the folder of worktrees).
HL = next(
    (
        p / "shared" / "data" / "external" / "herzog_leonard_2002"
        for p in (ROOT.parent, ROOT.parents[1])
        if (p / "shared" / "data" / "external" / "herzog_leonard_2002").is_dir()
    ),
    ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002",
)
MAPPINGS = ROOT / "data" / "herzog_leonard_2002"

#: Limits the tests use, whatever the machine: the default steps and 4 GB.
LIMITS = budget.Limits(budget.DEFAULT_MAX_STEPS, 4_000_000_000)
#: The property test's limits: 0.5 GB, so that every request of 10,000 ramps or more is refused
#: and those within the limits are small enough to build.
SMALL = budget.Limits(budget.DEFAULT_MAX_STEPS, 500_000_000)
#: What a refusal may allocate (bytes): no array of the request's size.
REFUSAL_BYTES = 64_000


def _refused(ramps, dt) -> tuple[str, int]:
    """The refusal of sweeping ``ramps`` at ``dt`` and the peak bytes allocated reaching it."""
    tracemalloc.start()
    try:
        with pytest.raises((ResourceError, mj.ProtocolError)) as info:
            budget.check_budget(budget.ramps_budget(ramps, dt=dt), LIMITS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return str(info.value), peak


@pytest.mark.parametrize(
    ("ramps", "dt", "expected"),
    [
        pytest.param(
            [mj.Ramp(-27.0)],
            1e-9,
            "1 ramp(s) and their isometric references: 702 samples x 1,000,000 CE steps per "
            "sample = 702,000,000 CE steps, over the limit of 50,000,000; raise it with "
            "max_steps",
            id="dt-1e-9",
        ),
        pytest.param(
            [mj.Ramp(-27.0, after=1e6)],
            1e-4,
            "1 ramp(s) and their isometric references: 2,000,000,602 samples x 10 CE steps per "
            "sample = 20,000,006,020 CE steps",
            id="after-1e6",
        ),
        pytest.param(
            [mj.Ramp(-27.0)] * 60_000,
            1e-4,
            "60,000 ramp(s) and their isometric references: 42,120,000 samples x 10 CE steps "
            "per sample = 421,200,000 CE steps",
            id="60000-velocities",
        ),
        pytest.param(
            [mj.Ramp(-27.0)],
            1e-300,
            "702 samples x 1.00e+297 CE steps per sample = 7.02e+299 CE steps",
            id="dt-1e-300",
        ),
        pytest.param(
            [mj.Ramp(-27.0)], 1e-320, "dt = 1e-320 s is too small for the sample", id="dt-1e-320"
        ),
    ],
)
def test_requests_that_would_eat_the_machine_are_refused_before_allocating(ramps, dt, expected):
    message, peak = _refused(ramps, dt)
    assert expected in message
    assert peak < REFUSAL_BYTES


def test_memory_is_refused_where_steps_are_not():
    """120,000 contractions at the sample interval: 42 million steps but 22 GB of traces."""
    limits = budget.Limits(10**9, 4_000_000_000, "--max-steps N", "--max-memory GB")
    with pytest.raises(ResourceError) as info:
        budget.check_budget(budget.ramps_budget([mj.Ramp(-27.0)] * 60_000, dt=1e-3), limits)
    assert str(info.value) == (
        "60,000 ramp(s) and their isometric references: about 21.6 GB of memory for 120,000 "
        "contractions of 42,120,000 samples in all, over the limit of 4 GB; raise it with "
        "--max-memory GB"
    )


def test_default_memory_limit_is_half_the_physical_memory(monkeypatch):
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 6_000_000}
    monkeypatch.setattr(budget.os, "sysconf", pages.__getitem__)
    assert budget.default_limits()[:2] == (budget.DEFAULT_MAX_STEPS, 4096 * 3_000_000)

    def no_sysconf(name):
        raise ValueError(name)

    monkeypatch.setattr(budget.os, "sysconf", no_sysconf)
    assert budget.default_limits().max_memory_bytes == budget.FALLBACK_MAX_MEMORY


def test_the_documented_requests_are_within_the_default_limits(default_params):
    """The Fig 3 sweep, the paper's Fig 5a ramp at dt 10 us, the memory benchmark's 64 x 10 s
    gradient and a fit of 70 trials of 15 s at dt 1 ms from 4 starts."""
    fig3 = list(mj.paper_ramps("fig3").values())
    budget.check_budget(budget.ramps_budget(fig3, dt=1e-4), LIMITS)
    budget.check_budget(budget.ramps_budget(list(mj.paper_ramps("fig5a").values()), dt=1e-5))
    long = budget.estimate(
        "benchmark", contractions=64, samples=64 * 10_001, sample_dt=1e-3, dt=1e-4, gradient=True
    )
    assert budget.check_budget(long, LIMITS).ce_steps == 6_400_640
    trial = _trial("t", 15_001)
    cat = Dataset("cat soleus", None, "", True, {}, tuple([trial] * 70))
    fit = budget.dataset_budget(cat, dt=1e-3, what="fit", gradient=True, starts=4, free=6)
    assert budget.check_budget(fit, LIMITS).ce_steps == 4 * 70 * 15_001


def _trial(trial_id: str, n: int) -> Trial:
    t = np.arange(n) * 1e-3
    protocol = mj.Protocol(t, np.full(n, 50.0), np.ones(n), 1e-3)
    return Trial(trial_id, None, protocol, np.zeros(n), {"kind": "isometric"})


DTS = [1e-3, 5e-4, 1e-4, 2e-5, 1e-5, 1e-6, 1e-9, 3e-4, 0.0, -1e-4, math.nan, math.inf, 1e-300]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    dt=st.sampled_from(DTS),
    after=st.one_of(st.floats(0.0, 3.0), st.sampled_from([1e3, 1e6, 1e12, 1e300])),
    amplitude=st.one_of(st.none(), st.floats(0.01, 6.0)),
    count=st.one_of(st.integers(1, 12), st.integers(10_000, 100_000)),
)
def test_sweep_estimate_is_the_protocols_size_or_refused_without_allocating(
    dt, after, amplitude, count
):
    """Within the limits, the estimate's samples and substeps are those of the protocols
    ``isokinetic_sweep`` stacks (factor 1) and its memory at least their traces'; beyond them, or
    for a ``dt`` that cannot be used, the refusal allocates less than 64 kB. Many ramps of one
    velocity stand for many velocities (the estimate reads only the recordings' ends)."""
    distinct = [mj.Ramp.of(v, amplitude=amplitude, after=after) for v in (-27.0, -8.0, 4.0)]
    ramps = (distinct * count)[:count]
    tracemalloc.start()
    try:
        estimate = budget.check_budget(budget.ramps_budget(ramps, dt=dt), SMALL)
    except (ResourceError, mj.ProtocolError):
        assert tracemalloc.get_traced_memory()[1] < REFUSAL_BYTES
        return
    finally:
        tracemalloc.stop()
    assert count < 10_000
    t_end = max(r.t_end for r in ramps)
    protocols = [isokinetic(r, t_end=t_end) for r in ramps]
    batch = stack(
        protocols + [mj.isometric_reference(r, p) for r, p in zip(ramps, protocols, strict=True)]
    )
    assert estimate.contractions == batch.time.shape[0]
    assert estimate.samples == batch.time.size
    assert estimate.substeps == substeps(batch, dt)
    assert estimate.ce_steps == batch.time.size * substeps(batch, dt)
    assert estimate.memory_bytes >= batch.time.size * len(mj.Trace._fields) * 8


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    samples=st.lists(st.integers(2, 3000), min_size=1, max_size=12),
    starts=st.integers(1, 4),
)
def test_dataset_estimate_is_within_the_bucket_ratio_of_the_fitting_batches(
    default_params, samples, starts
):
    """The fitting batches pad each bucket to its longest trial: the estimate's samples (the
    trials' own, times the starts) are at most the batches' and at least 1 / 1.5 of them."""
    trials = tuple(_trial(f"t{i}", n) for i, n in enumerate(samples))
    dataset = Dataset("test", None, "", True, {}, trials)
    estimate = budget.dataset_budget(
        dataset, dt=1e-4, what="fit", gradient=True, starts=starts, free=2
    )
    padded = starts * sum(b.protocols.time.size for b in make_batches(dataset, default_params["h"]))
    assert estimate.samples <= padded <= BUCKET_RATIO * estimate.samples
    assert estimate.contractions == starts * len(samples)
    assert estimate.ce_steps == estimate.samples * 10


@settings(max_examples=30, deadline=None, derandomize=True)
@given(t_end=st.floats(1e-3, 30.0), sample_dt=st.sampled_from([1e-5, 2e-4, 1e-3, 0.01]))
def test_sample_count_is_the_builders_grid(t_end, sample_dt):
    grid = mj.isometric(50.0, stim_on=0.0, stim_off=t_end, t_end=t_end, sample_dt=sample_dt)
    assert budget.sample_count(t_end, sample_dt) == len(grid.time)


def test_a_recording_beyond_the_float_range_is_refused():
    with pytest.raises(ResourceError, match=r"a recording of 1e\+308 s at 0.001 s has too many"):
        budget.sample_count(1e308, 1e-3)


@pytest.mark.parametrize("dt", [1e-320, math.nan, math.inf, -1e-4])
def test_simulate_refuses_a_dt_it_cannot_use(default_params, dt):
    """``dt`` = 1e-320 s made ``round(sample_dt / dt)`` an OverflowError."""
    with pytest.raises(mj.ProtocolError, match="dt"):
        mj.simulate("h", default_params["h"], mj.isokinetic(mj.Ramp(-27.0)), dt=dt)


@pytest.mark.skipif(not HL.is_dir(), reason=f"the Herzog & Leonard exports are not at {HL}")
def test_a_smoothing_window_longer_than_the_recording_is_refused():
    """A 1e9 s window was a moving average of 1e12 samples: a MemoryError."""
    mapping = dataclasses.replace(load_mapping(MAPPINGS / "figure7b.json"), length_smoothing_s=1e9)
    with pytest.raises(mj.DataImportError) as info:
        import_wide(HL / "Figure7B.csv", mapping)
    assert str(info.value).endswith(
        "figure7b.json: 'length_smoothing_s' is 1e+09 s, longer than the recording (13.49 s)"
    )
