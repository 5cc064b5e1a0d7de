"""Recordings: the drawn target and predictions are the selector's, and the HTML renders.

The screenshot tests open a recording in headless Chromium (Debian's ``chromium`` package);
without it they fail.
"""

import shutil

import numpy as np
import pytest
from PIL import Image
from pydrake.geometry import Meshcat
from scipy.integrate import solve_ivp

from lqgobs_drake import load_scenario
from lqgobs_drake.core.selection.selection import select_target
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.visualization.meshcat import (
    PLANAR_DRAWING_HEIGHT,
    PREDICTED_PATH,
    TRAIL_STEP,
    animation_seconds,
    camera_pose,
    chosen_targets,
    draw_run,
    ellipsoid_frame,
    estimate_at,
    predictions,
    recording_commands,
    screenshot_budget_ms,
    screenshot_command,
    trail_pieces,
)
from lqgobs_drake.visualization.screenshot import take_screenshot


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    scenario = load_scenario("l-corridor")
    out = tmp_path_factory.mktemp("recording") / "l-corridor.html"
    result = run_scenario(scenario, seed=0, record=out)
    _, setup = build_diagram(scenario)
    return result, setup, out


def _matrix(values) -> np.ndarray:
    """A three.js matrix (16 numbers, column-major) as a (4, 4) array."""
    return np.asarray(values, dtype=float).reshape(4, 4).T


def test_recording_is_self_contained_html(recorded):
    result, _, out = recorded
    html = out.read_text()
    assert result.summary["reached_goal"] and not result.summary["collided"]
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert "<script src=" not in html and "<link " not in html
    assert "THREE.WebGLRenderer" in html  # the three.js/meshcat bundle is inline
    # The scene it replays: every obstacle where the scenario puts it, and the drawings.
    commands = recording_commands(html)
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    poses = {c["path"]: _matrix(c["matrix"]) for c in commands if c["type"] == "set_transform"}
    scenario = result.scenario
    for i, obs in enumerate(scenario.obstacles):
        path = f"/drake/visualizer/obstacle_{i}"
        assert path in objects
        np.testing.assert_allclose(poses[path][:2, 3], obs.center, atol=1e-12)
    assert f"/drake/visualizer/obstacle_{len(scenario.obstacles)}" not in objects
    for name in ("guiding_path", "trajectory", "target"):
        assert f"/drawing/{name}" in objects, name
    line = objects["/drawing/guiding_path"]
    vertices = line["geometries"][0]["data"]["attributes"]["position"]["array"].reshape(-1, 3)
    np.testing.assert_allclose(vertices[:, :2], scenario.path, atol=1e-6)  # float32: 1e-6 m
    # above the floor's grid lines (z = 0), which would hide parts of it (x = 8 is one)
    np.testing.assert_allclose(vertices[:, 2], PLANAR_DRAWING_HEIGHT, atol=1e-6)
    assert line["materials"][0]["color"] == (216 << 16) | (25 << 8) | 25  # (0.85, 0.1, 0.1)
    # The animation lasts the run (the last logged instant, to a frame of 1/30 s).
    assert animation_seconds(commands) == pytest.approx(result.times[-1], abs=1 / 30 + 1e-9)


def test_chosen_targets_are_the_selectors_choices(recorded):
    result, setup, _ = recorded
    times, targets = chosen_targets(result)
    assert times.size == result.cycle_times.size - 1 > 200
    x_hats = estimate_at(result, times)
    last = result.targets[0]
    for k in range(times.size):
        # the union the selector tests: the LQG-Obstacle and its limits' region
        _, obstacle, _ = setup.policy.obstacles_at(x_hats[k], setup.world)
        sel = select_target(obstacle, setup.path, x_hats[k], last)
        np.testing.assert_allclose(sel.target, targets[k], atol=1e-12)
        assert bool(sel.blocked) == bool(result.status[k, 0])
        last = sel.target


def _planar_covariances(loop, times) -> np.ndarray:
    """Σ_q(t) = C̃ Y(t) C̃ᵀ (len(times), d, d) of the planar robot's closed loop, from an
    integration of Ẏ = Ã Y + Y Ãᵀ + M̃, Y(0) = diag(P, 0) (paper Eq. (20)–(23)), with Ã and
    M̃ assembled here from the model's matrices and the gains L, K."""
    m = loop.model
    A, B, C, H = m.A, m.B, m.C, m.H
    n = A.shape[0]
    L, K = loop.L, loop.K
    A_t = np.block([[A, -B @ L], [K @ H, A - B @ L - K @ H]])
    M_t = np.block(
        [[m.motion_noise, np.zeros((n, n))], [np.zeros((n, n)), K @ m.measurement_noise @ K.T]]
    )
    Y0 = np.zeros((2 * n, 2 * n))
    Y0[:n, :n] = loop.P

    def rhs(_, y):
        Y = y.reshape(2 * n, 2 * n)
        return (A_t @ Y + Y @ A_t.T + M_t).ravel()

    span = (0.0, times[-1])
    sol = solve_ivp(rhs, span, Y0.ravel(), method="DOP853", t_eval=times, rtol=1e-11, atol=1e-14)
    assert sol.success
    Ys = sol.y.T.reshape(-1, 2 * n, 2 * n)
    C_t = np.hstack([C, np.zeros_like(C)])
    return np.einsum("ij,tjk,lk->til", C_t, Ys, C_t)


def test_drawn_ellipsoids_are_the_closed_loops_covariance(recorded):
    # Every ellipsoid in the recording is r_p² Σ_q(t_j) of an independent integration of the
    # covariance ODE, centred on the prediction's mean. Tolerance 1e-7 relative: the ODE is
    # integrated to 1e-11 and the tables are exact; the drawn shapes pass through float64.
    result, setup, out = recorded
    preds = predictions(result, setup, period=1.0)
    times = preds[0].times
    sigma = _planar_covariances(setup.robot.closed_loop, times)
    r_p = float(setup.obstacle.radius)
    commands = recording_commands(out.read_text())
    shapes = {
        c["path"]: _matrix(c["object"]["object"]["matrix"])
        for c in commands
        if c["type"] == "set_object" and "/ellipsoid_" in c["path"]
    }
    poses = {c["path"]: _matrix(c["matrix"]) for c in commands if c["type"] == "set_transform"}
    steps_per_ellipsoid = 15  # the default 0.5 s between ellipsoids at 30 steps per second
    checked = 0
    for pred in preds:
        group = f"{PREDICTED_PATH}/t_{pred.time:05.2f}s".replace(".", "_")
        np.testing.assert_allclose(pred.times, times, atol=0)
        np.testing.assert_allclose(pred.covariances, sigma, rtol=1e-7, atol=1e-12)
        for j in range(0, times.size, steps_per_ellipsoid):
            path = f"{group}/ellipsoid_{j:03d}"
            R = poses[path][:3, :3] @ shapes[path][:3, :3]
            np.testing.assert_allclose((R @ R.T)[:2, :2], r_p**2 * sigma[j], rtol=1e-7)
            np.testing.assert_allclose(poses[path][:2, 3], pred.means[j], atol=1e-12)
            checked += 1
        assert f"{group}/ellipsoid_{j + 1:03d}" not in shapes  # only every 0.5 s
    assert checked == len(preds) * len(range(0, times.size, steps_per_ellipsoid)) >= 40


def test_predictions_are_the_certified_ones(recorded):
    result, setup, _ = recorded
    obstacle = setup.obstacle
    preds = predictions(result, setup, period=1.0)
    assert len(preds) == int(np.floor(result.cycle_times[-2])) + 1
    np.testing.assert_allclose([p.time for p in preds], np.arange(len(preds)), atol=1e-9)
    loop = setup.robot.closed_loop
    C = loop.model.C
    sigma0 = C @ loop.P @ C.T
    np.testing.assert_allclose(sigma0, 0.01 * np.sqrt(3) * np.eye(2), rtol=1e-6)
    _, targets = chosen_targets(result)
    for pred in preds:
        k = int(round(pred.time * 30))
        blocked = bool(result.status[k, 0])
        np.testing.assert_allclose(pred.target, targets[k])
        np.testing.assert_allclose(pred.means[0], C @ pred.x_hat, atol=1e-12)  # μ(0) = C x̂
        np.testing.assert_allclose(pred.covariances[0], sigma0, atol=1e-12)  # Σ_q(0) = C P Cᵀ
        assert pred.times[0] == 0 and 4.0 <= pred.times[-1] <= 4.5
        full = obstacle.means(pred.x_hat, pred.target)  # (J, 1, d), the ∞ entry last
        np.testing.assert_allclose(full[:-1, 0], pred.means, atol=1e-12)
        np.testing.assert_allclose(full[-1, 0], pred.target, atol=1e-9)  # μ(∞) = c
        # What is drawn is what was certified: every r_p-ellipsoid clears the grown walls.
        distance = obstacle.mahalanobis_distances(full).min()
        if not blocked:
            assert distance >= obstacle.radius - 1e-9
    assert sum(not bool(result.status[int(round(p.time * 30)), 0]) for p in preds) >= 5


@pytest.mark.parametrize("dim", [2, 3])
def test_ellipsoid_frame_reproduces_the_contour(dim, rng):
    A = rng.normal(size=(dim, dim))
    cov = A @ A.T + 0.1 * np.eye(dim)
    rotation, axes = ellipsoid_frame(cov, 3.035)
    R = rotation.matrix()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    shape = R @ np.diag(axes**2) @ R.T
    np.testing.assert_allclose(shape[:dim, :dim], 3.035**2 * cov, rtol=1e-9)
    if dim == 2:  # a flat ellipsoid in the plane z = 0
        assert axes[2] < 0.01 and np.allclose(R[2], [0, 0, 1])


def test_draw_run_paths(recorded):
    result, setup, _ = recorded
    meshcat = Meshcat()
    drawn = draw_run(meshcat, result, setup, prediction_period=2.0, prediction_step=0.5)
    for path in ("/drawing/guiding_path", "/drawing/trajectory", "/drawing/target"):
        assert meshcat.HasPath(path)
    assert len(drawn) == int(np.floor(result.cycle_times[-2] / 2.0)) + 1
    assert meshcat.HasPath(f"{PREDICTED_PATH}/t_02_00s/mean")
    assert meshcat.HasPath(f"{PREDICTED_PATH}/t_02_00s/ellipsoid_015")  # 0.5 s = 15 steps
    assert not meshcat.HasPath(f"{PREDICTED_PATH}/t_01_00s")
    draw_run(meshcat, result, setup, prediction_period=None)
    assert not meshcat.HasPath(PREDICTED_PATH)


def test_trail_pieces_cut_the_trajectory_in_steps(rng):
    # Oracle: the pieces, joined at their shared end points, are the samples themselves;
    # each spans at most one step of samples beyond TRAIL_STEP (the cut falls on a sample).
    times = np.cumsum(rng.uniform(0.001, 0.05, 400))
    positions = rng.normal(size=(400, 2))
    pieces = trail_pieces(times, positions)
    joined = np.vstack([pieces[0][1]] + [pts[1:] for _, pts in pieces[1:]])
    np.testing.assert_array_equal(joined, positions)
    ends = np.array([end for end, _ in pieces])
    assert np.all(np.diff(ends) > 0) and ends[-1] == times[-1]
    starts = np.r_[times[0], ends[:-1]]
    assert np.all(ends - starts <= TRAIL_STEP + 0.05 + 1e-12)
    assert len(pieces) >= int((times[-1] - times[0]) / TRAIL_STEP)


def _visibility(commands) -> dict:
    """Meshcat path → its animated ``visible`` key frames ``[(frame, value)]``."""
    (animate,) = [c for c in commands if c["type"] == "set_animation"][-1:]
    out = {}
    for anim in animate["animations"]:
        for track in anim["clip"]["tracks"]:
            if track["name"] == ".visible":
                out[anim["path"]] = [(k["time"], k["value"]) for k in track["keys"]]
    return out


def test_the_recorded_trail_grows_with_time(recorded):
    # Each trail piece is the logged positions up to its end instant (float32: 2e-6 m) and is
    # shown from the frame of that instant on (frames of 1/30 s from the first log time), so
    # the trail never runs ahead of the robot and nothing flown a piece ago is missing. The
    # pieces chain in time and cover the run; the whole line stays hidden.
    result, _, out = recorded
    commands = recording_commands(out.read_text())
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    shown = _visibility(commands)
    assert shown["/drawing/trajectory"] == [(0, False)]
    paths = sorted(p for p in objects if p.startswith("/drawing/trail/"))
    expected = trail_pieces(result.times, result.positions)
    assert len(paths) == len(expected) > 20
    start = float(result.times[0])
    for path, (end, points) in zip(paths, expected, strict=True):
        drawn = objects[path]["geometries"][0]["data"]["attributes"]["position"]["array"]
        np.testing.assert_allclose(drawn.reshape(-1, 3)[:, :2], points, atol=2e-6)
        last = np.flatnonzero(result.times <= end)[-1]
        assert np.all(result.positions[last] == points[-1])
        frame = int(np.floor((end - start) * 30.0 + 1e-9))
        assert shown[path][-1] == (frame, True), (path, shown[path], frame)
        assert frame == 0 or shown[path][0] == (0, False)
    assert expected[-1][0] == result.times[-1]


def _screenshot(html, png, *, animation_s, budget_ms=None):
    """Render ``html`` to ``png`` with ``take_screenshot`` and return its pixels (H, W, 3) as
    ints."""
    assert shutil.which("chromium"), "Debian's chromium is not installed (apt-get install chromium)"
    take_screenshot(html, png, animation_seconds=animation_s, budget_ms=budget_ms)
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def _classes(img):
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    body = np.zeros(img.shape[:2], dtype=bool)
    body[30:] = True  # below Meshcat's black "Open Controls" bar
    return {
        "path_red": (R > 150) & (G < 80) & (B < 80),
        "trajectory_blue": (B > 150) & (R < 80) & (G < 110),
        "predicted_green": (G > R + 12) & (G > B + 8),
        "obstacle_dark": (img.max(axis=-1) < 60) & body,  # shaded wall faces (floor is lighter)
    }


def _robot_core(img) -> np.ndarray:
    """Pixels (H, W) of the robot's shaded dark blue disc whose 3 × 3 neighbourhood is too."""
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    robot = (R < 20) & (B > 50) & (B > G + 35)
    core = robot.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            core &= np.roll(np.roll(robot, dy, axis=0), dx, axis=1)
    return core


def test_screenshot_command_budget_grows_with_the_animation(tmp_path):
    # The budget covers loading (3 s) and the whole animation, in whole seconds.
    assert [screenshot_budget_ms(t) for t in (0.0, 1.5, 3.0, 8.53)] == [3000, 5000, 6000, 12000]
    cmd = screenshot_command(
        tmp_path / "r.html", tmp_path / "r.png", animation_seconds=3.0, profile=tmp_path / "p"
    )
    assert "--virtual-time-budget=6000" in cmd and "--headless" in cmd
    assert (
        f"--user-data-dir={tmp_path / 'p'}" in cmd and f"--screenshot={tmp_path / 'r.png'}" in cmd
    )
    assert cmd[-1] == (tmp_path / "r.html").as_uri()
    early = screenshot_command(
        tmp_path / "r.html", tmp_path / "r.png", animation_seconds=3.0, profile=tmp_path / "p",
        budget_ms=3000,
    )  # fmt: skip
    assert "--virtual-time-budget=3000" in early and "--virtual-time-budget=6000" not in early


def test_screenshot_shows_the_scene(recorded, tmp_path):
    result, _, html = recorded
    length = float(result.times[-1])
    early = _screenshot(html, tmp_path / "early.png", animation_s=length, budget_ms=3000)
    late = _screenshot(html, tmp_path / "late.png", animation_s=length)
    for img in (early, late):
        assert img.shape == (600, 800, 3)
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 1500  # a blank page has ~560
        counts = {k: int(v.sum()) for k, v in _classes(img).items()}
        assert counts["path_red"] > 150, counts
        assert counts["trajectory_blue"] > 150, counts
        assert counts["predicted_green"] > 300, counts
        assert counts["obstacle_dark"] > 3000, counts
    # The animation plays: the robot (a dark blue disc; its 3 × 3 cores, which the 2 px
    # trajectory line has none of) is at the corner early on and later far north, up the
    # image (the camera looks straight down, north up).
    rows = [np.argwhere(_robot_core(img))[:, 0] for img in (early, late)]
    assert rows[0].size >= 5 and rows[1].size >= 5, rows
    assert rows[1].mean() < rows[0].mean() - 200, (rows[0].mean(), rows[1].mean())
    # The trail grows with the animation: early on it ends at the robot (none of it ahead,
    # up the north leg, beyond the robot's own size), at the end it reaches the far north.
    blue = [np.nonzero(_classes(img)["trajectory_blue"].any(axis=1))[0] for img in (early, late)]
    assert blue[0].min() > rows[0].min() - 15, (blue[0].min(), rows[0].min())
    assert blue[1].min() < blue[0].min() - 200, (blue[0].min(), blue[1].min())


def test_short_planar_recording_shows_the_guiding_path_from_above(tmp_path):
    # A 3 s run of the disc scenario: the red guiding path must not be hidden by the
    # prediction ellipsoids, and the camera looks straight down, north up the image.
    scenario = load_scenario("disc").with_overrides(duration=3.0)
    html = tmp_path / "disc.html"
    result = run_scenario(scenario, seed=0, record=html)
    _, setup = build_diagram(scenario)
    camera, target = camera_pose(setup)
    lo, hi = np.min(scenario.path, axis=0), np.max(scenario.path, axis=0)
    np.testing.assert_allclose(target[:2], 0.5 * (lo + hi), atol=1.0)  # over the scene
    view = (target - camera) / np.linalg.norm(target - camera)
    assert view[2] < -0.9999  # straight down (within 0.8°)
    img = _screenshot(html, tmp_path / "disc.png", animation_s=float(result.times[-1]))
    red = _classes(img)["path_red"]
    assert red.sum() > 300, int(red.sum())
    # The path runs (0, 0) → (2, −1.3) → (4.5, 0): its red pixels span most of the image's
    # width, and its middle vertex (the most southern point) lies below both its ends.
    cols = np.nonzero(red.any(axis=0))[0]
    assert cols.max() - cols.min() > 0.4 * img.shape[1], (cols.min(), cols.max())
    ys, xs = np.nonzero(red)
    left, right = ys[xs < np.percentile(xs, 10)].mean(), ys[xs > np.percentile(xs, 90)].mean()
    middle = ys[np.abs(xs - np.median(xs)) < 20].max()
    assert middle > left + 20 and middle > right + 20, (left, middle, right)


def _quadrotor_covariances(cache, cell, num_steps: int) -> np.ndarray:
    """Σ_q(t_j) = C̃ Y_j C̃ᵀ (num_steps + 1, 3, 3) of the quadrotor's sampled-data loop, from its
    own matrices (linearisation, LQR gains, noise, filter gain), from Y(0) = diag(P⁺, 0)
    (docs/method.md §2). Over one frame the loop (estimate predicted open-loop) maps Y to
    F Y Fᵀ + Q, with F and Q integrated here (Ḟ = Ã_c F from I, Q̇ = Ã_c Q + Q Ã_cᵀ + M̃_c from
    0); the frame's update then maps Y to J Y Jᵀ + diag(0, K N_d Kᵀ)."""
    lin, kf, loop = cell.extra.linearization, cell.extra.kalman, cell.closed_loop
    A, B, H, V, W = lin.A, lin.B, lin.H, lin.V, lin.W
    n = A.shape[0]
    Z = np.zeros((n, n))
    BL = B @ loop.L
    A_c = np.block([[A, -BL], [Z, A - BL]])
    M_c = np.block([[V @ cache.motion_noise @ V.T, Z], [Z, Z]])
    KH = kf.K @ H
    J = np.block([[np.eye(n), Z], [KH, np.eye(n) - KH]])
    jump_noise = np.block([[Z, Z], [Z, kf.K @ W @ cache.measurement_noise @ W.T @ kf.K.T]])

    def rhs(_, y):
        F, Q = y.reshape(2, 2 * n, 2 * n)
        return np.concatenate([(A_c @ F).ravel(), (A_c @ Q + Q @ A_c.T + M_c).ravel()])

    start = np.concatenate([np.eye(2 * n).ravel(), np.zeros(4 * n * n)])
    frame = (0.0, cache.frame_period)
    sol = solve_ivp(rhs, frame, start, method="DOP853", rtol=1e-12, atol=1e-15)
    assert sol.success
    F, Q = sol.y[:, -1].reshape(2, 2 * n, 2 * n)
    Y = np.block([[kf.P_plus, Z], [Z, Z]])
    out = [Y[:3, :3].copy()]
    for _ in range(num_steps):
        Y = J @ (F @ Y @ F.T + Q) @ J.T + jump_noise
        out.append(Y[:3, :3].copy())
    return np.array(out)


def test_quadrotor_recording_predictions_and_view(tmp_path):
    from lqgobs_drake.visualization.meshcat import see_through

    scenario = load_scenario("s-maze").with_overrides(duration=2.0)
    _, setup = build_diagram(scenario)
    html = tmp_path / "s-maze.html"
    result = run_scenario(scenario, seed=0, record=html, robot=setup.robot)  # shares its cells
    commands = recording_commands(html.read_text())
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    for i in range(len(scenario.obstacles)):
        assert f"/drake/visualizer/obstacle_{i}" in objects
    assert {"/drawing/guiding_path", "/drawing/trajectory", "/drawing/target"} <= objects
    assert f"{PREDICTED_PATH}/t_01_00s/mean" in objects
    preds = predictions(result, setup, period=1.0)
    assert [round(p.time, 9) for p in preds] == [0.0, 1.0]
    cache = setup.robot.cells
    for pred in preds:
        cell = setup.robot.cell_at(pred.x_hat)
        x_lin = setup.robot.linear_coordinates(pred.x_hat)
        np.testing.assert_allclose(pred.means[0], pred.x_hat[:3], atol=1e-9)  # μ(0) = C x̂
        np.testing.assert_allclose(pred.times, np.arange(pred.times.size) / 30, atol=1e-12)
        # The drawn covariances are the sampled-data loop's. Tolerance 1e-6 relative (and
        # 1e-12 m²): one frame's ODE is integrated to 1e-12 and its error compounds over the
        # 90 frames; the tables are exact.
        sigma = _quadrotor_covariances(cache, cell, pred.times.size - 1)
        np.testing.assert_allclose(pred.covariances, sigma, rtol=1e-6, atol=1e-12)
        k = int(round(pred.time * 30))
        if not result.status[k, 0]:  # the drawn prediction is one the selector certified
            assert not setup.policy.obstacle(cell, setup.world).contains(x_lin, pred.target)[0]
    # Seen from above, the ceiling (obstacle 1, wholly above the path) is hidden.
    meshcat = Meshcat()
    assert see_through(meshcat, result, setup) == ["/drake/visualizer/obstacle_1"]


def test_team_recording_shows_every_robot_and_its_path(tmp_path):
    """A team's recording (``run_scenario(record=)`` on ``swap-4``, 2 s): every robot's sphere
    in the SceneGraph's drawing, and its own guiding path, trajectory and target under
    ``/drawing/<name>``, the path's vertices its scenario path (float32: 1e-6 m), the trajectory
    its logged positions, and an animation that lasts the run."""
    scenario = load_scenario("swap-4").with_overrides(duration=2.0)
    out = tmp_path / "swap-4.html"
    result = run_scenario(scenario, seed=1, record=out, stall_seconds=None)
    commands = recording_commands(out.read_text())
    objects = {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}
    for member in result.members:
        name = member.scenario.robot_names[0]
        assert f"/drake/visualizer/{name}/robot/{name}/robot" in objects, name
        for part in ("guiding_path", "trajectory", "target"):
            assert f"/drawing/{name}/{part}" in objects, (name, part)
        line = objects[f"/drawing/{name}/guiding_path"]
        vertices = line["geometries"][0]["data"]["attributes"]["position"]["array"]
        np.testing.assert_allclose(vertices.reshape(-1, 3)[:, :2], member.scenario.path, atol=1e-6)
        flown = objects[f"/drawing/{name}/trajectory"]["geometries"][0]["data"]["attributes"]
        flown = flown["position"]["array"].reshape(-1, 3)[:, :2]
        np.testing.assert_allclose(flown, member.positions[::2], atol=1e-6)
    assert "/drawing/guiding_path" not in objects  # no single-robot drawing
    assert animation_seconds(commands) == pytest.approx(result.times[-1], abs=1 / 30 + 1e-9)


def _project(camera, target, points, aspect):
    """Pinhole projection (Meshcat's perspective camera, CAMERA_FOV_DEG vertical) of world
    points (N, 3) for a camera at ``camera`` looking at ``target``, image up towards +y (a
    camera looking down with north up): normalised image coordinates, ±1 at the frame's
    edges."""
    from lqgobs_drake.visualization.meshcat import CAMERA_FOV_DEG

    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(points, dtype=float) - camera
    depth = rel @ forward
    t = np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    return np.column_stack([(rel @ right) / (depth * t * aspect), (rel @ up) / (depth * t)])


@pytest.mark.parametrize("name", ["l-corridor", "disc", "field-10k"])
def test_the_planar_camera_frames_the_scene_tightly_and_centred(name):
    # Oracle: a pinhole projection of the scene's bounds (obstacle tops at z = 0.25 m, the
    # floor at 0). Every corner is in the 4:3 frame; the scene spans at least 80 % of it along
    # one axis (the margin is 8 % a side); its centre is the frame's centre (to 1 %).
    from lqgobs_drake.visualization.meshcat import CAMERA_ASPECT, scene_bounds

    _, setup = build_diagram(load_scenario(name), warm=False)
    camera, target = camera_pose(setup)
    lo, hi = scene_bounds(setup)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (0.0, 0.25)]
    )
    uv = _project(camera, target, corners, CAMERA_ASPECT)
    assert np.all(np.abs(uv) <= 1.0), uv
    extent = uv.max(axis=0) - uv.min(axis=0)
    assert extent.max() >= 2 * 0.8, extent
    centre = 0.5 * (uv.max(axis=0) + uv.min(axis=0))
    assert np.all(np.abs(centre) < 0.01), centre
