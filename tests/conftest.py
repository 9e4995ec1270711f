"""Shared fixtures. ``import diffenv`` picks the backend (CUDA with a GPU, else LLVM;
``DIFFENV_BACKEND`` overrides), so every test runs on whatever this machine offers."""

import drjit as dr
import numpy as np
import pytest

import diffenv  # noqa: F401  (sets up libLLVM and the Mitsuba variant before anything else)
import mitsuba as mi


@pytest.fixture
def np_rng():
    """A seeded generator: every random choice in a test is reproducible."""
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _flush_jit_caches():
    """Release Dr.Jit's kernel and memory caches between tests (as Mitsuba's conftest does),
    so one test's arrays never pin memory for the next."""
    yield
    dr.flush_malloc_cache()


def uses_hw_texture() -> bool:
    """diffenv never uses hardware texture units; kept for tolerances that depend on the
    backend's float behaviour."""
    return mi.variant().startswith("cuda")
