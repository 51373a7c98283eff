"""Recorded stimulation pulses in datasets: a trial whose manifest ``protocol`` says
``"stimulation": "pulses"`` drives the model with the excitation gate of its pulses
(:func:`muscle_jax.datasets.model_protocol`), keeps its column as recorded, and a ``.ddf`` import
writes it so; the keys are validated and the fit fingerprint follows ``excitation_s``.

The twitch regression test reads workloopR's example recordings in place from
``../shared/data/external/workloopr/`` and simulates them with the H model and the rat GM set.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from fitting.checkpoints import data_component
from fitting.loss import make_batches
from muscle_jax.activation import EXCITATION_S, excitation_gate
from muscle_jax.cli import main
from muscle_jax.cli.predict import dataset_traces
from muscle_jax.datasets import model_protocol

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = next(
    (p / "shared" / "data" / "external" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared" / "data" / "external",
)
WL = EXTERNAL / "workloopr"
RAT_GM = "rat medial gastrocnemius"
SAMPLE_DT = 1e-3


def _trial(stimulation, info, *, tid="p1", sample_dt=SAMPLE_DT) -> mj.Trial:
    """An isometric trial of the rat GM at 45 mm with the stimulation column ``stimulation``
    and the manifest protocol ``info``; its force rises while the column is on."""
    stim = np.asarray(stimulation, dtype=float)
    n = len(stim)
    t = np.arange(n) * sample_dt
    force = 0.2 + 3.0 * np.cumsum(stim) / max(1.0, stim.sum())
    return mj.Trial(tid, None, mj.make_protocol(t, np.full(n, 45.0), stim), force, info)


def _dataset(*trials) -> mj.Dataset:
    return mj.Dataset(RAT_GM, None, "test", True, {}, tuple(trials))


def _pulses(n: int, onsets, width: int = 1) -> np.ndarray:
    column = np.zeros(n)
    for k in onsets:
        column[k : k + width] = 1.0
    return column


# ---- the regression: a .ddf twitch is a twitch -------------------------------------------------


@pytest.mark.skipif(not WL.is_dir(), reason=f"the workloopR recordings are not at {WL}")
def test_predicted_ddf_twitch_is_a_plausible_fraction_of_the_tetanus(tmp_path):
    """``twitch.ddf`` (one 0.2 ms pulse) and ``tetanus.ddf`` (a train of 0.2 ms pulses) imported
    as rat GM and predicted with the H model's rat GM set: the tetanus fuses (its active force
    reaches most of ``F_o``) and the twitch peaks at 10-50 % of it, as a mammalian fast muscle's
    twitch does. Driven by the 0.2 ms pulses themselves (the code before ``model_protocol``) the
    twitch peaked at under 1 % of ``F_o`` and the tetanus at 14 %."""
    folder = tmp_path / "ddf"
    folder.mkdir()
    for name in ("twitch.ddf", "tetanus.ddf"):
        (folder / name).symlink_to(WL / name)
    out = tmp_path / "iso"
    assert main(["import", str(folder), "--muscle", RAT_GM, "--out", str(out)]) == 0
    dataset = mj.load_dataset(out)
    params = mj.load_params("rat_gm", model="h")
    _, _, _, simulated = dataset_traces("h", params, dataset, 1e-4)
    active = {i: float(np.max(f) - f[0]) for i, f in simulated.items()}
    F_o = params.muscle.F_o
    assert active["tetanus"] > 0.8 * F_o, active
    assert 0.1 < active["twitch"] / active["tetanus"] < 0.5, active
    # The recorded columns stay the Stim channel: 2 samples per pulse at 10 kHz.
    by_id = {t.id: t for t in dataset.trials}
    assert by_id["twitch"].protocol.stimulation.sum() == 2
    assert by_id["twitch"].info["stimulation"] == "pulses"
    assert by_id["twitch"].info["excitation_s"] == EXCITATION_S


# ---- property: the model protocol is the excitation gate of the column -------------------------


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    n=st.integers(10, 120),
    onsets=st.lists(st.integers(0, 119), min_size=1, max_size=6),
    width=st.integers(1, 3),
    sample_dt=st.sampled_from([1e-4, 2.5e-4, 1e-3, 2e-3]),
    excitation_s=st.floats(1e-4, 0.05) | st.none(),
    pulses=st.booleans(),
)
def test_model_protocol_is_the_gate_of_the_pulses_or_the_column(
    tmp_path_factory, n, onsets, width, sample_dt, excitation_s, pulses
):
    """For a trial of ``"stimulation": "pulses"`` (``excitation_s`` given or left to its
    default), the model protocol's stimulation is exactly ``excitation_gate`` of the column,
    time and length unchanged; for a gate trial it is the column; and writing the dataset and
    loading it back keeps the column as recorded and gives the same model protocol."""
    column = _pulses(n, [k for k in onsets if k < n] or [0], width)
    if pulses:
        info = {"kind": "twitch", "stimulation": "pulses"}
        if excitation_s is not None:
            info["excitation_s"] = excitation_s
        expected = excitation_gate(
            column, sample_dt, EXCITATION_S if excitation_s is None else excitation_s
        )
    else:
        info = {"kind": "isometric"}
        expected = column
    trial = _trial(column, info, sample_dt=sample_dt)
    driven = model_protocol(trial)
    np.testing.assert_array_equal(driven.stimulation, expected)
    np.testing.assert_array_equal(driven.time, trial.protocol.time)
    np.testing.assert_array_equal(driven.l_m, trial.protocol.l_m)
    assert driven.sample_dt == trial.protocol.sample_dt
    folder = mj.write_dataset(_dataset(trial), tmp_path_factory.mktemp("ds") / "ds")
    loaded = mj.load_dataset(folder).trials[0]
    np.testing.assert_array_equal(loaded.protocol.stimulation, column)
    np.testing.assert_array_equal(model_protocol(loaded).stimulation, expected)


def test_fit_batches_and_fingerprint_follow_excitation_s():
    """``make_batches`` stacks the excitation gate of a pulses trial, so the fit fingerprint's
    data component differs between 10 ms and 20 ms of excitation, and equals itself."""
    column = _pulses(200, [20, 120])
    params = mj.load_params("rat_gm", model="h")

    def batches(excitation_s):
        info = {"kind": "tetanus", "stimulation": "pulses", "excitation_s": excitation_s}
        return make_batches(_dataset(_trial(column, info)), params)

    ten, twenty = batches(0.01), batches(0.02)
    np.testing.assert_array_equal(
        ten[0].protocols.stimulation[0], excitation_gate(column, SAMPLE_DT, 0.01)
    )
    assert data_component(ten) == data_component(batches(0.01))
    assert data_component(ten) != data_component(twenty)


# ---- validation ----------------------------------------------------------------------------------


def _written(tmp_path, info, column=None) -> Path:
    """A dataset folder of one trial whose manifest protocol is replaced by ``info``."""
    trial = _trial(_pulses(50, [10]) if column is None else column, {"kind": "twitch"})
    folder = mj.write_dataset(_dataset(trial), tmp_path / "ds")
    doc = json.loads((folder / "manifest.json").read_text())
    doc["trials"][0]["protocol"] = info
    (folder / "manifest.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize(
    ("info", "message"),
    [
        (
            {"kind": "twitch", "stimulation": "pulse"},
            "trial 1 ('p1'): 'protocol' 'stimulation' must be 'gate' or 'pulses', got 'pulse'",
        ),
        (
            {"kind": "twitch", "stimulation": "gate", "excitation_s": 0.01},
            "trial 1 ('p1'): 'protocol' 'excitation_s' is for a trial of \"stimulation\": "
            '"pulses"; this one\'s column is a gate',
        ),
        (
            {"kind": "twitch", "excitation_s": 0.01},
            "trial 1 ('p1'): 'protocol' 'excitation_s' is for a trial of",
        ),
        *(
            (
                {"kind": "twitch", "stimulation": "pulses", "excitation_s": value},
                "trial 1 ('p1'): 'protocol' 'excitation_s' must be a number of seconds in "
                f"(0, 1], got {value!r}",
            )
            for value in (0, -0.01, 2.0, "10 ms", True, None)
        ),
    ],
)
def test_bad_stimulation_keys_are_refused_naming_trial_and_key(tmp_path, info, message):
    with pytest.raises(mj.DatasetError) as error:
        mj.load_dataset(_written(tmp_path, info))
    assert message in str(error.value)
    assert "\n" not in str(error.value)
    with pytest.raises(mj.DatasetError) as error:
        model_protocol(_trial(_pulses(50, [10]), info))
    assert str(error.value).startswith("trial 'p1': " + message.split("('p1'): ")[1])


def test_a_pulse_column_holds_only_0_and_1(tmp_path):
    """A pulses trial whose column holds 0.5 is refused at its file, row and column, and by
    ``model_protocol`` for a trial made in Python; as a gate the same column is fine."""
    column = _pulses(50, [10])
    column[30] = 0.5
    folder = _written(tmp_path, {"kind": "twitch", "stimulation": "pulses"}, column)
    with pytest.raises(mj.DatasetError) as error:
        mj.load_dataset(folder)
    assert str(error.value) == (
        f"{folder / 'p1.csv'}: row 32, column 3 'stimulation': stimulation 0.5 is not a pulse "
        'sample (0 or 1), which the manifest\'s "stimulation": "pulses" says the column holds'
    )
    with pytest.raises(mj.DatasetError) as error:
        model_protocol(_trial(column, {"kind": "twitch", "stimulation": "pulses"}))
    assert str(error.value) == (
        "trial 'p1': stimulation sample 30 is 0.5, not a pulse sample (0 or 1), which "
        '"stimulation": "pulses" says the column holds'
    )
    gate = _trial(column, {"kind": "isometric"})
    assert model_protocol(gate) is gate.protocol


# ---- the .ddf import ----------------------------------------------------------------------------


@pytest.mark.skipif(not WL.is_dir(), reason=f"the workloopR recordings are not at {WL}")
def test_ddf_import_records_excitation_ms(tmp_path, capsys):
    """``--excitation-ms 5`` is recorded as ``excitation_s`` 0.005, and the twitch's model
    protocol is on for its two pulse samples plus 50 - 1 samples of 0.1 ms (``excitation_gate``
    of a pulse of ``w`` samples: ``w + n - 1``)."""
    out = tmp_path / "tw"
    argv = ["import", str(WL / "twitch.ddf"), "--excitation-ms", "5", "--out", str(out), "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["trials"][0]["excitation_s"] == 0.005
    trial = mj.load_dataset(out).trials[0]
    assert (trial.info["stimulation"], trial.info["excitation_s"]) == ("pulses", 0.005)
    gate = model_protocol(trial).stimulation
    on = np.flatnonzero(gate)
    assert len(on) == 2 + 50 - 1 and np.all(np.diff(on) == 1)
    assert on[0] == np.flatnonzero(trial.protocol.stimulation)[0]
    again = dataclasses.replace(trial, info={**trial.info, "excitation_s": EXCITATION_S})
    assert int(model_protocol(again).stimulation.sum()) == 2 + 100 - 1


@pytest.mark.parametrize(
    ("source", "value", "message"),
    [
        (
            "twitch.ddf",
            "0",
            "--excitation-ms: the excitation time of a pulse must be a number of ms in "
            "(0, 1000], got 0",
        ),
        ("twitch.ddf", "nan", "got nan"),
        ("twitch.ddf", "5000", "got 5000"),
        ("wide.csv", "10", "--excitation-ms: only for a .ddf file or a folder of them"),
    ],
)
def test_bad_excitation_ms_exits_2_with_one_line(tmp_path, capsys, source, value, message):
    if source.endswith(".ddf") and not WL.is_dir():
        pytest.skip(f"the workloopR recordings are not at {WL}")
    path = WL / source if source.endswith(".ddf") else tmp_path / source
    if not source.endswith(".ddf"):
        path.write_text("time (s),force 1 (N),length 1 (mm)\n0,1,2\n")
    out = tmp_path / "out"
    rc = main(["import", str(path), "--excitation-ms", value, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.count("\n") == 0 and err.startswith("muscle-jax: error: ") and message in err
    assert not out.exists()
