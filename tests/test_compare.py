"""``muscle-jax compare`` and :mod:`fitting.compare`: every model calibrated by a tiny pipeline
on short synthetic MH trials and scored on held-out ones, checked against the written trace CSV
(RMSE, AIC, BIC and the history measure recomputed here), against
:func:`fitting.pipeline.calibrate` run by hand and an independent simulation, and the
refusals."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import math
import sys
from collections import defaultdict

import numpy as np
import pytest

import muscle_jax as mj
from fitting import compare as compare_lib
from fitting.compare import (
    default_pipeline,
    default_split,
    paired_tests,
    reference_trial,
    split,
    trial_kind,
)
from fitting.pipeline import PipelineError, calibrate, load_pipeline
from muscle_jax import cli
from muscle_jax.datasets import model_protocol
from muscle_jax.params import params_to_values, save_params, with_values
from muscle_jax.status import SolverStatus

DT = 1e-3
WINDOW = 0.04
#: Stimulation 0.05-0.25 s of 0.3 s trials, all ending at L_END (mm).
L_END = 46.0
STIM = (0.05, 0.25)
#: One constant per stage for every model (k = 2), two Adam steps each: the scores are checked
#: against the calibration run by hand, not against the generating constants.
PIPELINE = {
    "model": "mh",
    "params": "start.json",
    "dt_s": DT,
    "stages": [
        {
            "name": "elements",
            "model": "h",
            "trials": "isometric",
            "free": ["tau_rise"],
            "optimizer": "adam",
            "steps": 2,
        },
        {
            "name": "history",
            "trials": "isometric,stretch,shortening",
            "free": {"h": ["fv_b_ec"], "mh": ["h_ec"], "mh_permanent": ["p_ec"], "ed": ["A"]},
            "optimizer": "adam",
            "steps": 2,
        },
    ],
}
TRAIN = ("iso_a", "stretch_10", "short_10")
TEST = ("iso_b", "stretch_20", "short_20")


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


def _trial(tid: str, speed: float, change: float, rng, truth) -> mj.Trial:
    """A 0.3 s trial ending at :data:`L_END`: isometric (``change`` 0) or a ramp of ``change``
    mm at ``speed`` mm/s from 0.1 s, simulated with MH at 0.1 ms plus 0.01 N noise."""
    t = np.arange(300) * DT
    length = np.full(t.size, L_END - change)
    if change:
        ramp = np.clip((t - 0.1) * speed, 0.0, abs(change))
        length = L_END - change + np.sign(change) * ramp
    stim = ((t >= STIM[0]) & (t < STIM[1])).astype(float)
    protocol = mj.make_protocol(t, length, stim)
    force = np.asarray(mj.simulate("mh", truth, protocol, dt=1e-4).F)
    kind = "isometric" if not change else "stretch" if change > 0 else "shortening"
    info = {"kind": kind, "role": kind}
    if change:
        info["speed_mm_s"] = speed
    return mj.Trial(tid, None, protocol, force + rng.normal(0.0, 0.01, t.size), info)


@pytest.fixture(scope="module")
def truth():
    return mj.load_params("mh_table1", model="mh")


@pytest.fixture(scope="module")
def data(tmp_path_factory, truth):
    """Training and held-out datasets (written), the pipeline file and its starting set."""
    rng = np.random.default_rng(1)
    trials = {
        "iso_a": _trial("iso_a", 0, 0.0, rng, truth),
        "stretch_10": _trial("stretch_10", 10.0, 1.0, rng, truth),
        "short_10": _trial("short_10", 10.0, -1.0, rng, truth),
        "iso_b": _trial("iso_b", 0, 0.0, rng, truth),
        "stretch_20": _trial("stretch_20", 20.0, 1.0, rng, truth),
        "short_20": _trial("short_20", 20.0, -1.0, rng, truth),
    }
    root = tmp_path_factory.mktemp("compare")
    whole = mj.Dataset(
        "rat medial gastrocnemius",
        None,
        "test",
        True,
        {},
        tuple(trials.values()),
        generator={"model": "mh"},
    )
    for name, ids in (("train", TRAIN), ("test", TEST)):
        mj.write_dataset(
            dataclasses.replace(whole, trials=tuple(trials[i] for i in ids)), root / name
        )
    mj.write_dataset(whole, root / "whole")
    # an H set: it serves every model, with MH's and ED's default history constants
    elements = mj.load_params("mh_table1", model="h")
    start = with_values(elements, {"tau_rise": 1.3 * truth.muscle.tau_rise})
    save_params(start, root / "start.json", model="h")
    (root / "pipeline.json").write_text(json.dumps(PIPELINE))
    return root


@pytest.fixture(scope="module")
def compared(data):
    out = data / "out"
    argv = ["compare", "--train", str(data / "train"), "--test", str(data / "test")]
    argv += ["--pipeline", str(data / "pipeline.json"), "--window", str(WINDOW)]
    status, stdout, stderr = run([*argv, "--out", str(out), "--json"])
    assert status == 0, stderr
    return json.loads(stdout), out, stderr


def _traces(out):
    """traces.csv by (model, trial): time (s), stimulated, measured and predicted force (N)."""
    rows = defaultdict(list)
    with open(out / "traces.csv", newline="") as f:
        for r in csv.DictReader(f):
            rows[(r["model"], r["trial"])].append(
                [
                    float(r["time_s"]),
                    int(r["stimulated"]),
                    float(r["measured_N"]),
                    float(r["predicted_N"]),
                ]
            )
    return {k: np.asarray(v) for k, v in rows.items()}


def test_json_contract_and_files(compared):
    doc, out, stderr = compared
    assert set(doc["models"]) == {"h", "mh", "mh_permanent", "ed"}
    for scores in doc["models"].values():
        assert {"rmse_N", "rmse_stimulated_N", "aic", "bic", "n_free", "history_error_N"} <= set(
            scores
        )
    assert len(doc["trials"]) == 4 * len(TEST)
    for row in doc["trials"]:
        assert {
            "id",
            "model",
            "rmse_N",
            "rmse_stimulated_N",
            "history_measured_N",
            "history_predicted_N",
        } <= set(row)
    assert json.loads((out / "compare.json").read_text()) == doc
    for name in (
        "report.md",
        "models.csv",
        "trials.csv",
        "tests.csv",
        "traces.png",
        "residuals.png",
        "history.png",
        "params-mh_permanent.json",
    ):
        assert (out / name).is_file(), name
    report = (out / "report.md").read_text()
    assert "made by MH" in report and "noise floor" in report
    assert "Wilcoxon signed-rank test needs at least 6 paired held-out trials" in report
    # one progress line as each stage of each model starts and ends; the elements stage, the
    # same for every model, is fitted once
    lines = stderr.splitlines()
    assert sum(line.startswith("mh_permanent: stage") for line in lines) == 4
    assert sum("the same fit made for an earlier model" in line for line in lines) == 3


def test_only_held_out_trials_are_scored(compared):
    doc, out, _ = compared
    assert {r["id"] for r in doc["trials"]} == set(TEST)
    assert {k[1] for k in _traces(out)} == set(TEST)


def test_rmse_aic_bic_from_the_trace_csv(compared):
    doc, out, _ = compared
    traces = _traces(out)
    for row in doc["trials"]:
        t = traces[(row["model"], row["id"])]
        assert row["rmse_N"] == pytest.approx(np.sqrt(np.mean((t[:, 2] - t[:, 3]) ** 2)), rel=1e-9)
        on = t[:, 1] == 1
        assert row["rmse_stimulated_N"] == pytest.approx(
            np.sqrt(np.mean((t[on, 2] - t[on, 3]) ** 2)), rel=1e-9
        )
    for model, scores in doc["models"].items():
        err = np.concatenate([traces[(model, i)][:, 2] - traces[(model, i)][:, 3] for i in TEST])
        n, rss, k = err.size, float(np.sum(err**2)), 2  # one free constant per stage
        assert scores["n_free"] == k
        assert scores["rmse_N"] == pytest.approx(math.sqrt(rss / n), rel=1e-9)
        assert scores["aic"] == pytest.approx(n * math.log(rss / n) + 2 * k, rel=1e-9)
        assert scores["bic"] == pytest.approx(n * math.log(rss / n) + k * math.log(n), rel=1e-9)


def test_history_measure_from_the_trace_csv(compared):
    doc, out, _ = compared
    traces = _traces(out)

    def level(t, column):
        on = t[:, 1] == 1
        t_off = t[on, 0][-1]
        return np.mean(t[on & (t[:, 0] > t_off - WINDOW), column])

    errors = defaultdict(list)
    for row in doc["trials"]:
        if row["id"] == "iso_b":
            assert row["history_measured_N"] is None
            continue
        t, ref = traces[(row["model"], row["id"])], traces[(row["model"], "iso_b")]
        assert row["reference"] == "iso_b"
        measured, predicted = level(t, 2) - level(ref, 2), level(t, 3) - level(ref, 3)
        assert row["history_measured_N"] == pytest.approx(measured, rel=1e-9)
        assert row["history_predicted_N"] == pytest.approx(predicted, rel=1e-9)
        errors[row["model"]].append(abs(predicted - measured))
    # a stretch enhances, a shortening depresses
    measured = {r["id"]: r["history_measured_N"] for r in doc["trials"] if r["model"] == "mh"}
    assert measured["stretch_20"] > 0 > measured["short_20"]
    for model, scores in doc["models"].items():
        assert scores["history_error_N"] == pytest.approx(np.mean(errors[model]), rel=1e-9)


def test_mh_equals_calibrate_by_hand_and_an_independent_simulation(compared, data):
    doc, _, _ = compared
    train, test = mj.load_dataset(data / "train"), mj.load_dataset(data / "test")
    result = calibrate(load_pipeline(data / "pipeline.json"), train, model="mh")
    written = mj.load_params(compared[1] / "params-mh.json", model="mh")
    assert params_to_values(written) == pytest.approx(params_to_values(result.params), rel=1e-12)
    rows = {r["id"]: r for r in doc["trials"] if r["model"] == "mh"}
    err = []
    for trial in test.trials:
        force = np.asarray(mj.simulate("mh", result.params, model_protocol(trial), dt=DT).F)
        err.append(force - trial.force)
        rmse = np.sqrt(np.mean((force - trial.force) ** 2))
        assert rows[trial.id]["rmse_N"] == pytest.approx(rmse, rel=1e-6)
    assert doc["models"]["mh"]["rmse_N"] == pytest.approx(
        np.sqrt(np.mean(np.concatenate(err) ** 2)), rel=1e-6
    )


def test_each_calibration_stage_and_its_convergence_are_reported(compared, data):
    """Two Adam steps per stage do not converge: compare.json lists every stage as the
    calibration run by hand ends it, report.md and stderr say which stopped short."""
    doc, out, stderr = compared
    train = mj.load_dataset(data / "train")
    expected = []
    for model in ("h", "mh", "mh_permanent", "ed"):
        result = calibrate(load_pipeline(data / "pipeline.json"), train, model=model)
        for stage in result.stages:
            fit = stage.result
            expected.append((model, stage.name, fit.steps, fit.converged, fit.message))
    rows = [
        (r["model"], r["stage"], r["steps"], r["converged"], r["message"])
        for r in doc["calibration"]
    ]
    assert rows == expected
    for r in doc["calibration"]:
        assert r["fold"] == "test" and r["rmse_N"] > 0 and r["seconds"] >= 0
    missed = [f"test: {m} {s!r}" for m, s, _, converged, _ in expected if not converged]
    assert missed  # the check below can fail
    report = (out / "report.md").read_text()
    assert f"**Not converged:** {'; '.join(missed)}." in report
    (warning,) = [line for line in stderr.splitlines() if "warning" in line]
    assert warning.startswith(
        f"muscle-jax: warning: {len(missed)} calibration stage(s) stopped without converging "
        f"({'; '.join(missed)})"
    )


def test_an_unsolved_prediction_is_refused_and_nothing_written(data, tmp_path, monkeypatch):
    real = compare_lib.predict_trials
    unsolved = SolverStatus(False, 1, "trial stretch_20", 0.125, 0.5, False)

    def failing(*args, **kwargs):
        return dataclasses.replace(real(*args, **kwargs), status=unsolved)

    monkeypatch.setattr(compare_lib, "predict_trials", failing)
    out = tmp_path / "cmp"
    argv = ["compare", "--train", str(data / "train"), "--test", str(data / "test"), "--models"]
    argv += ["h", "--pipeline", str(data / "pipeline.json"), "--out", str(out)]
    status, stdout, stderr = run(argv)
    errors = [line for line in stderr.splitlines() if not line.startswith("h: stage")]
    assert status == 2 and stdout == "" and len(errors) == 1
    assert errors[0].startswith(
        "muscle-jax: error: nothing written: h: prediction of the held-out trials: trial "
        "stretch_20: the CE-SEE force balance is not solved at t = 0.125 s"
    )
    assert not out.exists()


def test_an_unsolved_stage_stops_the_comparison(data, tmp_path, monkeypatch):
    real = compare_lib.calibrate
    unsolved = SolverStatus(False, 1, "trial iso_a", 0.1, 0.5, False)

    def failing(*args, stage_done=None, **kwargs):
        def done(stage):
            if stage.result is not None:
                stage = dataclasses.replace(stage, result=stage.result._replace(solver=unsolved))
            stage_done(stage)

        return real(*args, stage_done=done, **kwargs)

    monkeypatch.setattr(compare_lib, "calibrate", failing)
    out = tmp_path / "cmp"
    argv = ["compare", "--train", str(data / "train"), "--test", str(data / "test"), "--models"]
    argv += ["h,mh", "--pipeline", str(data / "pipeline.json"), "--out", str(out)]
    status, stdout, stderr = run(argv)
    lines = stderr.splitlines()
    # stopped after the first stage of the first model, nothing written
    assert status == 2 and stdout == "" and len(lines) == 3
    assert lines[-1].startswith(
        "muscle-jax: error: nothing written: h: stage 'elements': trial iso_a: the CE-SEE force "
        "balance is not solved at t = 0.1 s"
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--split", "colour"], "--split colour: no trial has that field"),
        (["--split", "speed=5"], "no trial has speed = 5"),
        (["--split", "speed", "--train", "TRAIN"], "not both"),
    ],
)
def test_bad_split_is_one_line_exit_2(data, tmp_path, argv, message):
    out = tmp_path / "cmp"
    argv = [str(data / "train") if a == "TRAIN" else a for a in argv]
    status, stdout, stderr = run(
        ["compare", "--data", str(data / "whole"), *argv, "--out", str(out)]
    )
    assert status == 2 and stdout == "" and len(stderr.splitlines()) == 1
    assert message in stderr
    assert not out.exists()


def test_split_holds_out_a_group_and_keeps_fieldless_trials_for_training(data):
    whole = mj.load_dataset(data / "whole")
    (fold,) = split(whole, "speed=20")
    assert {t.id for t in fold.test.trials} == {"stretch_20", "short_20"}
    assert {t.id for t in fold.train.trials} == {"iso_a", "stretch_10", "short_10", "iso_b"}
    folds = split(whole, "speed")
    assert [f.name for f in folds] == ["speed=10", "speed=20"]
    for f in folds:
        assert not {t.id for t in f.train.trials} & {t.id for t in f.test.trials}
    kinds = {t.id: trial_kind(t) for t in whole.trials}
    assert kinds == {
        "iso_a": "isometric",
        "stretch_10": "stretch",
        "short_10": "shortening",
        "iso_b": "isometric",
        "stretch_20": "stretch",
        "short_20": "shortening",
    }
    trials = {t.id: t for t in whole.trials}
    assert reference_trial(trials["stretch_20"], [trials["iso_a"]]) is trials["iso_a"]
    assert reference_trial(trials["iso_a"], whole.trials) is None


def test_default_split_takes_the_first_field_that_leaves_history_on_both_sides(data):
    whole = mj.load_dataset(data / "whole")
    assert default_split(whole) == "speed"

    def relabelled(trial):
        if "speed_mm_s" not in trial.info:
            return trial
        amplitude = 1.0 if trial.id.endswith("10") else 2.0
        info = {**trial.info, "speed_mm_s": 10.0, "amplitude_mm": amplitude}
        return dataclasses.replace(trial, info=info)

    one_speed = dataclasses.replace(whole, trials=tuple(map(relabelled, whole.trials)))
    assert default_split(one_speed) == "amplitude"
    # one stretch only: every split leaves a fold with no history to train on or to hold out
    few = dataclasses.replace(
        whole, trials=tuple(t for t in whole.trials if t.id in ("iso_a", "iso_b", "stretch_10"))
    )
    with pytest.raises(compare_lib.CompareError, match=r"no field of .* splits the trials"):
        default_split(few)


def test_paired_tests_need_scipy_and_enough_trials(monkeypatch):
    rmse = {"mh": [1.0, 2.0, 3.0, 4.0, 5.0, 6.5], "ed": [1.5, 2.1, 3.3, 4.4, 5.2, 7.0]}
    from scipy import stats

    done = paired_tests(rmse)
    assert done["wilcoxon"][0]["p"] == pytest.approx(stats.wilcoxon(rmse["mh"], rmse["ed"]).pvalue)
    tukey = stats.tukey_hsd(rmse["mh"], rmse["ed"])
    assert done["tukey_hsd"][0]["p"] == pytest.approx(tukey.pvalue[0, 1])
    few = paired_tests({m: v[:5] for m, v in rmse.items()})
    assert few["wilcoxon"] == [] and "at least 6" in few["notes"][0]
    monkeypatch.setitem(sys.modules, "scipy", None)
    assert paired_tests(rmse) == {
        "available": False,
        "why": "the paired tests need SciPy: pip install muscle-jax[stats]",
    }


def test_predict_gives_the_same_history_measure_and_traces(compared, data, tmp_path):
    doc, out, _ = compared
    argv = ["predict", "--model", "mh", "--params", str(out / "params-mh.json"), "--data"]
    argv += [str(data / "test"), "--window", str(WINDOW), "--traces", "--dt", str(DT)]
    status, stdout, stderr = run([*argv, "--out", str(tmp_path / "p"), "--json"])
    assert status == 0, stderr
    predicted = json.loads(stdout)
    rows = {r["id"]: r for r in doc["trials"] if r["model"] == "mh"}
    for tid, h in predicted["history"].items():
        assert h["reference"] == rows[tid]["reference"]
        if rows[tid]["history_measured_N"] is None:
            assert "measured_N" not in h
            continue
        assert h["measured_N"] == pytest.approx(rows[tid]["history_measured_N"], rel=1e-9)
        assert h["predicted_N"] == pytest.approx(rows[tid]["history_predicted_N"], rel=1e-9)
    with open(tmp_path / "p" / "traces.csv", newline="") as f:
        samples = defaultdict(list)
        for r in csv.DictReader(f):
            samples[r["trial"]].append(float(r["predicted_N"]) - float(r["measured_N"]))
    for tid, err in samples.items():
        rmse = np.sqrt(np.mean(np.square(err)))
        assert predicted["per_trial_rmse_N"][tid] == pytest.approx(rmse, rel=1e-9)
        assert rows[tid]["rmse_N"] == pytest.approx(rmse, rel=1e-9)


def test_default_pipeline_follows_the_trial_kinds(data):
    whole = mj.load_dataset(data / "whole")
    pipeline = default_pipeline(whole)
    elements, history = pipeline.stages
    assert elements.model == "h" and set(elements.trials) == {"iso_a", "iso_b"}
    assert elements.free == ("F_o", "l_osee", "tau_rise", "tau_decay")  # no passive trial
    assert set(history.trials) == {t.id for t in whole.trials}
    assert history.free == {
        "ed": ("A", "B", "C", "D"),
        "mh": ("h_ec", "f_ec", "T_ec", "h_co", "f_co", "T_co"),
        "mh_permanent": ("h_ec", "T_ec", "p_ec", "h_co", "T_co", "p_co"),
        "h": ("fv_c_ec",),
    }
    # the trials' muscle names the rat_gm set: it starts from that, unchanged
    assert pipeline.dt_s == DT and pipeline.params == "rat_gm" and pipeline.start == {}
    shortening = dataclasses.replace(
        whole, trials=tuple(t for t in whole.trials if trial_kind(t) != "stretch")
    )
    assert "h" not in default_pipeline(shortening).stages[1].free  # H is skipped there
    isometric = dataclasses.replace(
        whole, trials=tuple(t for t in whole.trials if trial_kind(t) == "isometric")
    )
    with pytest.raises(PipelineError, match="none shows the history constants"):
        default_pipeline(isometric)
