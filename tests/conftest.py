"""Strict test settings: float64 on, implicit rank promotion raises, shared parameter sets."""

import os

import jax
import pytest

import muscle_jax as mj
from muscle_jax.compilation_cache import NO_CACHE_ENV

# The command's persistent compilation cache stays off in tests (in this process and the
# subprocesses they start), so that they never write into the user's cache folder.
os.environ[NO_CACHE_ENV] = "1"

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def default_params():
    """The default parameter set of each model."""
    return {name: mj.load_params(None, model=name) for name in mj.MODELS}
