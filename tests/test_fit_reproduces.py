"""A fit's own output reproduces it: ``predict`` on a fit's ``params.json``, the same data and
the same ``--dt`` gives the fit's RMSE; a free constant that a subject overrides is refused; a
fit removes exactly the checkpoint files it wrote.

The fits take two Adam steps of one constant on two short trials (one of a subject that
overrides a fixed element constant) at a coarse step, so that they compile quickly."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from types import SimpleNamespace

import numpy as np
import pytest

import fitting.optimize
import muscle_jax as mj
from fitting import recipes
from muscle_jax import cli
from muscle_jax.cli.predict import time_step
from muscle_jax.datasets import Dataset, Trial, write_dataset

DT = 5e-4
FREE = {"h": "fv_k", "mh": "T_ec", "ed": "xi_ec"}
SUBJECTS = {"m1": {"l_oce": 14.0}}


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def data(tmp_path_factory, default_params):
    """Three short trials with made-up forces; ``t0`` and ``t1`` of subject ``m1``."""
    trials = []
    for i, velocity in enumerate((8.0, -20.0, 4.0)):
        ramp = mj.Ramp(velocity, duration=0.03, start=0.02, after=0.02, stim_on=0.01)
        protocol = mj.isokinetic(ramp, muscle=default_params["mh"].muscle)
        force = (4.0 + i) * (1.0 - np.exp(-np.linspace(0.0, 5.0, len(protocol.time))))
        info = {"kind": "isokinetic", "velocity_mm_s": velocity, "after_s": ramp.after}
        trials.append(Trial(f"t{i}", "m1" if i < 2 else None, protocol, force, info))
    folder = tmp_path_factory.mktemp("data") / "tiny"
    write_dataset(Dataset("rat GM", 30.0, "made up", True, SUBJECTS, tuple(trials)), folder)
    return folder


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
def test_predict_on_a_fits_params_gives_the_fits_rmse(model, data, tmp_path):
    # A glob pattern in --out: the clean-up once removed other runs' checkpoints that match it.
    other = tmp_path / ".r1.checkpoint"
    other.write_bytes(b"another run's")
    out = tmp_path / "r[12]"
    argv = ["fit", "--model", model, "--data", str(data), "--trials", "t2,t0"]
    argv += ["--free", FREE[model], "--optimizer", "adam", "--steps", "2", "--dt", f"{DT:g}"]
    status, stdout, stderr = run([*argv, "--out", str(out), "--json"])
    assert status == 0, stderr
    fitted = json.loads(stdout)
    assert other.read_bytes() == b"another run's"
    assert not (tmp_path / ".r[12].checkpoint").exists()
    provenance = json.loads((out / "params.json").read_text())["provenance"]
    assert provenance["dt_s"] == DT and provenance["trials"] == ["t0", "t2"]
    assert fitted["trials"] == ["t0", "t2"]
    predict = ["predict", "--model", model, "--params", str(out / "params.json")]
    predict += ["--data", str(data), "--trials", ",".join(provenance["trials"]), "--json"]
    # With the fit's --dt, and without --dt (the step params.json records).
    for extra in (["--dt", f"{DT:g}"], []):
        status, stdout, stderr = run([*predict, *extra, "--out", str(tmp_path / "p"), "--force"])
        assert status == 0 and stderr == ""
        predicted = json.loads(stdout)
        assert predicted["dt_s"] == DT
        assert predicted["rmse_N"] == pytest.approx(fitted["rmse_N"], rel=1e-9, abs=0.0)
        for trial, rmse in fitted["per_trial_rmse_N"].items():
            assert predicted["per_trial_rmse_N"][trial] == pytest.approx(rmse, rel=1e-9, abs=0.0)


def test_a_free_constant_a_subject_sets_is_refused(data, tmp_path):
    argv = ["fit", "--model", "mh", "--data", str(data), "--free", "T_ec,l_oce"]
    status, stdout, stderr = run([*argv, "--out", str(tmp_path / "o")])
    assert status == 2 and stdout == ""
    assert stderr.strip().splitlines() == [
        "muscle-jax: error: cannot fit l_oce: subject(s) 'm1' of the dataset set it, and a "
        "subject's value would replace the fitted one when its constants are used; remove l_oce "
        "from those subjects in the manifest, or fit only trials of subjects that do not set it "
        "(--trials)"
    ]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 cut short", b"not a checkpoint"])
def test_resume_from_a_file_that_is_no_checkpoint_exits_2(data, tmp_path, content):
    checkpoint = tmp_path / ".o.checkpoint"
    checkpoint.write_bytes(content)
    argv = ["fit", "--model", "mh", "--data", str(data), "--out", str(tmp_path / "o"), "--resume"]
    status, stdout, stderr = run(argv)
    assert (status, stdout) == (2, "")
    assert stderr == (
        f"muscle-jax: error: {checkpoint}: not a usable fit checkpoint (empty, truncated or not "
        "written by a fit); run without --resume to start afresh\n"
    )


def test_predicts_step_is_the_fits_unless_given(tmp_path, capsys):
    path = tmp_path / "params.json"
    mj.save_params(mj.load_params(None, model="mh"), path, model="mh", provenance={"dt_s": DT})
    assert time_step(argparse.Namespace(params=str(path), dt=None)) == DT
    assert time_step(argparse.Namespace(params=None, dt=None)) == mj.DEFAULT_DT
    assert time_step(argparse.Namespace(params="mh_table1", dt=None)) == mj.DEFAULT_DT
    assert capsys.readouterr().err == ""
    assert time_step(argparse.Namespace(params=str(path), dt=1e-3)) == 1e-3
    assert capsys.readouterr().err == (
        f"muscle-jax: warning: --params {path} was fitted at dt 0.0005 s; at --dt 0.001 s the "
        "RMSE is not the fit's\n"
    )


def test_a_recipe_checkpoints_to_the_files_it_names(monkeypatch, tmp_path, default_params):
    """The stage checkpoints :func:`fitting.recipes.run_recipe` passes to each stage's fit are
    the files :func:`fitting.recipes.stage_checkpoints` names (what the command removes)."""
    used = []

    def stage_fit(model, params, batches, free, *, checkpoint, **options):
        used.append(checkpoint)
        return SimpleNamespace(params=params, converged=True, steps=0, seconds=0.0, message="")

    monkeypatch.setattr(fitting.optimize, "fit", stage_fit)
    monkeypatch.setattr(fitting.optimize, "evaluate", lambda *args, **options: None)
    protocol = mj.isokinetic(mj.Ramp(8.0, after=0.4))
    force = np.zeros(len(protocol.time))
    stretch = {"kind": "isokinetic", "velocity_mm_s": 8.0, "after_s": 0.4}
    trials = (
        Trial("creep", None, protocol, force, {"role": "isometric_long"}),
        Trial("stretch", None, protocol, force, stretch),
    )
    dataset = Dataset("rat GM", 30.0, "made up", True, {}, trials)
    checkpoint = tmp_path / ".o.checkpoint"
    recipes.run_recipe("mh", default_params["mh"], dataset, dt=DT, checkpoint=checkpoint)
    assert used == recipes.stage_checkpoints("mh", checkpoint)
    assert [p.name for p in used] == [".o.checkpoint.stage0", ".o.checkpoint.stage1"]
