"""The safeguarded Newton solver and its implicit gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from muscle_jax.numerics import safe_divide, solve_increasing


def _root(theta, x0=0.0, lo=-10.0, hi=10.0, iterations=30):
    return solve_increasing(lambda x: x**3 + theta * x - 2.0, x0, lo, hi, iterations, 1e-13)


def test_root_and_implicit_gradient_match_analytic():
    theta = 1.0  # root x = 1; dx/dtheta = -x / (3 x^2 + theta) = -1/4
    assert float(_root(theta)) == pytest.approx(1.0, abs=1e-12)
    assert float(jax.grad(_root)(theta)) == pytest.approx(-0.25, abs=1e-10)


def test_root_outside_bracket_is_clipped_to_the_bound_quickly():
    # The root (x = 1) lies above hi = 0.5: four iterations already sit on the bound.
    assert float(_root(1.0, hi=0.5, iterations=4)) == pytest.approx(0.5, abs=1e-12)
    assert float(_root(1.0, lo=2.0, x0=3.0, iterations=4)) == pytest.approx(2.0, abs=1e-12)


def test_kinked_residual_converges():
    # Slopes 1 and 7 either side of zero, as the ED gain xi switches with the sign of dl.
    def root(offset):
        f = lambda x: jnp.where(x > 0, 7.0 * x, x) - offset  # noqa: E731
        return solve_increasing(f, -0.3, -1.0, 1.0, 6, 1e-13)

    assert float(root(0.7)) == pytest.approx(0.1, abs=1e-12)
    assert float(root(-0.2)) == pytest.approx(-0.2, abs=1e-12)
    assert float(jax.grad(root)(0.7)) == pytest.approx(1 / 7, rel=1e-9)


def test_safe_divide_has_no_nan():
    value, grad = jax.value_and_grad(lambda d: safe_divide(1.0, d))(0.0)
    assert np.isfinite(value) and np.isfinite(grad)
    assert float(safe_divide(1.0, -2.0)) == -0.5
