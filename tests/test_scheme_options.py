"""The integration scheme of fitting: ``fitting.fit(scheme=...)`` (the loss it minimises and the
loss it reports are those of that scheme, recomputed here with :func:`fitting.loss.weighted_loss`),
a pipeline file's ``"scheme"`` key, and ``--scheme`` of ``fit``, ``calibrate``, ``predict`` and
``compare`` reaching the simulations (recorded where :mod:`fitting.loss` calls
:func:`muscle_jax.sweep`) on a tiny synthetic dataset."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj
from fitting import compare as compare_lib
from fitting import fit, make_batches
from fitting import loss as loss_module
from fitting.loss import weighted_loss
from fitting.pipeline import PipelineError, check_pipeline, load_pipeline, parse_pipeline
from muscle_jax import cli
from muscle_jax.datasets import select_trials
from muscle_jax.errors import MuscleJaxError
from muscle_jax.params import params_document, with_values

DT = 1e-3
#: The shipped pipeline files.
PIPELINES = Path(__file__).resolve().parents[1] / "data" / "pipelines"
#: 0.137 s trials: a length no other test uses, so that every compiled function of the fits
#: below is traced here (where the recorder sees its scheme) rather than taken from JAX's cache.
SAMPLES = 137
#: One MH stage freeing the eccentric history amplitude.
PIPELINE = {
    "model": "mh",
    "params": "mh_table1",
    "dt_s": DT,
    "stages": [
        {
            "name": "history",
            "trials": "stretch",
            "free": {"mh": ["h_ec"]},
            "optimizer": "lm",
            "steps": 2,
        }
    ],
}


def _trial(tid: str, change: float, truth) -> mj.Trial:
    """A trial stimulated from 0.01 s, stretched by ``change`` mm from 0.05 s at 40 mm/s (or
    isometric), its force MH's at dt 1 ms."""
    t = np.arange(SAMPLES) * DT
    length = 46.0 - change + np.clip((t - 0.05) * 40.0, 0.0, change)
    protocol = mj.make_protocol(t, length, (t >= 0.01).astype(float))
    force = np.asarray(mj.simulate("mh", truth, protocol, dt=DT).F)
    kind = "stretch" if change else "isometric"
    return mj.Trial(tid, None, protocol, force, {"kind": kind, "role": kind})


@pytest.fixture(scope="module")
def truth():
    return mj.load_params("mh_table1", model="mh")


@pytest.fixture(scope="module")
def folder(tmp_path_factory, truth):
    """Two datasets (train: iso_a, stretch_a; test: iso_b, stretch_b) and the pipeline file."""
    root = tmp_path_factory.mktemp("schemes")
    for name, ids in (("train", ("iso_a", "stretch_a")), ("test", ("iso_b", "stretch_b"))):
        trials = (_trial(ids[0], 0.0, truth), _trial(ids[1], 1.0, truth))
        dataset = mj.Dataset("rat medial gastrocnemius", None, "test", True, {}, trials)
        mj.write_dataset(dataset, root / name)
    (root / "pipeline.json").write_text(json.dumps(PIPELINE))
    return root


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture
def reached(monkeypatch):
    """The scheme of the first simulation a command asks :mod:`fitting.loss` for; that call
    stops the command (exit 2), before anything is fitted or written."""
    schemes: list[str] = []

    def stop(*args, **kwargs):
        schemes.append(kwargs["scheme"])
        raise MuscleJaxError("stopped before simulating")

    monkeypatch.setattr(loss_module, "sweep", stop)
    return schemes


def test_fit_minimises_and_reports_the_loss_of_its_scheme(folder, truth):
    """The first loss of the history and the fitted loss are those of the scheme asked for,
    recomputed independently, and differ from backward Euler's (so the check can fail)."""
    data = select_trials(mj.load_dataset(folder / "train"), ["stretch"])
    start = with_values(truth, {"h_ec": 0.8 * truth.history.h_ec})
    batches = make_batches(data, start)
    result = fit("mh", start, batches, ["h_ec"], optimizer="lm", steps=2, dt=DT, scheme="sdirk2")
    fitted = {"h_ec": result.values["h_ec"]}
    for values, reported in (({}, result.loss_history[0]), (fitted, result.loss)):
        sdirk2 = float(weighted_loss("mh", start, batches, values, dt=DT, scheme="sdirk2"))
        euler = float(weighted_loss("mh", start, batches, values, dt=DT))
        assert reported == pytest.approx(sdirk2, rel=1e-9)
        assert abs(reported - euler) > 1e-6 * euler


def test_fit_refuses_an_unknown_scheme_in_one_line(folder, truth):
    data = mj.load_dataset(folder / "train")
    with pytest.raises(mj.ProtocolError, match=r"^unknown scheme 'rk4'; choose one of \[.*\]$"):
        fit("mh", truth, make_batches(data, truth), ["h_ec"], scheme="rk4")


def test_pipeline_scheme_key_defaults_to_backward_euler():
    assert parse_pipeline(PIPELINE).scheme == "backward_euler"
    assert parse_pipeline({**PIPELINE, "scheme": "sdirk2"}).scheme == "sdirk2"


@pytest.mark.parametrize("scheme", ["rk4", 2, None])
def test_pipeline_refuses_a_scheme_it_does_not_know(scheme):
    with pytest.raises(PipelineError) as caught:
        parse_pipeline({**PIPELINE, "scheme": scheme}, source="p.json")
    message = str(caught.value)
    assert message == (
        f"p.json: 'scheme' must be one of ['backward_euler', 'sdirk2'], got {scheme!r}"
    )


def test_fit_scheme_reaches_the_simulation(folder, tmp_path, reached):
    argv = ["fit", "--model", "mh", "--data", str(folder / "train"), "--free", "h_ec"]
    argv += ["--steps", "2", "--out", str(tmp_path / "fit")]
    assert run([*argv, "--scheme", "sdirk2"])[0] == 2
    assert run(argv)[0] == 2
    assert reached == ["sdirk2", "backward_euler"]
    status, _, stderr = run([*argv, "--scheme", "rk4"])
    assert status == 2 and "invalid choice: 'rk4'" in stderr
    assert not (tmp_path / "fit").exists()


def test_calibrate_takes_the_pipelines_scheme_unless_given(folder, tmp_path, reached):
    path = tmp_path / "pipeline.json"
    path.write_text(json.dumps({**PIPELINE, "scheme": "sdirk2"}))
    argv = ["calibrate", "--data", str(folder / "train"), "--out", str(tmp_path / "cal")]
    assert run([*argv, str(path)])[0] == 2
    assert run([*argv, str(path), "--scheme", "backward_euler"])[0] == 2
    assert run([*argv, str(folder / "pipeline.json")])[0] == 2
    assert run([*argv, str(folder / "pipeline.json"), "--scheme", "sdirk2"])[0] == 2
    assert reached == ["sdirk2", "backward_euler", "backward_euler", "sdirk2"]
    assert not (tmp_path / "cal").exists()


def test_calibrate_refuses_a_pipeline_with_an_unknown_scheme(folder, tmp_path):
    path = tmp_path / "pipeline.json"
    bad = copy.deepcopy(PIPELINE) | {"scheme": "bdf2"}
    path.write_text(json.dumps(bad))
    out = tmp_path / "cal"
    status, stdout, stderr = run(
        ["calibrate", str(path), "--data", str(folder / "train"), "--out", str(out)]
    )
    assert status == 2 and stdout == "" and len(stderr.splitlines()) == 1
    assert "'scheme' must be one of ['backward_euler', 'sdirk2'], got 'bdf2'" in stderr
    assert not out.exists()


def test_predict_takes_the_scheme_its_params_were_fitted_with(folder, tmp_path, reached, truth):
    fitted = tmp_path / "params.json"
    fitted.write_text(
        params_document(truth, name="params", model="mh", provenance={"scheme": "sdirk2"})
    )
    argv = ["predict", "--model", "mh", "--data", str(folder / "test")]
    argv += ["--out", str(tmp_path / "pred")]
    assert run([*argv, "--params", str(fitted)])[0] == 2
    status, _, stderr = run([*argv, "--params", str(fitted), "--scheme", "backward_euler"])
    assert status == 2
    assert "was fitted with scheme sdirk2; with --scheme backward_euler the RMSE" in stderr
    assert run([*argv, "--scheme", "sdirk2"])[0] == 2
    assert run(argv)[0] == 2
    assert reached == ["sdirk2", "backward_euler", "sdirk2", "backward_euler"]
    assert not (tmp_path / "pred").exists()


def test_predict_refuses_a_recorded_scheme_it_does_not_know(folder, tmp_path, truth):
    fitted = tmp_path / "params.json"
    fitted.write_text(
        params_document(truth, name="params", model="mh", provenance={"scheme": "rk4"})
    )
    argv = ["predict", "--model", "mh", "--data", str(folder / "test"), "--params", str(fitted)]
    status, stdout, stderr = run([*argv, "--out", str(tmp_path / "pred")])
    assert status == 2 and stdout == "" and len(stderr.splitlines()) == 1
    assert "its provenance records the scheme 'rk4'" in stderr


def test_compare_takes_the_pipelines_scheme_unless_given(folder, tmp_path, reached):
    path = tmp_path / "pipeline.json"
    path.write_text(json.dumps({**PIPELINE, "scheme": "sdirk2"}))
    argv = ["compare", "--train", str(folder / "train"), "--test", str(folder / "test")]
    argv += ["--models", "mh", "--out", str(tmp_path / "cmp")]
    assert run([*argv, "--pipeline", str(path)])[0] == 2
    assert run([*argv, "--pipeline", str(path), "--scheme", "backward_euler"])[0] == 2
    assert run([*argv, "--pipeline", str(folder / "pipeline.json")])[0] == 2
    assert reached == ["sdirk2", "backward_euler", "backward_euler"]
    assert not (tmp_path / "cmp").exists()


def test_compare_predicts_with_the_pipelines_scheme(folder, monkeypatch):
    """The held-out trials are simulated with the scheme the calibration used."""
    seen: list[str] = []

    def recorded(model, params, data, dt, mesh=None, scheme="backward_euler"):
        seen.append(scheme)
        raise MuscleJaxError("stopped before simulating")

    pipeline = dataclasses.replace(parse_pipeline(PIPELINE), scheme="sdirk2")
    train, test = mj.load_dataset(folder / "train"), mj.load_dataset(folder / "test")
    calibration = compare_lib.calibrate(pipeline, train, model="mh")
    monkeypatch.setattr(compare_lib, "calibrate", lambda *args, **kwargs: calibration)
    monkeypatch.setattr(compare_lib, "predict_trials", recorded)
    with pytest.raises(MuscleJaxError, match="stopped"):
        compare_lib.compare_models(pipeline, [compare_lib.Fold("test", train, test)], ["mh"])
    assert seen == ["sdirk2"]


def test_the_shipped_pipelines_parse_with_their_schemes():
    shipped = load_pipeline(PIPELINES / "cat_soleus.json")
    fast = load_pipeline(PIPELINES / "cat_soleus_fast.json")
    assert (shipped.scheme, shipped.dt_s) == ("backward_euler", 1e-3)
    assert (fast.scheme, fast.dt_s) == ("sdirk2", 1e-2)
    assert [s.optimizer for s in fast.stages] == ["lbfgs", "lm"]
    # the same stages, trials and MH constants as the shipped file
    for a, b in zip(shipped.stages, fast.stages, strict=True):
        assert (a.name, a.trials, a.free_for("mh")) == (b.name, b.trials, b.free_for("mh"))
    with pytest.raises(PipelineError, match="'free' gives no constants for model 'ed'"):
        check_pipeline(fast, "ed")
