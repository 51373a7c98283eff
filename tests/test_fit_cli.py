"""``muscle-jax fit`` end to end on a small dataset, and the fit on the built-in reference set."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from test_fitting import RAMPS, synthetic

import muscle_jax as mj
from fitting import fit, make_batches
from muscle_jax import cli
from muscle_jax.datasets import load_dataset, write_dataset
from muscle_jax.params import with_values

FIT_FIELDS = {
    "model",
    "free",
    "parameters",
    "stderr",
    "correlation",
    "loss",
    "rmse_N",
    "per_trial_rmse_N",
    "n_samples",
    "converged",
    "steps",
    "seconds",
    "data",
}


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory, default_params):
    """Two noisy MH trials written in the dataset format."""
    folder = tmp_path_factory.mktemp("data") / "small"
    data = synthetic("mh", default_params["mh"], ramps=RAMPS[:2], noise=0.02, seed=5)
    write_dataset(data, folder)
    return folder


@pytest.fixture(scope="module")
def start_file(tmp_path_factory, default_params):
    """An MH parameter file 30 % off the generating T_ec and T_co."""
    path = tmp_path_factory.mktemp("params") / "start.json"
    p = default_params["mh"]
    off = with_values(p, {"T_ec": 1.3 * p.history.T_ec, "T_co": 0.7 * p.history.T_co})
    mj.save_params(off, path, model="mh")
    return path


def test_fit_writes_three_files_and_the_json(small_dataset, start_file, tmp_path, default_params):
    out = tmp_path / "fit"
    args = ["fit", "--model", "mh", "--data", str(small_dataset), "--params", str(start_file)]
    status, stdout, _ = run([*args, "--out", str(out), "--json"])
    assert status == 0
    doc = json.loads(stdout)
    assert set(doc) >= FIT_FIELDS
    assert doc == json.loads((out / "fit.json").read_text())
    assert doc["free"] == ["T_ec", "T_co"] and doc["converged"] is True
    true = default_params["mh"].history
    for name in ("T_ec", "T_co"):
        se = doc["stderr"][name]
        assert abs(doc["parameters"][name] - getattr(true, name)) < 3 * se
    assert doc["n_samples"] == 351 + 351
    assert set(doc["per_trial_rmse_N"]) == {"t0", "t1"}
    assert doc["rmse_N"] == pytest.approx(0.02, rel=0.2)
    assert np.asarray(doc["correlation"]).shape == (2, 2)
    fitted = mj.load_params(out / "params.json", model="mh")
    assert fitted.history.T_ec == pytest.approx(doc["parameters"]["T_ec"])
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The output folder is not overwritten without --force.
    status, _, stderr = run([*args, "--out", str(out), "--steps", "1"])
    assert status == 2 and "--force" in stderr


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--free", "T_xx"], "unknown constant"),
        (["--recipe", "paper", "--free", "T_ec"], "exclude each other"),
        (["--steps", "0"], "at least 1"),
        (["--data", "/nonexistent/folder"], "not a dataset folder"),
        (["--trials", "t0,nope"], "no trial has the id or role ['nope']"),
    ],
)
def test_fit_bad_input_exits_2(extra, message, small_dataset, tmp_path):
    argv = ["fit", "--model", "mh", "--data", str(small_dataset), "--out", str(tmp_path / "o")]
    status, stdout, stderr = run([*argv, *extra])
    assert status == 2 and stdout == ""
    assert message in stderr and len(stderr.strip().splitlines()) == 1


def test_fit_on_chosen_trials(small_dataset, start_file, tmp_path):
    """``--trials`` fits the named trials only, and fit.json says which."""
    out = tmp_path / "fit-t1"
    argv = ["fit", "--model", "mh", "--data", str(small_dataset), "--params", str(start_file)]
    status, stdout, _ = run(
        [*argv, "--trials", "t1", "--free", "T_ec", "--out", str(out), "--json"]
    )
    assert status == 0
    doc = json.loads(stdout)
    assert set(doc["per_trial_rmse_N"]) == {"t1"} and doc["n_samples"] == 351
    assert doc["trials"] == ["t1"]


def test_no_paper_recipe_for_hill(small_dataset, tmp_path):
    argv = ["fit", "--model", "h", "--recipe", "paper", "--data", str(small_dataset)]
    status, _, stderr = run([*argv, "--out", str(tmp_path / "o")])
    assert status == 2 and "no procedure" in stderr


def test_reference_set_fit_covers_the_generating_values(default_params):
    """On the noisy built-in reference set, from a start 30 % off, the generating MH constants lie
    within 3 standard errors of the fitted ones."""
    data = load_dataset(Path(cli.REFERENCE_DATA))
    true = default_params["mh"]
    start = with_values(true, {"T_ec": 1.3 * true.history.T_ec, "T_co": 0.7 * true.history.T_co})
    result = fit("mh", start, make_batches(data, start), ("T_ec", "T_co"), steps=50)
    assert result.converged
    for name in ("T_ec", "T_co"):
        se = result.uncertainty.stderr[name]
        assert 0 < se < 0.01 * abs(getattr(true.history, name))
        assert abs(result.values[name] - getattr(true.history, name)) < 3 * se
    assert result.uncertainty.residual_sd == pytest.approx(0.02, rel=0.05)


def test_predict_compares_given_constants_with_the_data(small_dataset, tmp_path, default_params):
    """``muscle-jax predict``: the RMSE per trial of the generating constants is the noise, and
    equals the RMSE of a direct simulation of each trial."""
    out = tmp_path / "predict"
    argv = ["predict", "--model", "mh", "--data", str(small_dataset), "--out", str(out)]
    status, stdout, _ = run([*argv, "--json"])
    assert status == 0
    doc = json.loads(stdout)
    assert doc == json.loads((out / "predict.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == ["predict.json", "predict.png"]
    data = load_dataset(small_dataset)
    for trial in data.trials:
        trace = mj.simulate("mh", default_params["mh"], trial.protocol)
        direct = np.sqrt(np.mean((np.asarray(trace.F) - trial.force) ** 2))
        assert doc["per_trial_rmse_N"][trial.id] == pytest.approx(direct, rel=1e-9)
    assert doc["rmse_N"] == pytest.approx(0.02, rel=0.2)
    status, _, stderr = run([*argv, "--trials", "nope"])
    assert status == 2 and "no trial has the id or role" in stderr
