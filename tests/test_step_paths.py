"""The fast paths of the CE step give the results of the plain formulation: the quadratic-SEE path
against the general power law (values and gradients, every SEE constant), the one-kernel history
forces against the filters they stand for, the early exit of the Newton loop against solving each
contraction alone, and the batch predicates."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax import elements as el
from muscle_jax.history.exponential_decay import (
    ed_force,
    ed_held,
    ed_history_init,
    ed_induce,
    ed_step_force,
)
from muscle_jax.history.modified_hill import (
    MHHistory,
    mh_force,
    mh_held,
    mh_induce,
    mh_step_force,
)
from muscle_jax.numerics import batch_all, batch_any, solve_increasing

#: A coarse step keeps the gradient tests short; the paths are the same at every dt.
DT = 5e-4


def test_power_laws_and_their_derivatives():
    x = jnp.linspace(0.2, 3.0, 7)
    u = 2.3
    np.testing.assert_allclose(el.power(x, u), np.asarray(x) ** u, rtol=1e-14)
    dx = jax.vmap(jax.grad(el.power, argnums=0), in_axes=(0, None))(x, u)
    du = jax.vmap(jax.grad(el.power, argnums=1), in_axes=(0, None))(x, u)
    np.testing.assert_allclose(dx, u * np.asarray(x) ** (u - 1), rtol=1e-13)
    np.testing.assert_allclose(du, np.asarray(x) ** u * np.log(x), rtol=1e-13, atol=1e-15)

    # The quadratic path: x * x, with the general derivative in both arguments.
    np.testing.assert_array_equal(el.square_power(x, 2.0), np.asarray(x) * np.asarray(x))
    for argnum in (0, 1):
        square = jax.vmap(jax.grad(el.square_power, argnums=argnum), in_axes=(0, None))(x, 2.0)
        general = jax.vmap(jax.grad(el.power, argnums=argnum), in_axes=(0, None))(x, 2.0)
        np.testing.assert_allclose(square, general, rtol=1e-13, atol=1e-15)

    b = jnp.asarray([-3.0, -0.5, 0.25, 4.0])
    np.testing.assert_allclose(el.reciprocal(b), 1.0 / np.asarray(b), rtol=1e-15)
    slope = jax.vmap(jax.grad(el.reciprocal))(b)
    np.testing.assert_allclose(slope, -1.0 / np.asarray(b) ** 2, rtol=1e-14)


def test_see_force_square_path_equals_power_law():
    m = mj.load_params("rat_gm", model="h").muscle
    assert m.see_u == el.SQUARE_EXPONENT
    lengths = jnp.linspace(m.l_osee - 0.5, m.l_osee + 2.0, 11)
    np.testing.assert_allclose(
        el.see_force(m, lengths, square=True), el.see_force(m, lengths), rtol=1e-13, atol=0.0
    )
    for argnums in (0, 1):
        square = jax.jacfwd(lambda mm, x: el.see_force(mm, x, square=True), argnums)(m, lengths)
        general = jax.jacfwd(el.see_force, argnums)(m, lengths)
        leaves = zip(
            jax.tree_util.tree_leaves(square), jax.tree_util.tree_leaves(general), strict=True
        )
        for a, b in leaves:
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_batch_predicates_are_unbatched_reductions():
    values = jnp.asarray([2.0, 2.0, 2.5])
    assert bool(batch_all(values[0] == 2.0))
    every = jax.vmap(lambda v: batch_all(v == 2.0))(values)
    some = jax.vmap(lambda v: batch_any(v == 2.5))(values)
    np.testing.assert_array_equal(every, [False, False, False])
    np.testing.assert_array_equal(some, [True, True, True])
    assert bool(jnp.all(jax.vmap(lambda v: batch_all(v == 2.0))(values[:2])))


def test_early_exit_gives_each_contraction_its_own_root():
    # Start points at different distances from the roots: in a batch the loop runs until the
    # slowest has converged, and every member must come out as when solved alone.
    def root(theta, x0):
        return solve_increasing(lambda x: x**3 + theta * x - 2.0, x0, -10.0, 10.0, 8, 1e-13)

    thetas = jnp.asarray([1.0, 1.0, 3.0, 0.5])
    starts = jnp.asarray([0.999999, -4.0, 0.6, 9.0])
    batched = jax.vmap(root)(thetas, starts)
    alone = [float(root(t, s)) for t, s in zip(thetas, starts, strict=True)]
    np.testing.assert_array_equal(batched, alone)
    grads = jax.vmap(jax.grad(root))(thetas, starts)
    # Implicit gradient dx/dtheta = -x / (3 x^2 + theta) at each root.
    x = np.asarray(batched)
    np.testing.assert_allclose(grads, -x / (3 * x**2 + np.asarray(thetas)), rtol=1e-9)


def test_ed_step_force_equals_the_filters():
    c = mj.load_params(None, model="ed").history
    rng = np.random.default_rng(3)
    h = ed_history_init()
    for _ in range(20):
        h = ed_induce(c, h, 0.8, rng.normal(0.0, 1e-3), 1e-4)
    for Q, dl_hat in ((0.7, -3e-4), (0.2, 5e-4), (1.0, 0.0)):
        direct = ed_force(c, ed_induce(c, h, Q, dl_hat, 1e-4), Q)
        fast = ed_step_force(c, ed_held(c, h, 1e-4), Q, dl_hat)
        assert float(fast) == pytest.approx(float(direct), rel=1e-13, abs=1e-16)


@pytest.mark.parametrize("permanent", [0.0, 0.3])
def test_mh_step_force_equals_the_accumulators(permanent):
    p = mj.load_params(None, model="mh")
    c = p.history._replace(p_ec=permanent, p_co=0.5 * permanent)
    h = MHHistory(*(jnp.asarray(v) for v in (2e-3, -1e-3, 4e-4, -3e-4, -0.4)))
    for Q, dl_hat, v_hat, x in ((0.7, -3e-4, -3.0, 0.98), (0.4, 2e-4, 2.0, 1.03)):
        direct = mh_force(c, mh_induce(c, h, Q, dl_hat, v_hat, 0.0, 1e-4, h.v_ef), Q, x, 0.0)
        held = mh_held(c, h, h.v_ef, 0.0, 1e-4)
        fast = mh_step_force(c, held, Q, dl_hat, v_hat, x, 0.0)
        assert float(fast) == pytest.approx(float(direct), rel=1e-13)


def _protocols():
    ramps = [mj.Ramp(-27.0, duration=0.05), mj.Ramp(8.0, duration=0.05)]
    t_end = max(r.t_end for r in ramps)
    return mj.stack([mj.isokinetic(r, t_end=t_end) for r in ramps])


@pytest.fixture(scope="module")
def see_loss():
    """Mean squared force of two ramps as a function of the SEE constants, compiled once per
    model; the parameters are batched per contraction (as the fitting loss passes them)."""
    protocols = _protocols()
    names = ("see_u", "see_s", "l_osee")

    def make(model):
        p = mj.load_params(None, model=model)

        @jax.jit
        def loss(theta):
            m = p.muscle._replace(**dict(zip(names, theta, strict=True)))
            batch = jax.tree_util.tree_map(
                lambda v: jnp.broadcast_to(v, (2,)), p._replace(muscle=m)
            )
            trace = mj.sweep(model, batch, protocols, over="both", dt=DT)
            return jnp.mean(trace.F**2) / p.muscle.F_o**2

        return loss, jnp.asarray([float(getattr(p.muscle, n)) for n in names])

    return {model: make(model) for model in ("h", "mh", "ed")}


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
@pytest.mark.parametrize("see_u", [2.0, 2.2])
def test_see_gradients_match_finite_differences(model, see_u, see_loss):
    # At u = 2 the gradient comes from the quadratic path, the differences from the general one.
    loss, theta = see_loss[model]
    theta = theta.at[0].set(see_u)
    grad = np.asarray(jax.grad(loss)(theta))
    assert np.all(np.isfinite(grad))
    for i in range(len(theta)):
        h = 1e-5 * abs(float(theta[i]))
        e = jnp.zeros_like(theta).at[i].set(h)
        fd = (float(loss(theta + e)) - float(loss(theta - e))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=2e-4), i
        assert abs(fd) > 1e-6, "the constant must matter, or the test proves nothing"


def test_mixed_exponents_in_one_batch_equal_each_alone():
    # One member with u != 2 sends the whole batch down the general path; each member's trace
    # must still be what it is alone (where the other one takes the quadratic path).
    p = mj.load_params(None, model="mh")
    proto = mj.isokinetic(mj.Ramp(-27.0, duration=0.05))
    exponents = np.array([2.0, 2.2])
    batch = jax.tree_util.tree_map(lambda v: jnp.full(2, v), p)
    batch = batch._replace(muscle=batch.muscle._replace(see_u=jnp.asarray(exponents)))
    together = mj.sweep("mh", batch, proto, over="params", dt=DT)
    for i, u in enumerate(exponents):
        alone = mj.simulate(
            "mh", p._replace(muscle=p.muscle._replace(see_u=float(u))), proto, dt=DT
        )
        np.testing.assert_allclose(together.F[i], alone.F, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
@pytest.mark.parametrize("scheme", ["backward_euler", "sdirk2"])
def test_the_see_path_chosen_before_tracing_gives_the_per_step_choice(model, scheme):
    # simulate reads the SEE path from concrete constants and the SDIRK step compiles that path
    # alone; traced constants keep the per-step cond; square_see=False: the general path.
    p = mj.load_params(None, model=model)
    proto = mj.isokinetic(mj.Ramp(-27.0, duration=0.05))
    dt = DT if scheme == "backward_euler" else 1e-3

    def run(p, **kw):
        return mj.simulate(model, p, proto, dt=dt, scheme=scheme, **kw).F

    per_step = jax.jit(run)(p)
    np.testing.assert_allclose(run(p), per_step, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(run(p, square_see=False), per_step, rtol=1e-12, atol=1e-11)
    # Chosen once, the SDIRK step has no cond on the path; backward Euler keeps its own.
    once, per_step_jaxpr = jax.make_jaxpr(lambda: run(p))(), jax.make_jaxpr(run)(p)
    conds = [str(jaxpr).count("cond[") for jaxpr in (once, per_step_jaxpr)]
    if scheme == "sdirk2":
        assert conds[0] < conds[1], conds
    else:
        assert conds[0] == conds[1], conds


def test_a_quadratic_see_declared_against_the_constants_is_refused_or_unsolved():
    p = mj.load_params(None, model="h")
    p = p._replace(muscle=p.muscle._replace(see_u=2.2))
    proto = mj.isokinetic(mj.Ramp(-27.0, duration=0.05))
    with pytest.raises(mj.ParameterError, match="see_u is not 2"):
        mj.simulate("h", p, proto, dt=DT, square_see=True)
    with pytest.raises(mj.ParameterError, match="True, False or None"):
        mj.simulate("h", p, proto, dt=DT, square_see="yes")
    traced = jax.jit(lambda p: mj.simulate("h", p, proto, dt=DT, square_see=True).status)(p)
    assert np.all(np.asarray(traced) == mj.models.base.UNSOLVED)
    honest = jax.jit(lambda p: mj.simulate("h", p, proto, dt=DT).status)(p)
    assert np.all(np.asarray(honest) == mj.models.base.SOLVED)
