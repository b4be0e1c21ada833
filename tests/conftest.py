"""Shared test fixtures."""

from __future__ import annotations

import os

import pytest

# Tests compare against float64 references; JAX code is float32 by default and casts explicitly.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

from vinejax.paths import shared_real_data_dir  # noqa: E402


@pytest.fixture(scope="session")
def real_dir():
    """Folder with the paper authors' 003.png / 003.json / 003_info.json; skips when absent."""
    d = shared_real_data_dir()
    if d is None:
        pytest.skip("../shared/data/real is not present")
    return d


@pytest.fixture(scope="session")
def setup():
    """The default camera set-up (calib/default.json)."""
    from vinejax.camera_model import CameraSetup

    return CameraSetup.load()


@pytest.fixture(scope="session")
def planner(setup):
    """One warmed-up Planner on the default set-up, shared by the control tests (JIT once)."""
    from vinejax.control.planner import Planner

    p = Planner(setup=setup)
    p.warmup()
    return p
