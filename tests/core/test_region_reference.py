"""The region obstacle's compiled, screened membership test (``core.region_kernel``) against
a plain reference evaluation of the same region: the Boole sum of the tails at every fine
time and sub-step bound, no screen, no block bounds, scipy's tails (``reference_sums``), on
the robots' default limits (quadrotor, 3-D point robot, planar robot), on seeded random
targets and on targets placed at the region's boundary by bisection.

Tolerance: the decisions agree exactly, except for targets whose largest Boole sum lies
within 1e-12 of p (there the two evaluations' rounding may differ): none of the random
targets is, some of the bisected ones are (the test asks that most are not). The block
screen's bounds are checked to contain every mean and chord bound of their blocks (a
structure test of what lets the compiled test skip a block).
"""

import numpy as np
import pytest
from conftest import with_default_limits
from scipy.stats import norm

from lqgobs_drake.core.geometry.shapes import Ball
from lqgobs_drake.core.obstacle.region import LimitedObstacle
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath

#: Sums this close to p are left out of the exact comparison (module doc).
TIE = 1e-12
#: Start velocities (m/s) of the states tested, per scenario: at rest and moving.
CASES = {
    "3-window": [None, [-1.2, -0.6, 0.3]],
    "forest-1k": [None, [1.5, 0.4, -0.3]],
    "l-corridor": [[1.2, -0.8]],
}


def reference_sums(region, x_hat, targets) -> np.ndarray:
    """(T, k): at every fine time and every sub-step's bound, the Boole sum of the rows'
    tails (scipy.stats.norm.sf of the standardised margins, every row, both sides)."""
    z_hi, z_lo = region.margins(x_hat, targets)
    return norm.sf(z_hi).sum(-1) + norm.sf(z_lo).sum(-1)


def reference_inside(region, x_hat, targets):
    """(inside, clear): the reference decisions (k,) and which of them are clear of p by
    more than ``TIE``."""
    sums = reference_sums(region, x_hat, targets)
    inside = np.any(sums > region.p, axis=0)
    tied = ~np.any(sums > region.p + TIE, axis=0) & np.any(sums > region.p - TIE, axis=0)
    return inside, ~tied


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    """(name, robot, policy, [(x_hat in linear coordinates, position), ...]) with the
    scenario's default limits certified."""
    name = request.param
    scenario = with_default_limits(name)
    robot = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policy = SelectionPolicy(
        robot, path, p=scenario.p, bound=scenario.bound, limits=robot.limits
    )  # fmt: skip
    states = []
    for velocity in CASES[name]:
        v = None if velocity is None else np.array(velocity, dtype=float)
        x = robot.initial_state(np.asarray(scenario.start, dtype=float), v)
        states.append(x)
    return name, robot, policy, scenario, states


def boundary_targets(region, x_lin, inside_pts, free_pts, steps=30):
    """Targets within a hair of the region's boundary: bisection (on the reference) between
    pairs of an inside and a free target, then nudged by ± 1e-9 and ± 1e-6 of the pair's
    distance along their segment."""
    lo, hi = free_pts.copy(), inside_pts.copy()
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ins, _ = reference_inside(region, x_lin, mid)
        hi = np.where(ins[:, None], mid, hi)
        lo = np.where(ins[:, None], lo, mid)
    direction = hi - lo
    out = [lo, hi]
    for nudge in (1e-9, 1e-6):
        scale = nudge / max(float(np.max(np.abs(direction))), 1e-300)
        out += [lo - scale * direction, hi + scale * direction]
    return np.vstack(out)


def test_compiled_test_is_the_reference_boole_sum(case, rng):
    name, robot, policy, scenario, states = case
    d = np.size(scenario.path[0])
    for x in states:
        region = policy.region_obstacle(robot.cell_at(x))
        x_lin = robot.linear_coordinates(x)
        here = robot.configuration(x)
        targets = here + rng.uniform(-3.0, 3.0, (300, d))
        want, clear = reference_inside(region, x_lin, targets)
        assert clear.all()  # random targets are not within a hair of p
        # Both answers must be well represented for the comparison to mean something.
        assert 20 < want.sum() < 280, (name, int(want.sum()))
        got = region.contains(x_lin, targets)
        np.testing.assert_array_equal(got[clear], want[clear])
        inside_pts = targets[want][:40]
        free_pts = targets[~want][:40]
        m = min(len(inside_pts), len(free_pts))
        edge = boundary_targets(region, x_lin, inside_pts[:m], free_pts[:m])
        want_e, clear_e = reference_inside(region, x_lin, edge)
        assert 0 < want_e.sum() < edge.shape[0]
        np.testing.assert_array_equal(region.contains(x_lin, edge)[clear_e], want_e[clear_e])
        # Asked again for the same estimate (the cycle's shared data reused): the same.
        np.testing.assert_array_equal(region.contains(x_lin, edge)[clear_e], want_e[clear_e])
        # Bisected to 6 m / 2³⁰: most sums are still clear of p by more than the tie band.
        assert clear_e.mean() > 0.5, clear_e.mean()


def test_furthest_free_and_the_selection_match_the_reference(case, rng):
    """The region's furthest free target, and the selector's pick over the offered path
    candidates (collision and region), against the reference region test on every one."""
    name, robot, policy, scenario, states = case
    # One ball on the path a little ahead of the start, so that the collision test binds too.
    ahead = policy.path.candidates[min(30, policy.path.candidates.shape[0] - 1)]
    world = World((Ball(ahead, 0.3),))
    for x in states:
        cell = robot.cell_at(x)
        region = policy.region_obstacle(cell)
        x_lin = robot.linear_coordinates(x)
        offered = policy.offered(robot.configuration(x))
        cands = policy.path.candidates[offered]
        want, clear = reference_inside(region, x_lin, cands)
        assert clear.all()
        free = np.flatnonzero(~want)
        assert region.furthest_free(x_lin, cands) == (free[-1] if free.size else -1)
        collision = policy.obstacle(cell, world)
        both = LimitedObstacle(collision, region)
        outside = np.flatnonzero(~want & ~np.asarray(collision.contains(x_lin, cands)))
        assert both.furthest_free(x_lin, cands) == (outside[-1] if outside.size else -1)
        # Shuffled targets: the furthest free one in that order too (chunks from the end).
        order = rng.permutation(cands.shape[0])
        free = np.flatnonzero(~want[order])
        assert region.furthest_free(x_lin, cands[order]) == (free[-1] if free.size else -1)


def test_block_bounds_contain_every_mean_of_their_block(case, rng):
    """Structure: the block screen's interval of each row (``RegionBlocks.bounds``) contains
    the row's mean at every grid time of the block and every sub-step's chord bound."""
    name, robot, policy, scenario, states = case
    d = np.size(scenario.path[0])
    x = states[-1]
    region = policy.region_obstacle(robot.cell_at(x))
    x_lin = robot.linear_coordinates(x)
    targets = robot.configuration(x) + rng.uniform(-3.0, 3.0, (50, d))
    upper, lower, _ = region.blocks.bounds(x_lin, targets)  # (nb, k, r)
    z_hi, z_lo = region.margins(x_lin, targets)
    inv = region.inv_sd[:, None, :]
    # Back from the margins to the tested values (upper side: the top of the chord bound;
    # lower side: its bottom), on the rows whose bound on that side is finite.
    hi_rows, lo_rows = np.isfinite(region.upper), np.isfinite(region.lower)
    top = (region.upper - z_hi / inv)[:, :, hi_rows]
    bottom = (region.lower + z_lo / inv)[:, :, lo_rows]
    K = region.num_fine - 2
    size = region.blocks.size
    assert upper.shape[0] == -(-K // size)
    for b in range(upper.shape[0]):
        grid = np.arange(b * size, min((b + 1) * size, K) + 1)
        sub = region.num_fine + np.arange(b * size, min((b + 1) * size, K))
        for idx in (grid, sub):
            # Rounding of the back-conversion only (the margins are scaled by 1/σ).
            tol_hi = 1e-9 * (1.0 + np.abs(top[idx]))
            tol_lo = 1e-9 * (1.0 + np.abs(bottom[idx]))
            assert np.all(top[idx] <= upper[b][None][:, :, hi_rows] + tol_hi), (name, b)
            assert np.all(bottom[idx] >= lower[b][None][:, :, lo_rows] - tol_lo), (name, b)
