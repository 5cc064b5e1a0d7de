"""Scenarios: obstacles, guiding path, start and run settings, loaded from YAML files.

The format is documented in the README ("Scenario files"). Built-in scenarios live beside this
module in ``scenarios/NAME.yaml``; ``load_scenario`` takes a built-in name or a path. Every
error names the file and the field. The robot is a ``robots.RobotSpec`` whose type is a name
in ``robots.ROBOTS``; its own options are validated by that type. The obstacles are put in a
Drake ``SceneGraph`` by ``scene.register_obstacles`` and read back from there by the selector.

A scenario gives either its guiding ``path`` or only its ``goal``; then the path is planned at
load time by ``planning.plan_guiding_path`` (IRIS + GCS) among the obstacles, keeping
``PLANNING_SLACK`` times the robot's steady-state 1 − p radius (``planning_margin``) beyond
its radius, and the ``PlannedPath`` is kept on the scenario (``Scenario.planned``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RollPitchYaw, RotationMatrix

from .core.geometry import Box, Disc, Sphere
from .core.obstacle import BOUNDS, validate_probability
from .core.selection import GuidingPath
from .errors import LQGObsError, ScenarioError
from .planning import PlannedPath, plan_guiding_path, steady_state_margin
from .robots import ROBOTS, RobotSpec

#: Largest accepted magnitude (m) of a coordinate, size or radius in a scenario file.
MAX_LENGTH = 1e6
#: A start or goal with clearance (m) at or below this is "touching" an obstacle: refused.
CONTACT_TOLERANCE = 1e-9
#: A planned guiding path keeps this many times the robot's steady-state 1 − p radius
#: (``planning.steady_state_margin`` of Σ_q(∞) at the start, at the scenario's p and noise
#: scale) beyond its radius. The selector's mean trajectories cut the path's corners and the
#: look-ahead targets sit off its centre line, so a path with exactly that radius parks the
#: robot at the corners of a narrow gate; 1.25 makes the built-in planned scenarios (slalom,
#: forest) reach their goals (docs/method.md §5).
PLANNING_SLACK = 1.25

_TOP_KEYS = {
    "name": "a short name",
    "description": "one line",
    "robot": "mapping: type (" + "|".join(ROBOTS) + "), radius (m), type options",
    "start": "start position",
    "start_velocity": "start velocity (planar robot; default at rest)",
    "path": "guiding path: list of points; the last is the goal",
    "goal": "goal position: the guiding path is planned to it (instead of 'path')",
    "planning": "mapping: margin (m, default the slack times the 1 - p radius), seed",
    "obstacles": "list of {type: box|disc|sphere, ...}",
    "p": "collision probability bound in (0, 1]",
    "bound": "ellipsoid | halfspace | exact",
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
    robot: RobotSpec
    start: np.ndarray
    path: np.ndarray
    obstacles: tuple
    description: str = ""
    start_velocity: np.ndarray | None = None
    p: float = 0.01
    bound: str = "ellipsoid"
    noise_scale: float = 1.0
    duration: float = 20.0
    goal_tolerance: float = 0.15
    candidate_spacing: float = 0.05
    source: str = field(default="<memory>", compare=False)
    #: How the path is planned when the file gives a ``goal`` (None for a given ``path``).
    planning: PlanningRequest | None = field(default=None, compare=False)
    #: The planned path (its ``points`` are ``path``), or None for a given ``path``.
    planned: PlannedPath | None = field(default=None, compare=False, repr=False)

    @property
    def robot_type(self) -> str:
        """The robot's type name (``robots.ROBOTS``)."""
        return self.robot.type

    @property
    def robot_radius(self) -> float:
        """The robot's radius (m)."""
        return self.robot.radius

    @property
    def dim(self) -> int:
        """Configuration dimension d of the robot (2 or 3)."""
        return ROBOTS[self.robot.type].dim

    def robot_model(self):
        """A new model of this scenario's robot, designed for its ``noise_scale``."""
        return ROBOTS[self.robot.type].from_spec(
            self.robot, noise_scale=self.noise_scale, source=self.source
        )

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
            raise ScenarioError(
                f"{self.source}: field 'bound' must be one of {BOUNDS}, got {changes['bound']!r}"
            )
        new = dataclasses.replace(self, **changes)
        replan = any(k in changes and changes[k] != getattr(self, k) for k in ("p", "noise_scale"))
        if self.planning is not None and self.planning.margin is None and replan:
            new = _with_planned_path(new)  # the margin follows p and the noise scale
        return new

    def planning_warnings(self) -> list[str]:
        """One line per problem of the planned path (none for a given ``path``): the
        steady-state margin that no path keeps, the margin kept and where it is tight."""
        plan = self.planned
        if plan is None or plan.full_margin:
            return []
        where = "" if plan.tight_point is None else f" at {_fmt(plan.tight_point)}"
        what = (
            "the start's or goal's own clearance"
            if plan.tight_obstacle is None
            else f"obstacles[{plan.tight_obstacle}]"
        )
        return [
            f"{self.source}: field 'goal': no guiding path keeps the margin "
            f"{plan.requested_margin:.3g} m; planned with the largest that exists, "
            f"{plan.margin:.3g} m, tight{where} by {what}"
        ]


@dataclass(frozen=True)
class PlanningRequest:
    """How a scenario's guiding path is planned: to ``goal`` (d,) m, with ``margin`` (m
    beyond the robot's radius; None: ``PLANNING_SLACK`` times the steady-state 1 − p radius)
    and the sampler's ``seed``."""

    goal: np.ndarray
    margin: float | None = None
    seed: int = 0


def planning_margin(scenario: Scenario) -> tuple[float, float]:
    """``(m_ss, m)`` in m: the robot's steady-state 1 − p radius at the start,
    ``steady_state_margin(Σ_q(∞), p)`` at the scenario's p and noise scale, and the margin a
    planned path keeps, ``PLANNING_SLACK · m_ss``."""
    model = scenario.robot_model()
    x0 = model.initial_state(scenario.start, np.zeros(scenario.dim))
    m_ss = steady_state_margin(model.cell_at(x0).tables.Sigma_q[-1], scenario.p)
    return m_ss, PLANNING_SLACK * m_ss


def _fmt(point) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(point, dtype=float)) + "]"


def _with_planned_path(scenario: Scenario) -> Scenario:
    """``scenario`` with its guiding path planned as its ``planning`` request says."""
    req, source = scenario.planning, scenario.source
    explicit = req.margin is not None
    margin = req.margin if explicit else planning_margin(scenario)[1]
    try:
        plan = plan_guiding_path(
            scenario.obstacles,
            scenario.start,
            req.goal,
            radius=scenario.robot_radius,
            margin=margin,
            seed=req.seed,
        )
    except ScenarioError as exc:
        raise ScenarioError(
            f"{source}: field 'goal' {_fmt(req.goal)} is unreachable: {exc}"
        ) from exc
    if explicit and not plan.full_margin:
        tight = "" if plan.tight_obstacle is None else f" by obstacles[{plan.tight_obstacle}]"
        raise ScenarioError(
            f"{source}: field 'planning.margin' {margin:g} m: no guiding path keeps it (the "
            f"largest is {plan.margin:.3g} m, tight{tight}); give a smaller margin"
        )
    try:
        GuidingPath(plan.points, scenario.candidate_spacing)
    except LQGObsError as exc:
        raise ScenarioError(f"{source}: field 'goal': the planned path: {exc}") from exc
    return dataclasses.replace(scenario, path=np.asarray(plan.points, dtype=float), planned=plan)


def _planning_request(data, goal: np.ndarray, source: str) -> PlanningRequest:
    raw = data.get("planning", {})
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: field 'planning' must be a mapping such as {{margin: 0.5, seed: 0}}, "
            f"got {raw!r}"
        )
    unknown = set(raw) - {"margin", "seed"}
    if unknown:
        raise ScenarioError(f"{source}: field 'planning' has unknown keys {_names(unknown)}")
    margin = raw.get("margin")
    if margin is not None:
        margin = _number(margin, "planning.margin", source, minimum=0.0, maximum=MAX_LENGTH)
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ScenarioError(
            f"{source}: field 'planning.seed' must be an integer in [0, 2**32), got {seed!r}"
        )
    return PlanningRequest(goal=goal, margin=margin, seed=int(seed))


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario names mapped to their one-line descriptions."""
    out = {}
    folder = resources.files("lqgobs_drake") / "scenarios"
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".yaml"):
            # only the top-level description line: the benchmark worlds hold 10,000 obstacles
            lines = [ln for ln in entry.read_text().splitlines() if ln.startswith("description:")]
            data = yaml.safe_load(lines[0]) if lines else {}
            out[entry.name[:-5]] = str(data.get("description", ""))
    return out


#: PyYAML's libyaml parser where it is built in (about 4x faster on the 600 kB benchmark
#: worlds), else the pure-Python one; both are safe loaders.
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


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
            if "rpy" in entry and "yaw" in entry:
                raise ScenarioError(
                    f"{source}: field '{key}' gives both 'yaw' and 'rpy'; give one of them"
                )
            if "rpy" in entry:
                if dim != 3:
                    raise ScenarioError(f"{source}: field '{key}.rpy' is for 3-D boxes; use yaw")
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

    Degenerate geometry: a ``start`` or goal (the path's last point) at which the
    robot would overlap or touch an obstacle (exact clearance ≤ ``CONTACT_TOLERANCE``) is
    refused with a ``ScenarioError``; a goal the robot could never occupy has no safe
    outcome. A guiding path through a wall, or a corridor narrower than the robot, is
    accepted: the selector never chooses a target past the obstruction, so the robot stops
    short of it without collision and the run reports ``reached_goal: false``.

    A ``goal`` instead of ``path`` plans the path here (``Scenario.planned``): an unreachable
    goal, or an explicit ``planning.margin`` that no path keeps, is a ``ScenarioError``; a
    default margin that no path keeps gives the largest that exists and
    ``Scenario.planning_warnings``.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a mapping, got {type(data).__name__}")
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ScenarioError(f"{source}: unknown field(s) {_names(unknown)}")
    if "path" in data and "goal" in data:
        raise ScenarioError(
            f"{source}: fields 'path' and 'goal' are both given; give 'path' (a guiding path) "
            "or 'goal' (the path is planned), not both"
        )
    if "planning" in data and "goal" not in data:
        raise ScenarioError(f"{source}: field 'planning' needs a 'goal' (it plans the path)")
    for req in ("name", "robot", "start", "path", "obstacles"):
        if req == "path" and "goal" in data:
            continue
        if req not in data:
            raise ScenarioError(f"{source}: field '{req}' is missing ({_TOP_KEYS[req]})")
    robot = data["robot"]
    if not isinstance(robot, dict):
        raise ScenarioError(
            f"{source}: field 'robot' must be a mapping such as {{type: planar, radius: 0.1}}, "
            f"got {robot!r}"
        )
    robot_type = robot.get("type")
    if robot_type not in ROBOTS:
        raise ScenarioError(
            f"{source}: field 'robot.type' must be one of {tuple(ROBOTS)}, got {robot_type!r}"
        )
    dim = ROBOTS[robot_type].dim
    radius = _number(
        robot.get("radius", 0.0), "robot.radius", source, minimum=0.0, maximum=MAX_LENGTH
    )
    options = {k: v for k, v in robot.items() if k not in ("type", "radius")}
    spec = RobotSpec(robot_type, radius, options)
    start = _point(data["start"], "start", source, dim)
    planning = None
    if "goal" in data:
        goal = _point(data["goal"], "goal", source, dim)
        planning = _planning_request(data, goal, source)
        path = np.array([start, goal])  # replaced by the planned path below
    else:
        path_raw = data["path"]
        if not isinstance(path_raw, list) or len(path_raw) == 0:
            raise ScenarioError(f"{source}: field 'path' must be a non-empty list of points")
        path = np.array([_point(pt, f"path[{i}]", source, dim) for i, pt in enumerate(path_raw)])
    if not isinstance(data["obstacles"], list):
        raise ScenarioError(f"{source}: field 'obstacles' must be a list")
    obstacles = tuple(_obstacle(o, i, source, dim) for i, o in enumerate(data["obstacles"]))
    p_value = _number(data.get("p", 0.01), "p", source)
    try:
        p = validate_probability(p_value)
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
    # The robot type validates its own options (noise matrices, ...) before any work.
    ROBOTS[robot_type].from_spec(spec, noise_scale=1.0, source=source)
    _check_free(start, "start", obstacles, radius, source)
    _check_free(
        path[-1],
        "goal" if planning else "goal (the last point of 'path')",
        obstacles,
        radius,
        source,
    )
    scenario = Scenario(
        name=name,
        robot=spec,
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
        planning=planning,
    )
    return scenario if planning is None else _with_planned_path(scenario)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a scenario YAML file by path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if path.is_dir():
            raise ScenarioError(f"scenario {text!r} is a directory, not a scenario file")
        if not path.is_file():
            raise ScenarioError(f"scenario file {text!r} does not exist")
        source = str(path)
        try:
            raw = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError(
                f"{source}: not UTF-8 text (byte {exc.start}); save the file as UTF-8"
            ) from exc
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
        data = yaml.load(raw, Loader=_YAML_LOADER)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    return scenario_from_dict(data, source)
