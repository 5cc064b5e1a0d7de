"""Input limits through ``SelectionPolicy`` (docs/method.md, "Limits and the trusted
region"): the region obstacle (at the limits' share of p) is excluded together with the
LQG-Obstacle, and the chosen target's commanded input stays
within the limit where it is deterministic (t = 0) and, in probability, at every instant."""

from __future__ import annotations

import numpy as np
import pytest

from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.robots.planar import PlanarRobot

ROBOT = PlanarRobot(radius=0.2)
PATH = GuidingPath([[0.0, 0.0], [8.0, 0.0]], 0.1)
AT_REST = np.zeros(4)


def test_a_limit_shortens_the_choice_and_keeps_the_input_within_it():
    free = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    limited = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", input_limit=1.0)
    far = free(AT_REST, AT_REST[:2], World(()))
    near = limited(AT_REST, AT_REST[:2], World(()))
    assert 0 <= near.index < far.index
    # At t = 0 the estimate is the state, so the input u = −L x̂ + E c is deterministic: the
    # chosen target's is within the limit (closed form; no tolerance beyond round-off).
    L, E, _, u_bar = ROBOT.controller_gains()
    u0 = u_bar - L @ AT_REST + E @ near.target
    assert np.abs(u0).max() < 1.0
    # Every instant: the region obstacle's own bound of P(|u_i| > u_max) at the chosen
    # target is at most its share of p, and the next candidate along the path is over it.
    cell = ROBOT.cell_at(AT_REST)
    control = limited.region_obstacle(cell)
    assert control.p == pytest.approx(limited.limits.share * 0.01)
    assert control.max_risk(AT_REST, near.target[None])[0] <= control.p
    beyond = PATH.candidates[near.index + 1]
    assert control.contains(AT_REST, beyond[None])[0]


def test_a_loose_limit_changes_nothing():
    free = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid")
    loose = SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", input_limit=1e6)
    x_hat = np.array([1.0, 0.2, 0.5, -0.1])
    a = free(x_hat, x_hat[:2], World(()))
    b = loose(x_hat, x_hat[:2], World(()))
    assert a.index == b.index and np.array_equal(a.target, b.target)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_bad_limits_name_the_field(bad):
    with pytest.raises(LQGObsError, match="input_limit"):
        SelectionPolicy(ROBOT, PATH, p=0.01, bound="ellipsoid", input_limit=bad)
