"""Recordings: the drawn target and predictions are the selector's, and the HTML renders.

The screenshot test opens a recording in headless Chromium (Debian's ``chromium`` package);
without it the test fails.
"""

import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image
from pydrake.geometry import Meshcat

from lqgobs_drake import load_scenario
from lqgobs_drake.core.selection import select_target
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import run_scenario
from lqgobs_drake.visualization.meshcat import (
    PREDICTED_PATH,
    chosen_targets,
    draw_run,
    ellipsoid_frame,
    estimate_at,
    predictions,
)

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=800,600",
]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    scenario = load_scenario("l-corridor")
    out = tmp_path_factory.mktemp("recording") / "l-corridor.html"
    result = run_scenario(scenario, seed=0, record=out)
    _, setup = build_diagram(scenario)
    return result, setup, out


def test_recording_is_self_contained_html(recorded):
    result, _, out = recorded
    html = out.read_text()
    assert result.summary["reached_goal"] and not result.summary["collided"]
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert "<script src=" not in html and "<link " not in html
    assert len(html) > 1_000_000  # the three.js/meshcat bundle is inline


def test_chosen_targets_are_the_selectors_choices(recorded):
    result, setup, _ = recorded
    times, targets = chosen_targets(result)
    assert times.size == result.cycle_times.size - 1 > 200
    x_hats = estimate_at(result, times)
    last = result.targets[0]
    for k in range(times.size):
        sel = select_target(setup.obstacle, setup.path, x_hats[k], last)
        np.testing.assert_allclose(sel.target, targets[k], atol=1e-12)
        assert bool(sel.blocked) == bool(result.status[k, 0])
        last = sel.target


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


def _screenshot(html, png, budget_ms, profile):
    chromium = shutil.which("chromium")
    assert chromium is not None, "Debian's chromium is not installed (apt-get install chromium)"
    cmd = [
        chromium,
        *CHROMIUM_FLAGS,
        f"--user-data-dir={profile}",
        f"--screenshot={png}",
        f"--virtual-time-budget={budget_ms}",
        html.as_uri(),
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def _classes(img):
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    body = np.zeros(img.shape[:2], dtype=bool)
    body[30:] = True  # below Meshcat's black "Open Controls" bar
    return {
        "path_red": (R > 150) & (G < 80) & (B < 80),
        "trajectory_blue": (B > 150) & (R < 80) & (G < 110),
        "predicted_green": (G > R + 25) & (G > B + 15),
        "obstacle_dark": (img.max(axis=-1) < 60) & body,  # shaded wall faces (floor is lighter)
    }


def test_screenshot_shows_the_scene(recorded, tmp_path):
    _, _, html = recorded
    early = _screenshot(html, tmp_path / "early.png", 3000, tmp_path / "profile")
    late = _screenshot(html, tmp_path / "late.png", 8000, tmp_path / "profile")
    for img in (early, late):
        assert img.shape == (600, 800, 3)
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 1500  # a blank page has ~560
        counts = {k: int(v.sum()) for k, v in _classes(img).items()}
        assert counts["path_red"] > 150, counts
        assert counts["trajectory_blue"] > 150, counts
        assert counts["predicted_green"] > 300, counts
        assert counts["obstacle_dark"] > 3000, counts
    # The animation plays: the prediction shown later lies further north (up the image).
    rows = [np.nonzero(_classes(img)["predicted_green"])[0].mean() for img in (early, late)]
    assert rows[1] < rows[0] - 40, rows


def test_quadrotor_recording_predictions_and_view(tmp_path):
    from lqgobs_drake.visualization.meshcat import see_through

    scenario = load_scenario("s-maze").with_overrides(duration=2.0)
    result = run_scenario(scenario, seed=0, record=tmp_path / "s-maze.html")
    assert (tmp_path / "s-maze.html").stat().st_size > 1_000_000
    _, setup = build_diagram(scenario)
    preds = predictions(result, setup, period=1.0)
    assert [round(p.time, 9) for p in preds] == [0.0, 1.0]
    for pred in preds:
        cell = setup.robot.cell_at(pred.x_hat)
        x_lin = setup.robot.linear_coordinates(pred.x_hat)
        np.testing.assert_allclose(pred.means[0], pred.x_hat[:3], atol=1e-9)  # μ(0) = C x̂
        np.testing.assert_allclose(pred.covariances, cell.tables.Sigma_q[:-1], atol=0)
        k = int(round(pred.time * 30))
        if not result.status[k, 0]:  # the drawn prediction is one the selector certified
            assert not setup.policy.obstacle(cell, setup.world).contains(x_lin, pred.target)[0]
    # Seen from above, the ceiling (obstacle 1, wholly above the path) is hidden.
    meshcat = Meshcat()
    assert see_through(meshcat, result, setup) == ["/drake/visualizer/obstacle_1"]
