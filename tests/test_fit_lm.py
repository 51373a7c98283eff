"""Levenberg-Marquardt (``fit(..., optimizer="lm")``): recovery of known constants, the loss
L-BFGS reaches, several starts, progress, the step cap, NaN trial points, checkpoints, bad input.

Every fit here is of MH's ``T_ec`` and ``T_co`` on the same two ramps at a coarse step (data made
by the simulator at that same step, so the model is exact), so that the compiled solver step is
shared."""

import contextlib
import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import muscle_jax as mj
from fitting import fit, make_batches, make_transform, weighted_loss
from fitting import least_squares as lsq
from fitting.optimize import START_SPREAD, _run
from fitting.uncertainty import simulate_with_jacobian
from muscle_jax import cli
from muscle_jax.datasets import Dataset, Trial, write_dataset
from muscle_jax.params import params_to_values, with_values

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
FREE = ("T_ec", "T_co")
RAMPS = (mj.Ramp(-27.0), mj.Ramp(8.0))
NOISE_N = 0.02


def _dataset(params, noise=0.0, seed=0):
    """The ramps simulated with ``params`` at :data:`DT`, plus seeded Gaussian noise (N)."""
    rng = np.random.default_rng(seed)
    trials = []
    for i, ramp in enumerate(RAMPS):
        protocol = mj.isokinetic(ramp, muscle=params.muscle)
        force = np.asarray(mj.simulate("mh", params, protocol, dt=DT).F)
        force = force + noise * rng.normal(size=force.shape)
        info = {"kind": "isokinetic", "velocity_mm_s": ramp.velocity, "after_s": ramp.after}
        trials.append(Trial(f"t{i}", None, protocol, force, info))
    return Dataset("rat GM", 30.0, "simulated in the test", True, {}, tuple(trials))


def _start(true, factors=(1.3, 0.7)):
    return with_values(
        true, {n: f * float(getattr(true.history, n)) for n, f in zip(FREE, factors, strict=True)}
    )


def _truth(true):
    return {n: float(getattr(true.history, n)) for n in FREE}


@pytest.fixture(scope="module")
def true(default_params):
    return default_params["mh"]


@pytest.fixture(scope="module")
def clean(true):
    start = _start(true)
    return start, make_batches(_dataset(true), start)


@pytest.fixture(scope="module")
def noisy(true):
    start = _start(true, (0.8, 1.25))
    return start, make_batches(_dataset(true, noise=NOISE_N, seed=5), start)


@pytest.fixture(scope="module")
def noisy_fits(noisy):
    start, batches = noisy
    return {
        opt: fit("mh", start, batches, FREE, optimizer=opt, steps=100, dt=DT)
        for opt in ("lm", "lbfgs")
    }


def test_noise_free_constants_are_recovered_tightly(clean, true):
    start, batches = clean
    result = fit("mh", start, batches, FREE, optimizer="lm", steps=100, dt=DT)
    assert result.converged and result.message == "converged"
    # Zero residual at the truth: Gauss-Newton converges quadratically there, so the step
    # that passed the stopping test (changes below sqrt(ftol) = 1e-5) leaves an error of the
    # order of its square.
    for name, value in _truth(true).items():
        assert result.values[name] == pytest.approx(value, rel=1e-8), name
    assert result.rmse_N < 1e-8
    assert 1 <= result.steps < 30
    assert len(result.loss_history) == result.steps + 1
    assert np.all(np.diff(result.loss_history) <= 0), "accepted points never raise the loss"
    assert result.loss_history[-1] == pytest.approx(result.loss, rel=1e-12, abs=1e-30)


def test_noisy_fit_covers_the_truth_within_three_standard_errors(noisy_fits, true):
    result = noisy_fits["lm"]
    assert result.converged, result.message
    for name, value in _truth(true).items():
        se = result.uncertainty.stderr[name]
        assert 0 < se < 0.5 * abs(value)
        assert abs(result.values[name] - value) < 3 * se, name
    assert result.uncertainty.residual_sd == pytest.approx(NOISE_N, rel=0.15)


def test_lm_reaches_the_loss_lbfgs_reaches(noisy_fits):
    lm, lbfgs = noisy_fits["lm"], noisy_fits["lbfgs"]
    assert lm.converged and lbfgs.converged
    # Both stop within about ftol = 1e-10 (relative) of a minimum. The loss is only piecewise
    # smooth (the bounded Newton iterations of the force balance and the ramp's corners), and the
    # two can stop on neighbouring smooth pieces whose minima differ by about 1e-9 of the loss
    # (on the ED fit of the benchmark: 1.0683896872 against 1.0683896858 N²); 1e-8 admits that,
    # while a fit stopped short of the minimum is off by far more (after two steps: see
    # test_the_step_cap_is_respected).
    assert lm.loss <= lbfgs.loss * (1 + 1e-8)
    assert lm.loss == pytest.approx(lbfgs.loss, rel=1e-8)
    for name in FREE:
        assert lm.values[name] == pytest.approx(lbfgs.values[name], rel=1e-3)


def test_result_fields_are_those_of_an_independent_evaluation(noisy_fits, noisy):
    _, batches = noisy
    result = noisy_fits["lm"]
    assert result.free == FREE and result.model == "mh"
    assert params_to_values(result.params)["T_ec"] == result.values["T_ec"]
    loss = float(weighted_loss("mh", result.params, batches, {}, dt=DT))
    assert result.loss == pytest.approx(loss, rel=1e-12)
    assert result.n_samples == sum(b.n_samples for b in batches)
    assert result.rmse_N == pytest.approx(np.sqrt(loss), rel=1e-12)  # unit weights: MSE = loss
    assert set(result.per_trial_rmse_N) == {"t0", "t1"}
    # The start's loss from the optimiser's program, the result's from the evaluation's: the
    # same sum, rounded in another order.
    assert result.seconds > 0 and len(result.start_losses) == 1
    assert result.start_losses[0] == pytest.approx(result.loss, rel=1e-14)
    assert all(np.isfinite(list(result.uncertainty.stderr.values())))


def test_several_starts_run_as_separate_fits_and_the_best_is_kept(noisy, true):
    start, batches = noisy
    steps = 3
    together = fit("mh", start, batches, FREE, optimizer="lm", starts=3, seed=4, steps=steps, dt=DT)
    # The starts fit() draws, and each fitted on its own.
    values = [params_to_values(start)[n] for n in FREE]
    transform = make_transform(FREE, values)
    z0 = transform.to_z(values)
    rng = np.random.default_rng(4)
    starts = [z0] + [z0 + rng.normal(0.0, START_SPREAD, len(z0)) for _ in range(2)]
    alone = []
    for z in starts:
        v = [float(x) for x in transform.to_values(z)]
        p = with_values(start, dict(zip(FREE, v, strict=True)))
        alone.append(fit("mh", p, batches, FREE, optimizer="lm", steps=steps, dt=DT).loss)
    np.testing.assert_allclose(together.start_losses, alone, rtol=1e-9)
    assert max(alone) > min(alone) * (1 + 1e-6), "the starts must end apart for the test to bite"
    assert together.loss == pytest.approx(min(alone), rel=1e-9)
    assert together.loss_history[-1] == pytest.approx(min(alone), rel=1e-9)


def test_progress_is_called_once_per_step_with_the_best_loss(clean):
    start, batches = clean
    calls = []
    result = fit(
        "mh", start, batches, FREE, optimizer="lm", steps=100, dt=DT,
        progress=lambda step, loss: calls.append((step, loss)),
    )  # fmt: skip
    assert [s for s, _ in calls] == list(range(1, result.steps + 1))
    assert [loss for _, loss in calls] == result.loss_history[1:]


def test_the_step_cap_is_respected(noisy, noisy_fits):
    start, batches = noisy
    result = fit("mh", start, batches, FREE, optimizer="lm", steps=2, dt=DT)
    assert result.steps == 2 and len(result.loss_history) == 3
    assert not result.converged
    assert result.message == "stopped after 2 steps without converging"
    assert result.loss > noisy_fits["lm"].loss * (1 + 1e-6)
    assert np.isfinite(result.loss) and all(np.isfinite(list(result.uncertainty.stderr.values())))


def test_a_resumed_fit_reaches_the_uninterrupted_result(noisy, tmp_path):
    start, batches = noisy
    whole = fit("mh", start, batches, FREE, optimizer="lm", steps=100, dt=DT)
    assert whole.steps > 3
    checkpoint = tmp_path / "fit.checkpoint"

    def interrupt(step, loss):
        if step == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(
            "mh", start, batches, FREE, optimizer="lm", steps=100, dt=DT,
            checkpoint=checkpoint, progress=interrupt,
        )  # fmt: skip
    with np.load(checkpoint) as data:
        assert int(data["n"]) == 2
    resumed = fit(
        "mh", start, batches, FREE, optimizer="lm", steps=100, dt=DT,
        checkpoint=checkpoint, resume=True,
    )  # fmt: skip
    assert resumed.steps == whole.steps
    assert resumed.values == whole.values
    assert resumed.loss_history == whole.loss_history
    # An L-BFGS fit refuses the checkpoint of this LM fit.
    with pytest.raises(mj.MuscleJaxError, match="different fit"):
        fit("mh", start, batches, FREE, steps=100, dt=DT, checkpoint=checkpoint, resume=True)


def test_bad_requests_are_refused(clean):
    start, batches = clean
    with pytest.raises(mj.MuscleJaxError, match="patience"):
        fit("mh", start, batches, FREE, optimizer="lm", patience=5)
    with pytest.raises(mj.MuscleJaxError, match="learning_rate"):
        fit("mh", start, batches, FREE, optimizer="lm", learning_rate=0.1)
    with pytest.raises(mj.MuscleJaxError, match="'lm'"):
        fit("mh", start, batches, FREE, optimizer="gauss-newton")
    with pytest.raises(mj.MuscleJaxError, match="steps"):
        fit("mh", start, batches, FREE, optimizer="lm", steps=0)


def test_the_command_line_fits_with_lm(tmp_path, true, noisy_fits):
    data = tmp_path / "data"
    write_dataset(_dataset(true, noise=NOISE_N, seed=5), data)
    start = tmp_path / "start.json"
    mj.save_params(_start(true, (0.8, 1.25)), start, model="mh")
    argv = ["fit", "--model", "mh", "--data", str(data), "--params", str(start)]
    argv += ["--free", ",".join(FREE), "--optimizer", "lm", "--dt", str(DT), "--json"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = cli.main([*argv, "--out", str(tmp_path / "out")])
    assert status == 0
    doc = json.loads(out.getvalue())
    assert doc["optimizer"] == "lm" and doc["converged"]
    for name in FREE:
        assert doc["parameters"][name] == pytest.approx(noisy_fits["lm"].values[name], rel=1e-6)


def _toy_run(monkeypatch, clean, z_star, nan_where, toy_dt, steps=60):
    """The LM loop on a toy residual ``r(z) = z - z_star``, NaN where ``nan_where(z)``, in place of
    the simulator's; ``toy_dt``, unused by the toy, is one of its own for every toy, so that it
    keys a compiled step of its own."""
    start, batches = clean
    values = [params_to_values(start)[n] for n in FREE]
    transform = make_transform(FREE, values)
    z0 = transform.to_z(values)

    def toy(model, params, batches, values, *, dt, mesh, scheme):
        import jax.numpy as jnp

        z = jnp.log(-jnp.stack([values[n] for n in FREE]))
        return jnp.where(nan_where(z, z0), jnp.nan, z - z_star)

    monkeypatch.setattr(lsq, "residuals", toy)
    out = _run(
        "mh", start, batches, transform, z0[None, :],
        opt=("lm", 0.05, steps), stops=(1e-300, 1e-10, 3), dt=toy_dt, progress=False,
        checkpoint=None, mesh=None,
    )  # fmt: skip
    z, _, _, converged, n, message = out
    return z0, z, converged, n, message


def test_a_trial_point_with_a_nan_loss_is_rejected_and_the_fit_goes_on(monkeypatch, clean):
    import jax.numpy as jnp

    z_star = np.array([1.0, 0.5])
    z0, z, converged, n_clean, _ = _toy_run(
        monkeypatch, clean, z_star, lambda z, z0: jnp.zeros((), bool), toy_dt=0.11
    )
    assert converged and np.allclose(z, z_star, atol=1e-9)
    # NaN on a band across the straight path from the start to z_star, where the first trial
    # point (half way: the damping starts at lambda = 1, and J = I) lands.
    mid = 0.5 * (z0 + z_star)
    d = (z_star - z0) / np.linalg.norm(z_star - z0)

    def band(z, z0):
        return jnp.abs(jnp.dot(z - mid, d)) < 0.05

    z0, z, converged, n, message = _toy_run(monkeypatch, clean, z_star, band, toy_dt=0.12)
    assert converged, message
    np.testing.assert_allclose(z, z_star, atol=1e-9)
    assert n > n_clean, "the NaN band must have cost rejected trial points"


def test_a_start_with_nan_all_around_stops_at_its_last_good_point(monkeypatch, clean):
    import jax.numpy as jnp

    def everywhere_but_the_start(z, z0):
        return jnp.any(jnp.abs(z - z0) > 1e-9)

    z0, z, converged, n, message = _toy_run(
        monkeypatch, clean, np.array([1.0, 0.5]), everywhere_but_the_start, toy_dt=0.13
    )
    assert not converged
    assert n == lsq.MAX_REJECTIONS
    np.testing.assert_array_equal(z, z0)
    assert f"{lsq.MAX_REJECTIONS} trial points in a row" in message


#: The optimisation loop of the ``noisy`` fixture's fit, 4 steps, on 2 emulated CPU devices with
#: the trials split across them (the final evaluation, unsharded in part, is left out). The
#: trials come from the file the test writes (protocols and forces as this process made them),
#: so that the subprocess compiles only the sharded fit.
SHARDED = textwrap.dedent(
    """
    import sys

    import jax
    import numpy as np

    import muscle_jax as mj
    from fitting import make_batches, make_transform
    from fitting.optimize import _run
    from muscle_jax.datasets import Dataset, Trial
    from muscle_jax.params import with_values

    jax.config.update("jax_enable_x64", True)
    assert len(jax.devices()) == 2, jax.devices()
    true = mj.load_params(None, model="mh")
    with np.load(sys.argv[2]) as saved:
        trials = [
            Trial(
                f"t{i}",
                None,
                mj.Protocol(
                    saved[f"time{i}"], saved[f"l_m{i}"], saved[f"stimulation{i}"],
                    float(saved["sample_dt"]),
                ),
                saved[f"force{i}"],
                {},
            )
            for i in range(int(saved["n"]))
        ]
    data = Dataset("rat GM", 30.0, "simulated", True, {}, tuple(trials))
    start = with_values(true, {"T_ec": 0.8 * true.history.T_ec, "T_co": 1.25 * true.history.T_co})
    batches = make_batches(data, start)
    values = [start.history.T_ec, start.history.T_co]
    transform = make_transform(("T_ec", "T_co"), values)
    z, history, *_ = _run(
        "mh", start, batches, transform, transform.to_z(values)[None, :],
        opt=("lm", 0.05, 4), stops=(1e-9, 1e-10, 3), dt=1e-3, progress=False, checkpoint=None,
        mesh=mj.batch_mesh(),
    )  # fmt: skip
    np.savez(sys.argv[1], values=transform.to_values(z), history=np.asarray(history))
    """
)


def test_a_sharded_fit_equals_the_unsharded_one(tmp_path, noisy, true):
    start, batches = noisy
    plain = fit("mh", start, batches, FREE, optimizer="lm", steps=4, dt=DT)
    trials = _dataset(true, noise=NOISE_N, seed=5).trials
    saved = tmp_path / "trials.npz"
    arrays = {"n": len(trials), "sample_dt": trials[0].protocol.sample_dt}
    for i, trial in enumerate(trials):
        p = trial.protocol
        arrays |= {f"time{i}": p.time, f"l_m{i}": p.l_m, f"stimulation{i}": p.stimulation}
        arrays[f"force{i}"] = trial.force
    np.savez(saved, **arrays)
    path = tmp_path / "sharded.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run(
        [sys.executable, "-c", SHARDED, str(path), str(saved)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(path) as data:
        out = dict(data)
    assert len(plain.loss_history) == 5
    np.testing.assert_allclose(out["history"], plain.loss_history, rtol=1e-12)
    np.testing.assert_allclose(out["values"], [plain.values[n] for n in FREE], rtol=1e-12)


def test_the_gauss_newton_decrement_is_the_reduction_the_full_step_predicts():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(60, 3))
    r = rng.normal(size=60)
    dz, *_ = np.linalg.lstsq(J, -r, rcond=None)
    expected = np.sum((J @ dz) ** 2) / np.sum(r**2)
    assert float(lsq.gauss_newton_decrement(r, J)) == pytest.approx(expected, rel=1e-12)
    # A rank-deficient J (a column repeated): at least the reduction its span allows.
    K = np.concatenate([J[:, :2], J[:, :1]], axis=1)
    dz, *_ = np.linalg.lstsq(K, -r, rcond=None)
    assert float(lsq.gauss_newton_decrement(r, K)) >= np.sum((K @ dz) ** 2) / np.sum(r**2) - 1e-12
    assert float(lsq.gauss_newton_decrement(np.zeros(60), J)) == 0.0


def test_a_noisy_fit_stops_where_no_step_can_lower_the_loss(noisy, noisy_fits):
    """Near the minimum of a noisy fit the trial points' predicted reductions fall below the
    loss's roughness and are rejected as often as not, so optimistix's test (which needs an
    accepted step) may never hold; the fit stops by the Gauss-Newton decrement instead, and the
    decrement computed here from the fit's own Jacobian confirms it."""
    start, batches = noisy
    result = noisy_fits["lm"]
    assert result.converged and result.message.startswith("converged: a Gauss-Newton step")
    theta = [result.values[n] for n in FREE]
    _, r, J, _ = simulate_with_jacobian("mh", result.params, batches, FREE, theta, dt=DT)
    r, J = np.asarray(r), np.asarray(J)
    dz, *_ = np.linalg.lstsq(J, -r, rcond=None)
    assert np.sum((J @ dz) ** 2) / np.sum(r**2) < 1e-10
    # One trial point fewer, the test did not hold yet.
    short = fit("mh", start, batches, FREE, optimizer="lm", steps=result.steps - 1, dt=DT)
    assert not short.converged and short.loss > result.loss
