"""Forward- and reverse-mode value and gradient of the fitting loss agree, and with central
finite differences."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import muscle_jax as mj
from fitting import make_batches, make_transform, weighted_loss
from fitting.gradients import (
    FORWARD_MODE_MAX_CONTRACTIONS,
    FORWARD_MODE_MAX_FREE,
    TANGENT_VALUES_PER_PASS,
    gradient_mode,
    tangent_group,
    value_and_grad,
)
from fitting.loss import contractions_per_device
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.params import params_to_values, with_values

#: Short ramps at a coarse step: the test is about derivatives, not accuracy.
RAMPS = (mj.Ramp(-27.0, duration=0.05, after=0.03), mj.Ramp(8.0, duration=0.05, after=0.03))
DT = 5e-4
CASES = {
    "h": ("fv_k", "fv_vmax", "fv_c_ec", "fv_b_ec"),
    "mh": ("T_ec", "T_co"),
    "ed": ("A", "B", "C", "D", "xi_ec"),
}


def _loss(model, default_params):
    """A loss in unconstrained variables over two noisy ramps, and a start away from the truth."""
    true = default_params[model]
    protocols = [mj.isokinetic(r, t_end=RAMPS[0].t_end) for r in RAMPS]
    force = np.asarray(mj.sweep(model, true, mj.stack(protocols), dt=DT).F)
    force = force + np.random.default_rng(1).normal(0.0, 0.02, force.shape)
    trials = tuple(
        Trial(f"t{i}", None, p, f, {"kind": "isokinetic"})
        for i, (p, f) in enumerate(zip(protocols, force, strict=True))
    )
    data = Dataset("rat GM", 30.0, "simulated in the test", True, {}, trials)
    names = CASES[model]
    start = [1.2 * params_to_values(true)[n] for n in names]
    params = with_values(true, dict(zip(names, start, strict=True)))
    batches = make_batches(data, params)
    tr = make_transform(names, start)

    def loss(z):
        values = dict(zip(names, tr.to_values(z), strict=True))
        return weighted_loss(model, params, batches, values, dt=DT)

    return loss, jnp.asarray(tr.to_z(start))


@pytest.fixture(scope="module")
def compiled(default_params):
    """Per model, built once for the module: the loss, its start, and its value and gradient in
    reverse and in forward mode, each jitted, so that a second test of the same model reuses
    what the first compiled."""
    made = {}

    def get(model):
        if model not in made:
            loss, z = _loss(model, default_params)
            reverse = jax.jit(value_and_grad(loss, "reverse"))
            made[model] = loss, z, reverse, jax.jit(value_and_grad(loss, "forward"))
        return made[model]

    return get


@pytest.mark.parametrize("model", sorted(CASES))
def test_forward_and_reverse_mode_agree_with_each_other_and_finite_differences(model, compiled):
    _, z, reverse, forward = compiled(model)
    n = z.shape[0]
    f_rev, g_rev = reverse(z)
    f_fwd, g_fwd = forward(z)
    assert float(f_fwd) == pytest.approx(float(f_rev), rel=1e-14)
    np.testing.assert_allclose(np.asarray(g_fwd), np.asarray(g_rev), rtol=1e-9, atol=0)
    for i in range(n):
        h = 1e-5
        e = jnp.zeros_like(z).at[i].set(h)
        # The loss values of the reverse-mode function: its forward pass is the loss itself.
        fd = (float(reverse(z + e)[0]) - float(reverse(z - e)[0])) / (2 * h)
        assert float(g_fwd[i]) == pytest.approx(fd, rel=1e-4), CASES[model][i]


def test_forward_mode_maps_over_starts(compiled):
    loss, z, reverse, _ = compiled("mh")
    Z = jnp.stack([z, z + 0.1])
    f, g = jax.vmap(value_and_grad(loss, "forward"))(Z)
    for k in range(2):
        f_k, g_k = reverse(Z[k])
        assert float(f[k]) == pytest.approx(float(f_k), rel=1e-14)
        np.testing.assert_allclose(np.asarray(g[k]), np.asarray(g_k), rtol=1e-9)


def test_auto_mode_takes_forward_mode_for_few_free_constants_or_few_contractions():
    assert gradient_mode("auto", 1) == "forward"
    assert gradient_mode("auto", FORWARD_MODE_MAX_FREE) == "forward"
    assert gradient_mode("auto", FORWARD_MODE_MAX_FREE + 1) == "reverse"
    many = FORWARD_MODE_MAX_FREE + 1
    assert gradient_mode("auto", many, FORWARD_MODE_MAX_CONTRACTIONS) == "forward"
    assert gradient_mode("auto", many, FORWARD_MODE_MAX_CONTRACTIONS + 1) == "reverse"
    assert gradient_mode("auto", FORWARD_MODE_MAX_FREE, 10**6) == "forward"
    assert gradient_mode("reverse", 1) == "reverse"
    assert gradient_mode("forward", 9) == "forward"
    assert gradient_mode("forward", 9, 10**6) == "forward"


def test_tangents_go_in_two_passes_only_where_two_fit_the_cheap_size():
    n = FORWARD_MODE_MAX_FREE + 1  # 5
    # 16 contractions: 4 tangents per pass fit 64 values, 2 passes carry 5.
    assert tangent_group(n, 16, "cpu") == TANGENT_VALUES_PER_PASS // 16 == 4
    # One pass of all 5 already fits; 32 contractions would need 3 passes of 2: one pass.
    assert tangent_group(n, TANGENT_VALUES_PER_PASS // n, "cpu") == n
    assert tangent_group(n, 32, "cpu") == n
    assert tangent_group(n, 10**4, "cpu") == n
    # Few free constants, an unknown batch, or another platform: one pass.
    assert tangent_group(FORWARD_MODE_MAX_FREE, 32, "cpu") == FORWARD_MODE_MAX_FREE
    assert tangent_group(n, None, "cpu") == n
    assert tangent_group(n, 16, "gpu") == n


def test_forward_mode_in_two_passes_gives_the_reverse_mode_gradient(compiled):
    loss, z, reverse, _ = compiled("ed")
    # Claiming 16 contractions per device: on the CPU the 5 tangents go in passes of 4 and 1.
    group = tangent_group(z.shape[0], 16, jax.default_backend())
    assert group == (4 if jax.default_backend() == "cpu" else z.shape[0])
    f, g = jax.jit(value_and_grad(loss, "forward", contractions=16))(z)
    f_rev, g_rev = reverse(z)
    assert float(f) == pytest.approx(float(f_rev), rel=1e-14)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_rev), rtol=1e-9, atol=0)


def test_contractions_per_device_is_the_largest_batch_split_across_the_mesh():
    batches = [SimpleNamespace(force=np.zeros((n, 7))) for n in (3, 5)]
    assert contractions_per_device(batches) == 5
    devices = len(jax.devices())
    assert contractions_per_device(batches, mj.batch_mesh()) == -(-5 // devices)
    assert contractions_per_device(batches, mj.batch_mesh(1)) == 5


def test_an_unknown_mode_is_refused():
    with pytest.raises(mj.MuscleJaxError, match="unknown gradient mode 'backward'"):
        gradient_mode("backward", 2)
