"""Strict test settings: float64 on, implicit rank promotion raises, shared parameter sets."""

import jax
import pytest

import muscle_jax as mj

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def default_params():
    """The default parameter set of each model."""
    return {name: mj.load_params(None, model=name) for name in mj.MODELS}
