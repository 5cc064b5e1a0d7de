"""The LQG-Obstacle between tabulated times (docs/method.md §4, "Between tabulated times").

Oracles: the deterministic closed-loop mean rolled out with exact matrix exponentials on a
grid of about 1 ms (for the quadrotor, the between-frame flow plus the frame's update), and
the covariance propagated on the same fine grid; both independent of the bounds under test.
"""

import numpy as np
import pytest
from scipy.linalg import expm

from lqgobs_drake import Box, Disc, LQGObsError, LQGObstacle
from lqgobs_drake.core.geometry.shapes import Sphere
from lqgobs_drake.core.model.prediction import discrete_step
from lqgobs_drake.robots.planar import PlanarRobot
from lqgobs_drake.robots.quadrotor.model import QuadrotorRobot
from lqgobs_drake.scenario import load_scenario

#: Fine sub-steps per table step: 34 for Δ = 1/30 s, i.e. 0.98 ms.
SUBSTEPS = 34


@pytest.fixture(scope="module")
def planar():
    return PlanarRobot(radius=0.1)


@pytest.fixture(scope="module")
def quad_cell():
    robot = QuadrotorRobot()
    return robot.cell_at(np.array([2.0, 2.0, 1.5] + [0.0] * 10))


def _flow_and_jump(loop, sampled):
    """(A_f, B_f, M_f) between samples and the jump J applied at each t_{j+1} (I if none).

    The quadrotor cell's ``A_aug``/``B_aug``/``M_aug`` are its between-frame flow; the frame's
    update ``x̂⁺ = x̂⁻ + K (H x − H x̂⁻)`` acts on the mean as ``J = [[I, 0], [K H, I − K H]]``.
    """
    A, B, M = loop.A_aug, loop.B_aug, loop.M_aug
    n2 = A.shape[0]
    if not sampled:
        return (A, B, M), np.eye(n2)
    n = n2 // 2
    KH = loop.K @ loop.model.H
    jump = np.block([[np.eye(n), np.zeros((n, n))], [KH, np.eye(n) - KH]])
    return (A, B, M), jump


def _fine_rollout(loop, tables, x_hat, targets, *, sampled=False):
    """Means (S, k, d) of the configuration on the fine grid t = i Δ / SUBSTEPS, 0 ≤ t ≤ T,
    from ŷ(0) = (x̂, x̂) with each target held (exact exponentials of the flow)."""
    (A, B, _), jump = _flow_and_jump(loop, sampled)
    n2, d = A.shape[0], B.shape[1]
    h = tables.time_step / SUBSTEPS
    block = np.zeros((n2 + d, n2 + d))
    block[:n2, :n2], block[:n2, n2:] = A, B
    step = expm(block * h)
    F, G = step[:n2, :n2], step[:n2, n2:]
    C = loop.C_aug
    y = np.tile(np.concatenate([x_hat, x_hat]), (targets.shape[0], 1))
    out = [y @ C.T]
    num_steps = tables.num_times - 2
    for _ in range(num_steps):
        for _ in range(SUBSTEPS):
            y = y @ F.T + targets @ G.T
            out.append(y @ C.T)
        y = y @ jump.T  # the frame's update (identity for a continuous loop): C̃ J = C̃
    return np.array(out)


def _min_signed_distance(grown, means):
    """Least signed distance (k,) of means (S, k, d) to the grown primitives, m."""
    return np.min([g.signed_distance(means).min(axis=0) for g in grown], axis=0)


def _planar_world():
    """Discs and rotated boxes scattered 1.5–8 m around the origin (seeded, fixed)."""
    rng = np.random.default_rng(7)
    world = []
    for _ in range(14):
        centre = rng.uniform(-8, 8, 2)
        if np.linalg.norm(centre) < 1.5:
            continue
        if rng.random() < 0.5:
            world.append(Disc(centre, rng.uniform(0.2, 0.6)))
        else:
            world.append(Box(centre, rng.uniform(0.3, 1.2, 2), yaw=rng.uniform(0, np.pi)))
    return world


def test_lqr_obstacle_holds_along_the_continuous_mean(planar, rng):
    # A fast robot (3 m/s) and far targets (5–10 m): the mean moves up to ~0.3 m per step.
    world = _planar_world()
    tube = LQGObstacle(planar, world, p=1.0)
    grid = LQGObstacle(planar, world, p=1.0, tables=tube.tables, between_samples=False)
    x_hat = np.array([0.0, 0.0, 3.0 * np.cos(0.4), 3.0 * np.sin(0.4)])
    angle = rng.uniform(0, 2 * np.pi, 600)
    dist = rng.uniform(5, 10, 600)
    targets = np.column_stack([dist * np.cos(angle), dist * np.sin(angle)])
    means = _fine_rollout(planar.closed_loop, tube.tables, x_hat, targets)
    grown = [o.grown(planar.radius) for o in world]
    enters = _min_signed_distance(grown, means) < -1e-9  # round-off only
    # The ∞ entry is a point the rollout over [0, T] does not reach: add it.
    limit = tube.tables.means(x_hat, targets)[-1]
    enters |= _min_signed_distance(grown, limit[None]) < -1e-9
    inside = tube.contains(x_hat, targets)
    grid_inside = grid.contains(x_hat, targets)
    # Sound: no entering target is called free (tolerance: none beyond 1e-9 m round-off).
    assert not np.any(enters & ~inside), targets[enters & ~inside]
    # The case exercises the gap: the grid alone misses some of them.
    assert np.any(enters & ~grid_inside)
    assert 100 < inside.sum() < 500


def test_quadrotor_lqr_obstacle_holds_between_frames(quad_cell, rng):
    # Between frames the true state flows without the update; the jumps leave it alone.
    radius = QuadrotorRobot().radius
    rot = np.array([[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0], [0, 0, 1]])
    world = [
        Sphere((3.6, 2.4, 1.5), 0.25),
        Sphere((2.4, 3.7, 1.2), 0.3),
        Box((3.2, 1.0, 1.5), (0.3, 0.8, 1.0), rotation=rot),
        Box((1.0, 3.0, 1.8), (0.6, 0.2, 0.6)),
    ]
    cell = quad_cell
    obs = LQGObstacle(cell, world, p=1.0, tables=cell.tables)
    grid = LQGObstacle(cell, world, p=1.0, tables=cell.tables, between_samples=False)
    x_lin = np.zeros(13)  # linear coordinates: hover offsets, φ − m g = 0
    x_lin[:3] = [2.0, 2.0, 1.5]
    x_lin[3:5] = [1.2, 0.8]  # 1.4 m/s
    angle = rng.uniform(0, 2 * np.pi, 300)
    dist = rng.uniform(1.5, 3.5, 300)
    targets = np.column_stack(
        [2.0 + dist * np.cos(angle), 2.0 + dist * np.sin(angle), rng.uniform(1.0, 2.0, 300)]
    )
    means = _fine_rollout(cell.closed_loop, cell.tables, x_lin, targets, sampled=True)
    # The rollout's frame times agree with the tables (an independent check of the oracle).
    np.testing.assert_allclose(
        means[::SUBSTEPS], cell.tables.means(x_lin, targets)[:-1], atol=1e-9, rtol=0
    )
    grown = [o.grown(radius) for o in world]
    enters = _min_signed_distance(grown, means) < -1e-9
    enters |= _min_signed_distance(grown, cell.tables.means(x_lin, targets)[-1][None]) < -1e-9
    inside = obs.contains(x_lin, targets)
    assert not np.any(enters & ~inside), targets[enters & ~inside]
    assert np.all(inside[grid.contains(x_lin, targets)])
    assert 30 < inside.sum() < 270


def _fine_covariance_ratio(loop, tables, *, sampled, substeps=SUBSTEPS):
    """max over t in each step of λ_max(Σ̄_j^{-1/2} Σ_q(t) Σ̄_j^{-1/2}) (N,), Σ_q(t) propagated
    exactly on the fine grid from Y(0) = diag(P, 0)."""
    (A, B, M), jump = _flow_and_jump(loop, sampled)
    F_h, _, Q_h = discrete_step(A, B, M, tables.time_step / substeps)
    n2 = A.shape[0]
    n = n2 // 2
    Y = np.zeros((n2, n2))
    Y[:n, :n] = loop.P
    C = loop.C_aug
    out = []
    F, _, Q = tables.step
    for j in range(tables.num_times - 2):
        chol = np.linalg.cholesky(tables.between.Sigma_bar[j])
        Ym, worst = Y, 0.0
        for _ in range(substeps + 1):
            X = np.linalg.solve(chol, np.linalg.solve(chol, C @ Ym @ C.T).T)
            worst = max(worst, np.linalg.eigvalsh(0.5 * (X + X.T))[-1])
            Ym = F_h @ Ym @ F_h.T + Q_h
        out.append(worst)
        Y = F @ Y @ F.T + Q  # the tables' own step (the fine one above is independent)
    return np.array(out)


@pytest.mark.parametrize("which", ["planar", "quadrotor"])
def test_covariance_bound_dominates_between_samples(planar, quad_cell, which):
    loop, tables = (
        (planar.closed_loop, LQGObstacle(planar, []).tables)
        if which == "planar"
        else (quad_cell.closed_loop, quad_cell.tables)
    )
    ratio = _fine_covariance_ratio(loop, tables, sampled=which == "quadrotor", substeps=17)
    # Σ̄_j ⪰ Σ_q(t) on every step (1e-9: round-off of the eigenvalue test).
    assert np.all(ratio <= 1 + 1e-9)
    # And not much larger: within 15 % in variance at the median step (measured 1.4 % for
    # the planar robot, 5 % for the quadrotor).
    assert np.median(ratio) > 0.85


@pytest.mark.parametrize("which", ["planar", "quadrotor"])
def test_chord_error_bounds_the_fine_path(planar, quad_cell, which, rng):
    if which == "planar":
        loop, tables, sampled = planar.closed_loop, LQGObstacle(planar, []).tables, False
        x_hat = np.array([0.3, -0.2, 3.0, 1.0])
        targets = rng.uniform(-10, 10, size=(20, 2))
    else:
        loop, tables, sampled = quad_cell.closed_loop, quad_cell.tables, True
        x_hat = np.zeros(13)
        x_hat[:6] = [2.0, 2.0, 1.5, 1.0, -0.5, 0.2]
        targets = np.array([2.0, 2.0, 1.5]) + rng.uniform(-3.5, 3.5, size=(20, 3))
    means = _fine_rollout(loop, tables, x_hat, targets, sampled=sampled)  # (S, k, d)
    N = tables.num_times - 2
    a = means[:-1:SUBSTEPS][:N]
    b = means[SUBSTEPS::SUBSTEPS][:N]
    u = (np.arange(SUBSTEPS + 1) / SUBSTEPS)[None, :, None, None]
    steps = np.stack([means[j * SUBSTEPS : (j + 1) * SUBSTEPS + 1] for j in range(N)])
    chord = a[:, None] + u * (b - a)[:, None]
    true = np.linalg.norm(steps - chord, axis=-1).max(axis=1)  # (N, k)
    exact_bound = tables.between.chord_error(x_hat, targets)
    _, _, fast_bound = tables.between_values(x_hat, targets)
    # Both bounds hold on every step (1e-12 m: round-off of the rollout) ...
    assert np.all(exact_bound >= true - 1e-12)
    assert np.all(fast_bound >= exact_bound * (1 - 1e-9))
    # ... and are not loose where the deviation matters (its largest value): measured 1.1×
    # (planar) and 1.1× (quadrotor) for the exact bound, 3.4× and 2.4× for the fast one.
    worst = np.unravel_index(np.argmax(true), true.shape)
    assert exact_bound[worst] < 2.0 * true[worst]
    assert fast_bound[worst] < 5.0 * true[worst]


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_nested_in_p_and_contains_the_grid_answer(planar, bound, rng):
    world = _planar_world()
    x_hat = np.array([0.5, 0.2, 2.5, -1.0])
    targets = rng.uniform(-9, 9, size=(1500, 2))
    tables = LQGObstacle(planar, []).tables
    previous = None
    for p in (0.01, 0.03, 0.1, 0.3, 1.0):
        tube = LQGObstacle(planar, world, p=p, bound=bound, tables=tables)
        grid = LQGObstacle(planar, world, p=p, bound=bound, tables=tables, between_samples=False)
        inside = tube.contains(x_hat, targets)
        assert np.all(inside[grid.contains(x_hat, targets)]), f"p={p}: grid ⊄ between"
        if previous is not None:
            assert np.all(previous[inside]), f"p={p}: not nested in the smaller p's"
        previous = inside
    assert 0 < previous.sum() < previous.size


@pytest.mark.parametrize("p", [0.03, 0.2])
def test_quadrotor_nested_and_contains_the_grid_answer(quad_cell, p, rng):
    world = [
        Sphere((3.0, 2.5, 1.5), 0.3),
        Box((1.2, 3.0, 1.5), (0.2, 1.5, 3.0)),
        Box((2.5, 0.8, 1.0), (1.0, 0.3, 2.0)),
    ]
    cell = quad_cell
    x_lin = np.zeros(13)
    x_lin[:6] = [2.0, 2.0, 1.5, 0.8, 0.4, 0.0]
    targets = np.array([2.0, 2.0, 1.5]) + rng.uniform(-3.0, 3.0, size=(400, 3))
    loose = LQGObstacle(cell, world, p=p, tables=cell.tables).contains(x_lin, targets)
    tight = LQGObstacle(cell, world, p=p / 3, tables=cell.tables).contains(x_lin, targets)
    grid = LQGObstacle(cell, world, p=p, tables=cell.tables, between_samples=False)
    assert np.all(loose[grid.contains(x_lin, targets)])
    assert np.all(tight[loose])
    assert 0 < loose.sum() < loose.size


@pytest.mark.parametrize("name", ["disc", "l-corridor"])
def test_cost_in_conservativeness_is_small(name, rng):
    scenario = load_scenario(name)
    robot = scenario.robot_model()
    x_hat = np.concatenate([scenario.start, scenario.start_velocity])
    tube = LQGObstacle(robot, scenario.obstacles, p=scenario.p, bound=scenario.bound)
    grid = LQGObstacle(
        robot,
        scenario.obstacles,
        p=scenario.p,
        bound=scenario.bound,
        tables=tube.tables,
        between_samples=False,
    )
    # Targets spread about the guiding path (where the selector looks), 0.3 m to each side.
    pts = np.asarray(scenario.path, dtype=float)
    seg = rng.integers(0, pts.shape[0] - 1, 4000)
    along = pts[seg] + rng.random(4000)[:, None] * (pts[seg + 1] - pts[seg])
    targets = along + rng.normal(scale=0.3, size=along.shape)
    inside = tube.contains(x_hat, targets)
    grid_inside = grid.contains(x_hat, targets)
    assert np.all(inside[grid_inside])
    changed = int(np.sum(inside & ~grid_inside))
    free = int(np.sum(~grid_inside))
    # Measured (seeded): disc 27 of 938 free targets (2.9 %), l-corridor 25 of 1,345 (1.9 %).
    print(f"{name}: {changed} of {free} free targets now inside")
    assert free > 500 and changed < 0.05 * free, (changed, free)


def test_degraded_covariance_keeps_the_bound(planar, rng):
    import dataclasses

    from lqgobs_drake.core.selection.policy import (
        initial_covariance_rows,
        tables_with_initial_covariance,
    )

    loop = planar.closed_loop
    tables = LQGObstacle(planar, []).tables
    rows = initial_covariance_rows(tables, loop.model.C)
    root = rng.normal(size=(4, 4)) * 0.05
    P = loop.P + root @ root.T - 0.3 * np.diag(np.diag(loop.P))  # larger and smaller parts
    P = 0.5 * (P + P.T)
    degraded = tables_with_initial_covariance(tables, rows, loop.P, P)
    obs = LQGObstacle(planar, _planar_world(), tables=degraded)  # accepted: Σ̄ was updated
    assert obs.tables.between.grid_covariance is degraded.Sigma_q
    # The updated Σ̄ dominates the degraded covariance on the fine grid (Y(0) = diag(P, 0)).
    ratio = _fine_covariance_ratio(
        dataclasses.replace(loop, P=P), degraded, sampled=False, substeps=9
    )
    assert np.all(ratio <= 1 + 1e-9)


def test_replaced_covariance_is_refused(planar):
    import dataclasses

    tables = LQGObstacle(planar, []).tables
    scaled = dataclasses.replace(tables, Sigma_q=2.0 * tables.Sigma_q)
    with pytest.raises(LQGObsError, match="with_initial_covariance_change"):
        LQGObstacle(planar, _planar_world(), tables=scaled)
    bare = dataclasses.replace(tables, between=None)
    with pytest.raises(LQGObsError, match="between-sample bounds"):
        LQGObstacle(planar, _planar_world(), tables=bare)
    # The grid-only test needs neither.
    LQGObstacle(planar, _planar_world(), tables=scaled, between_samples=False)


def test_quadrotor_with_tables_equals_a_fresh_obstacle(quad_cell, rng):
    """The selector builds one cell's obstacle from another's (``with_tables``: the grown
    primitives and broad phase shared); it answers as one built for that cell from scratch."""
    robot = QuadrotorRobot()
    other = robot.cell_at(np.array([3.4, 1.1, 2.2] + [0.0] * 10))
    assert other.key != quad_cell.key
    world = [
        Sphere((3.0, 2.5, 1.5), 0.3),
        Box((1.2, 3.0, 1.5), (0.2, 1.5, 3.0)),
        Box((2.5, 0.8, 1.0), (1.0, 0.3, 2.0)),
        Box((3.0, 1.8, 2.6), (0.6, 0.3, 0.4), yaw=0.5),
    ]
    first = LQGObstacle(quad_cell, world, p=0.05, tables=quad_cell.tables)
    copy = first.with_tables(other, other.tables)
    fresh = LQGObstacle(other, world, p=0.05, tables=other.tables)
    assert copy.obstacles is first.obstacles and copy.reach == fresh.reach
    x_lin = np.zeros(13)
    x_lin[:6] = [3.4, 1.1, 2.2, 0.5, -0.3, 0.1]
    targets = np.array([3.4, 1.1, 2.2]) + rng.uniform(-2.5, 2.5, size=(400, 3))
    inside = copy.contains(x_lin, targets)
    np.testing.assert_array_equal(inside, fresh.contains(x_lin, targets))
    np.testing.assert_array_equal(inside, fresh._reference_contains(x_lin, targets))
    assert 0 < inside.sum() < inside.size


@pytest.mark.parametrize("budget", [None, 0])
def test_furthest_free_refines_from_the_end_and_keeps_the_full_answer(budget):
    # furthest_free runs the first pass on every target and refines only the last undecided
    # ones, in growing groups (or, over its pair budget, screens with the grid test first and
    # tests groups in full; budget 0 forces that path): the same index as the last target
    # that `contains` calls free, on random worlds, the three bounds and p (300 cases each,
    # exact equality).
    rng = np.random.default_rng(11)
    robot = PlanarRobot(radius=0.1)
    for trial in range(300):
        discs = [Disc(rng.uniform(-3, 8, 2), rng.uniform(0.2, 0.8)) for _ in range(3)]
        boxes = [Box(rng.uniform(-3, 8, 2), rng.uniform(0.2, 2, 2), yaw=rng.uniform(0, 3))]
        p = (0.01, 0.2, 1.0)[trial % 3]
        bound = ("ellipsoid", "halfspace", "exact")[(trial // 3) % 3]
        obstacle = LQGObstacle(robot, discs + boxes, p=p, bound=bound)
        if budget is not None:
            obstacle.first_pass_budget = budget
        x_hat = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2)]
        steps = np.linspace(0.0, 1.0, int(rng.integers(5, 60)))[:, None]
        targets = steps * rng.uniform(2, 10, 2)[None, :]
        free = np.flatnonzero(~obstacle.contains(x_hat, targets))
        expected = int(free[-1]) if free.size else -1
        assert obstacle.furthest_free(x_hat, targets) == expected, trial


def test_quadrotor_cells_share_flow_bounds_with_the_same_numbers():
    """The quadrotor's cells take the flow's between-sample bounds computed once; a cell's
    tables are then bit-for-bit those computed from scratch (exact equality: the same
    arithmetic, only done once), and bounds for another step length are refused."""
    import dataclasses

    from lqgobs_drake.core.model.prediction import flow_bounds
    from lqgobs_drake.core.model.sampled_data import sampled_data_tables
    from lqgobs_drake.errors import ModelError
    from lqgobs_drake.robots.quadrotor.cache import C_POSITION
    from lqgobs_drake.robots.quadrotor.linearization import (
        hover_linearization_at,
        kalman_from_discrete,
    )

    cells = QuadrotorRobot().cells
    shared = cells._build((4, -3, 5)).tables
    lin = hover_linearization_at(cells.key_position((4, -3, 5)), cells.reference, cells.params)
    Nd = lin.W @ cells.measurement_noise @ lin.W.T
    kf = kalman_from_discrete(cells.F, cells.Qd, lin.H, Nd, cells.frame_period, name="x")
    args = (lin.A, lin.B, cells.motion_density, lin.H, Nd, cells.lqr.L, cells.lqr.E, kf.K)
    fresh = sampled_data_tables(
        *args, kf.P_plus, C_POSITION, cells.frame_period, horizon=cells.horizon
    )
    for field in dataclasses.fields(fresh.between):
        assert np.array_equal(
            getattr(fresh.between, field.name), getattr(shared.between, field.name)
        )
    assert np.array_equal(fresh.Sigma_q, shared.Sigma_q) and np.array_equal(fresh.CF, shared.CF)
    other = flow_bounds(
        cells.flow_bounds.generator,
        np.hstack([C_POSITION, np.zeros_like(C_POSITION)]),
        time_step=2 * cells.frame_period,
    )
    with pytest.raises(ModelError, match="flow bounds for steps of"):
        sampled_data_tables(
            *args, kf.P_plus, C_POSITION, cells.frame_period, horizon=cells.horizon, bounds=other
        )
