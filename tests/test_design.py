"""Experiment design (fitting.design): the Fisher information against finite differences and the
fit's Gauss-Newton covariance, the search against brute force, the manifest against the loader.

Tiny protocols (0.3 s at dt 1 ms, as the sample interval) and two free constants keep it fast;
the compiled functions are shared through module-scoped fixtures.
"""

import itertools
import json
import os

import numpy as np
import pytest

import muscle_jax as mj
from fitting import design as fd
from fitting.design_check import Check, check, fill, simulated_forces
from fitting.design_space import LONGEST_S, SHORTEST_S, _isokinetic, most_design_samples
from fitting.loss import make_batches
from fitting.uncertainty import gauss_newton
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.params import params_to_values, with_values

DT = 1e-3
NAMES = ("T_ec", "h_ec")
NOISE = 0.02


def _ramp(l0, velocity, amplitude, after=0.05):
    spec = _isokinetic(l0, velocity, amplitude, start=0.06, after=after, stim_on=0.02)
    spec["t_end_s"] = spec["stim_off_s"] + 0.02
    return spec


@pytest.fixture(scope="module")
def setting():
    params = mj.load_params(None, model="mh")
    l0 = float(optimum_mtc_length(params.muscle))
    specs = [
        _ramp(l0, -40.0, 2.0),
        _ramp(l0, 20.0, 1.0),
        _ramp(l0 - 1.0, -100.0, 3.0),
        _ramp(l0 + 1.0, 30.0, 2.0),
        _ramp(l0, -10.0, 1.0, after=0.1),
        _ramp(l0, 200.0, 1.0),
    ]
    protocols = [fd.protocol_of(s) for s in specs]
    info = fd.trial_information("mh", params, protocols, NAMES, noise_N=NOISE, dt=DT)
    return params, specs, protocols, info


def test_protocol_of_matches_the_isokinetic_ramp(setting):
    params = setting[0]
    ramp = mj.Ramp(-27.0, duration=0.1, start=0.1, after=0.05)
    expected = mj.isokinetic(ramp, muscle=params.muscle)
    l0 = float(optimum_mtc_length(params.muscle))
    got = fd.protocol_of(_isokinetic(l0, -27.0, 2.7, start=0.1, after=0.05, stim_on=0.05))
    np.testing.assert_allclose(got.time, expected.time, atol=1e-12)
    np.testing.assert_allclose(got.l_m, expected.l_m, atol=1e-9)
    np.testing.assert_array_equal(got.stimulation, expected.stimulation)


def test_information_matches_central_differences(setting):
    params, _, protocols, info = setting
    assert not np.any(info.failed)
    values = params_to_values(params)
    columns = []
    for name in NAMES:
        h = 1e-5 * abs(values[name])
        up = simulated_forces("mh", with_values(params, {name: values[name] + h}), protocols, dt=DT)
        down = simulated_forces(
            "mh", with_values(params, {name: values[name] - h}), protocols, dt=DT
        )
        columns.append([(u - d) / (2 * h) for u, d in zip(up, down, strict=True)])
    for k in range(len(protocols)):
        J = np.stack([columns[i][k] for i in range(len(NAMES))], axis=1)
        expected = J.T @ J / NOISE**2
        np.testing.assert_allclose(
            info.per_trial[k], expected, rtol=2e-5, atol=1e-8 * np.abs(expected).max()
        )


def test_predicted_stderr_equals_the_fit_gauss_newton_stderr(setting):
    params, specs, protocols, _ = setting
    data = fill("mh", params, specs, noise_N=NOISE, seed=3, dt=DT)
    values = [params_to_values(params)[n] for n in NAMES]
    unc = gauss_newton("mh", params, make_batches(data, params), NAMES, values, dt=DT)
    info = fd.trial_information(
        "mh", params, protocols, NAMES, noise_N=unc.residual_sd, dt=DT
    ).per_trial.sum(axis=0)
    errors = fd.predicted_errors(info, NAMES)
    for name in NAMES:
        assert errors.stderr[name] == pytest.approx(unc.stderr[name], rel=1e-8)
    np.testing.assert_allclose(errors.correlation, unc.correlation, atol=1e-10)


def test_log_det_criterion_is_numpy_log_det(setting):
    _, _, _, info = setting
    M = fd.relative(info.per_trial[:3].sum(axis=0), [-6.23, 4.671])
    assert fd.criterion_values(M, "D") == pytest.approx(np.log(np.linalg.det(M)), rel=1e-12)
    assert fd.criterion_values(M, "A") == pytest.approx(-np.trace(np.linalg.inv(M)), rel=1e-12)
    assert fd.criterion_values(M, "se", [1]) == pytest.approx(-np.linalg.inv(M)[1, 1], rel=1e-12)


def test_a_singular_member_scores_minus_infinity_alone():
    M = np.stack([2.0 * np.eye(2), np.zeros((2, 2)), np.array([[2.0, 1.0], [1.0, 1.0]])])
    for criterion, targets in (("A", None), ("se", [1])):
        got = fd.criterion_values(M, criterion, targets)
        assert got[1] == -np.inf
        for i in (0, 2):
            inv = np.linalg.inv(M[i])
            expected = -(np.trace(inv) if criterion == "A" else inv[1, 1])
            assert got[i] == pytest.approx(expected, rel=1e-12)
    assert fd.criterion_values(M, "D")[1] == -np.inf


def _brute_force(F, k, criterion, targets=None):
    best = -np.inf
    for subset in itertools.combinations(range(F.shape[1]), k):
        M = F[:, list(subset)].sum(axis=1)
        best = max(best, float(np.mean(fd.criterion_values(M, criterion, targets))))
    return best


@pytest.mark.parametrize(("criterion", "k"), [("D", 2), ("D", 3), ("A", 2), ("se", 3)])
def test_greedy_and_exchange_find_the_best_subset(setting, criterion, k):
    params, _, _, info = setting
    values = [params_to_values(params)[n] for n in NAMES]
    F = fd.relative(info.per_trial, values)[None]
    targets = [0] if criterion == "se" else None
    sel = fd.select(F, k, criterion=criterion, targets=targets)
    assert len(set(sel.chosen)) == k
    M = F[:, sel.chosen].sum(axis=1)
    assert sel.value == pytest.approx(float(fd.criterion_values(M, criterion, targets)[0]))
    assert sel.value == pytest.approx(_brute_force(F, k, criterion, targets), rel=1e-9)


def test_bayesian_selection_maximises_the_mean_over_draws(setting):
    params, _, protocols, _ = setting
    values = [params_to_values(params)[n] for n in NAMES]
    draws = fd.prior_draws(params, {"T_ec": (-6.23, 1.5), "h_ec": (4.671, 1.0)}, 2, seed=1)
    F = np.stack(
        [
            fd.relative(
                fd.trial_information("mh", p, protocols, NAMES, noise_N=NOISE, dt=DT).per_trial,
                values,
            )
            for p in draws
        ]
    )
    sel = fd.select(F, 2)
    assert sel.value == pytest.approx(_brute_force(F, 2, "D"), rel=1e-9)


def test_a_time_budget_is_respected_and_filled(setting):
    params, specs, _, info = setting
    values = [params_to_values(params)[n] for n in NAMES]
    cost = [fd.duration_s(s) for s in specs]
    budget = sum(sorted(cost)[:3]) + 1e-6
    sel = fd.select(fd.relative(info.per_trial, values), criterion="D", cost=cost, budget=budget)
    spent = sum(cost[i] for i in sel.chosen)
    assert spent <= budget
    left = [c for i, c in enumerate(cost) if i not in sel.chosen]
    assert min(left) > budget - spent


def test_design_manifest_fills_and_loads(setting, tmp_path):
    params, specs, _, _ = setting
    result = fd.design(
        "mh", params, NAMES, trials=2, candidates=specs, dt=DT, screen_dt=None, noise_N=NOISE
    )
    assert result.candidates == len(specs) and len(result.chosen) == 2
    doc = fd.manifest(result, muscle="test muscle")
    assert [t["protocol"] for t in doc["trials"]] == result.chosen
    data = fill("mh", params, result.chosen, dt=DT, muscle="test muscle")
    mj.write_dataset(data, tmp_path / "filled")
    written = json.loads((tmp_path / "filled" / "manifest.json").read_text())
    assert [t["protocol"] for t in written["trials"]] == result.chosen
    loaded = mj.load_dataset(tmp_path / "filled")
    for trial, spec in zip(loaded.trials, result.chosen, strict=True):
        expected = fd.protocol_of(spec)
        np.testing.assert_allclose(trial.protocol.l_m, expected.l_m, rtol=1e-9)
        np.testing.assert_array_equal(trial.protocol.stimulation, expected.stimulation)


def test_check_realises_the_predicted_stderr(setting):
    params, _, protocols, info = setting
    chosen = protocols[:3]
    predicted = fd.predicted_errors(info.per_trial[:3].sum(axis=0), NAMES)
    result = check("mh", params, chosen, NAMES, repeats=24, noise_N=NOISE, seed=5, dt=DT)
    assert result.converged == 24 and all(result.each_converged)
    assert len(result.steps) == len(result.messages) == len(result.seconds) == 24
    assert all(1 <= n <= 30 for n in result.steps)
    assert all(m.startswith("converged") for m in result.messages)
    # The SD of 24 Gaussian draws lies within 35 % of the true SD with probability 0.984
    # (chi-squared, 23 degrees of freedom); the seed is fixed.
    for name in NAMES:
        assert result.stderr[name] == pytest.approx(predicted.stderr[name], rel=0.35)


def test_bad_input_is_refused(setting):
    params, specs, protocols, _ = setting
    with pytest.raises(mj.MuscleJaxError, match="noise SD must be positive"):
        fd.trial_information("mh", params, protocols, NAMES, noise_N=0.0, dt=DT)
    with pytest.raises(mj.MuscleJaxError, match="unknown constant"):
        fd.design("mh", params, ("nope",), trials=1, candidates=specs, dt=DT)
    with pytest.raises(mj.MuscleJaxError, match="cannot choose 9 trials"):
        fd.select(np.zeros((3, 2, 2)), 9)
    with pytest.raises(mj.MuscleJaxError, match="unknown protocol kind"):
        fd.protocol_of({"kind": "jump"})


def test_cli_prints_the_contract_and_writes_the_files(tmp_path, capsys, monkeypatch):
    """The command's JSON, files and ``--check`` fields. The check's fits themselves are
    tested in :func:`test_check_realises_the_predicted_stderr`; here a stand-in records what
    the command asks of it (the reference's 14 long protocols would take a minute to fit)."""
    from muscle_jax.cli import design as design_cli
    from muscle_jax.cli import main

    calls = []

    def stand_in(model, params, protocols, free, *, repeats, noise_N, seed, dt):
        calls.append((model, len(protocols), tuple(free), repeats, noise_N, seed, dt))
        k = len(calls)
        return Check(
            stderr={n: 0.001 * k * (i + 1) for i, n in enumerate(free)},
            estimates=np.zeros((repeats, len(free))),
            converged=repeats - k + 1,
            steps=[2 + k] * repeats,
            messages=["converged"] + ["stopped: steps"] * (repeats - 1),
            each_converged=[True] + [False] * (repeats - 1),
            seconds=[0.5 * k] * repeats,
        )

    monkeypatch.setattr(design_cli, "check", stand_in)
    out = tmp_path / "design"
    argv = ["design", "--model", "mh", "--free", ",".join(NAMES), "--trials", "2"]
    argv += ["--candidates", "4", "--dt", str(DT), "--cores", "1", "--out", str(out), "--json"]
    assert main([*argv, "--check", "2", "--seed", "3", "--no-cache"]) == 0
    doc = json.loads(capsys.readouterr().out)
    keys = {"model", "free", "chosen", "predicted_stderr", "reference_stderr"}
    keys |= {"predicted_correlation", "reference_correlation", "seconds"}
    keys |= {"realised_stderr", "realised_reference_stderr"}
    assert keys <= set(doc)
    # the chosen design first (its 2 trials), then the reference (the paper's 14 protocols),
    # each with its own seed
    assert calls == [
        ("mh", 2, NAMES, 2, doc["noise_N"], 3, DT),
        ("mh", 14, NAMES, 2, doc["noise_N"], 4, DT),
    ]
    for k, (realised, stops, converged) in enumerate(
        (
            ("realised_stderr", "stops", "converged"),
            ("realised_reference_stderr", "reference_stops", "reference_converged"),
        ),
        start=1,
    ):
        assert doc[realised] == {n: 0.001 * k * (i + 1) for i, n in enumerate(NAMES)}
        assert doc["check"][converged] == 3 - k
        assert doc["check"][stops] == [
            {"steps": 2 + k, "converged": True, "message": "converged", "seconds": 0.5 * k},
            {"steps": 2 + k, "converged": False, "message": "stopped: steps", "seconds": 0.5 * k},
        ]
    for name in NAMES:
        assert 0 < doc["realised_stderr"][name] < float("inf")
        assert 0 < doc["realised_reference_stderr"][name] < float("inf")
    assert doc["free"] == list(NAMES) and len(doc["chosen"]) == 2
    assert json.loads((out / "design.json").read_text()) == doc
    manifest = json.loads((out / "manifest.json").read_text())
    assert [t["protocol"] for t in manifest["trials"]] == doc["chosen"]
    assert (out / "design.png").stat().st_size > 0
    for name in NAMES:
        assert 0 < doc["predicted_stderr"][name] < float("inf")
        assert 0 < doc["reference_stderr"][name] < float("inf")


#: Refusals of ``muscle-jax design`` (docs/errors.md): the arguments after ``design --model mh``
#: (``<tmp>``: the test's folder, which holds the files named) and the message.
REFUSALS = {
    "trials 0": (["--trials", "0"], "--trials must be at least 1, got 0"),
    "check 0": (["--check", "0"], "--check must be at least 1, got 0"),
    "check 1": (["--check", "1"], "--check needs at least 2 fits to give a standard deviation"),
    "seconds 0": (["--seconds", "0"], "--seconds must be a positive number of seconds, got 0.0"),
    "seconds inf": (
        ["--seconds", "inf"],
        "--seconds must be a positive number of seconds, got inf",
    ),
    "candidates 0": (["--candidates", "0"], "--candidates must be at least 1, got 0"),
    "draws 0": (
        ["--prior", "<tmp>/prior.json", "--draws", "0"],
        "--draws must be at least 1, got 0",
    ),
    "noise 0": (["--noise", "0"], "--noise must be a positive SD in N, got 0"),
    "noise no file": (
        ["--noise", "<tmp>/none.json"],
        "<tmp>/none.json: cannot read fit.json (No such file or directory)",
    ),
    "noise without rmse_N": (
        ["--noise", "<tmp>/fit.json"],
        "--noise <tmp>/fit.json: neither a number (N) nor a fit.json with rmse_N",
    ),
    "prior not mean and sd": (
        ["--prior", "<tmp>/bad.json"],
        '--prior <tmp>/bad.json: expected {"name": {"mean": M, "sd": S}, ...}',
    ),
    "prior no file": (
        ["--prior", "<tmp>/none.json"],
        "<tmp>/none.json: cannot read prior file (No such file or directory)",
    ),
    "prior FIFO": (
        ["--prior", "<tmp>/fifo"],
        "<tmp>/fifo: a FIFO (named pipe), not a file: a prior file must be a file",
    ),
    "prior of a fixed constant": (
        ["--prior", "<tmp>/fixed.json"],
        "the prior names constants that are not free: ['h_co']",
    ),
    "prior SD negative": (
        ["--prior", "<tmp>/negative.json"],
        "prior of T_ec: mean and SD must be finite, SD >= 0",
    ),
    "free unknown": (["--free", "nope"], "unknown constant(s) ['nope'] for model 'mh'"),
    "free twice": (["--free", "T_ec,T_ec"], "a constant is named twice in ['T_ec', 'T_ec']"),
    "se without targets": (
        ["--criterion", "se"],
        "criterion 'se' needs target constants among the free ones",
    ),
    "se target not free": (
        ["--criterion", "se", "--targets", "B"],
        "criterion 'se' needs target constants among the free ones",
    ),
    "subject unknown": (["--subject", "nope"], "the dataset has no trials of subject 'nope'"),
    "more trials than candidates": (
        ["--trials", "9", "--candidates", "4"],
        "--trials 9: more than the 4 candidates to choose from",
    ),
    "dt past the limit in the second pass": (
        ["--dt", "1e-7"],
        "design: the 14 chosen and 14 reference trials at dt 1e-07 s: 56,352 samples x 10,000 CE "
        "steps per sample = 563,520,000 CE steps, over the limit of 50,000,000; raise it with "
        "--max-steps N",
    ),
    "fewer candidates than the reference": (
        ["--candidates", "4"],
        "4 candidates: fewer than the reference design's 14 trials; give --trials N",
    ),
    "prior draws past the limit": (
        ["--prior", "<tmp>/prior.json", "--draws", "1000"],
        "design: screening 2,883 candidates at 1,000 prior draws: 3,157,248,000 samples x 2 CE "
        "steps per sample = 6,314,496,000 CE steps, over the limit of 50,000,000; raise it with "
        "--max-steps N",
    ),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_cli_refusals_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, monkeypatch, case):
    from muscle_jax.cli import design as command
    from muscle_jax.cli import main

    def never(*args, **kwargs):
        raise AssertionError("a refused request reached the search")

    monkeypatch.setattr(command, "random_candidates", never)
    monkeypatch.setattr(command, "design", never)
    (tmp_path / "fit.json").write_text('{"rmse": 0.1}')
    (tmp_path / "bad.json").write_text('{"T_ec": {"mean": -6.23}}')
    (tmp_path / "prior.json").write_text('{"T_ec": {"mean": -6.23, "sd": 1}}')
    (tmp_path / "fixed.json").write_text('{"h_co": {"mean": 1, "sd": 0.1}}')
    (tmp_path / "negative.json").write_text('{"T_ec": {"mean": -6.23, "sd": -1}}')
    os.mkfifo(tmp_path / "fifo")
    extra, expected = REFUSALS[case]
    argv = [a.replace("<tmp>", str(tmp_path)) for a in extra]
    out = tmp_path / "out"
    assert main(["design", "--model", "mh", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["muscle-jax: error: " + expected.replace("<tmp>", str(tmp_path))]
    assert not out.exists()


@pytest.mark.parametrize("option", ["--noise", "--prior"])
def test_cli_refuses_a_device_as_its_noise_or_prior_file(tmp_path, capsys, option):
    from muscle_jax.cli import main

    out = tmp_path / "out"
    assert main(["design", "--model", "mh", option, "/dev/zero", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/dev/zero" in err[0] and "not a file" in err[0]
    assert not out.exists()


def test_screening_budget_counts_the_samples_the_screening_simulates(setting, monkeypatch):
    params = setting[0]
    specs = fd.random_candidates(params.muscle, 40, seed=2)
    simulated = []

    def record(theta, params, batch, *, model, names, dt, mesh):
        n, samples = np.shape(batch.protocols.l_m)
        simulated.append(n * samples)
        return np.zeros((n, len(names), len(names))), np.zeros(n, int)

    monkeypatch.setattr(fd, "_information", record)
    protocols = [fd.protocol_of(s) for s in specs]
    fd.trial_information("mh", params, protocols, NAMES, dt=fd.SCREEN_DT, chunk=16)
    budget = fd.screening_budget(specs, len(NAMES), draws=3, chunk=16)
    assert budget.samples == 3 * sum(simulated)
    assert budget.ce_steps == 3 * sum(simulated) * round(1e-3 / fd.SCREEN_DT)
    # Counted before drawing, each candidate at the longest rung: never less.
    assert fd.screening_budget(40, len(NAMES), chunk=16).samples >= sum(simulated)


def test_final_budget_counts_the_samples_of_the_second_pass(setting, monkeypatch):
    params, specs, _, _ = setting
    longest = max(fd.candidate_grid(params.muscle), key=fd.duration_s)
    reference = fd.Reference([longest], [fd.protocol_of(longest)], None, {}, params.muscle)
    simulated = []

    def record(theta, params, batch, *, model, names, dt, mesh):
        n, samples = np.shape(batch.protocols.l_m)
        simulated.append(n * samples)
        J = np.random.default_rng(n).normal(size=(n, 5, len(names)))
        return np.einsum("tki,tkj->tij", J, J), np.zeros(n, int)

    monkeypatch.setattr(fd, "_information", record)
    fd.design("mh", params, NAMES, trials=2, candidates=specs, reference=reference, dt=DT)
    # The last call is the second pass: 2 chosen trials and the reference, padded to the rung
    # of the longest recording and filled to a chunk of 4.
    budget = fd.final_budget(2, [len(reference.protocols[0].time)], len(NAMES), dt=DT)
    assert budget.samples == simulated[-1] == 4 * 1761
    assert budget.ce_steps == simulated[-1]


def test_the_longest_and_shortest_recording_bound_every_candidate(setting):
    params = setting[0]
    specs = fd.candidate_grid(params.muscle) + fd.random_candidates(params.muscle, 3000, seed=4)
    durations = [fd.duration_s(s) for s in specs]
    assert max(durations) <= LONGEST_S + 1e-9 and min(durations) >= SHORTEST_S - 1e-9
    longest = max(len(fd.protocol_of(s).time) for s in specs)
    assert most_design_samples(len(specs), trials=3) == 3 * longest
    # A recording-time budget: the most samples any choice of candidates within it can have.
    budget = 2.0
    shortest = sorted(specs, key=fd.duration_s)
    picked, spent = [], 0.0
    for s in shortest:
        if spent + fd.duration_s(s) <= budget:
            picked.append(s)
            spent += fd.duration_s(s)
    assert sum(len(fd.protocol_of(s).time) for s in picked) <= most_design_samples(
        len(specs), seconds=budget
    )


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (
            ["--candidates", "100000000"],
            "design: screening 100,000,000 candidates: 176,100,000,000 samples x 2 CE steps per "
            "sample = 352,200,000,000 CE steps, over the limit of 50,000,000; raise it with "
            "--max-steps N",
        ),
        (
            ["--candidates", "100000000", "--max-steps", "1000000000000"],
            "design: screening 100,000,000 candidates: about 4.34e+03 GB of memory for 100,000,000 "
            "contractions of 176,100,000,000 samples in all, over the limit of",
        ),
        (
            ["--check", "100000"],
            "design --check 100,000: 100,000 fits of each of 2 designs: 3,177,800,000 samples x "
            "10 CE steps per sample = 31,778,000,000 CE steps, over the limit of 50,000,000; "
            "raise it with --max-steps N",
        ),
    ],
    ids=["candidates", "candidates-memory", "check"],
)
def test_cli_refuses_a_huge_search_or_check_before_drawing_a_candidate(
    tmp_path, capsys, monkeypatch, extra, expected
):
    from muscle_jax.cli import design as command
    from muscle_jax.cli import main

    def never(*args, **kwargs):
        raise AssertionError("reached past the limits")

    monkeypatch.setattr(command, "random_candidates", never)
    monkeypatch.setattr(command, "design", never)
    out = tmp_path / "out"
    assert main(["design", "--model", "mh", *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"muscle-jax: error: {expected}")
    assert not out.exists()
