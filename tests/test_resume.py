"""A fit killed mid-run and resumed gives the result of an uninterrupted run, and leaves no
partial output behind."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from test_fitting import COARSE_DT, RAMPS, synthetic

import muscle_jax as mj
from fitting import fit, make_batches
from muscle_jax import cli
from muscle_jax.datasets import load_dataset, write_dataset
from muscle_jax.params import with_values


def run(argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = cli.main(argv)
    return status, out.getvalue()


def _checkpoint_step(path) -> int:
    try:
        with np.load(path) as data:
            return int(data["n"])
    except (OSError, ValueError, KeyError, EOFError):
        return -1


def test_killed_fit_resumes_to_the_uninterrupted_result(tmp_path, default_params):
    true = default_params["mh"]
    data = tmp_path / "data"
    # Data and fit at a coarse CE step: resuming is exact at any step.
    noisy = synthetic("mh", true, ramps=RAMPS[:2], noise=0.02, seed=11, dt=COARSE_DT)
    write_dataset(noisy, data)
    start = tmp_path / "start.json"
    mj.save_params(
        with_values(true, {"T_ec": 1.3 * true.history.T_ec, "T_co": 0.7 * true.history.T_co}),
        start,
        model="mh",
    )
    args = ["fit", "--model", "mh", "--data", str(data), "--params", str(start)]
    args += ["--optimizer", "adam", "--steps", "200", "--dt", f"{COARSE_DT:g}", "--json"]

    status, stdout = run([*args, "--out", str(tmp_path / "whole")])
    assert status == 0
    whole = json.loads(stdout)

    out = tmp_path / "killed"
    checkpoint = tmp_path / ".killed.checkpoint"
    command = [sys.executable, "-m", "muscle_jax.cli", *args, "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while _checkpoint_step(checkpoint) < 5:
            assert proc.poll() is None, "the fit ended before it could be killed"
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.005)
        proc.kill()
    finally:
        proc.wait()
    killed_at = _checkpoint_step(checkpoint)
    assert 5 <= killed_at < 200
    assert not out.exists(), "a killed fit must leave no output folder"

    status, stdout = run([*args, "--out", str(out), "--resume"])
    assert status == 0
    resumed = json.loads(stdout)
    assert resumed["steps"] == whole["steps"]
    for name, value in whole["parameters"].items():
        assert resumed["parameters"][name] == pytest.approx(value, rel=1e-12, abs=0.0)
    assert resumed["loss"] == pytest.approx(whole["loss"], rel=1e-12)
    assert not checkpoint.exists(), "the checkpoint is removed once the results are written"


def test_resume_refuses_a_checkpoint_of_another_fit(tmp_path, default_params):
    true = default_params["mh"]
    data = tmp_path / "data"
    write_dataset(synthetic("mh", true, ramps=RAMPS[:1]), data)
    # A checkpoint of a fit of T_ec alone where a fit of T_ec and T_co is resumed.
    checkpoint = tmp_path / ".o.checkpoint"
    batches = make_batches(load_dataset(data), true)
    fit("mh", true, batches, ("T_ec",), steps=1, checkpoint=checkpoint)
    argv = ["fit", "--model", "mh", "--data", str(data), "--out", str(tmp_path / "o"), "--resume"]
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    assert status == 2
    assert "different fit" in err.getvalue() and str(checkpoint) in err.getvalue()


def test_resume_with_other_fixed_constants_is_refused(tmp_path, default_params):
    """``fit --resume`` with a ``--params`` whose fixed ``f_co`` differs from the interrupted
    run's is refused, naming the constant; with the same constants it resumes."""
    true = default_params["mh"]
    data = tmp_path / "data"
    write_dataset(synthetic("mh", true, ramps=RAMPS[:1]), data)
    checkpoint = tmp_path / ".o.checkpoint"
    # The checkpoint of the fit the command below makes (L-BFGS, the default), compiled as above.
    batches = make_batches(load_dataset(data), true)
    whole = fit("mh", true, batches, ("T_ec",), steps=1, checkpoint=checkpoint)
    other = tmp_path / "other.json"
    mj.save_params(with_values(true, {"f_co": 1.001 * true.history.f_co}), other, model="mh")
    argv = ["fit", "--model", "mh", "--data", str(data), "--out", str(tmp_path / "o")]
    argv += ["--free", "T_ec", "--steps", "1", "--resume", "--json"]
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        status = cli.main([*argv, "--params", str(other)])
    assert status == 2
    assert err.getvalue() == (
        f"muscle-jax: error: {checkpoint}: the checkpoint belongs to a different fit: constants "
        "differ (history.f_co); run without --resume to start afresh\n"
    )
    status, stdout = run(argv)
    assert status == 0
    assert json.loads(stdout)["parameters"] == whole.values
