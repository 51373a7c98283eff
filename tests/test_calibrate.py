"""``muscle-jax calibrate`` and :func:`fitting.pipeline.calibrate`: a two-stage pipeline on
short trials of the synthetic rat GM set, checked against :func:`fitting.fit` run by hand on
each stage, and the pipeline file's refusals."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
from pathlib import Path

import pytest

import muscle_jax as mj
from fitting import fit, make_batches
from fitting.pipeline import PipelineError, calibrate, load_pipeline, parse_pipeline
from muscle_jax import cli
from muscle_jax.cli import calibrate as calibrate_command
from muscle_jax.cli.calibrate import report_text
from muscle_jax.cli.options import REFERENCE_DATA
from muscle_jax.datasets import load_dataset, select_trials
from muscle_jax.models import Params
from muscle_jax.params import params_to_values, with_values
from muscle_jax.status import SolverStatus

DT = 1e-3
STEPS = 15
#: Stage 1 (H) fits the activation on one isometric trial, stage 2 (MH) the eccentric history
#: amplitude on a stretch and a shortening.
PIPELINE = {
    "model": "mh",
    "params": "start.json",
    "dt_s": DT,
    "stages": [
        {
            "name": "activation",
            "model": "h",
            "trials": "m1_isometric",
            "free": ["tau_rise", "tau_decay"],
            "steps": STEPS,
        },
        {
            "name": "history",
            "trials": "m1_ramp_8,m1_ramp_-27",
            "free": {"mh": ["h_ec"], "ed": ["xi_ec"]},
            "steps": STEPS,
        },
    ],
}
#: How far the start is from the generating constants (factor).
OFF = {"tau_rise": 1.4, "tau_decay": 0.7, "h_ec": 0.7}


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def truth():
    """The constants the rat GM set was generated with (MH, Table 1 on rat_gm)."""
    return mj.load_params("mh_table1", model="mh")


@pytest.fixture(scope="module")
def folder(tmp_path_factory, truth):
    """A folder with the pipeline file and its starting constants, off the generating ones."""
    path = tmp_path_factory.mktemp("pipeline")
    values = params_to_values(truth)
    mj.save_params(
        with_values(truth, {k: f * values[k] for k, f in OFF.items()}),
        path / "start.json",
        model="mh",
    )
    (path / "pipeline.json").write_text(json.dumps(PIPELINE))
    return path


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(REFERENCE_DATA)


@pytest.fixture(scope="module")
def result(folder, dataset):
    lines: list[str] = []
    res = calibrate(load_pipeline(folder / "pipeline.json"), dataset, progress=lines.append)
    return res, lines


def by_hand(model, params, dataset, trials, free):
    """One stage as ``muscle-jax fit`` runs it."""
    data = select_trials(dataset, trials)
    return fit(model, params, make_batches(data, params), free, steps=STEPS, dt=DT)


def test_stage_one_fits_from_the_start_towards_the_generating_constants(
    result, folder, dataset, truth
):
    res, _ = result
    start = mj.load_params(folder / "start.json", model="h")
    stage = res.stages[0].result
    hand = by_hand("h", start, dataset, ["m1_isometric"], ["tau_rise", "tau_decay"])
    assert stage.values == pytest.approx(hand.values, rel=1e-9)
    # H at 1 ms has its own minimum, off the MH constants made at 0.1 ms: a fit started at the
    # generating constants finds the same point as the stage did from 40 % away.
    generating = Params(truth.muscle, start.history)
    optimum = by_hand("h", generating, dataset, ["m1_isometric"], ["tau_rise", "tau_decay"])
    assert stage.converged and optimum.converged
    assert stage.values == pytest.approx(optimum.values, rel=1e-6)
    for name in ("tau_rise", "tau_decay"):
        true, begun = getattr(truth.muscle, name), getattr(start.muscle, name)
        assert abs(stage.values[name] - true) < abs(begun - true)


def test_stage_two_starts_from_stage_one(result, folder, dataset):
    res, _ = result
    first, second = res.stages
    base = mj.load_params(folder / "start.json", model="mh")
    for name, value in first.result.values.items():
        assert second.start[name] == value != getattr(base.muscle, name)
    assert second.start["h_ec"] == base.history.h_ec
    start = with_values(base, first.result.values)
    hand = by_hand("mh", start, dataset, ["m1_ramp_8", "m1_ramp_-27"], ["h_ec"])
    assert second.result.values == pytest.approx(hand.values, rel=1e-9)
    final = params_to_values(with_values(start, hand.values))
    assert params_to_values(res.params) == pytest.approx(final, rel=1e-9)


def test_history_constants_are_kept_aside_during_an_h_stage(result, folder):
    res, _ = result
    base = mj.load_params(folder / "start.json", model="mh")
    kept = {k: v for k, v in base.history._asdict().items() if k != "h_ec"}
    assert {k: v for k, v in res.params.history._asdict().items() if k != "h_ec"} == kept


def test_progress_names_each_stage(result):
    _, lines = result
    assert [line.split(":")[0] for line in lines] == [
        "stage 1/2 activation",
        "stage 1/2 activation",
        "stage 2/2 history",
        "stage 2/2 history",
    ]


def test_cli_writes_what_the_library_returns(result, folder, tmp_path):
    res, _ = result
    out = tmp_path / "cal"
    argv = ["calibrate", str(folder / "pipeline.json"), "--out", str(out), "--json"]
    status, stdout, stderr = run(argv)
    assert status == 0, stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["params.json", "calibration.json", "report.md", "calibration.png"]
    )
    doc = json.loads(stdout)
    assert doc == json.loads((out / "calibration.json").read_text())
    written = mj.load_params(out / "params.json", model="mh")
    assert params_to_values(written) == pytest.approx(params_to_values(res.params), rel=1e-9)
    for stage, ran in zip(doc["stages"], res.stages, strict=True):
        assert stage["values"] == pytest.approx(ran.result.values, rel=1e-9)
        assert stage["start"] == {n: ran.start[n] for n in ran.free}
        assert stage["solver"]["converged"] is True
    assert doc["rmse_N"] == pytest.approx(res.stages[-1].result.rmse_N, rel=1e-9)
    report = (out / "report.md").read_text()
    assert "## Stage 1: activation" in report and "## Stage 2: history" in report
    assert report == report_text(doc)
    skipped = {**doc, "stages": [doc["stages"][0], {"name": "history", "skipped": "no h entry"}]}
    assert "## Stage 2: history\n\nSkipped: no h entry." in report_text(skipped)
    assert "stage 2/2 history" in stderr


def test_an_unsolved_stage_is_refused_and_nothing_written(result, folder, tmp_path, monkeypatch):
    res, _ = result
    first, second = res.stages
    failed = SolverStatus(False, 1, "trial m1_ramp_8", 0.125, 0.5, False)
    unsolved = dataclasses.replace(second, result=second.result._replace(solver=failed))
    stand_in = dataclasses.replace(res, stages=(first, unsolved))
    monkeypatch.setattr(calibrate_command, "calibrate", lambda *args, **kwargs: stand_in)
    out = tmp_path / "cal"
    status, stdout, stderr = run(["calibrate", str(folder / "pipeline.json"), "--out", str(out)])
    assert status == 2 and stdout == "" and len(stderr.splitlines()) == 1
    assert stderr.startswith(
        "muscle-jax: error: nothing written: stage 'history': trial m1_ramp_8: the CE-SEE force "
        "balance is not solved at t = 0.125 s"
    )
    assert not out.exists()


def test_model_h_skips_the_history_stage_and_says_so(result, folder, dataset):
    res, _ = result
    lines: list[str] = []
    pipeline = load_pipeline(folder / "pipeline.json")
    h = calibrate(pipeline, dataset, model="h", progress=lines.append)
    assert lines[-1].startswith("stage 2/2 history: skipped: model 'h' has no constants for it")
    assert h.stages[1].result is None and h.stages[1].skipped
    assert h.final is h.stages[0]
    assert h.params.muscle == res.stages[0].result.params.muscle


def edited(change):
    doc = copy.deepcopy(PIPELINE)
    change(doc)
    return doc


REFUSALS = {
    "unknown key": (lambda d: d.update(steps=3), "unknown key(s) ['steps']"),
    "unknown stage key": (
        lambda d: d["stages"][0].update(frees=["F_o"]),
        "stage 1 ('activation'): unknown key(s) ['frees']",
    ),
    "unknown constant": (
        lambda d: d["stages"][0].update(free=["tau_rise", "T_ec"]),
        "unknown constant(s) ['T_ec'] for model 'h'",
    ),
    "a fitted constant freed again": (
        lambda d: d["stages"][1]["free"].update(mh=["h_ec", "tau_rise"]),
        "frees tau_rise, which stage 'activation' fitted",
    ),
    "refit of a constant no stage fitted": (
        lambda d: d["stages"][1].update(refit=["h_ec"]),
        "'refit' names h_ec",
    ),
    "no trial matching": (
        lambda d: d["stages"][1].update(trials="m1_ramp_8,hl44"),
        "stage 2 ('history'): select_trials: no trial has the id or role ['hl44']",
    ),
    "a constant a subject sets": (
        lambda d: d["stages"][0].update(free=["F_o"]),
        "cannot fit F_o: subject 'm1' of trial 'm1_isometric' sets it in the manifest",
    ),
    "no stages": (lambda d: d.update(stages=[]), "'stages' must be a non-empty list"),
    "empty free": (
        lambda d: d["stages"][0].update(free=[]),
        "'free' is empty",
    ),
    "a starting set of another model": (
        lambda d: d.update(params="mh_table1"),
        "built-in set 'mh_table1': a set for model 'mh', not 'ed'",
    ),
    "no free constants for the model": (
        lambda d: d["stages"][1]["free"].pop("ed"),
        "stage 2 ('history'): 'free' gives no constants for model 'ed'",
    ),
}


#: The refusals of a run with ``--model ed``.
FOR_ED = ("a starting set of another model", "no free constants for the model")


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_refusals_are_one_line_exit_2_and_write_nothing(case, folder, tmp_path):
    change, message = REFUSALS[case]
    path = tmp_path / "pipeline.json"
    path.write_text(json.dumps(edited(change)))
    (tmp_path / "start.json").write_text((folder / "start.json").read_text())
    out = tmp_path / "out"
    model = ["--model", "ed"] if case in FOR_ED else []
    status, stdout, stderr = run(["calibrate", str(path), "--out", str(out), *model])
    assert status == 2
    assert stdout == "" and len(stderr.splitlines()) == 1
    assert message in stderr
    assert not out.exists()


def test_a_stage_may_refit_what_it_lists():
    doc = edited(lambda d: d["stages"][1].update(free=["h_ec", "tau_rise"], refit=["tau_rise"]))
    pipeline = parse_pipeline(doc, folder=Path("."))
    assert pipeline.stages[1].refit == ("tau_rise",)
    with pytest.raises(PipelineError, match="which stage 'activation' fitted"):
        parse_pipeline(edited(lambda d: d["stages"][1].update(free=["h_ec", "tau_rise"])))
