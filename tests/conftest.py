"""Shared fixtures.  Statistical tests use fixed seeds and state their bounds."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.lab.simulate import simulate


@pytest.fixture(scope="session")
def paper_clean():
    """The paper preset, 197 positions, no noise."""
    return simulate("paper", n_points=197, noise_px=0.0, seed=0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
