"""Shared fixtures. Every random number in the suite comes from a seeded generator."""

import numpy as np
import pytest

from lqgobs_drake import PlanarRobot


@pytest.fixture
def rng():
    return np.random.default_rng(20120514)


@pytest.fixture(scope="session")
def planar_robot():
    return PlanarRobot()
