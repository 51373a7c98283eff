"""``muscle-jax predict`` writes the analysis of the measured and of the predicted force side by
side (analysis.csv, analysis.json, an overlaid loop plot per work loop), checked against an
independent path: ``mj.simulate`` of each trial's model protocol, then ``analyze_workloop`` or
``isometric_timing`` on that force directly.

The dataset is tiny and synthetic (``write_dataset``): a 4 Hz work loop of the rat GM at 1 kHz
(3 cycles), a twitch from one recorded pulse, and an isometric trial that no analysis takes, all
of 751 samples (one bucket, one compilation); the H model at ``dt`` = 1 ms (one step per
sample). The direct analyses read the dataset as written (its CSV rounds the columns).
"""

import csv
import dataclasses
import json

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.activation import excitation_gate
from muscle_jax.analysis.predicted import compare, measured_analyses
from muscle_jax.analysis.timing import DEFAULT_RELAXING, DEFAULT_RISING, isometric_timing
from muscle_jax.analysis.workloop import analyze_workloop
from muscle_jax.cli import main
from muscle_jax.elements import optimum_mtc_length

FREQUENCY_HZ, FS, DT = 4.0, 1000.0, 1e-3
#: Samples of every trial: 3 cycles of the work loop.
N = int(3 * FS / FREQUENCY_HZ) + 1
PARAMS = mj.load_params("rat_gm", model="h")
L_OPT = float(optimum_mtc_length(PARAMS.muscle))


def _workloop() -> mj.Trial:
    """3 cycles of ``L_opt + 1 mm sin(2 pi f t)``, stimulated (a gate) for a quarter of each
    cycle from 20 % of it; the "measured" force an analytic loop, not a simulation."""
    t = np.arange(N) / FS
    length = L_OPT + np.sin(2 * np.pi * FREQUENCY_HZ * t)
    stim = (((FREQUENCY_HZ * t - 0.2) % 1.0) < 0.25).astype(float)
    force = 3.0 + 2.0 * np.sin(2 * np.pi * FREQUENCY_HZ * t + 1.0)
    info = {"kind": "workloop", "frequency_Hz": FREQUENCY_HZ}
    return mj.Trial("wl", None, mj.make_protocol(t, length, stim), force, info)


def _twitch() -> mj.Trial:
    """Isometric at ``L_opt`` with one recorded pulse (one sample) at 50 ms; the "measured"
    force a smooth bump after it."""
    t = np.arange(N) / FS
    stim = np.zeros_like(t)
    stim[50] = 1.0
    x = np.clip((t - 0.05) / 0.02, 0.0, None)
    force = 0.2 + 4.0 * x * np.exp(-x)
    info = {"kind": "twitch", "stimulation": "pulses", "excitation_s": 0.01}
    return mj.Trial("tw", None, mj.make_protocol(t, np.full_like(t, L_OPT), stim), force, info)


def _isometric() -> mj.Trial:
    t = np.arange(N) / FS
    stim = ((t >= 0.05) & (t < 0.15)).astype(float)
    force = 0.2 + 5.0 * stim
    protocol = mj.make_protocol(t, np.full_like(t, L_OPT), stim)
    return mj.Trial("iso", None, protocol, force, {"kind": "isometric"})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    trials = (_workloop(), _twitch(), _isometric())
    ds = mj.Dataset("rat medial gastrocnemius", None, "test", True, {}, trials)
    return mj.write_dataset(ds, tmp_path_factory.mktemp("data") / "ds")


@pytest.fixture(scope="module")
def trials(dataset):
    """The trials by id as loaded back from the dataset folder."""
    return {t.id: t for t in mj.load_dataset(dataset).trials}


@pytest.fixture(scope="module")
def independent(trials):
    """Per trial id, the H model's force by ``mj.simulate`` of the trial as recorded, the
    twitch's pulse turned into its 10 ms gate here (not by ``model_protocol``)."""
    out = {}
    for trial in (trials["wl"], trials["tw"]):
        p = trial.protocol
        stim = p.stimulation
        if trial.info.get("stimulation") == "pulses":
            stim = excitation_gate(stim, p.sample_dt, trial.info["excitation_s"])
        protocol = mj.make_protocol(p.time, p.l_m, stim)
        out[trial.id] = np.asarray(mj.simulate("h", PARAMS, protocol, dt=DT).F)
    return out


def _predict(capsys, dataset, out, *options):
    argv = ["predict", "--model", "h", "--params", "rat_gm", "--data", str(dataset)]
    rc = main([*argv, "--dt", str(DT), "--out", str(out), *options])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return captured.out


def _rows(out):
    with open(out / "analysis.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize(
    ("definition", "convention", "cycles"),
    [("lo", "workloopr", None), ("t2t", "closed", "2-3"), ("p2p", "closed", None)],
)
def test_predicted_beside_measured_matches_the_direct_analyses(
    capsys, tmp_path, dataset, trials, independent, definition, convention, cycles
):
    out = tmp_path / "out"
    options = ["--cycle-def", definition, "--convention", convention]
    options += ["--cycles", cycles] if cycles else []
    _predict(capsys, dataset, out, *options)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["predict.json", "predict.png", "analysis.csv", "analysis.json", "workloop-wl.png"]
    )
    rows = _rows(out)
    assert {r["trial"] for r in rows} == {"wl", "tw"}
    chosen = None if cycles is None else [2, 3]

    wl = trials["wl"]
    t, length = wl.protocol.time, wl.protocol.l_m
    kw = {"cycle_frequency_Hz": FREQUENCY_HZ, "definition": definition, "convention": convention}
    measured = analyze_workloop(t, length, wl.force, cycles=chosen, **kw)
    predicted = analyze_workloop(t, length, independent["wl"], cycles=chosen, **kw)
    loop_rows = [r for r in rows if r["trial"] == "wl"]
    assert [int(r["cycle"]) for r in loop_rows] == [c.index for c in measured.cycles]
    assert len(loop_rows) >= 2
    for row, m, p in zip(loop_rows, measured.cycles, predicted.cycles, strict=True):
        assert row["kind"] == "workloop" and row["point"] == ""
        assert float(row["work_J_measured"]) == m.work_J
        assert float(row["net_power_W_measured"]) == m.net_power_W
        np.testing.assert_allclose(float(row["work_J_predicted"]), p.work_J, rtol=1e-7)
        np.testing.assert_allclose(float(row["net_power_W_predicted"]), p.net_power_W, rtol=1e-7)
    # The model does other work than the analytic "measurement": the columns are not copies.
    assert all(r["work_J_measured"] != r["work_J_predicted"] for r in loop_rows)

    tw = trials["tw"]
    timing = {"rising": DEFAULT_RISING, "relaxing": DEFAULT_RELAXING}
    expected = {
        "measured": isometric_timing(tw.protocol.time, tw.force, tw.protocol.stimulation, **timing),
        "predicted": isometric_timing(
            tw.protocol.time, independent["tw"], tw.protocol.stimulation, **timing
        ),
    }
    twitch_rows = {r["point"]: r for r in rows if r["trial"] == "tw"}
    points = expected["measured"].as_dict()
    assert sorted(twitch_rows) == sorted(
        k.removeprefix("time_").removesuffix("_s") for k in points if k.startswith("time_")
    )
    for side, result in expected.items():
        for key, value in result.as_dict().items():
            quantity = "time_s" if key.startswith("time_") else "force_N"
            point = key.removeprefix(quantity.split("_")[0] + "_").removesuffix("_s")
            point = point.removesuffix("_N")
            got = float(twitch_rows[point][f"{quantity}_{side}"])
            np.testing.assert_allclose(got, value, rtol=1e-7, err_msg=f"{side} {key}")
    # A twitch from one 1 ms pulse: its 10 ms gate makes a twitch of some N, not a few mN.
    assert float(twitch_rows["peak"]["force_N_predicted"]) > 0.1 * PARAMS.muscle.F_o

    doc = json.loads((out / "analysis.json").read_text())
    assert (doc["cycle_def"], doc["convention"], doc["cycles"]) == (definition, convention, chosen)
    by_id = {t["id"]: t for t in doc["trials"]}
    assert list(by_id) == ["wl", "tw"]
    pairs = zip(measured.cycles, predicted.cycles, strict=True)
    diff = np.array([p.work_J - m.work_J for m, p in pairs])
    np.testing.assert_allclose(by_id["wl"]["work_rmse_J"], np.sqrt(np.mean(diff**2)), rtol=1e-6)
    assert by_id["tw"]["work_rmse_J"] is None and by_id["tw"]["measured"]["cycles"] == []
    assert by_id["wl"]["predicted"]["timing"] is None
    np.testing.assert_allclose(
        by_id["tw"]["predicted"]["timing"]["force_peak_N"],
        expected["predicted"].force_peak_N,
        rtol=1e-7,
    )


def test_no_analysis_files_without_a_work_loop_twitch_or_tetanus(capsys, tmp_path, trials):
    """The same trials as kind "other" (the same batch, so no new compilation): predict.json
    and predict.png only."""
    others = tuple(
        dataclasses.replace(t, info={**t.info, "kind": "other"}) for t in trials.values()
    )
    ds = mj.Dataset("rat medial gastrocnemius", None, "test", True, {}, others)
    out = tmp_path / "out"
    _predict(capsys, mj.write_dataset(ds, tmp_path / "ds"), out)
    assert sorted(p.name for p in out.iterdir()) == ["predict.json", "predict.png"]


def test_an_unsolved_prediction_writes_no_analysis(capsys, tmp_path, dataset):
    """Constants whose force balance does not solve (a tendon at the stiff end of its physical
    range, ``see_s`` = 1.2e6 N/mm^2, at the 1 ms step): exit 2, one line, nothing written,
    analysis included."""
    params = tmp_path / "stiff.json"
    params.write_text(json.dumps({"base": "rat_gm", "values": {"see_s": 1.2e6}}))
    out = tmp_path / "out"
    argv = ["predict", "--model", "h", "--params", str(params), "--data", str(dataset)]
    rc = main([*argv, "--dt", str(DT), "--out", str(out)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith("muscle-jax: error: nothing written: trial ")
    assert not out.exists() or list(out.iterdir()) == []


def test_bad_cycles_are_refused_before_simulating(capsys, tmp_path, dataset):
    out = tmp_path / "out"
    argv = ["predict", "--model", "h", "--data", str(dataset), "--out", str(out)]
    rc = main([*argv, "--cycles", "9-12"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "trial 'wl' (workloop)" in err, err
    assert not out.exists() or list(out.iterdir()) == []


def test_a_predicted_force_that_cannot_be_analysed_is_named(trials):
    """A flat predicted force has no twitch to time: the refusal names the predicted force and
    the trial (``compare`` directly, no simulation)."""
    tw = trials["tw"]
    (measured,) = measured_analyses([tw]).values()
    with pytest.raises(mj.AnalysisError) as error:
        compare(tw, measured, np.full(len(tw.force), 0.2))
    assert str(error.value).startswith("the predicted force of trial 'tw' (twitch): the force ")
    assert "\n" not in str(error.value)
