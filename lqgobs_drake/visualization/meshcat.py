"""Meshcat drawings of a run.

``draw_run`` adds to a Meshcat scene (and, when given, to the ``MeshcatAnimation`` of a
recording) everything a recording shows besides Drake's own geometry:

* ``/drawing/guiding_path``: the guiding path (red polyline);
* ``/drawing/trajectory``: the flown trajectory (blue polyline). In a recording it grows with
  time instead: ``/drawing/trail/seg_NNNN`` are its pieces of ``TRAIL_STEP`` seconds, each
  shown from the instant its end was flown (so the trail never runs ahead of the robot), and
  the whole line is hidden;
* ``/drawing/target``: the current target (orange sphere), moved every control cycle in the
  animation;
* ``/drawing/predicted/t_SS_SSs``: for one control cycle about every ``prediction_period``
  seconds, the prediction the selector certified at that cycle: the mean ``μ(t_j, c)`` of the
  configuration for the chosen target c (a green line) and, every ``prediction_step`` seconds
  (0.5 s by default) along it, the contour ellipsoid ``{q : (q − μ)ᵀ Σ_q(t_j)⁻¹ (q − μ) ≤
  r_p²}`` holding 1 − p of the Gaussian's mass (faint translucent green, so that overlapping
  ellipsoids do not hide the guiding path). A planar robot's ellipse is a flat ellipsoid at
  z = 0. The ellipsoids must stay clear of the obstacles *grown by the robot's radius*. In the
  animation each cycle's prediction is shown from its cycle until the next drawn one; the
  Meshcat controls toggle ``/drawing/predicted`` (or any one cycle) on and off.

Everything here runs after a simulation, from a ``RunResult`` and the setup returned by
``build_diagram``; no system's Calc method draws. ``recording_commands`` decodes the Meshcat
commands a saved recording replays, and ``screenshot_command`` is the headless-Chromium
command that renders one to a PNG (``visualization.screenshot`` runs it).
"""

from __future__ import annotations

import base64
import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Ellipsoid, Meshcat, MeshcatAnimation, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from ..scene import PLANAR_EXTRUSION
from .floorplan import primitive_bounds

PATH_RGBA = Rgba(0.85, 0.1, 0.1, 1.0)
TRAJECTORY_RGBA = Rgba(0.1, 0.2, 0.8, 1.0)
TARGET_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)
PREDICTED_MEAN_RGBA = Rgba(0.0, 0.45, 0.15, 1.0)
PREDICTED_ELLIPSOID_RGBA = Rgba(0.1, 0.75, 0.3, 0.12)
#: Thickness (m) of the flat ellipsoid that draws a planar robot's 2-D ellipse.
PLANAR_ELLIPSE_THICKNESS = 0.01
#: Height (m) of the top of a planar scene's obstacle slabs.
PLANAR_SLAB_TOP = PLANAR_EXTRUSION / 2.0
#: Height (m) above the floor at which a planar scene's drawings lie: Meshcat's grid lines
#: at z = 0 would otherwise hide, depending on the camera, a path that runs along one.
PLANAR_DRAWING_HEIGHT = 0.01
#: Smallest semi-axis (m) drawn: Drake's Ellipsoid needs positive axes (noise-free runs).
MIN_SEMI_AXIS = 1e-3
PREDICTED_PATH = "/drawing/predicted"
#: Default time (s) between the ellipsoids drawn along one prediction.
PREDICTION_STEP = 0.5
#: Duration (s) of flight in one piece of a recording's growing trail.
TRAIL_STEP = 0.2


# -- what the selector predicted ---------------------------------------------------------------
@dataclass(frozen=True)
class Prediction:
    """The prediction certified at one control cycle: cycle time ``time`` (s), the estimate
    ``x_hat`` (n,), the chosen ``target`` (d,), and along the closed loop the tabulated times
    ``times`` (J,) s after the cycle (finite ones only), the means ``means`` (J, d) m and the
    covariances ``covariances`` (J, d, d) m² of the configuration."""

    time: float
    x_hat: np.ndarray
    target: np.ndarray
    times: np.ndarray
    means: np.ndarray
    covariances: np.ndarray


def chosen_targets(result) -> tuple[np.ndarray, np.ndarray]:
    """The target chosen at each control cycle: ``(times (K−1,) s, targets (K−1, d) m)``.

    The target logger publishes at each cycle time just before that cycle's update, so
    ``result.targets[k]`` is the target chosen at ``result.cycle_times[k − 1]``; the choice of
    the last cycle was never logged and is left out.
    """
    return result.cycle_times[:-1].copy(), result.targets[1:].copy()


def estimate_at(result, times) -> np.ndarray:
    """The estimate x̂ (len(times), n) logged at (or last before) each of ``times`` (s)."""
    times = np.atleast_1d(np.asarray(times, dtype=float))
    idx = np.searchsorted(result.times, times + 1e-9, side="right") - 1
    return result.x_hat[np.clip(idx, 0, result.times.size - 1)]


def predicted_distribution(setup, x_hat, target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The configuration's predicted mean and covariance for estimate ``x_hat`` (n,) and a
    constant ``target`` (d,): ``(times (J,) s, means (J, d) m, covariances (J, d, d) m²)`` at
    the finite tabulated times of the setup's LQG-Obstacle.

    The tables are those of the loop cell the selector used at ``x_hat`` (for a relinearised
    robot, the cell at its position), in the coordinates it tested.
    """
    x_hat = np.asarray(x_hat, dtype=float)
    target = np.asarray(target, dtype=float)
    tables, x_model = _tables_for(setup, x_hat)
    finite = np.isfinite(tables.times)
    means = tables.means(x_model, target[None])[:, 0]
    return tables.times[finite], means[finite], tables.Sigma_q[finite]


def _tables_for(setup, x_hat):
    """The prediction tables the selector used at ``x_hat``, and x̂ in their coordinates."""
    robot = setup.robot
    return robot.cell_at(x_hat).tables, robot.linear_coordinates(x_hat)


def _ellipsoid_radius(setup) -> float:
    """r_p of the setup's LQG-Obstacle (the same in every quadrotor cell)."""
    return float(setup.obstacle.radius)


def predictions(result, setup, *, period: float = 1.0) -> list[Prediction]:
    """The selector's predictions at the first cycle and then one cycle about every ``period``
    seconds (the first cycle at or after each multiple of ``period``)."""
    cycle_times, targets = chosen_targets(result)
    if cycle_times.size == 0:
        return []
    marks = np.arange(0.0, cycle_times[-1] + 1e-9, float(period))
    picked = np.unique(np.searchsorted(cycle_times, marks - 1e-9))
    picked = picked[picked < cycle_times.size]
    x_hats = estimate_at(result, cycle_times[picked])
    out = []
    for k, x_hat in zip(picked, x_hats, strict=True):
        times, means, covs = predicted_distribution(setup, x_hat, targets[k])
        out.append(Prediction(float(cycle_times[k]), x_hat, targets[k], times, means, covs))
    return out


def ellipsoid_frame(covariance, radius: float) -> tuple[RotationMatrix, np.ndarray]:
    """Orientation and semi-axes (3,) m of the contour ``(q − μ)ᵀ Σ⁻¹ (q − μ) = radius²`` of a
    2-D or 3-D covariance (d, d) m²; a 2-D ellipse gets a thin z axis (it lies in z = 0)."""
    cov = np.asarray(covariance, dtype=float)
    w, U = np.linalg.eigh(0.5 * (cov + cov.T))
    axes = radius * np.sqrt(np.maximum(w, 0.0))
    if cov.shape == (2, 2):
        U = np.block([[U, np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]])
        axes = np.append(axes, PLANAR_ELLIPSE_THICKNESS / 2)
    if np.linalg.det(U) < 0:
        U[:, 0] = -U[:, 0]
    return RotationMatrix(U), np.maximum(axes, MIN_SEMI_AXIS)


def _lift(points) -> np.ndarray:
    """Points (N, 2 or 3) as a (3, N) array, planar points at z = ``PLANAR_DRAWING_HEIGHT``."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if pts.shape[1] == 2:
        pts = np.hstack([pts, np.full((pts.shape[0], 1), PLANAR_DRAWING_HEIGHT)])
    return pts.T


def _group_name(t: float) -> str:
    return f"{PREDICTED_PATH}/t_{t:05.2f}s".replace(".", "_")


def draw_prediction(
    meshcat: Meshcat,
    path: str,
    prediction: Prediction,
    radius: float,
    *,
    step: float = PREDICTION_STEP,
) -> int:
    """Draw one prediction under ``path``: its mean line and, every ``step`` seconds along it,
    the ``radius``-scaled contour ellipsoid. Returns the number of ellipsoids drawn."""
    meshcat.SetLine(
        f"{path}/mean", _lift(prediction.means), line_width=2.0, rgba=PREDICTED_MEAN_RGBA
    )
    if radius <= 0:  # p = 1: the LQR-Obstacle of the mean, no ellipsoid
        return 0
    dt = np.diff(prediction.times).min() if prediction.times.size > 1 else 1.0
    stride = max(1, int(round(step / dt)))
    count = 0
    for j in range(0, prediction.times.size, stride):
        rotation, axes = ellipsoid_frame(prediction.covariances[j], radius)
        name = f"{path}/ellipsoid_{j:03d}"
        meshcat.SetObject(name, Ellipsoid(*axes), PREDICTED_ELLIPSOID_RGBA)
        meshcat.SetTransform(name, RigidTransform(rotation, _lift(prediction.means[j])[:, 0]))
        count += 1
    return count


def scene_bounds(setup) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo (3,), hi (3,)) m of the guiding path and the obstacles."""
    pts = [_lift(setup.path.points).T]
    pts += [np.vstack(_bounds(obs)) for obs in setup.obstacle.workspace_obstacles]
    allpts = np.vstack(pts)
    return allpts.min(axis=0), allpts.max(axis=0)


def _bounds(obs) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo (3,), hi (3,)) m of one workspace primitive (2-D: z = 0)."""
    lo, hi = primitive_bounds(obs)
    return _lift(lo)[:, 0], _lift(hi)[:, 0]


def see_through(
    meshcat: Meshcat,
    result,
    setup,
    *,
    opacity: float = 0.35,
    prefix: str = "/drake/visualizer",
) -> list[str]:
    """For a 3-D scene viewed from above: hide the obstacles that lie wholly above the guiding
    path and the robot (a ceiling) and make the others translucent. ``prefix`` is the
    ``MeshcatVisualizer``'s; returns the Meshcat paths that were hidden."""
    inspector = setup.scene_graph.model_inspector()
    top = float(np.max(setup.path.points[:, 2], initial=-np.inf))
    top = max(top, float(np.max(result.positions[:, 2]))) + float(setup.robot.radius)
    hidden = []
    for obs, gid in zip(result.scenario.obstacles, setup.obstacle_ids, strict=True):
        path = f"{prefix}/{inspector.GetName(gid)}"
        if _bounds(obs)[0][2] > top:
            meshcat.SetProperty(path, "visible", False)
            hidden.append(path)
        else:
            meshcat.SetProperty(path, "opacity", float(opacity))
    return hidden


#: Meshcat's vertical field of view (degrees), the window aspect (width / height) the
#: default view of a planar scene fits, and the margin around the scene (a fraction).
CAMERA_FOV_DEG = 75.0
CAMERA_ASPECT = 4.0 / 3.0
CAMERA_MARGIN = 0.08


def camera_pose(setup) -> tuple[np.ndarray, np.ndarray]:
    """Default camera position and view target (3,) m in Drake's world frame.

    A planar scene (z = 0) is seen straight down from above the centre of its bounds
    (``scene_bounds``), north up the image, from the lowest height at which Meshcat's
    ``CAMERA_FOV_DEG`` vertical field of view holds its bounds' width and depth in a
    ``CAMERA_ASPECT`` window with ``CAMERA_MARGIN`` to spare on each side (above the tops of
    the obstacles' slabs). The camera sits 1e-4 × that height south of the centre so that
    "up" is defined (Drake's ``SetCameraPose`` turns the camera's up towards +z, which is the
    view direction itself when looking exactly down). A 3-D scene is seen from the south,
    above, looking down at 59° to the horizontal.
    """
    lo, hi = scene_bounds(setup)
    center = 0.5 * (lo + hi)
    if np.asarray(setup.path.points).shape[1] == 2:
        width, depth = np.maximum(hi[:2] - lo[:2], 0.5) * (1.0 + 2.0 * CAMERA_MARGIN)
        half_fov = np.tan(np.radians(CAMERA_FOV_DEG) / 2.0)
        height = max(depth / (2 * half_fov), width / (2 * half_fov * CAMERA_ASPECT))
        height = float(height) + PLANAR_SLAB_TOP
        return center + np.array([0.0, -1e-4 * height, height]), center
    span = float(max(np.max(hi - lo), 1.0))
    return center + np.array([0.0, -0.45 * span, 0.75 * span]), center


def set_camera_view(meshcat: Meshcat, setup) -> None:
    """Point Meshcat's camera at the whole scene (``camera_pose``): a planar scene straight
    down from above its centre, a 3-D one from the south, above, looking down."""
    camera, target = camera_pose(setup)
    meshcat.SetCameraPose(camera, target)


def draw_run(
    meshcat: Meshcat,
    result,
    setup,
    *,
    animation: MeshcatAnimation | None = None,
    prediction_period: float | None = 1.0,
    prediction_step: float = PREDICTION_STEP,
    camera: bool = True,
    root: str = "/drawing",
) -> list[Prediction]:
    """Draw a finished run into ``meshcat`` (see the module doc for the paths).

    ``animation``: the recording's ``MeshcatAnimation`` (for example
    ``visualizer.get_mutable_recording()`` after ``StopRecording``), into which the current
    target and the visibility of each drawn prediction are animated; publish it afterwards.
    ``prediction_period`` (s) between drawn predictions, None draws none; ``prediction_step``
    (s) between ellipsoids along one prediction. ``camera`` points the camera at the scene
    (for a 3-D scene it also hides a ceiling and makes the walls translucent: ``see_through``).
    ``root``: the Meshcat folder of the drawing (a team's robots draw into one each, with
    predictions only at the default root). Returns the drawn predictions.
    """
    meshcat.SetLine(
        f"{root}/guiding_path", _lift(setup.path.points), line_width=3.0, rgba=PATH_RGBA
    )
    meshcat.SetLine(
        f"{root}/trajectory", _lift(result.positions[::2]), line_width=2.0, rgba=TRAJECTORY_RGBA
    )
    if animation is not None:
        draw_trail(meshcat, animation, result, root=root)
    cycle_times, targets = chosen_targets(result)
    target_radius = max(0.04, 0.6 * float(setup.robot.radius))
    meshcat.SetObject(f"{root}/target", Sphere(target_radius), TARGET_RGBA)
    final = targets[-1] if targets.size else result.targets[-1]
    meshcat.SetTransform(f"{root}/target", RigidTransform(_lift(final)[:, 0]))
    if animation is not None:
        for t, c in zip(cycle_times, targets, strict=True):
            frame = animation.frame(max(float(t), animation.start_time()))
            animation.SetTransform(frame, f"{root}/target", RigidTransform(_lift(c)[:, 0]))
    drawn = []
    if root == "/drawing":
        meshcat.Delete(PREDICTED_PATH)
    if prediction_period is not None and root == "/drawing":
        drawn = predictions(result, setup, period=prediction_period)
        radius = _ellipsoid_radius(setup)
        for pred in drawn:
            draw_prediction(meshcat, _group_name(pred.time), pred, radius, step=prediction_step)
        if animation is not None:
            _animate_visibility(animation, [_group_name(p.time) for p in drawn], drawn)
    if camera:
        if result.scenario.dim == 3:
            see_through(meshcat, result, setup)
        set_camera_view(meshcat, setup)
    return drawn


def trail_pieces(times, positions, step: float = TRAIL_STEP) -> list[tuple[float, np.ndarray]]:
    """The flown trajectory cut into pieces of ``step`` seconds: ``(end time (s), points (m,
    d))`` each, consecutive pieces sharing their end point. ``times`` (N,) s ascending,
    ``positions`` (N, d) m."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.size < 2:
        return []
    edges = np.arange(times[0], times[-1], float(step))[1:]
    cuts = np.unique(np.r_[0, np.searchsorted(times, edges), times.size - 1])
    return [
        (float(times[b]), positions[a : b + 1]) for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]


def draw_trail(meshcat: Meshcat, animation: MeshcatAnimation, result, *, root="/drawing"):
    """The recording's growing trail (module doc): hide ``{root}/trajectory`` and draw
    ``trail_pieces`` of the run under ``{root}/trail``, each animated visible from the frame
    at which its last point was flown. Returns the number of pieces."""
    animation.SetProperty(0, f"{root}/trajectory", "visible", False)
    meshcat.Delete(f"{root}/trail")
    start = animation.start_time()
    pieces = trail_pieces(result.times, result.positions)
    for k, (end, points) in enumerate(pieces):
        path = f"{root}/trail/seg_{k:04d}"
        meshcat.SetLine(path, _lift(points), line_width=2.0, rgba=TRAJECTORY_RGBA)
        frame = animation.frame(max(end, start))
        if frame > 0:
            animation.SetProperty(0, path, "visible", False)
        animation.SetProperty(frame, path, "visible", True)
    return len(pieces)


def _animate_visibility(animation: MeshcatAnimation, paths, drawn) -> None:
    """Show each prediction's group from its cycle until the next drawn cycle."""
    start = animation.start_time()
    frames = [animation.frame(max(p.time, start)) for p in drawn]
    for i, path in enumerate(paths):
        on = frames[i]
        off = frames[i + 1] if i + 1 < len(frames) else None
        if on > 0:
            animation.SetProperty(0, path, "visible", False)
        animation.SetProperty(on, path, "visible", True)
        if off is not None and off > on:
            animation.SetProperty(off, path, "visible", False)


# -- reading a saved recording -----------------------------------------------------------------
#: How ``Meshcat.StaticHtml`` embeds each command: a base64 msgpack payload in a data URL.
_COMMAND_URL = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)')
#: msgpack extension code of a little-endian Float32Array (meshcat's vertex arrays).
_FLOAT32_ARRAY = 0x17


def recording_commands(html: str) -> list[dict]:
    """The Meshcat commands (``set_object``, ``set_transform``, ``set_property``,
    ``set_animation``, …) that a ``StaticHtml`` recording replays, in order, decoded from
    their msgpack payloads. A Float32Array (vertex positions) becomes an (N,) float32 array;
    any other msgpack extension a ``(code, bytes)`` pair."""
    return [_unpack(base64.b64decode(b64)) for b64 in _COMMAND_URL.findall(html)]


def _unpack(data: bytes):
    value, end = _unpack_at(data, 0)
    if end != len(data):
        raise ValueError(f"msgpack payload has {len(data) - end} trailing bytes")
    return value


def _unpack_at(data: bytes, i: int):
    """Decode the msgpack value at ``data[i]``; returns (value, index after it)."""
    b = data[i]
    i += 1
    if b <= 0x7F:
        return b, i
    if b >= 0xE0:
        return b - 0x100, i
    if 0x80 <= b <= 0x8F:
        return _unpack_map(data, i, b & 0x0F)
    if 0x90 <= b <= 0x9F:
        return _unpack_array(data, i, b & 0x0F)
    if 0xA0 <= b <= 0xBF:
        n = b & 0x1F
        return data[i : i + n].decode(), i + n
    fixed = {0xC0: None, 0xC2: False, 0xC3: True}
    if b in fixed:
        return fixed[b], i
    scalars = {
        0xCA: ">f", 0xCB: ">d", 0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q",
        0xD0: ">b", 0xD1: ">h", 0xD2: ">i", 0xD3: ">q",
    }  # fmt: skip
    if b in scalars:
        fmt = scalars[b]
        return struct.unpack_from(fmt, data, i)[0], i + struct.calcsize(fmt)
    sized = {0xC4: (">B", "bin"), 0xC5: (">H", "bin"), 0xC6: (">I", "bin"),
             0xD9: (">B", "str"), 0xDA: (">H", "str"), 0xDB: (">I", "str"),
             0xDC: (">H", "array"), 0xDD: (">I", "array"),
             0xDE: (">H", "map"), 0xDF: (">I", "map"),
             0xC7: (">B", "ext"), 0xC8: (">H", "ext"), 0xC9: (">I", "ext")}  # fmt: skip
    if b in sized:
        fmt, kind = sized[b]
        n = struct.unpack_from(fmt, data, i)[0]
        i += struct.calcsize(fmt)
        if kind == "array":
            return _unpack_array(data, i, n)
        if kind == "map":
            return _unpack_map(data, i, n)
        if kind == "ext":
            return _ext(data[i], data[i + 1 : i + 1 + n]), i + 1 + n
        raw = data[i : i + n]
        return (raw.decode() if kind == "str" else bytes(raw)), i + n
    if 0xD4 <= b <= 0xD8:  # fixext 1, 2, 4, 8, 16
        n = 1 << (b - 0xD4)
        return _ext(data[i], data[i + 1 : i + 1 + n]), i + 1 + n
    raise ValueError(f"unknown msgpack type byte 0x{b:02x}")


def _unpack_array(data, i, n):
    out = []
    for _ in range(n):
        value, i = _unpack_at(data, i)
        out.append(value)
    return out, i


def _unpack_map(data, i, n):
    out = {}
    for _ in range(n):
        key, i = _unpack_at(data, i)
        out[key], i = _unpack_at(data, i)
    return out, i


def _ext(code: int, payload: bytes):
    if code == _FLOAT32_ARRAY:
        return np.frombuffer(bytes(payload), dtype="<f4").copy()
    return code, bytes(payload)


def animation_seconds(commands) -> float:
    """Length (s) of the animation in decoded ``recording_commands``: the last key frame of
    any track over its clip's frame rate; 0 without an animation."""
    length = 0.0
    for cmd in commands:
        for anim in cmd.get("animations", []) if cmd.get("type") == "set_animation" else []:
            clip = anim["clip"]
            for track in clip["tracks"]:
                if track["keys"]:
                    length = max(length, float(track["keys"][-1]["time"]) / float(clip["fps"]))
    return length


#: Chromium flags for a headless, offline, reproducible screenshot.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def screenshot_budget_ms(animation_seconds: float) -> int:
    """Chromium's ``--virtual-time-budget`` (ms) for a recording whose animation lasts
    ``animation_seconds`` (s): the animation's length plus 3 s for loading, rounded up to
    whole seconds, so that the screenshot shows the animation's end."""
    return int(1000 * np.ceil(max(float(animation_seconds), 0.0) + 3.0))


def screenshot_command(
    html,
    png,
    *,
    animation_seconds: float,
    profile,
    chromium: str = "/usr/bin/chromium",
    size: tuple[int, int] = (800, 600),
    budget_ms: int | None = None,
) -> list[str]:
    """The command that renders the recording ``html`` to ``png`` (``size`` px) in headless
    Chromium, at the end of its ``animation_seconds`` (s) long animation, or at the instant
    ``budget_ms`` (ms of virtual time, loading included) when given. For example::

        chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \\
            --disable-background-networking --disable-component-update --disable-sync \\
            --user-data-dir="$(mktemp -d)" --window-size=800,600 \\
            --virtual-time-budget=6000 --screenshot=run.png file://$PWD/run.html

    for a 3 s recording (``screenshot_budget_ms``: the budget grows with the animation).
    ``profile``: a fresh, empty directory for Chromium's user data (a shared or reused profile
    can block a second instance). Chromium on a loaded machine sometimes never exits, with
    or without having written the picture: ``visualization.screenshot.take_screenshot``
    runs this command, stops the browser once the PNG is complete and retries a render that
    wrote nothing.
    """
    budget = screenshot_budget_ms(animation_seconds) if budget_ms is None else int(budget_ms)
    return [
        str(chromium),
        *CHROMIUM_FLAGS,
        f"--user-data-dir={Path(profile)}",
        f"--window-size={int(size[0])},{int(size[1])}",
        f"--virtual-time-budget={budget}",
        f"--screenshot={Path(png)}",
        Path(html).resolve().as_uri(),
    ]
