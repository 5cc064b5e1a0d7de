"""What the quadrotor's cells share in their region obstacles (``core.obstacle.region``
``FlowParts``, ``SelectionPolicy._build_region``): a region built with a policy's shared parts
is the one built from scratch, array by array and to the bit; the flow's mean tables are each
cell's own to round-off (the frame's update acts on x − x̂ only); the covariance maps give
the covariances the explicit products give; loops that differ get parts of their own.

Oracles: ``region_obstacle`` without parts (everything computed from the cell alone);
``fine_states`` with the cell's own step and its explicit covariances ``Ys`` carried to the
rows (``C Ys Cᵀ``) and through ``variance_envelope``.
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from lqgobs_drake import QuadrotorRobot
from lqgobs_drake.core.obstacle.region import (
    DEFAULT_REFINE,
    fine_states,
    flow_parts,
    mean_steady,
    region_obstacle,
    region_rows,
    row_means,
    row_tables,
    same_mean_step,
    same_step,
    variance_envelope,
)
from lqgobs_drake.core.selection.policy import SelectionPolicy
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.errors import ModelError

HOVER = np.array([0.0, 0.0, 1.5])
#: Two hovers in different cells of the quadrotor's grid (0.5 m), one with a wider view.
POSITIONS = (HOVER, HOVER + [1.5, -1.0, 0.5])


@pytest.fixture(scope="module")
def quad():
    """(robot, policy, the two cells) with the quadrotor's default limits."""
    robot = QuadrotorRobot(limits="default")
    path = GuidingPath([HOVER, HOVER + [2.0, 0.0, 0.0]], 0.1)
    policy = SelectionPolicy(robot, path, p=0.01, bound="ellipsoid", limits=robot.limits)
    cells = [robot.cell_at(robot.initial_state(x)) for x in POSITIONS]
    assert cells[0].key != cells[1].key
    return robot, policy, cells


def scratch(robot, policy, loop, tables):
    """The region of ``loop`` and ``tables`` computed from them alone (no shared parts)."""
    _, _, x_bar, u_bar = robot.controller_gains()
    return region_obstacle(
        loop, tables, policy.limits, policy.region_p, x_bar=x_bar, u_bar=u_bar,
        between_samples=policy.between_samples,
    )  # fmt: skip


def assert_same(a, b, where="region"):
    """Every array, number and name reachable from ``a`` equals ``b``'s, to the bit."""
    if isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
        assert a.dtype == b.dtype, where
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif hasattr(a, "__dict__"):
        keys = [k for k in vars(a) if not k.startswith("_")]  # not the per-cycle caches
        assert keys == [k for k in vars(b) if not k.startswith("_")], where
        for k in keys:
            assert_same(getattr(a, k), getattr(b, k), f"{where}.{k}")
    else:
        assert a == b, where


def test_a_region_built_with_shared_parts_is_the_one_built_from_scratch(quad):
    robot, policy, (first, second) = quad
    policy.clear_memos()
    policy.region_obstacle(first)
    shared = policy.region_obstacle(second)
    (parts,) = policy.memo.flows.values()  # one flow for both cells
    # The second cell did use the first one's parts: its mean tables are theirs.
    assert shared.tables.UF is parts.means.RF
    assert shared.tables.row_drift is parts.row_drift
    fresh = scratch(robot, policy, second.closed_loop, second.tables)
    assert fresh.tables.UF is not parts.means.RF
    assert_same(shared.tables, fresh.tables, "tables")
    assert_same(shared, fresh)
    # And they are the second cell's, not the first's: its covariances differ; the blocks'
    # mean bounds are the first's, their deviations its own.
    other = policy.region_obstacle(first)
    assert not np.array_equal(other.tables.Sigma_u, shared.tables.Sigma_u)
    assert shared.blocks.mid is other.blocks.mid
    assert not np.array_equal(shared.blocks.sd_max, other.blocks.sd_max)


def test_the_flows_means_are_each_cells_own_to_round_off(quad):
    """The numerical check behind sharing the means: each cell's step (with its own frame
    update) acts on x = x̂ as the flow's does, and the means predicted with it agree with the
    flow's to round-off (1e-11 of the tables' largest entry: the N · refine products' rounding
    is ~1e-14 of it; any real difference in the loop would be far above)."""
    robot, policy, cells = quad
    _, _, x_bar, u_bar = robot.controller_gains()
    for cell in cells:
        loop, tables = cell.closed_loop, cell.tables
        rows = region_rows(loop, policy.limits, x_bar, u_bar)
        parts = flow_parts(loop, rows, tables.time_step, tables.num_times)
        step_dt, step_h = parts.steps
        assert not same_step(step_dt, tables.step)  # the update changes the step ...
        assert same_mean_step(step_dt, tables.step)  # ... but not on the mean
        own = row_means(tables.step, step_h, rows, tables.num_times - 2, DEFAULT_REFINE,
                        parts.bounds)  # fmt: skip
        for name in ("RF", "CG", "steady"):
            want, got = getattr(own, name), getattr(parts.means, name)
            assert np.max(np.abs(got - want)) <= 1e-11 * np.max(np.abs(want)), name
        for name in ("accel_x", "accel_c", "rate_gain"):
            want, got = getattr(own.between, name), getattr(parts.means.between, name)
            assert np.max(np.abs(got - want)) <= 1e-11 * np.max(np.abs(want)), name
        # The cell's mean from its own full step, as the tables' definition has it.
        n = loop.P.shape[0]
        Phi, _, _ = fine_states(tables.step, step_h, None, tables.num_times - 2, DEFAULT_REFINE)
        RF = rows.rows @ (Phi[:, :, :n] + Phi[:, :, n:])
        assert np.max(np.abs(parts.means.RF[:-1] - RF)) <= 1e-11 * np.max(np.abs(RF))


def test_the_covariance_maps_give_the_explicit_covariances(quad):
    """``Sigma_q`` against ``C Ys Cᵀ`` and ``Sigma_bar`` against ``variance_envelope`` of the
    explicit ``Ys`` (``fine_states``). Tolerance 1e-12 of each row's largest variance: the two
    sum the same products in another order (rounding ~1e-15 of it)."""
    robot, policy, cells = quad
    _, _, x_bar, u_bar = robot.controller_gains()
    cell = cells[1]
    loop, tables = cell.closed_loop, cell.tables
    rows = region_rows(loop, policy.limits, x_bar, u_bar)
    rt = row_tables(loop, tables, rows)
    parts = flow_parts(loop, rows, tables.time_step, tables.num_times)
    n = loop.P.shape[0]
    Y0 = np.zeros((2 * n, 2 * n))
    Y0[:n, :n] = loop.P
    K = (tables.num_times - 2) * DEFAULT_REFINE
    _, _, Ys = fine_states(tables.step, parts.steps[1], Y0, tables.num_times - 2, DEFAULT_REFINE)
    C = rows.rows
    want = C @ Ys @ C.T
    got = rt.Sigma_u[: K + 1]
    scale = np.einsum("kii->i", np.abs(want)).max()
    assert np.max(np.abs(got - want)) <= 1e-12 * scale
    flow = (loop.A_aug, loop.B_aug, loop.M_aug)
    env = variance_envelope(flow, C, Ys[:K], tables.time_step / DEFAULT_REFINE)
    got_env = rt.tables.between.Sigma_bar
    per_row = np.einsum("kii->ki", env).max(axis=0)  # (r,)
    diff = np.abs(np.einsum("kii->ki", got_env - env))
    assert np.all(diff <= 1e-12 * per_row[None])


def test_another_flow_gets_parts_of_its_own(quad):
    """A loop with another flow (twice the motion noise) is keyed apart: its region is its
    own from scratch, and not the shared flow's."""
    robot, policy, (first, _) = quad
    policy.clear_memos()
    base = policy.region_obstacle(first)
    loop = dataclasses.replace(first.closed_loop, M_aug=2.0 * first.closed_loop.M_aug)
    noisy = SimpleNamespace(key=("noisy",), closed_loop=loop, tables=first.tables)
    region = policy.region_obstacle(noisy)
    assert len(policy.memo.flows) == 2
    assert_same(region, scratch(robot, policy, loop, first.tables))
    assert not np.array_equal(region.tables.tables.between.Sigma_bar,
                              base.tables.tables.between.Sigma_bar)  # fmt: skip


def test_a_step_that_acts_otherwise_on_the_mean_predicts_its_own_means(quad):
    """Same flow, but a step whose target gain G differs (by 10 %): the flow's means are not
    this loop's, so the region predicts its own (equal to the one from scratch)."""
    robot, policy, (first, _) = quad
    policy.clear_memos()
    policy.region_obstacle(first)
    F, G, Q = first.tables.step
    tables = dataclasses.replace(first.tables, step=(F, 1.1 * G, Q))
    loop = dataclasses.replace(first.closed_loop, P=first.closed_loop.P.copy())
    other = SimpleNamespace(key=("other",), closed_loop=loop, tables=tables)
    region = policy.region_obstacle(other)
    (parts,) = policy.memo.flows.values()  # the same flow's parts ...
    assert region.tables.UF is not parts.means.RF  # ... but not its means
    assert not np.allclose(region.tables.tables.CG, parts.means.CG)
    assert_same(region, scratch(robot, policy, loop, tables))


def test_parts_of_another_flow_or_grid_are_refused(quad):
    robot, policy, (first, _) = quad
    _, _, x_bar, u_bar = robot.controller_gains()
    loop, tables = first.closed_loop, first.tables
    rows = region_rows(loop, policy.limits, x_bar, u_bar)
    parts = flow_parts(loop, rows, tables.time_step, tables.num_times)
    noisy = dataclasses.replace(loop, M_aug=2.0 * loop.M_aug)
    with pytest.raises(ModelError, match="parts are another"):
        row_tables(noisy, tables, rows, parts=parts)
    with pytest.raises(ModelError, match="parts are another"):
        row_tables(loop, tables, rows, refine=4, parts=parts)


def test_mean_steady_refuses_a_step_that_moves_the_error_mean(quad):
    _, _, (first, _) = quad
    F, G, Q = first.tables.step
    n = F.shape[0] // 2
    steady = mean_steady((F, G, Q))
    np.testing.assert_array_equal(steady[:n], steady[n:])
    # The fixed point of the whole step (1e-9: its conditioning, ~1e3, times the rounding).
    want = np.linalg.solve(np.eye(2 * n) - F, G)
    assert np.max(np.abs(steady - want)) <= 1e-9 * np.max(np.abs(want))
    biased = G.copy()
    biased[n:] += 1e-3
    with pytest.raises(ModelError, match="mean off 0"):
        mean_steady((F, biased, Q))
