"""Shared fixtures. Every random number in the suite comes from a seeded generator.

The suite runs on as many worker processes as there are cores (``pytest -n 2`` on two), so
each worker's BLAS gets one thread: set before numpy is first imported, here in the process
that starts the workers, which inherit it. Two workers with a two-thread OpenBLAS each spin
against each other (measured: 46-53 s against 29-30 s for the same two Monte Carlo tests
run side by side). A value set by the caller is kept.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest

from lqgobs_drake import PlanarRobot


@pytest.fixture
def rng():
    return np.random.default_rng(20120514)


@pytest.fixture(scope="session")
def planar_robot():
    return PlanarRobot()
