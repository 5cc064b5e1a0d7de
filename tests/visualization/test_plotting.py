"""plot-obstacle's figure: a view fitted to the scenario, and shading where the obstacles are."""

import numpy as np
import pytest
from matplotlib.image import imread
from scipy.ndimage import distance_transform_edt

from lqgobs_drake.core.geometry.shapes import Ball
from lqgobs_drake.errors import LQGObsError
from lqgobs_drake.scenario import load_scenario
from lqgobs_drake.visualization.plotting import fit_view, obstacle_masks, plot_obstacle


def _corners(obs) -> np.ndarray:
    """Points (k, 2) on the outline of a planar primitive: its corners, or its disc's extremes."""
    if isinstance(obs, Ball):
        return obs.center + obs.radius * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    return obs.center + (signs * obs.half_size) @ obs.rotation.T


def _inside(points, view, margin=0.0) -> bool:
    xmin, xmax, ymin, ymax = view
    pts = np.atleast_2d(points)
    return bool(
        np.all(pts[:, 0] >= xmin + margin)
        and np.all(pts[:, 0] <= xmax - margin)
        and np.all(pts[:, 1] >= ymin + margin)
        and np.all(pts[:, 1] <= ymax - margin)
    )


@pytest.mark.parametrize("name", ["l-corridor", "disc"])
def test_fitted_view_holds_every_obstacle_and_path_point(name):
    scenario = load_scenario(name)
    view = fit_view(scenario)
    # Everything the figure draws is inside, with at least the 1 m margin to spare.
    for obs in scenario.obstacles:
        assert _inside(_corners(obs.grown(scenario.robot_radius)), view, margin=1.0 - 1e-9), obs
    assert _inside(scenario.path, view, margin=1.0 - 1e-9)
    assert _inside(scenario.start, view, margin=1.0 - 1e-9)
    if name == "l-corridor":
        # The old fixed view, x in [-2, 6] and y in [-4, 4], cut off the corridor's north leg.
        assert view[1] > 9.35 and view[3] > 9.3


def test_png_is_shaded_at_an_obstacle_and_clear_in_free_space(tmp_path):
    scenario = load_scenario("l-corridor")
    out = tmp_path / "lc.png"
    resolution = 121
    fig = plot_obstacle(scenario, [0.01], out, resolution=resolution)
    ax = fig.axes[0]
    view = (*ax.get_xlim(), *ax.get_ylim())
    assert view == pytest.approx(fit_view(scenario))
    image = imread(out)[..., :3]
    assert image.shape[:2] == (round(fig.bbox.height), round(fig.bbox.width))

    def pixel(x, y):
        px, py = ax.transData.transform((x, y))
        return image[int(round(image.shape[0] - py)), int(round(px))]

    # A point of free space far from the LQG-Obstacle (and from the start's marker): the
    # free grid cell furthest from every cell inside it.
    xs, ys, masks = obstacle_masks(scenario, [0.01], resolution=resolution, extent=view)
    gx, gy = np.meshgrid(xs, ys)
    blocked = masks[0.01] | (np.hypot(gx - scenario.start[0], gy - scenario.start[1]) < 0.5)
    far = distance_transform_edt(~blocked)
    j, i = np.unravel_index(np.argmax(far), far.shape)
    assert far[j, i] * (xs[1] - xs[0]) > 0.2  # at least 0.2 m from anything drawn
    free = pixel(xs[i], ys[j])
    assert np.allclose(free, 1.0, atol=0.02), free  # the white background
    # Every wall's centre is inside the LQG-Obstacle: shaded, clearly unlike free space.
    for wall in scenario.obstacles:
        shaded = pixel(*wall.center)
        assert np.abs(shaded - free).max() > 0.3, (wall.center, shaded)


def test_given_limits_are_kept(tmp_path):
    scenario = load_scenario("disc")
    fig = plot_obstacle(
        scenario, [0.05], tmp_path / "d.png", resolution=41, xlim=(0.0, 5.0), ylim=(-2.0, 1.0)
    )
    assert fig.axes[0].get_xlim() == (0.0, 5.0) and fig.axes[0].get_ylim() == (-2.0, 1.0)


@pytest.mark.parametrize("xlim", [(1.0, 1.0), (2.0, 1.0), (float("nan"), 1.0)])
def test_bad_limits_are_refused(tmp_path, xlim):
    with pytest.raises(LQGObsError, match="finite with min < max"):
        plot_obstacle(load_scenario("disc"), [0.05], tmp_path / "d.png", resolution=11, xlim=xlim)
    assert list(tmp_path.iterdir()) == []


def test_the_legend_covers_nothing_drawn(tmp_path):
    # The legend lies outside the axes (its box and theirs do not overlap) and inside the
    # figure, so it hides no part of any obstacle, whatever the view.
    scenario = load_scenario("disc")
    fig = plot_obstacle(scenario, [0.01, 0.05, 1.0], tmp_path / "d.png", resolution=31)
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    legend = ax.get_legend().get_window_extent(renderer)
    axes = ax.get_window_extent(renderer)
    figure = fig.bbox
    assert not legend.overlaps(axes), (legend, axes)
    assert legend.x0 >= figure.x0 and legend.x1 <= figure.x1
    assert legend.y0 >= figure.y0 and legend.y1 <= figure.y1
    assert len(ax.get_legend().get_texts()) == 3
