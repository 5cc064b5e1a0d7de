"""Scenarios: obstacles, guiding path, start and run settings, loaded from YAML files.

The format is documented in the README ("Scenario files"). Built-in scenarios live beside this
module in ``scenarios/NAME.yaml``; ``load_scenario`` takes a built-in name or a path. Obstacles
are registered in a Drake ``SceneGraph`` by ``register_obstacles``, and everything else (the
selector, the ground-truth clearance, Meshcat) reads them back from there with
``obstacles_from_scene_graph``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from pydrake.geometry import (
    Box as DrakeBox,
)
from pydrake.geometry import (
    Cylinder,
    GeometryInstance,
    MakePhongIllustrationProperties,
    ProximityProperties,
    Role,
    SceneGraph,
)
from pydrake.geometry import (
    Sphere as DrakeSphere,
)
from pydrake.math import RigidTransform, RotationMatrix

from .errors import LQGObsError, ScenarioError
from .core.geometry import Ball, Box, Disc, Sphere
from .core.linear import check_psd
from .core.obstacle import BOUNDS, validate_probability
from .core.selection import GuidingPath

ROBOT_TYPES = ("planar", "quadrotor")
#: Height (m) of the slab by which a planar scenario's 2-D obstacles are extruded in Drake.
PLANAR_EXTRUSION = 0.5
OBSTACLE_COLOR = (0.55, 0.55, 0.6, 1.0)
#: Largest accepted magnitude (m) of a coordinate, size or radius in a scenario file.
MAX_LENGTH = 1e6
#: A start or goal with clearance (m) at or below this is "touching" an obstacle: refused.
CONTACT_TOLERANCE = 1e-9

_TOP_KEYS = {
    "name": "a short name",
    "description": "one line",
    "robot": "mapping: type (planar|quadrotor), radius (m), optional noise matrices",
    "start": "start position",
    "start_velocity": "start velocity (planar robot; default at rest)",
    "path": "guiding path: list of points; the last is the goal",
    "obstacles": "list of {type: box|disc|sphere, ...}",
    "p": "collision probability bound in (0, 1]",
    "bound": "ellipsoid | halfspace",
    "noise_scale": "multiplies the noise standard deviations",
    "duration": "simulated seconds",
    "goal_tolerance": "m, distance to the goal that counts as reached",
    "candidate_spacing": "m, spacing of the candidate targets along the path",
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Positions in m, times in s; ``obstacles`` are workspace
    primitives (not yet grown by the robot's radius)."""

    name: str
    robot_type: str
    robot_radius: float
    start: np.ndarray
    path: np.ndarray
    obstacles: tuple
    description: str = ""
    start_velocity: np.ndarray | None = None
    robot_noise: dict = field(default_factory=dict)
    p: float = 0.01
    bound: str = "ellipsoid"
    noise_scale: float = 1.0
    duration: float = 20.0
    goal_tolerance: float = 0.15
    candidate_spacing: float = 0.05
    source: str = field(default="<memory>", compare=False)

    @property
    def dim(self) -> int:
        """Configuration dimension: 2 (planar) or 3 (quadrotor)."""
        return 2 if self.robot_type == "planar" else 3

    @property
    def goal(self) -> np.ndarray:
        """The guiding path's last point (d,)."""
        return self.path[-1]

    def with_overrides(self, **changes) -> Scenario:
        """A copy with some run settings replaced (None values are ignored), revalidated."""
        changes = {k: v for k, v in changes.items() if v is not None}
        settable = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - settable
        if unknown:
            raise ScenarioError(f"a Scenario has no field(s) {_names(unknown)}")
        if "p" in changes:
            changes["p"] = validate_probability(_number(changes["p"], "p", self.source))
        for key in ("noise_scale", "duration"):
            if key in changes:
                changes[key] = _number(
                    changes[key], key, self.source, minimum=0.0, strict=(key == "duration")
                )
        if "bound" in changes and changes["bound"] not in BOUNDS:
            raise ScenarioError(f"bound must be one of {BOUNDS}, got {changes['bound']!r}")
        return dataclasses.replace(self, **changes)


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario names mapped to their one-line descriptions."""
    out = {}
    folder = resources.files("lqgobs_drake") / "scenarios"
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".yaml"):
            data = yaml.safe_load(entry.read_text())
            out[entry.name[:-5]] = str(data.get("description", ""))
    return out


def _number(
    value,
    key: str,
    source: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    maximum: float | None = None,
) -> float:
    if isinstance(value, bool):
        raise ScenarioError(f"{source}: field '{key}' must be a number, got {value!r}")
    try:
        val = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ScenarioError(f"{source}: field '{key}' must be a number, got {value!r}") from exc
    if not np.isfinite(val):
        raise ScenarioError(f"{source}: field '{key}' must be finite, got {value!r}")
    if maximum is not None and abs(val) > maximum:
        raise ScenarioError(f"{source}: field '{key}' must be within ±{maximum:g}, got {value!r}")
    if minimum is not None and (val < minimum or (strict and val <= minimum)):
        op = ">" if strict else ">="
        raise ScenarioError(f"{source}: field '{key}' must be {op} {minimum}, got {value!r}")
    return val


def _names(keys) -> list[str]:
    return sorted(str(k) for k in keys)


def _point(value, key: str, source: str, dim: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != dim:
        raise ScenarioError(
            f"{source}: field '{key}' must be a list of {dim} numbers, got {value!r}"
        )
    return np.array([_number(v, key, source, maximum=MAX_LENGTH) for v in value])


def _obstacle(entry, index: int, source: str, dim: int):
    key = f"obstacles[{index}]"
    if not isinstance(entry, dict) or "type" not in entry:
        raise ScenarioError(f"{source}: field '{key}' must be a mapping with a 'type'")
    kind = entry["type"]
    if not isinstance(kind, str):
        kind = repr(kind)
    allowed = {
        "box": {"type", "center", "size", "yaw", "rpy"},
        "disc": {"type", "center", "radius"},
        "sphere": {"type", "center", "radius"},
    }
    if kind not in allowed:
        raise ScenarioError(
            f"{source}: field '{key}.type' must be box, disc or sphere, got {kind!r}"
        )
    if (kind == "disc" and dim != 2) or (kind == "sphere" and dim != 3):
        raise ScenarioError(f"{source}: field '{key}.type' {kind!r} does not fit a {dim}-D robot")
    unknown = set(entry) - allowed[kind]
    if unknown:
        raise ScenarioError(f"{source}: field '{key}' has unknown keys {_names(unknown)}")
    for req in ("center", "size") if kind == "box" else ("center", "radius"):
        if req not in entry:
            raise ScenarioError(f"{source}: field '{key}.{req}' is missing")
    center = _point(entry["center"], f"{key}.center", source, dim)
    try:
        if kind == "box":
            size = _point(entry["size"], f"{key}.size", source, dim)
            if np.any(size <= 0):
                raise ScenarioError(
                    f"{source}: field '{key}.size' must be positive, got {size.tolist()}"
                )
            if "rpy" in entry:
                if dim != 3:
                    raise ScenarioError(f"{source}: field '{key}.rpy' is for 3-D boxes; use yaw")
                from pydrake.math import RollPitchYaw

                rpy = _point(entry["rpy"], f"{key}.rpy", source, 3)
                return Box(center, size, rotation=RotationMatrix(RollPitchYaw(rpy)).matrix())
            return Box(center, size, yaw=_number(entry.get("yaw", 0.0), f"{key}.yaw", source))
        radius = _number(
            entry["radius"], f"{key}.radius", source, minimum=0.0, strict=True, maximum=MAX_LENGTH
        )
        return (Disc if kind == "disc" else Sphere)(center, radius)
    except LQGObsError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"{source}: field '{key}': {exc}") from exc


def clearance_of(point: np.ndarray, obstacles, radius: float) -> tuple[float, int]:
    """Exact clearance (m) of a robot of ``radius`` at ``point`` (d,) from workspace
    ``obstacles``, and the index of the nearest one; ``(inf, -1)`` without obstacles."""
    best, index = np.inf, -1
    for i, obs in enumerate(obstacles):
        dist = float(obs.signed_distance(np.asarray(point, dtype=float))) - radius
        if dist < best:
            best, index = dist, i
    return best, index


def _check_free(point, label: str, obstacles, radius: float, source: str) -> None:
    """Refuse a start or goal where the robot would overlap or touch an obstacle."""
    dist, index = clearance_of(point, obstacles, radius)
    if dist <= CONTACT_TOLERANCE:
        state = "inside" if dist < -CONTACT_TOLERANCE else "touching"
        raise ScenarioError(
            f"{source}: {label} {np.asarray(point).tolist()} puts the robot (radius {radius:g} m) "
            f"{state} obstacles[{index}] (clearance {dist:.3g} m); move it into free space"
        )


def scenario_from_dict(data, source: str = "<memory>") -> Scenario:
    """Validate a scenario mapping (as read from YAML); errors name the field and ``source``.

    Degenerate geometry (issue 6): a ``start`` or goal (the path's last point) at which the
    robot would overlap or touch an obstacle (exact clearance ≤ ``CONTACT_TOLERANCE``) is
    refused with a ``ScenarioError``; a goal the robot could never occupy has no safe
    outcome. A guiding path through a wall, or a corridor narrower than the robot, is
    accepted: the selector never chooses a target past the obstruction, so the robot stops
    short of it without collision and the run reports ``reached_goal: false``.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a mapping, got {type(data).__name__}")
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ScenarioError(f"{source}: unknown field(s) {_names(unknown)}")
    for req in ("name", "robot", "start", "path", "obstacles"):
        if req not in data:
            raise ScenarioError(f"{source}: field '{req}' is missing ({_TOP_KEYS[req]})")
    robot = data["robot"]
    if not isinstance(robot, dict) or robot.get("type") not in ROBOT_TYPES:
        raise ScenarioError(f"{source}: field 'robot.type' must be one of {ROBOT_TYPES}")
    unknown = set(robot) - {"type", "radius", "motion_noise", "measurement_noise"}
    if unknown:
        raise ScenarioError(f"{source}: field 'robot' has unknown keys {_names(unknown)}")
    robot_type = robot["type"]
    dim = 2 if robot_type == "planar" else 3
    radius = _number(
        robot.get("radius", 0.0), "robot.radius", source, minimum=0.0, maximum=MAX_LENGTH
    )
    noise = {}
    for key in ("motion_noise", "measurement_noise"):
        if key in robot:
            if robot_type != "planar":
                raise ScenarioError(f"{source}: field 'robot.{key}' is for the planar robot")
            try:
                noise[key] = check_psd(robot[key], f"{source}: field 'robot.{key}'")
            except LQGObsError as exc:
                raise ScenarioError(str(exc)) from exc
    start = _point(data["start"], "start", source, dim)
    path_raw = data["path"]
    if not isinstance(path_raw, list) or len(path_raw) == 0:
        raise ScenarioError(f"{source}: field 'path' must be a non-empty list of points")
    path = np.array([_point(pt, f"path[{i}]", source, dim) for i, pt in enumerate(path_raw)])
    if not isinstance(data["obstacles"], list):
        raise ScenarioError(f"{source}: field 'obstacles' must be a list")
    obstacles = tuple(_obstacle(o, i, source, dim) for i, o in enumerate(data["obstacles"]))
    try:
        p = validate_probability(_number(data.get("p", 0.01), "p", source))
    except LQGObsError as exc:
        raise ScenarioError(f"{source}: field 'p': {exc}") from exc
    bound = data.get("bound", "ellipsoid")
    if bound not in BOUNDS:
        raise ScenarioError(f"{source}: field 'bound' must be one of {BOUNDS}, got {bound!r}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: field 'name' must be a non-empty string")
    spacing = _number(
        data.get("candidate_spacing", 0.05), "candidate_spacing", source, minimum=0.0, strict=True
    )
    try:
        GuidingPath(path, spacing)
    except LQGObsError as exc:
        raise ScenarioError(f"{source}: field 'path': {exc}") from exc
    _check_free(start, "start", obstacles, radius, source)
    _check_free(path[-1], "goal (the last point of 'path')", obstacles, radius, source)
    return Scenario(
        name=name,
        robot_type=robot_type,
        robot_radius=radius,
        robot_noise=noise,
        start=start,
        path=path,
        obstacles=obstacles,
        description=str(data.get("description", "")),
        start_velocity=(
            _point(data["start_velocity"], "start_velocity", source, dim)
            if "start_velocity" in data
            else np.zeros(dim)
        ),
        p=p,
        bound=bound,
        noise_scale=_number(data.get("noise_scale", 1.0), "noise_scale", source, minimum=0.0),
        duration=_number(data.get("duration", 20.0), "duration", source, minimum=0.0, strict=True),
        goal_tolerance=_number(
            data.get("goal_tolerance", 0.15), "goal_tolerance", source, minimum=0.0, strict=True
        ),
        candidate_spacing=spacing,
        source=source,
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a scenario YAML file by path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"scenario file {text!r} does not exist")
        source = str(path)
        raw = path.read_text()
    else:
        folder = resources.files("lqgobs_drake") / "scenarios"
        entry = folder / f"{text}.yaml"
        if not entry.is_file():
            names = ", ".join(builtin_scenarios())
            raise ScenarioError(
                f"unknown scenario {text!r} (built-in: {names}; or give a .yaml path)"
            )
        source = f"{text}.yaml"
        raw = entry.read_text()
    try:
        data = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    return scenario_from_dict(data, source)


# -- SceneGraph ------------------------------------------------------------------------------
def _drake_shape_and_pose(obs, dim: int):
    if isinstance(obs, Box):
        if dim == 2:
            yaw = float(np.arctan2(obs.rotation[1, 0], obs.rotation[0, 0]))
            shape = DrakeBox(obs.size[0], obs.size[1], PLANAR_EXTRUSION)
            pose = RigidTransform(RotationMatrix.MakeZRotation(yaw), [*obs.center, 0.0])
        else:
            shape = DrakeBox(*obs.size)
            pose = RigidTransform(RotationMatrix(obs.rotation), obs.center)
        return shape, pose
    if dim == 2:
        return Cylinder(obs.radius, PLANAR_EXTRUSION), RigidTransform([*obs.center, 0.0])
    return DrakeSphere(obs.radius), RigidTransform(obs.center)


def register_obstacles(scene_graph: SceneGraph, scenario: Scenario):
    """Register the scenario's obstacles as anchored geometry (proximity and illustration).

    Planar obstacles are extruded into slabs of ``PLANAR_EXTRUSION`` m about z = 0 (discs
    become cylinders), so that 3-D queries at z = 0 give the planar distances.
    Returns the list of geometry ids, in the scenario's order.
    """
    source = scene_graph.RegisterSource("obstacles")
    ids = []
    for i, obs in enumerate(scenario.obstacles):
        shape, pose = _drake_shape_and_pose(obs, scenario.dim)
        gid = scene_graph.RegisterAnchoredGeometry(
            source, GeometryInstance(pose, shape, f"obstacle_{i}")
        )
        scene_graph.AssignRole(source, gid, ProximityProperties())
        scene_graph.AssignRole(source, gid, MakePhongIllustrationProperties(OBSTACLE_COLOR))
        ids.append(gid)
    return ids


def obstacles_from_scene_graph(scene_graph_or_inspector, dim: int) -> list[Ball | Box]:
    """Read the anchored proximity geometry back as ``Disc``/``Sphere``/``Box`` primitives.

    This is the one source of obstacles for the selector: whatever the ``SceneGraph`` holds
    (planar: boxes and z-aligned cylinders, projected onto the plane z = 0).
    """
    inspector = (
        scene_graph_or_inspector.model_inspector()
        if isinstance(scene_graph_or_inspector, SceneGraph)
        else scene_graph_or_inspector
    )
    world = inspector.world_frame_id()
    out = []
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        if inspector.GetFrameId(gid) != world:
            continue
        shape = inspector.GetShape(gid)
        X = inspector.GetPoseInFrame(gid)
        R = X.rotation().matrix()
        t = X.translation()
        name = inspector.GetName(gid)
        if isinstance(shape, DrakeBox):
            size = np.array([shape.width(), shape.depth(), shape.height()])
            if dim == 2:
                if not np.allclose(R[2], [0, 0, 1], atol=1e-9):
                    raise LQGObsError(f"geometry {name!r} is tilted out of the plane")
                out.append(Box(t[:2], size[:2], rotation=R[:2, :2]))
            else:
                out.append(Box(t, size, rotation=R))
        elif isinstance(shape, Cylinder) and dim == 2:
            if not np.allclose(R[2], [0, 0, 1], atol=1e-9):
                raise LQGObsError(f"geometry {name!r} is tilted out of the plane")
            out.append(Disc(t[:2], shape.radius()))
        elif isinstance(shape, DrakeSphere) and dim == 3:
            out.append(Sphere(t, shape.radius()))
        else:
            raise LQGObsError(
                f"geometry {name!r}: {type(shape).__name__} is not supported for a {dim}-D robot"
            )
    return out
