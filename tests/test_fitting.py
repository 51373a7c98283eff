"""The fitting layer: parameter recovery, loss gradients, masks, identifiability."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from fitting import fit, gauss_newton, make_batches, make_transform, weighted_loss
from fitting.loss import batch_params
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.params import with_values

RAMPS = (mj.Ramp(-27.0), mj.Ramp(8.0), mj.Ramp(-35.0, after=0.6), mj.Ramp(8.0, after=0.6))
#: CE step (s) of the recovery tests, one per 1 ms sample: their data are simulated at the step
#: they are fitted at, so the model is exact at any step and the recovery is the fit's, not the
#: step's.
COARSE_DT = 1e-3


def synthetic(model, params, ramps=RAMPS, noise=0.0, seed=0, dt=mj.DEFAULT_DT):
    """A dataset simulated from known constants at CE step ``dt`` (s), with seeded Gaussian
    noise of SD ``noise`` (N) (lengths of the ramps' own recordings)."""
    t_end = max(r.t_end for r in ramps)
    res = mj.isokinetic_sweep(model, params, list(ramps), dt=dt)
    rng = np.random.default_rng(seed)
    trials = []
    for i, r in enumerate(ramps):
        full = mj.isokinetic(r, muscle=params.muscle, t_end=t_end)
        n = round(r.t_end / full.sample_dt) + 1
        proto = mj.Protocol(full.time[:n], full.l_m[:n], full.stimulation[:n], full.sample_dt)
        force = np.asarray(res.traces.F[i, :n]) + noise * rng.normal(size=n)
        info = {"kind": "isokinetic", "velocity_mm_s": r.velocity, "after_s": r.after}
        trials.append(Trial(f"t{i}", None, proto, force, info))
    return Dataset("rat GM", 30.0, "simulated in the test", True, {}, tuple(trials))


#: The ED truth's B (F_o/l_oce) in the recovery test: ed_default's B is 0 (its kernel fit keeps
#: the amplitudes non-negative, and B went to that bound), where neither a start 30 % off nor a
#: relative recovery of B means anything.
RECOVERY_ED_B = 30.0


def _off(params, names, factor=1.3):
    return with_values(params, {n: factor * float(getattr(params.history, n)) for n in names})


@pytest.mark.parametrize(
    "model, free", [("mh", ("T_ec", "T_co")), ("ed", ("A", "B", "C", "D", "xi_ec"))]
)
def test_parameter_recovery_from_noise_free_traces(model, free, default_params):
    true = default_params[model]
    if model == "ed":
        true = with_values(true, {"B": RECOVERY_ED_B})
    data = synthetic(model, true, dt=COARSE_DT)
    start = _off(true, free)
    result = fit(model, start, make_batches(data, start), free, steps=100, dt=COARSE_DT)
    assert result.converged, result.message
    for name in free:
        assert result.values[name] == pytest.approx(float(getattr(true.history, name)), rel=0.01)
    assert result.rmse_N < 1e-4
    # The two fast kernel terms (time constants 7 ms and 2 ms) act almost alike on these ramps:
    # the fit must say so, with the number, rather than present them as independent results.
    flagged = result.uncertainty.unidentifiable
    assert set(flagged) <= {"B", "C"}
    for name, why in flagged.items():
        assert "correlation" in why and np.isfinite(result.uncertainty.stderr[name])


def test_noisy_fit_covers_the_truth_within_three_standard_errors(default_params):
    true = default_params["mh"]
    data = synthetic("mh", true, ramps=RAMPS[:2], noise=0.02, seed=3)
    start = _off(true, ("T_ec", "T_co"), 0.8)
    result = fit("mh", start, make_batches(data, start), ("T_ec", "T_co"), steps=60)
    assert result.converged
    for name in ("T_ec", "T_co"):
        se = result.uncertainty.stderr[name]
        assert 0 < se < 0.5 * abs(float(getattr(true.history, name)))
        assert abs(result.values[name] - float(getattr(true.history, name))) < 3 * se
    assert result.rmse_N == pytest.approx(0.02, rel=0.15)
    assert result.uncertainty.residual_sd == pytest.approx(0.02, rel=0.15)


def test_confounded_constants_are_reported_not_identifiable(default_params):
    # With f_co = 0, x_offset enters only through H_ec = f_ec (l/l_oce - x_offset) + h_ec, so
    # h_ec and x_offset move the force along one direction only.
    true = default_params["mh"]
    true = true._replace(history=true.history._replace(f_co=0.0))
    data = synthetic("mh", true, ramps=RAMPS[1:2])
    result = fit("mh", true, make_batches(data, true), ("h_ec", "x_offset"), steps=3)
    unident = result.uncertainty.unidentifiable
    assert set(unident) == {"h_ec", "x_offset"}
    assert all("ill-conditioned" in why or "correlation" in why for why in unident.values())
    assert all(np.isinf(result.uncertainty.stderr[n]) for n in ("h_ec", "x_offset"))


def _z_loss(model, params, batches, names):
    tr = make_transform(names, [float(getattr(params.history, n)) for n in names])

    @jax.jit
    def loss(z):
        values = dict(zip(names, tr.to_values(z), strict=True))
        return weighted_loss(model, params, batches, values)

    return loss, jnp.asarray(tr.to_z([float(getattr(params.history, n)) for n in names]))


def test_loss_gradient_matches_finite_differences_in_unconstrained_variables(default_params):
    true = default_params["ed"]
    data = synthetic("ed", true, ramps=RAMPS[:2], noise=0.02)
    names = ("A", "D", "xi_ec", "a")
    start = with_values(true, {"A": 2.0, "D": 0.3, "xi_ec": 2.5, "a": -4.0})
    loss, z = _z_loss("ed", start, make_batches(data, start), names)
    grad = np.asarray(jax.grad(loss)(z))
    for i, name in enumerate(names):
        h = 1e-5
        e = jnp.zeros_like(z).at[i].set(h)
        fd = (float(loss(z + e)) - float(loss(z - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4), name


def test_padding_a_trial_changes_neither_loss_nor_gradient(default_params):
    true = default_params["mh"]
    data = synthetic("mh", true, ramps=RAMPS[:1], noise=0.02)
    (trial,) = data.trials
    proto = trial.protocol
    extra = 150
    time = np.concatenate([proto.time, proto.time[-1] + proto.sample_dt * np.arange(1, extra + 1)])
    padded = mj.Protocol(
        time,
        np.concatenate([proto.l_m, np.full(extra, proto.l_m[-1])]),
        np.concatenate([proto.stimulation, np.zeros(extra)]),
        proto.sample_dt,
    )
    # A second trial forces the first into a padded bucket of 501 samples.
    long_trial = Trial("long", None, padded, np.concatenate([trial.force, np.ones(extra)]), {})
    alone = make_batches(data, true)
    together = make_batches(Dataset("m", None, "", True, {}, (trial, long_trial)), true)
    assert together[0].force.shape == (2, len(time))
    names = ("T_ec", "T_co")

    def loss_and_grad(batches, index):
        def f(theta):
            values = dict(zip(names, theta, strict=True))
            b = batches[0]
            err = (
                mj.sweep("mh", batch_params(true, b, values), b.protocols, over="both").F - b.force
            )
            w = b.weights[index]
            return jnp.sum(w * err[index] ** 2) / jnp.sum(w)

        return jax.value_and_grad(f)(jnp.asarray([-5.0, -2.5]))

    v1, g1 = loss_and_grad(alone, 0)
    v2, g2 = loss_and_grad(together, 0)
    assert float(v1) == pytest.approx(float(v2), rel=1e-12)
    np.testing.assert_allclose(g1, g2, rtol=1e-10)
    assert float(jnp.sum(together[0].mask[0])) == len(proto.time)


def test_fit_refuses_bad_requests(default_params):
    true = default_params["mh"]
    data = synthetic("mh", true, ramps=RAMPS[:1])
    batches = make_batches(data, true)
    with pytest.raises(mj.MuscleJaxError, match="unknown constant"):
        fit("mh", true, batches, ("T_xx",))
    with pytest.raises(mj.MuscleJaxError, match="at least one"):
        fit("mh", true, batches, ())
    with pytest.raises(mj.MuscleJaxError, match="optimizer"):
        fit("mh", true, batches, ("T_ec",), optimizer="newton")


def _toy_value_and_grad(radius):
    """A quadratic loss around z = 3 that is NaN beyond ``radius`` of the origin."""

    def vg(Z):
        Z = np.asarray(Z)
        f = np.sum((Z - 3.0) ** 2, axis=1)
        g = 2.0 * (Z - 3.0)
        outside = np.linalg.norm(Z, axis=1) > radius
        return np.where(outside, np.nan, f), np.where(outside[:, None], np.nan, g)

    return vg


def test_a_step_into_nan_is_halved_until_the_loss_is_finite():
    from fitting.optimize import _backtrack

    Z = np.zeros((1, 2))
    f, g = _toy_value_and_grad(10.0)(Z)
    step = np.array([[40.0, 40.0]])  # lands far outside, where the loss is NaN
    Z_new, f_new, _, ok = _backtrack(_toy_value_and_grad(10.0), Z, f, g, step, armijo=False)
    assert ok[0] and np.isfinite(f_new[0])
    assert np.linalg.norm(Z_new[0]) <= 10.0 and np.linalg.norm(Z_new[0]) > 5.0


def test_an_unrecoverable_nan_stops_the_start_at_its_last_good_point():
    # Every step from the start leads into NaN: the fit keeps the start and says so.
    from fitting.checkpoints import Loop
    from fitting.optimize import _step

    vg = _toy_value_and_grad(1e-300)
    Z = np.zeros((1, 2))
    f, g = np.array([18.0]), np.array([[-6.0, -6.0]])
    loop = Loop(0, Z, f, g, np.zeros(1, bool), np.zeros(1, int), np.zeros(1, bool), [18.0], ())

    def direction(g, state, Z):
        return -g, state

    after = _step(loop, vg, direction, 1.0, "adam", (1e-9, 1e-10, 3))
    assert after.done[0] and after.failed[0]
    np.testing.assert_array_equal(after.Z, Z)
    assert after.f[0] == 18.0


def test_the_same_seed_gives_the_same_fit(default_params):
    true = default_params["mh"]
    data = synthetic("mh", true, ramps=RAMPS[:1], noise=0.02, seed=2)
    start = _off(true, ("T_ec", "T_co"))
    batches = make_batches(data, start)
    runs = [fit("mh", start, batches, ("T_ec", "T_co"), starts=3, seed=7, steps=15) for _ in "ab"]
    assert runs[0].values == runs[1].values
    assert runs[0].start_losses == runs[1].start_losses


def test_paper_recipe_recovers_mh_time_constants(default_params):
    """The staged recipe on noise-free traces: T_co from a long isometric contraction, then
    T_ec from a stretch with an after-phase, each normalised."""
    from fitting.recipes import run_recipe

    true = default_params["mh"]
    stretch = synthetic("mh", true, ramps=(mj.Ramp(8.0, after=0.6),), dt=COARSE_DT).trials[0]
    iso = mj.isometric(float(mj.elements.optimum_mtc_length(true.muscle)), stim_off=0.85, t_end=0.9)
    iso_force = np.asarray(mj.simulate("mh", true, iso, dt=COARSE_DT).F)
    trials = (
        Trial("iso", None, iso, iso_force, {"kind": "isometric", "role": "isometric_long"}),
        stretch,
    )
    data = Dataset("rat GM", 30.0, "simulated in the test", True, {}, trials)
    start = with_values(true, {"T_ec": 1.3 * true.history.T_ec, "T_co": 0.7 * true.history.T_co})
    final, stages = run_recipe("mh", start, data, dt=COARSE_DT, steps=60)
    assert [s.free for s in stages] == [("T_co",), ("T_ec",)]
    assert final.converged and set(final.per_trial_rmse_N) == {"iso", "t0"}
    assert final.values["T_co"] == pytest.approx(true.history.T_co, rel=0.01)
    assert final.values["T_ec"] == pytest.approx(true.history.T_ec, rel=0.01)


def test_mh_permanent_fraction_is_recovered_from_the_published_start(default_params):
    """Freeing ``p_ec`` from 0 (the published MH) finds the permanent fraction that made the
    data; the logistic transform starts it at ``FRACTION_MARGIN`` inside its bound."""
    true = with_values(default_params["mh"], {"p_ec": 0.4})
    data = synthetic("mh", true, ramps=(mj.Ramp(8.0, after=0.6),))
    start = default_params["mh"]
    result = fit("mh", start, make_batches(data, start), ("p_ec",), steps=60)
    assert result.converged, result.message
    assert result.values["p_ec"] == pytest.approx(0.4, rel=0.01)
    assert result.rmse_N < 1e-4


def test_non_negative_names_are_mapped_by_exp_and_others_stay_linear():
    t = make_transform(["A", "B", "f_ec"], [2.0, 0.5, 24.0], non_negative=("A", "B"))
    assert t.kinds == ("positive", "positive", "linear")
    z = t.to_z([2.0, 0.5, 24.0])
    np.testing.assert_allclose(z, [np.log(2.0), np.log(0.5), 1.0])
    assert np.all(np.asarray(t.to_values(jnp.array([-40.0, -5.0, -3.0])))[:2] > 0)
    with pytest.raises(ValueError, match="must be positive"):
        t.to_z([2.0, -0.5, 24.0])
    with pytest.raises(ValueError, match="not free constants"):
        make_transform(["A"], [1.0], non_negative=("B",))
    with pytest.raises(ValueError, match="sign class of their own"):
        make_transform(["T_ec"], [-6.0], non_negative=("T_ec",))


def test_fit_refuses_a_kept_positive_constant_that_starts_negative():
    """Table 2's B (-1.56) cannot start a fit that keeps the kernel amplitudes positive."""
    p = mj.load_params("ed_table2")
    with pytest.raises(mj.MuscleJaxError, match=r"^B must be positive to be fitted"):
        fit("ed", p, [], ("A", "B"), non_negative=("A", "B"))


def test_fraction_transform_round_trips_and_keeps_inside_the_bounds():
    t = make_transform(["p_ec", "p_co"], [0.25, 0.0])
    z = t.to_z([0.25, 0.0])
    values = np.asarray(t.to_values(jnp.asarray(z)))
    assert values[0] == pytest.approx(0.25, rel=1e-12)
    assert values[1] == pytest.approx(0.01, rel=1e-12)  # a start on the bound moves inside
    eps = 1e-6
    numeric = (np.asarray(t.to_values(jnp.asarray(z + eps))) - values) / eps
    np.testing.assert_allclose(t.dvalue_dz(z), numeric, rtol=1e-4)
    with pytest.raises(ValueError, match="fraction"):
        t.to_z([1.5, 0.2])


def test_constants_of_very_different_magnitude_are_not_called_insensitive(default_params):
    """``pee_p`` beside ``F_o``: the force depends on both, although the Jacobian column of
    ``pee_p`` in its own units is about 1e15 times larger (d F / d pee_p is ``exp(r l_m)``, with
    a steep PEE of ``r`` = 0.75 /mm carrying the same passive force at optimum length)."""
    p0 = default_params["mh"]
    l_opt = float(optimum_mtc_length(p0.muscle))
    pee_p = p0.muscle.pee_p * np.exp((p0.muscle.pee_r - 0.75) * l_opt)
    true = with_values(p0, {"pee_r": 0.75, "pee_p": pee_p})
    data = synthetic("mh", true, ramps=RAMPS[:1], noise=0.02, seed=1)
    batches = make_batches(data, true)
    names = ("F_o", "pee_p")
    unc = gauss_newton("mh", true, batches, names, [true.muscle.F_o, true.muscle.pee_p], dt=1e-4)
    assert unc.unidentifiable == {}
    assert all(np.isfinite(unc.stderr[n]) and unc.stderr[n] > 0 for n in names)
