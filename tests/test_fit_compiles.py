"""A second fit of the same shape compiles nothing: not the loss and its gradient (L-BFGS), not the
Levenberg-Marquardt step, not the final evaluation with its Gauss-Newton uncertainty, whatever the
start, the data and the trial ids."""

import jax
import numpy as np
import pytest

import muscle_jax as mj
from fitting import fit, make_batches
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.params import with_values

#: A coarse step: the test is about compilation, not accuracy.
DT = 1e-3
FREE = ("T_ec", "T_co")
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"

_compiles: list[str] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **kw: _compiles.append(event) if event == COMPILE_EVENT else None
)


def _dataset(params, tag, velocities):
    ramps = [mj.Ramp(v, duration=0.05) for v in velocities]
    t_end = max(r.t_end for r in ramps)
    traces = mj.isokinetic_sweep("mh", params, ramps, dt=DT).traces
    trials = tuple(
        Trial(f"{tag}{i}", None, mj.isokinetic(r, t_end=t_end), np.asarray(traces.F[i]), {})
        for i, r in enumerate(ramps)
    )
    return Dataset("rat GM", 30.0, "simulated in the test", True, {}, trials)


def _fit(true, data, factor, optimizer):
    start = with_values(true, {n: factor * float(getattr(true.history, n)) for n in FREE})
    return fit("mh", start, make_batches(data, start), FREE, optimizer=optimizer, steps=2, dt=DT)


@pytest.mark.parametrize("optimizer", ["lbfgs", "lm"])
def test_second_fit_of_the_same_shape_compiles_nothing(default_params, optimizer):
    true = default_params["mh"]
    first, second = _dataset(true, "a", (-27.0, 8.0)), _dataset(true, "b", (-40.0, 5.0))
    _compiles.clear()
    _fit(true, first, 1.2, optimizer)
    assert _compiles, "the first fit must compile (or the counter counts nothing)"
    _compiles.clear()
    result = _fit(true, second, 0.7, optimizer)
    assert _compiles == [], f"{len(_compiles)} compilations in the second fit"
    assert set(result.per_trial_rmse_N) == {"b0", "b1"}
    assert np.isfinite(result.loss) and all(np.isfinite(list(result.uncertainty.stderr.values())))
