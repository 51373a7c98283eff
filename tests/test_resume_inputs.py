"""A resumed fit is the same fit: a checkpoint is continued only with the same model, constants
(fixed ones too), data, options and code, and an unreadable checkpoint is refused in one line;
a free element constant that a subject overrides is refused.

Every fit here is an Adam fit of MH's ``T_ec`` on one short ramp at a coarse step, interrupted
after its first step, so that one compiled loss serves all of them; resuming refuses before any
simulation."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from fitting import checkpoints, fit, make_batches
from fitting.checkpoints import CheckpointError, differences, fingerprint
from fitting.loss import check_free_overrides
from fitting.transforms import make_transform
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.elements import Muscle
from muscle_jax.params import params_to_values, with_values

DT = 1e-3
FREE = ("T_ec",)
RAMP = mj.Ramp(8.0, duration=0.03, start=0.02, after=0.02, stim_on=0.01, relaxation=0.0)
PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)


def _dataset(params, subjects=None, trial_subject=None) -> Dataset:
    """Two trials of the ramp with made-up forces (the fits here take one step: the forces need
    not be the model's)."""
    protocol = mj.isokinetic(RAMP, muscle=params.muscle)
    force = 2.0 + np.sin(np.linspace(0.0, 3.0, len(protocol.time)))
    trials = tuple(
        Trial(f"t{i}", trial_subject, protocol, (1.0 + 0.1 * i) * force, {}) for i in range(2)
    )
    return Dataset("rat GM", 30.0, "made up in the test", True, subjects or {}, trials)


def _interrupt(step, loss):
    raise KeyboardInterrupt


def _fit(params, batches, checkpoint, *, resume, **options):
    options = {"optimizer": "adam", "steps": 5, "dt": DT} | options
    return fit("mh", params, batches, FREE, checkpoint=checkpoint, resume=resume, **options)


@pytest.fixture(scope="module")
def start(default_params):
    p = default_params["mh"]
    return with_values(p, {"T_ec": 1.2 * p.history.T_ec})


@pytest.fixture(scope="module")
def interrupted(start, tmp_path_factory):
    """A checkpoint written after the first step of the fit of :func:`_fit` from ``start``."""
    path = tmp_path_factory.mktemp("checkpoint") / "fit.checkpoint"
    batches = make_batches(_dataset(start), start)
    with pytest.raises(KeyboardInterrupt):
        _fit(start, batches, path, resume=False, progress=_interrupt)
    return path


def _refusal(start, checkpoint, params=None, data=None, **options) -> str:
    params = start if params is None else params
    batches = make_batches(_dataset(start) if data is None else data, params)
    with pytest.raises(CheckpointError) as info:
        _fit(params, batches, checkpoint, resume=True, **options)
    message = str(info.value)
    assert "\n" not in message and str(checkpoint) in message
    return message


def test_a_changed_fixed_constant_is_refused(start, interrupted):
    # f_co is fixed in this fit; before the fingerprint held every constant, the fit resumed.
    changed = with_values(start, {"f_co": 1.01 * start.history.f_co})
    message = _refusal(start, interrupted, params=changed)
    assert "different fit: constants differ (history.f_co)" in message


def test_changed_data_are_refused(start, interrupted):
    data = _dataset(start)
    t0 = data.trials[0]
    force = t0.force.copy()
    force[5] += 1e-6
    stronger = dataclasses.replace(
        data, trials=(dataclasses.replace(t0, force=force), *data.trials[1:])
    )
    assert "different fit: data differ;" in _refusal(start, interrupted, data=stronger)
    renamed = dataclasses.replace(
        data, trials=(dataclasses.replace(t0, id="other"), *data.trials[1:])
    )
    assert "different fit: data differ;" in _refusal(start, interrupted, data=renamed)


def test_changed_options_and_code_are_refused(start, interrupted, monkeypatch):
    message = _refusal(start, interrupted, steps=6, seed=1)
    assert "options differ (seed, steps)" in message
    monkeypatch.setattr(checkpoints, "code_version", lambda: "0.0.0 elsewhere")
    assert "code differs (" in _refusal(start, interrupted)


@pytest.mark.parametrize("keep", [0, 1, 100, -1])
def test_a_truncated_or_empty_checkpoint_is_refused(start, interrupted, tmp_path, keep):
    path = tmp_path / "cut.checkpoint"
    whole = interrupted.read_bytes()
    path.write_bytes(whole[: keep if keep >= 0 else len(whole) - 1])
    assert "not a usable fit checkpoint" in _refusal(start, path)


@PROPERTY
@given(data=st.data())
def test_any_change_of_any_constant_is_refused(start, interrupted, data):
    values = params_to_values(start)
    name = data.draw(st.sampled_from(sorted(values)), label="constant")
    rel = data.draw(st.floats(1e-9, 0.5) | st.floats(-0.5, -1e-9), label="relative change")
    old = values[name]
    new = old * (1.0 + rel) if old != 0 else rel
    changed = with_values(start, {name: new})
    where = "muscle" if name in Muscle._fields else "history"
    assert f"constants differ ({where}.{name})" in _refusal(start, interrupted, params=changed)


@PROPERTY
@given(data=st.data())
def test_a_truncated_or_garbage_checkpoint_is_always_refused(start, interrupted, data):
    whole = interrupted.read_bytes()
    keep = data.draw(st.integers(0, len(whole) - 1), label="bytes kept")
    garbage = data.draw(st.binary(min_size=1, max_size=64), label="garbage")
    path = interrupted.with_name("cut.checkpoint")
    path.write_bytes(data.draw(st.sampled_from([whole[:keep], garbage]), label="file"))
    assert "not a usable fit checkpoint" in _refusal(start, path)


def _fingerprint_of(params, batches, options=None):
    transform = make_transform(FREE, [params.history.T_ec])
    Z0 = transform.to_z([params.history.T_ec])[None, :]
    return fingerprint("mh", params, batches, transform, Z0, options or {"steps": 5})


def _perturbed(leaf, index, rel):
    a = np.array(leaf, dtype=float)
    flat = a.reshape(-1)
    k = index % flat.size
    flat[k] = flat[k] * (1.0 + rel) if flat[k] != 0 else rel
    return a


@PROPERTY
@given(data=st.data())
def test_the_fingerprint_tells_every_leaf_apart(start, data):
    batches = make_batches(_dataset(start), start)
    base = _fingerprint_of(start, batches)
    rel = data.draw(st.floats(1e-12, 1.0) | st.floats(-1.0, -1e-12), label="relative change")
    # A constant: named in what differs.
    leaves = jax.tree_util.tree_flatten_with_path(start)[0]
    i = data.draw(st.integers(0, len(leaves) - 1), label="constant")
    new = [_perturbed(x, 0, rel) if j == i else x for j, (_, x) in enumerate(leaves)]
    params = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(start), new)
    name = jax.tree_util.keystr(leaves[i][0], simple=True, separator=".")
    changed = _fingerprint_of(params, make_batches(_dataset(start), params))
    assert f"constants differ ({name})" in differences(base, changed)
    # A data array (times, lengths, stimulation, forces, masks, weights, scales): any element.
    b = batches[0]
    fields = {
        "time": lambda x: dataclasses.replace(b.protocols, time=x),
        "l_m": lambda x: dataclasses.replace(b.protocols, l_m=x),
        "stimulation": lambda x: dataclasses.replace(b.protocols, stimulation=x),
    }
    field = data.draw(
        st.sampled_from(["time", "l_m", "stimulation", "force", "mask", "weights", "scale"]),
        label="data field",
    )
    index = data.draw(st.integers(0, 10**6), label="element")
    if field in fields:
        leaf = getattr(b.protocols, field)
        changed = dataclasses.replace(b, protocols=fields[field](_perturbed(leaf, index, rel)))
    else:
        changed = dataclasses.replace(b, **{field: _perturbed(getattr(b, field), index, rel)})
    assert differences(base, _fingerprint_of(start, [changed])) == ["data differ"]
    # An option.
    options = {"steps": 5, "dt": DT, "gtol": 1e-9}
    key = data.draw(st.sampled_from(sorted(options)), label="option")
    other = options | {key: options[key] * (1.0 + rel)}
    assert differences(
        _fingerprint_of(start, batches, options), _fingerprint_of(start, batches, other)
    ) == [f"options differ ({key})"]


def test_a_changed_subject_override_is_refused(start, tmp_path):
    subjects = {"m1": {"l_oce": 14.0}}
    path = tmp_path / "fit.checkpoint"
    data = _dataset(start, subjects, "m1")
    with pytest.raises(KeyboardInterrupt):
        _fit(start, make_batches(data, start), path, resume=False, progress=_interrupt)
    other = dataclasses.replace(data, subjects={"m1": {"l_oce": 14.1}})
    message = _refusal(start, path, data=other)
    assert "fit: constants differ (muscle.l_oce[t0], muscle.l_oce[t1]); run without" in message


@PROPERTY
@given(data=st.data())
def test_a_free_element_constant_a_subject_sets_is_refused(start, data):
    names = sorted(Muscle._fields)
    overridden = data.draw(st.sets(st.sampled_from(names), min_size=1, max_size=3), label="set")
    free = data.draw(st.sampled_from(sorted(overridden)), label="free")
    values = params_to_values(start)
    subjects = {"m2": {n: values[n] for n in overridden}, "m1": {}}
    dataset = _dataset(start, subjects, "m2")
    batches = make_batches(dataset, start)
    with pytest.raises(mj.MuscleJaxError) as info:
        fit("mh", start, batches, ("T_ec", free), steps=1, dt=DT)
    assert str(info.value).startswith(f"cannot fit {free}: subject(s) 'm2' of the dataset set it")
    # Constants no subject sets are not refused.
    check_free_overrides(batches, ["T_ec", *(n for n in names if n not in overridden)])
