"""Starting constants from the recordings (:mod:`fitting.start`): for a muscle no built-in set
describes, the rat medial gastrocnemius scaled to its trials. Checked on an H muscle made from
``rat_gm`` with known factors (lengths x 2, force x 3) against what those factors imply, and
the PEE estimate against the generating Eq 2; a named muscle keeps its set; and the refusal."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import muscle_jax as mj
from fitting.compare import default_pipeline
from fitting.pipeline import PipelineError, start_params
from fitting.start import REFERENCE, starting_constants
from muscle_jax.elements import optimum_mtc_length, pee_force
from muscle_jax.params import with_values

LENGTH, FORCE = 2.0, 3.0
DT = 1e-3


@pytest.fixture(scope="module")
def muscle():
    """``rat_gm`` with every length times :data:`LENGTH` and every force times :data:`FORCE`:
    Eq 1's ``s`` such that the SEE stretch at ``F_o`` scales with the lengths, Eq 2's ``r`` over
    the length factor and ``p`` times the force factor."""
    ref = mj.load_params(REFERENCE, model="h")
    m = ref.muscle
    values = {
        "F_o": m.F_o * FORCE,
        "l_oce": m.l_oce * LENGTH,
        "l_osee": m.l_osee * LENGTH,
        "see_s": m.see_s * FORCE / LENGTH**m.see_u,
        "pee_p": m.pee_p * FORCE,
        "pee_r": m.pee_r / LENGTH,
    }
    return with_values(ref, values)


def _trial(tid, params, length, stim, kind):
    t = np.arange(length.size) * DT
    protocol = mj.make_protocol(t, length, stim)
    force = np.asarray(mj.simulate("h", params, protocol, dt=DT).F)
    return mj.Trial(tid, None, protocol, force, {"kind": kind, "role": kind})


@pytest.fixture(scope="module")
def dataset(muscle):
    """A tetanus at the optimum MTC length (rest 0-0.1 s, stimulated 0.1-0.5 s, 0.3 s of
    relaxation), a stretch from there, and a passive ramp of 10 % beyond it."""
    L = float(optimum_mtc_length(muscle.muscle))
    n = 800
    t = np.arange(n) * DT
    stim = ((t >= 0.1) & (t < 0.5)).astype(float)
    ramp = L + np.clip((t - 0.3) * 20.0, 0.0, 2.0)
    passive = L + np.linspace(0.0, 0.1 * L, n)
    trials = (
        _trial("iso", muscle, np.full(n, L), stim, "isometric"),
        _trial("stretch", muscle, ramp, stim, "stretch"),
        _trial("passive", muscle, passive, np.zeros(n), "passive"),
    )
    return mj.Dataset("an unnamed muscle", None, "test", True, {}, trials)


def test_scaled_start_recovers_the_factors(muscle, dataset):
    start = starting_constants(dataset)
    ref = mj.load_params(REFERENCE, model="h").muscle
    m = muscle.muscle
    assert start.params == REFERENCE
    assert set(start.sources) == set(start.values)
    # the plateau is F_o + F_pee; the rest force F_pee + Q_min F_o F_i, so the active force is
    # F_o less the resting active state's share (Q_min = 0.005)
    assert start.values["F_o"] == pytest.approx(m.F_o, rel=0.01)
    assert start.values["l_oce"] == pytest.approx(ref.l_oce * LENGTH, rel=1e-3)
    assert start.values["l_osee"] == pytest.approx(ref.l_osee * LENGTH, rel=1e-3)
    stretch = (start.values["F_o"] / start.values["see_s"]) ** (1 / m.see_u)
    assert stretch / start.values["l_osee"] == pytest.approx(
        (ref.F_o / ref.see_s) ** (1 / ref.see_u) / ref.l_osee, rel=1e-9
    )
    # Eq 2 with the estimate against the generating Eq 2 over the passive ramp
    passive = dataset.trials[2].protocol.l_m
    estimate = m._replace(pee_p=start.values["pee_p"], pee_r=start.values["pee_r"])
    error = np.abs(np.asarray(pee_force(estimate, passive)) - np.asarray(pee_force(m, passive)))
    assert error.max() < 0.01 * m.F_o
    # the force lags the activation, so 63 % of it comes no sooner than tau_rise
    assert m.tau_rise <= start.values["tau_rise"] < 5 * m.tau_rise
    assert m.tau_decay * 0.5 < start.values["tau_decay"] < 5 * m.tau_decay


def test_the_default_pipeline_starts_there(dataset):
    pipeline = default_pipeline(dataset)
    start = starting_constants(dataset)
    assert pipeline.start == start.values and pipeline.start_summary == start.summary
    params = start_params(pipeline, "mh")
    assert params.muscle.F_o == start.values["F_o"]
    assert params.muscle.l_oce == start.values["l_oce"]
    assert params.history == mj.load_params(None, model="mh").history
    named = default_pipeline(dataset, params="rat_gm")
    assert named.start == {} and named.params == "rat_gm"


def test_a_named_muscle_starts_from_its_set(dataset):
    start = starting_constants(dataclasses.replace(dataset, muscle="cat soleus, left leg"))
    assert start.params == "cat_soleus" and start.values == {}


def test_no_active_force_is_refused(dataset):
    passive = dataclasses.replace(dataset, trials=dataset.trials[2:])
    with pytest.raises(PipelineError, match="no trial of muscle 'an unnamed muscle' has an active"):
        starting_constants(passive)


def test_lengths_that_are_no_mtc_length_are_refused(dataset):
    """A length channel recorded from zero (a lever's travel, no offset) makes a muscle of a few
    millimetres: refused, not fitted."""

    def shifted(trial):
        l_m = np.asarray(trial.protocol.l_m) - float(trial.protocol.l_m[0]) + 1.0
        protocol = mj.make_protocol(trial.protocol.time, l_m, trial.protocol.stimulation)
        return dataclasses.replace(trial, protocol=protocol)

    lever = dataclasses.replace(dataset, trials=tuple(map(shifted, dataset.trials)))
    with pytest.raises(PipelineError, match=r"outside the span of all muscles \(5-500 mm\)"):
        starting_constants(lever)
