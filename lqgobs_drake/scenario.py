"""Scenarios: obstacles, guiding path, start and run settings, loaded from YAML files.

The format is documented in docs/scenario-format.md. Built-in scenarios live beside this
module in ``scenarios/NAME.yaml``; ``load_scenario`` takes a built-in name or a path. Every
error names the file and the field. The robot is a ``robots.RobotSpec`` whose type is a name
in ``robots.ROBOTS``, in the caller's ``robots.RobotRegistry`` (``load_scenario(..., robots=)``)
or an importable factory ``"module:attribute"``; its own options are validated by that type.
The obstacles are put in a Drake ``SceneGraph`` by ``scene.register_obstacles`` and read
back from there by the selector.

A scenario gives either its guiding ``path`` or only its ``goal``; then the path is planned by
``planning.plan_guiding_path`` (IRIS + GCS) among the obstacles, keeping ``PLANNING_SLACK``
times the robot's steady-state 1 − p radius (``planning_margin``) beyond its radius, on first
use: loading a file does not plan, ``Scenario.plan()`` or the first reading of ``path``,
``planned`` or ``robots`` does, once, and the ``PlannedPath`` is kept on the scenario
(``Scenario.planned``).

Every numeric field is a YAML number: a string that reads as one (``p: "0.01"``) is refused,
naming the field, as are the run settings outside their ranges (``check_setting``: p in
(0, 1], ``noise_scale`` in [0, ``NOISE_SCALE_MAX``], ``duration`` in (0, ``DURATION_MAX``]),
the same rules the command line applies to its flags.

A moving world (docs/method.md, "Moving obstacles and several robots"): an ``obstacles`` entry
with ``velocity`` or ``waypoints`` (and optionally ``tracked``) is a ``MovingObstacleSpec`` in
``Scenario.moving``, not in ``Scenario.obstacles`` (which stays the static world); a
``robots:`` list gives several robots (``Scenario.robots``, ``RobotEntry``; a single-robot
file is a one-element list named ``"robot"``), each with optional ``limits`` (read by the
robot type: ``robots.RobotModel.limits``, the type's defaults unless given, ``limits: off``
for none; a start
velocity beyond them, or beyond the type's defaults when they are off, is refused).
``Scenario.robot_scenario(name)`` is one robot's single-robot view of the shared
world.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RollPitchYaw, RotationMatrix

from .core.geometry.shapes import Ball, Box, Disc, Sphere
from .core.moving.moving import MovingObstacle
from .core.moving.tracking import ConstantVelocityFilter
from .core.obstacle.obstacle import BOUNDS, validate_probability
from .core.selection.selection import GuidingPath
from .errors import LQGObsError, ScenarioError
from .planning import PlannedPath, clearance_of, plan_guiding_path, steady_state_margin
from .robots import ROBOTS, RobotRegistry, RobotSpec
from .robots import robot_type as type_of

#: Largest ``noise_scale`` (and ``lqgobs --noise-scale``): far beyond the paper's 10 x; at
#: 1e5 Drake's Lyapunov solver fails on the scaled covariances.
NOISE_SCALE_MAX = 100.0
#: Longest ``duration`` (and ``lqgobs --duration``), simulated seconds: one hour.
DURATION_MAX = 3600.0
#: Largest scenario file read (bytes); scenario files are a few hundred bytes, the benchmark
#: worlds of 10,000 obstacles under a megabyte.
SCENARIO_MAX_BYTES = 10_000_000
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
#: The name of the robot of a single-robot file (``robot:``) in ``Scenario.robots``.
SINGLE_ROBOT_NAME = "robot"
#: A robot's name (a Drake name prefix): letters, digits, ``_`` and ``-``.
ROBOT_NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]+")
#: Hz, default rate of a tracked obstacle's position measurements.
DEFAULT_TRACKING_RATE = 10.0
#: m²/s³, default density q of the white acceleration of a tracked obstacle's
#: constant-velocity model (``core.moving.tracking``): the position's std from it alone grows as
#: ``sqrt(q t³ / 3)``, 0.13 m after 1 s; a walker's velocity changes more slowly than that.
DEFAULT_ACCELERATION_NOISE = 0.05
#: m: a waypoint obstacle's ``center``, when given, must be its waypoints' position at t = 0
#: within this.
CENTER_TOLERANCE = 1e-9

_TOP_KEYS = {
    "name": "a short name",
    "description": "one line",
    "robot": "mapping: type (" + "|".join(ROBOTS) + "), radius (m), limits, type options",
    "robots": "list of {name, type, radius, start, path or goal, ...}: several robots",
    "start": "start position",
    "start_velocity": "start velocity (planar robot; default at rest)",
    "path": "guiding path: list of points; the last is the goal",
    "goal": "goal position: the guiding path is planned to it (instead of 'path')",
    "planning": "mapping: margin (m, default the slack times the 1 - p radius), seed",
    "obstacles": "list of {type: box|disc|sphere, ...}; with velocity or waypoints: moving",
    "p": "collision probability bound in (0, 1]",
    "bound": "ellipsoid | halfspace | exact",
    "noise_scale": "multiplies the noise standard deviations",
    "duration": "simulated seconds",
    "goal_tolerance": "m, distance to the goal that counts as reached",
    "candidate_spacing": "m, spacing of the candidate targets along the path",
}
#: The top-level fields of one robot, given by a ``robots:`` entry in a multi-robot file.
_PER_ROBOT_KEYS = ("robot", "start", "start_velocity", "path", "goal", "planning")
#: The keys of a ``robots:`` entry besides its type's own options.
_ENTRY_KEYS = (
    "name",
    "type",
    "radius",
    "start",
    "start_velocity",
    "path",
    "goal",
    "planning",
    "input_limit",
)
#: The keys that make an ``obstacles`` entry a moving one.
_MOTION_KEYS = ("velocity", "waypoints", "tracked")
_TRACKED_KEYS = ("position_std", "velocity_std", "rate", "acceleration_noise")


@dataclass(frozen=True)
class TrackedOptions:
    """How the robot observes a moving obstacle (``tracked:``): position measurements of
    std ``position_std`` σ (m, per axis) at ``rate`` Hz, filtered by a constant-velocity
    Kalman filter (``core.moving.tracking.ConstantVelocityFilter``) whose white acceleration has
    density ``acceleration_noise`` q (m²/s³); its first belief is one measurement, with
    velocity 0 of std ``velocity_std`` σ_v (m/s, per axis)."""

    position_std: float
    velocity_std: float
    rate: float = DEFAULT_TRACKING_RATE
    acceleration_noise: float = DEFAULT_ACCELERATION_NOISE

    @property
    def period(self) -> float:
        """s between two measurements, ``1 / rate``."""
        return 1.0 / self.rate

    def first_belief(self, z, *, time: float = 0.0) -> ConstantVelocityFilter:
        """The filter after its first measurement ``z`` (d,) m at ``time`` s."""
        return ConstantVelocityFilter.from_measurement(
            z,
            sigma=self.position_std,
            q=self.acceleration_noise,
            speed_std=self.velocity_std,
            time=time,
        )


@dataclass(frozen=True, eq=False)
class MovingObstacleSpec:
    """A moving obstacle of a scenario file, its entry ``obstacles[index]``.

    ``shape``: the primitive (``Disc``, ``Sphere`` or ``Box``) at its pose at t = 0 s. Its
    true motion is exactly one of ``velocity`` (d,) m/s, constant, or ``waypoints`` (w, 1 + d):
    rows (time s, position m), times strictly increasing from ≥ 0, linear between, held before
    the first and after the last (``core.moving.moving.MovingObstacle``); a box translates only.
    ``tracked``: None when the robot knows the motion, else how the robot observes the
    obstacle (``TrackedOptions``).
    """

    index: int
    shape: Ball | Box
    velocity: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    tracked: TrackedOptions | None = None

    @property
    def name(self) -> str:
        """``obstacles[index]``: the entry of the file."""
        return f"obstacles[{self.index}]"

    @property
    def dim(self) -> int:
        """d, the dimension of the space."""
        return self.shape.dim

    @property
    def known(self) -> bool:
        """Whether the robot knows the motion (no ``tracked`` block)."""
        return self.tracked is None

    def to_moving_obstacle(self) -> MovingObstacle:
        """The true motion as a known ``core.moving.moving.MovingObstacle`` (epoch 0 s). A tracked
        obstacle moves so too; the robot's belief of it is ``tracked.first_belief`` updated by
        its measurements (``ConstantVelocityFilter.as_obstacle``)."""
        return MovingObstacle(
            self.shape, velocity=self.velocity, waypoints=self.waypoints, name=self.name
        )

    def position(self, t) -> np.ndarray:
        """The reference point at time ``t`` s: (d,) m for a number, (k, d) for times (k,)."""
        out = self.to_moving_obstacle().position(t)
        return out[0] if np.ndim(t) == 0 else out

    def shape_at(self, t: float) -> Ball | Box:
        """The primitive at its pose at time ``t`` s."""
        return self.to_moving_obstacle().shape_at(t)


@dataclass(frozen=True, eq=False)
class RobotEntry:
    """One robot of a scenario.

    ``name``: a Drake name prefix (``ROBOT_NAME_PATTERN``; ``SINGLE_ROBOT_NAME`` for a
    ``robot:`` file); ``spec``: type, radius (m) and the type's options; ``start`` (d,) m;
    the guiding ``path`` (w, d) m, its last point the goal; ``start_velocity`` (d,) m/s; the
    ``planning`` request of a ``goal:`` robot and its ``planned`` path (None for a given path,
    and for a goal robot of a multi-robot world without static obstacles, whose path is the
    straight line start → goal). The robot's limits are among ``spec.options``
    (``limits``), read by its type (``robots.RobotModel.limits``).
    """

    name: str
    spec: RobotSpec
    start: np.ndarray
    path: np.ndarray
    start_velocity: np.ndarray | None = None
    planning: PlanningRequest | None = None
    planned: PlannedPath | None = field(default=None, repr=False)

    @property
    def goal(self) -> np.ndarray:
        """The guiding path's last point (d,)."""
        return self.path[-1]

    @property
    def dim(self) -> int:
        """Configuration dimension d (2 or 3)."""
        return type_of(self.spec).dim


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Positions in m, times in s; ``obstacles`` are the static
    workspace primitives (not yet grown by the robot's radius), ``moving`` the moving ones.

    ``robots``: every robot (``RobotEntry``), in file order. A single-robot file (``robot:``)
    has one, named ``SINGLE_ROBOT_NAME``, and its top-level fields are the authority: ``robot``,
    ``start``, ``start_velocity``, ``path``, ``planning``, ``planned`` (the entry is rebuilt
    from them, so ``dataclasses.replace`` and ``with_overrides`` of them keep it in step). In a
    multi-robot scenario those fields are the *first* robot's, for code that reads one robot;
    a per-robot view of any robot is ``robot_scenario(name)``.

    ``path``, ``planned`` and ``robots`` are planned on read: a ``goal:`` robot's path is the
    line start → goal until ``plan()`` (called by the first reading of any of the three)
    plans it, once; ``goal``, ``robot_names`` and ``planning_pending`` do not plan.
    """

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
    #: The moving obstacles (not in ``obstacles``), in file order.
    moving: tuple[MovingObstacleSpec, ...] = ()
    #: Every robot; () is filled in with the single robot of the top-level fields.
    robots: tuple[RobotEntry, ...] = ()

    def __post_init__(self):
        raw = self.__dict__  # the fields as given: reading them through the class plans
        object.__setattr__(self, "moving", tuple(self.moving))
        robots = tuple(raw["robots"])
        if len(robots) <= 1:
            first = robots[0] if robots else None
            entry = RobotEntry(
                name=SINGLE_ROBOT_NAME if first is None else first.name,
                spec=self.robot,
                start=self.start,
                path=raw["path"],
                start_velocity=self.start_velocity,
                planning=self.planning,
                planned=raw["planned"],
            )
            object.__setattr__(self, "robots", (entry,))
            return
        first = robots[0]
        mirrored = ("robot", "start", "path", "start_velocity", "planning", "planned")
        own = ("spec", "start", "path", "start_velocity", "planning", "planned")
        if any(raw[a] is not getattr(first, b) for a, b in zip(mirrored, own, strict=True)):
            raise ScenarioError(
                f"{self.source}: a multi-robot scenario's fields {list(mirrored)} are its first "
                "robot's; change a robot through 'robots'"
            )
        object.__setattr__(self, "robots", robots)

    def plan(self) -> Scenario:
        """Plan the guiding path of every ``goal:`` robot not planned yet
        (``planning.plan_guiding_path``, IRIS + GCS, among the static obstacles) and keep it on
        this scenario; returns ``self``. Loading a file does not plan: reading ``path``,
        ``planned`` or ``robots`` plans first, once. An unreachable goal, or an explicit
        ``planning.margin`` that no path keeps, is a ``ScenarioError`` naming the field."""
        state = self.__dict__
        if not state.get(_PLANNED_KEY):
            robots = _plan_robots(self)
            state.update(robots=robots, path=robots[0].path, planned=robots[0].planned)
            state[_PLANNED_KEY] = True
        return self

    def __getstate__(self) -> dict:
        """The state a copy or a pickle takes (a worker process's scenario): planned first,
        so that the path is planned once, here, not in every copy."""
        return dict(self.plan().__dict__)

    @property
    def planning_pending(self) -> bool:
        """Whether a ``goal:`` robot's path is still to be planned (``plan``)."""
        return not self.__dict__.get(_PLANNED_KEY) and any(
            _needs_plan(self, e) for e in self.__dict__["robots"]
        )

    @property
    def robot_names(self) -> tuple[str, ...]:
        """The robots' names, in file order."""
        return tuple(r.name for r in self.__dict__["robots"])

    def robot_scenario(self, name: str) -> Scenario:
        """The single-robot view of robot ``name``: its spec (limits included), start, path,
        start velocity and planning, with this scenario's static and moving obstacles and run
        settings (p, bound, noise scale, duration, ...). The other robots are not in it."""
        for entry in self.robots:
            if entry.name == name:
                return with_robots(self, (entry,))
        raise ScenarioError(
            f"{self.source}: no robot named {name!r} (robots: {list(self.robot_names)})"
        )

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
        return type_of(self.robot).dim

    def robot_model(self):
        """A new model of this scenario's robot, designed for its ``noise_scale``."""
        return type_of(self.robot).from_spec(
            self.robot, noise_scale=self.noise_scale, source=self.source
        )

    @property
    def goal(self) -> np.ndarray:
        """The guiding path's last point (d,) (a ``goal:`` robot's goal, planned or not)."""
        return self.__dict__["path"][-1]

    def with_overrides(self, **changes) -> Scenario:
        """A copy with some run settings replaced (None values are ignored), revalidated. A
        path not planned yet stays so, unless the change is to the world (obstacles, start,
        robot, ...): then it is planned first, in this scenario's world, and kept; a change of
        p or the noise scale leaves the default-margin paths to plan again on use."""
        changes = {k: v for k, v in changes.items() if v is not None}
        settable = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - settable
        if unknown:
            raise ScenarioError(f"a Scenario has no field(s) {_names(unknown)}")
        per_robot = set(changes) & {"robot", "start", "start_velocity", "path", "robots"}
        if len(self.robot_names) > 1 and per_robot:
            raise ScenarioError(
                f"{self.source}: {_names(per_robot)} of a multi-robot scenario cannot be "
                "overridden; override them on robot_scenario(name)"
            )
        for key in RUN_SETTINGS:
            if key in changes:
                changes[key] = check_setting(key, changes[key], f"{self.source}: field '{key}'")
        if "bound" in changes and changes["bound"] not in BOUNDS:
            raise ScenarioError(
                f"{self.source}: field 'bound' must be one of {BOUNDS}, got {changes['bound']!r}"
            )
        if set(changes) - _PLAN_FREE_FIELDS:
            self.plan()  # a change of the world keeps the path planned in this one
        new = _replace(self, **changes)
        replan = any(k in changes and changes[k] != getattr(self, k) for k in ("p", "noise_scale"))
        if replan:
            new = _unplanned(new)  # a default margin follows p and the noise scale
        return new

    def planning_warnings(self) -> list[str]:
        """One line per problem of the planned path (none for a given ``path``): the
        steady-state margin that no path keeps, the margin kept and where it is tight."""
        lines = []
        for i, entry in enumerate(self.robots):
            plan = entry.planned
            if plan is None or plan.full_margin:
                continue
            where = "" if plan.tight_point is None else f" at {_fmt(plan.tight_point)}"
            what = (
                "the start's or goal's own clearance"
                if plan.tight_obstacle is None
                else f"obstacles[{_file_index(plan.tight_obstacle, self.moving)}]"
            )
            lines.append(
                f"{self.source}: field '{_robot_key(self, i, 'goal')}': no guiding path keeps "
                f"the margin {plan.requested_margin:.3g} m; planned with the largest that "
                f"exists, {plan.margin:.3g} m, tight{where} by {what}"
            )
        return lines


class _PlannedOnRead:
    """A ``Scenario`` field that planning a ``goal:`` robot fills in: reading it plans first
    (``Scenario.plan``); the value given to the constructor is kept as it is."""

    def __init__(self, name: str):
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return obj.plan().__dict__[self.name]

    def __set__(self, obj, value):
        obj.__dict__[self.name] = value


Scenario.path = _PlannedOnRead("path")
Scenario.planned = _PlannedOnRead("planned")
Scenario.robots = _PlannedOnRead("robots")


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


def _file_index(static_index: int, moving) -> int:
    """The index in the file's ``obstacles`` list of ``Scenario.obstacles[static_index]``
    (the moving entries ``moving`` are not in ``Scenario.obstacles``)."""
    index = static_index
    for k in sorted(m.index for m in moving):
        if k <= index:
            index += 1
    return index


def _robot_key(scenario: Scenario, i: int, key: str) -> str:
    """The file's name of robot i's field ``key``: ``key`` itself for a single robot."""
    return key if len(scenario.robot_names) == 1 else f"robots[{i}].{key}"


def with_robots(scenario: Scenario, robots) -> Scenario:
    """``scenario`` with ``robots`` (``RobotEntry``), its top-level fields the first one's."""
    first = robots[0]
    return dataclasses.replace(
        scenario,
        robots=tuple(robots),
        robot=first.spec,
        start=first.start,
        path=first.path,
        start_velocity=first.start_velocity,
        planning=first.planning,
        planned=first.planned,
    )


#: The fields whose change leaves a planned path as it is, or (p, noise scale) to be planned
#: again on use: ``with_overrides`` of others plans first, in the world before the change.
_PLAN_FREE_FIELDS = frozenset(
    ("p", "noise_scale", "duration", "bound", "goal_tolerance", "name", "description", "source")
)
#: The key in a ``Scenario``'s ``__dict__`` that marks its goal robots planned.
_PLANNED_KEY = "_goal_paths_planned"


def _replace(scenario: Scenario, **changes) -> Scenario:
    """``dataclasses.replace`` of the fields as they are, without planning first."""
    raw = scenario.__dict__
    kwargs = {f.name: raw[f.name] for f in dataclasses.fields(Scenario) if f.init}
    return Scenario(**{**kwargs, **changes})


def _needs_plan(scenario: Scenario, entry: RobotEntry) -> bool:
    """Whether robot ``entry`` of ``scenario`` has a goal whose path is still to be planned
    (in a multi-robot world without static obstacles it keeps the line start → goal)."""
    if entry.planning is None or entry.planned is not None:
        return False
    return len(scenario.__dict__["robots"]) == 1 or bool(scenario.obstacles)


def _plan_robots(scenario: Scenario) -> tuple[RobotEntry, ...]:
    """Every robot of ``scenario``, each ``goal:`` robot not planned yet planned
    (``_planned_path`` on its single-robot view)."""
    robots = list(scenario.__dict__["robots"])
    for i, entry in enumerate(robots):
        if not _needs_plan(scenario, entry):
            continue
        view = with_robots(scenario, (entry,))
        path, plan = _planned_path(view, key=_robot_key(scenario, i, "goal"))
        robots[i] = dataclasses.replace(entry, path=path, planned=plan)
    return tuple(robots)


def _unplanned(scenario: Scenario) -> Scenario:
    """``scenario`` with the paths planned at the default margin (it follows p and the noise
    scale) to be planned again: back to the line start → goal, planned on use."""
    robots = [
        dataclasses.replace(e, path=np.array([e.start, e.planning.goal]), planned=None)
        if e.planning is not None and e.planning.margin is None and e.planned is not None
        else e
        for e in scenario.__dict__["robots"]
    ]
    return with_robots(scenario, robots)


def _planned_path(scenario: Scenario, *, key: str = "goal") -> tuple[np.ndarray, PlannedPath]:
    """``(path (w, d) m, PlannedPath)``: the guiding path of single-robot ``scenario``
    planned as its ``planning`` request says; errors name the field ``key``."""
    req, source = scenario.planning, scenario.source
    explicit = req.margin is not None
    margin = req.margin if explicit else planning_margin(scenario)[1]
    # the default margin is the steady-state ellipse's: kept across each face by its extent
    model = scenario.robot_model()
    x0 = model.initial_state(scenario.start, np.zeros(scenario.dim))
    shape = None if explicit else model.cell_at(x0).tables.Sigma_q[-1]
    try:
        plan = plan_guiding_path(
            scenario.obstacles,
            scenario.start,
            req.goal,
            radius=scenario.robot_radius,
            margin=margin,
            seed=req.seed,
            margin_shape=shape,
        )
    except ScenarioError as exc:
        raise ScenarioError(
            f"{source}: field '{key}' {_fmt(req.goal)} is unreachable: {exc}"
        ) from exc
    if explicit and not plan.full_margin:
        tight = (
            ""
            if plan.tight_obstacle is None
            else f" by obstacles[{_file_index(plan.tight_obstacle, scenario.moving)}]"
        )
        margin_key = key[: -len("goal")] + "planning.margin"
        raise ScenarioError(
            f"{source}: field '{margin_key}' {margin:g} m: no guiding path keeps it (the "
            f"largest is {plan.margin:.3g} m, tight{tight}); give a smaller margin"
        )
    try:
        GuidingPath(plan.points, scenario.candidate_spacing)
    except LQGObsError as exc:
        raise ScenarioError(f"{source}: field '{key}': the planned path: {exc}") from exc
    return np.asarray(plan.points, dtype=float), plan


def _planning_request(
    data, goal: np.ndarray, source: str, *, key: str = "planning"
) -> PlanningRequest:
    """The request of ``data``'s ``planning`` mapping (absent: defaults), named ``key``."""
    raw = data.get("planning", {})
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: field '{key}' must be a mapping such as {{margin: 0.5, seed: 0}}, "
            f"got {raw!r}"
        )
    unknown = set(raw) - {"margin", "seed"}
    if unknown:
        raise ScenarioError(f"{source}: field '{key}' has unknown keys {_names(unknown)}")
    margin = raw.get("margin")
    if margin is not None:
        margin = _number(margin, f"{key}.margin", source, minimum=0.0, maximum=MAX_LENGTH)
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ScenarioError(
            f"{source}: field '{key}.seed' must be an integer in [0, 2**32), got {seed!r}"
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


def single_robot_builtins() -> list[str]:
    """Names of the built-in scenarios of one robot (the diagram of several robots is not
    built yet: ``diagram.build_diagram`` refuses those)."""
    return [n for n in builtin_scenarios() if len(load_scenario(n).robot_names) == 1]


def _read_scenario_file(path: Path, text: str) -> str:
    """The text of the scenario file ``path`` (given as ``text``): a regular file of at most
    ``SCENARIO_MAX_BYTES`` bytes of UTF-8 text, else a ``ScenarioError`` saying which."""
    if path.is_dir():
        raise ScenarioError(f"scenario {text!r} is a directory, not a scenario file")
    if not path.exists():
        raise ScenarioError(f"scenario file {text!r} does not exist")
    if not path.is_file():
        raise ScenarioError(f"scenario {text!r} is not a regular file")
    size = path.stat().st_size
    if size > SCENARIO_MAX_BYTES:
        raise ScenarioError(
            f"scenario file {text!r} is {size:,} bytes, more than {SCENARIO_MAX_BYTES:,}: "
            "not a scenario file"
        )
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"scenario file {text!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at "
            f"offset {exc.start}); save it as UTF-8"
        ) from exc


class _YamlLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """PyYAML's safe loader (its libyaml parser where it is built in, about 4x faster on the
    600 kB benchmark worlds) that also reads the YAML 1.2 numbers with an exponent and no
    dot or no exponent sign (``1e5``, ``1.5e-3``) as numbers, not strings; a quoted number
    stays a string (and is refused where a number is due)."""


_YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)
_YAML_LOADER = _YamlLoader


def _number(
    value,
    key: str,
    source: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    maximum: float | None = None,
) -> float:
    if not is_number(value):
        raise ScenarioError(f"{source}: field '{key}' must be a number, got {value!r}")
    try:
        val = float(value)
    except OverflowError as exc:  # an integer too large for a float
        raise ScenarioError(f"{source}: field '{key}' must be finite, got {value!r}") from exc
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


#: Each primitive type's keys (a moving entry adds ``_MOTION_KEYS``).
_PRIMITIVE_KEYS = {
    "box": ("type", "center", "size", "yaw", "rpy"),
    "disc": ("type", "center", "radius"),
    "sphere": ("type", "center", "radius"),
}


def _obstacle(entry, index: int, source: str, dim: int):
    """``obstacles[index]``: a static primitive, or a ``MovingObstacleSpec`` when the entry
    has ``velocity`` or ``waypoints``."""
    key = f"obstacles[{index}]"
    if not isinstance(entry, dict) or "type" not in entry:
        raise ScenarioError(f"{source}: field '{key}' must be a mapping with a 'type'")
    kind = entry["type"]
    if not isinstance(kind, str):
        kind = repr(kind)
    if kind not in _PRIMITIVE_KEYS:
        raise ScenarioError(
            f"{source}: field '{key}.type' must be box, disc or sphere, got {kind!r}"
        )
    if (kind == "disc" and dim != 2) or (kind == "sphere" and dim != 3):
        raise ScenarioError(f"{source}: field '{key}.type' {kind!r} does not fit a {dim}-D robot")
    moving = any(k in entry for k in _MOTION_KEYS)
    unknown = set(entry) - set(_PRIMITIVE_KEYS[kind]) - set(_MOTION_KEYS if moving else ())
    if unknown:
        raise ScenarioError(f"{source}: field '{key}' has unknown keys {_names(unknown)}")
    if not moving:
        return _primitive(entry, key, source, dim)
    return _moving_obstacle(entry, index, source, dim)


def _primitive(entry, key: str, source: str, dim: int, center=None):
    """The primitive of ``entry`` (field ``key``), at ``center`` (d,) if given."""
    kind = entry["type"]
    for req in ("center", "size") if kind == "box" else ("center", "radius"):
        if req not in entry and not (req == "center" and center is not None):
            raise ScenarioError(f"{source}: field '{key}.{req}' is missing")
    if center is None:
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


def _moving_obstacle(entry, index: int, source: str, dim: int) -> MovingObstacleSpec:
    """A moving ``obstacles[index]``: ``velocity`` (d,) or ``waypoints`` (rows t, position);
    without ``center`` a waypoint obstacle starts at its waypoints' position at t = 0."""
    key = f"obstacles[{index}]"
    if ("velocity" in entry) == ("waypoints" in entry):
        raise ScenarioError(
            f"{source}: field '{key}' moves: give exactly one of 'velocity' (m/s) and "
            "'waypoints' ([t, position...] rows)"
        )
    velocity = waypoints = center = None
    if "velocity" in entry:
        velocity = _point(entry["velocity"], f"{key}.velocity", source, dim)
    else:
        waypoints = _waypoints(entry["waypoints"], f"{key}.waypoints", source, dim)
        center = MovingObstacle._interpolate(waypoints, np.zeros(1))[0]
        if "center" in entry:
            given = _point(entry["center"], f"{key}.center", source, dim)
            if not np.allclose(given, center, rtol=0.0, atol=CENTER_TOLERANCE):
                raise ScenarioError(
                    f"{source}: field '{key}.center' {given.tolist()} is not the waypoints' "
                    f"position at t = 0 s, {center.tolist()}; omit 'center' or make them agree"
                )
    shape = _primitive(entry, key, source, dim, center=center)
    tracked = None
    if entry.get("tracked") is not None:
        tracked = _tracked(entry["tracked"], f"{key}.tracked", source)
    spec = MovingObstacleSpec(index, shape, velocity=velocity, waypoints=waypoints, tracked=tracked)
    try:
        spec.to_moving_obstacle()
    except LQGObsError as exc:
        raise ScenarioError(f"{source}: field '{key}': {exc}") from exc
    return spec


def _waypoints(value, key: str, source: str, dim: int) -> np.ndarray:
    """Rows (w, 1 + d) (time s, position m): times ≥ 0 and strictly increasing."""
    if not isinstance(value, list) or not value:
        raise ScenarioError(
            f"{source}: field '{key}' must be a non-empty list of [t, position...] rows"
        )
    rows = np.array([_point(row, f"{key}[{i}]", source, 1 + dim) for i, row in enumerate(value)])
    if rows[0, 0] < 0:
        raise ScenarioError(
            f"{source}: field '{key}[0]' has time {rows[0, 0]:g} s; times start at >= 0"
        )
    for i in range(1, len(rows)):
        if rows[i, 0] <= rows[i - 1, 0]:
            raise ScenarioError(
                f"{source}: field '{key}[{i}]' has time {rows[i, 0]:g} s, not after "
                f"{rows[i - 1, 0]:g} s: times must be strictly increasing"
            )
    return rows


def _tracked(raw, key: str, source: str) -> TrackedOptions:
    """The ``tracked`` mapping: position_std (m, > 0), velocity_std (m/s, >= 0), rate (Hz,
    > 0), acceleration_noise (m²/s³, >= 0)."""
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: field '{key}' must be a mapping such as "
            f"{{position_std: 0.05, velocity_std: 0.5}}, got {raw!r}"
        )
    unknown = set(raw) - set(_TRACKED_KEYS)
    if unknown:
        raise ScenarioError(f"{source}: field '{key}' has unknown keys {_names(unknown)}")
    for req in ("position_std", "velocity_std"):
        if req not in raw:
            raise ScenarioError(f"{source}: field '{key}.{req}' is missing")
    return TrackedOptions(
        position_std=_number(
            raw["position_std"], f"{key}.position_std", source, minimum=0.0, strict=True
        ),
        velocity_std=_number(raw["velocity_std"], f"{key}.velocity_std", source, minimum=0.0),
        rate=_number(
            raw.get("rate", DEFAULT_TRACKING_RATE), f"{key}.rate", source, minimum=0.0, strict=True
        ),
        acceleration_noise=_number(
            raw.get("acceleration_noise", DEFAULT_ACCELERATION_NOISE),
            f"{key}.acceleration_noise",
            source,
            minimum=0.0,
        ),
    )


def _check_free(
    point,
    label: str,
    obstacles,
    radius: float,
    source: str,
    *,
    who: str = "the robot",
    moving=(),
) -> None:
    """Refuse a start or goal where robot ``who`` would overlap or touch a static obstacle
    (``moving``: the scenario's moving obstacles, to name the static one by its file index)."""
    dist, index = clearance_of(point, obstacles, radius)
    if dist <= CONTACT_TOLERANCE:
        state = "inside" if dist < -CONTACT_TOLERANCE else "touching"
        raise ScenarioError(
            f"{source}: {label} {np.asarray(point).tolist()} puts {who} (radius {radius:g} m) "
            f"{state} obstacles[{_file_index(index, moving)}] (clearance {dist:.3g} m); "
            "move it into free space"
        )


def _check_top_level(data, source: str) -> None:
    """The top-level keys: known, one robot form (``robot`` or ``robots``), required ones."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a mapping, got {type(data).__name__}")
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ScenarioError(f"{source}: unknown field(s) {_names(unknown)}")
    if "robots" in data:
        both = [k for k in _PER_ROBOT_KEYS if k in data]
        if both:
            raise ScenarioError(
                f"{source}: fields 'robots' and {_names(both)} are both given; give one robot "
                "('robot', 'start', 'path' or 'goal') or several ('robots'), not both"
            )
        required = ("name", "robots", "obstacles")
    else:
        required = ("name", "robot", "start", "goal" if "goal" in data else "path", "obstacles")
    for req in required:
        if req not in data:
            raise ScenarioError(f"{source}: field '{req}' is missing ({_TOP_KEYS[req]})")


def _robot_spec(
    robot, rkey: str, source: str, dim: int | None, registry: RobotRegistry | None = None
) -> RobotSpec:
    """The ``RobotSpec`` of a robot mapping named ``rkey`` (type, radius and the type's
    options, ``limits`` among them); ``dim``: the dimension the robot must have (None: any);
    ``registry``: the robot types (None: the built-ins and import strings). An
    ``input_limit`` is refused: input bounds are the type's ``limits``."""
    name = robot.get("type")
    kind = (registry or RobotRegistry()).resolve(name, source=source, key=f"{rkey}.type")
    radius = _number(
        robot.get("radius", 0.0), f"{rkey}.radius", source, minimum=0.0, maximum=MAX_LENGTH
    )
    if "input_limit" in robot:
        example = (
            "{thrust: [0, 9.8], body_rate: 4.0}" if name == "quadrotor" else "{acceleration: 3.0}"
        )
        raise ScenarioError(
            f"{source}: field '{rkey}.input_limit' is not supported: give the input bounds as "
            f"'{rkey}.limits', such as limits: {example} ('limits: on' gives the defaults; "
            "docs/scenario-format.md)"
        )
    options = {k: v for k, v in robot.items() if k not in ("type", "radius")}
    spec = RobotSpec(name, radius, options, factory=None if name in ROBOTS else kind)
    if getattr(kind, "dim", None) is None:
        _robot_model(spec, rkey, source)  # a factory function: its model gives the dimension
    if dim is not None and kind.dim != dim:
        raise ScenarioError(
            f"{source}: field '{rkey}.type' {name!r} is {kind.dim}-D but "
            f"robots[0] is {dim}-D: all robots move in one space"
        )
    return spec


def _robot_model(spec: RobotSpec, rkey: str, source: str):
    """The type's own validation of ``spec`` (its errors name the field ``rkey``)."""
    try:
        return type_of(spec).from_spec(spec, noise_scale=1.0, source=source)
    except ScenarioError as exc:
        text, prefix = str(exc), f"{source}: field 'robot"
        if rkey == "robot" or not text.startswith(prefix):
            raise
        raise ScenarioError(f"{source}: field '{rkey}" + text[len(prefix) :]) from exc


def _check_start_within_limits(model, entry: RobotEntry, key, source: str) -> None:
    """Refuse a start state (the robot at ``start``, moving at ``start_velocity``) outside
    the robot's state limits (a start speed above its speed limit): the selector's region
    would be violated from the first instant. A robot whose limits are off is held to its
    type's default (physical) limits here all the same."""
    limits = model.limits
    if limits is None and hasattr(type(model), "default_limits"):
        limits = type(model).default_limits()[0]
    if limits is None or not limits.num_state_rows:
        return
    x0 = model.initial_state(entry.start, entry.start_velocity)
    try:
        limits.check_inside(x=x0)
    except LQGObsError as exc:
        raise ScenarioError(
            f"{source}: field '{key('start_velocity')}' {_fmt(entry.start_velocity)} starts "
            f"the robot beyond its limits ({exc}); start slower or change its 'limits'"
        ) from exc


def _guiding_path(fields, key, source: str, dim: int, start: np.ndarray):
    """``(path (w, d), planning request or None)`` of a robot's ``path`` or ``goal`` field
    (a goal's path is the line start → goal until it is planned)."""
    if "path" in fields and "goal" in fields:
        raise ScenarioError(
            f"{source}: fields '{key('path')}' and '{key('goal')}' are both given; give "
            f"'{key('path')}' (a guiding path) or '{key('goal')}' (the path is planned), not both"
        )
    if "planning" in fields and "goal" not in fields:
        raise ScenarioError(
            f"{source}: field '{key('planning')}' needs a '{key('goal')}' (it plans the path)"
        )
    if "goal" in fields:
        goal = _point(fields["goal"], key("goal"), source, dim)
        request = _planning_request(fields, goal, source, key=key("planning"))
        return np.array([start, goal]), request
    if "path" not in fields:
        raise ScenarioError(f"{source}: field '{key('path')}' is missing ({_TOP_KEYS['path']})")
    raw = fields["path"]
    if not isinstance(raw, list) or len(raw) == 0:
        raise ScenarioError(f"{source}: field '{key('path')}' must be a non-empty list of points")
    points = [_point(pt, f"{key('path')}[{i}]", source, dim) for i, pt in enumerate(raw)]
    return np.array(points), None


def _robot_entry(
    name: str,
    robot,
    fields,
    rkey: str,
    key,
    source: str,
    *,
    spacing: float,
    dim=None,
    registry: RobotRegistry | None = None,
) -> RobotEntry:
    """One robot: ``robot`` its mapping (named ``rkey``), ``fields`` the mapping of its start,
    path or goal, planning and start velocity (named ``key(field)``)."""
    spec = _robot_spec(robot, rkey, source, dim, registry)
    dim = type_of(spec).dim
    if "start" not in fields:
        raise ScenarioError(f"{source}: field '{key('start')}' is missing ({_TOP_KEYS['start']})")
    start = _point(fields["start"], key("start"), source, dim)
    path, request = _guiding_path(fields, key, source, dim, start)
    try:
        GuidingPath(path, spacing)
    except LQGObsError as exc:
        what = key("goal") if request is not None else key("path")
        raise ScenarioError(f"{source}: field '{what}': {exc}") from exc
    # The robot type validates its own options (noise matrices, limits, ...) before any work.
    model = _robot_model(spec, rkey, source)
    start_velocity = (
        _point(fields["start_velocity"], key("start_velocity"), source, dim)
        if "start_velocity" in fields
        else np.zeros(dim)
    )
    entry = RobotEntry(name, spec, start, path, start_velocity, request)
    _check_start_within_limits(model, entry, key, source)
    return entry


def _single_robot(data, source: str, spacing: float, registry=None) -> RobotEntry:
    """The robot of a ``robot:`` file, its fields at the top level."""
    robot = data["robot"]
    if not isinstance(robot, dict):
        raise ScenarioError(
            f"{source}: field 'robot' must be a mapping such as {{type: planar, radius: 0.1}}, "
            f"got {robot!r}"
        )
    return _robot_entry(
        SINGLE_ROBOT_NAME, robot, data, "robot", lambda k: k, source, spacing=spacing,
        registry=registry,
    )  # fmt: skip


def _robots(data, source: str, spacing: float, registry=None) -> tuple[RobotEntry, ...]:
    """Every robot of the file: the single one of ``robot:``, or each of ``robots:``."""
    if "robots" not in data:
        return (_single_robot(data, source, spacing, registry),)
    raw = data["robots"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"{source}: field 'robots' must be a non-empty list of robots")
    entries: list[RobotEntry] = []
    for i, item in enumerate(raw):
        rkey = f"robots[{i}]"
        if not isinstance(item, dict):
            raise ScenarioError(
                f"{source}: field '{rkey}' must be a mapping such as "
                f"{{name: a, type: planar, radius: 0.2, start: [0, 0], goal: [6, 6]}}"
            )
        name = _robot_name(item, rkey, source, [e.name for e in entries])
        robot_type = item.get("type")
        try:
            model = (registry or RobotRegistry()).resolve(robot_type, source=source)
        except ScenarioError:
            model = None  # refused below, naming the field
        options = getattr(model, "OPTION_KEYS", ())
        unknown = set(item) - set(_ENTRY_KEYS) - set(options)
        if unknown:
            raise ScenarioError(f"{source}: field '{rkey}' has unknown keys {_names(unknown)}")
        robot = {k: v for k, v in item.items() if k not in _PER_ROBOT_KEYS and k != "name"}
        entries.append(
            _robot_entry(
                name,
                robot,
                item,
                rkey,
                lambda k, rkey=rkey: f"{rkey}.{k}",
                source,
                spacing=spacing,
                dim=entries[0].dim if entries else None,
                registry=registry,
            )
        )
    return tuple(entries)


def _robot_name(item, rkey: str, source: str, taken) -> str:
    """A ``robots`` entry's ``name``: non-empty, ``ROBOT_NAME_PATTERN``, not ``taken``."""
    if "name" not in item:
        raise ScenarioError(f"{source}: field '{rkey}.name' is missing (a unique name)")
    name = item["name"]
    if not isinstance(name, str) or not ROBOT_NAME_PATTERN.fullmatch(name):
        raise ScenarioError(
            f"{source}: field '{rkey}.name' must be a non-empty string of letters, digits, "
            f"'_' and '-', got {name!r}"
        )
    if name in taken:
        raise ScenarioError(
            f"{source}: field '{rkey}.name' {name!r} is taken by robots[{list(taken).index(name)}]"
        )
    return name


def _check_world(robots, static, moving, source: str) -> None:
    """Refuse robots that start or end touching a static obstacle, starting on a moving
    obstacle (at t = 0), or starting (ending) in contact with each other."""
    single = len(robots) == 1
    for i, r in enumerate(robots):
        key = (lambda k: k) if single else (lambda k, i=i: f"robots[{i}].{k}")
        who = "the robot" if single else f"robot {r.name!r}"
        _check_free(r.start, key("start"), static, r.spec.radius, source, who=who, moving=moving)
        last = key("goal") if r.planning else f"goal (the last point of '{key('path')}')"
        _check_free(r.goal, last, static, r.spec.radius, source, who=who, moving=moving)
        for m in moving:
            dist = float(m.shape.signed_distance(r.start)) - r.spec.radius
            if dist <= CONTACT_TOLERANCE:
                raise ScenarioError(
                    f"{source}: field '{m.name}' (moving) at t = 0 s overlaps {who} at "
                    f"'{key('start')}' {r.start.tolist()} (radius {r.spec.radius:g} m, "
                    f"clearance {dist:.3g} m); start one of them elsewhere"
                )
    for j, b in enumerate(robots):
        for i, a in enumerate(robots[:j]):
            for what in ("start", "goal"):
                gap = float(np.linalg.norm(getattr(b, what) - getattr(a, what)))
                reach = a.spec.radius + b.spec.radius
                if gap <= reach + CONTACT_TOLERANCE:
                    field_ = what if what == "start" or b.planning else "path"
                    raise ScenarioError(
                        f"{source}: field 'robots[{j}].{field_}' "
                        f"puts robot {b.name!r} in contact with robot {a.name!r} "
                        f"(robots[{i}]) at its {what}: {gap:.3g} m apart, radii adding to "
                        f"{reach:.3g} m"
                    )


def _settings(data, source: str) -> dict:
    """The run settings shared by every robot: p, bound, noise scale, duration, ..."""
    bound = data.get("bound", "ellipsoid")
    if bound not in BOUNDS:
        raise ScenarioError(f"{source}: field 'bound' must be one of {BOUNDS}, got {bound!r}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: field 'name' must be a non-empty string")
    settings = {
        key: check_setting(key, data.get(key, default), f"{source}: field '{key}'")
        for key, default in RUN_SETTINGS.items()
    }
    return {
        "name": name,
        "description": str(data.get("description", "")),
        "bound": bound,
        **settings,
        "goal_tolerance": _number(
            data.get("goal_tolerance", 0.15), "goal_tolerance", source, minimum=0.0, strict=True
        ),
    }


#: The run settings ``check_setting`` checks, with their defaults.
RUN_SETTINGS = {"p": 0.01, "noise_scale": 1.0, "duration": 20.0}


def shown(value) -> str:
    """A number for a message: short (``%g``) when that is exact, else every digit (``repr``),
    so that a value just outside a range never reads as one inside it."""
    if not is_number(value):
        return repr(value)
    short = f"{value:g}"
    return short if not math.isfinite(value) or float(short) == value else repr(float(value))


def is_number(value) -> bool:
    """Whether ``value`` is a real number (an int or float, numpy's too), not a bool or a
    string that reads as one: a scenario file's numbers are YAML numbers."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def check_setting(key: str, value, where: str) -> float:
    """A run setting of ``RUN_SETTINGS`` as a float: ``p`` in (0, 1] (the rule of
    ``core.obstacle.validate_probability``), ``noise_scale`` in [0, ``NOISE_SCALE_MAX``],
    ``duration`` in (0, ``DURATION_MAX``] simulated seconds. ``where`` names the value in the
    ``ScenarioError`` (a file's field, or the command line's flag)."""
    if not is_number(value):
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    try:
        val = float(value)
    except OverflowError as exc:  # an integer too large for a float
        raise ScenarioError(
            f"{where} must be finite, got an integer of {len(str(value))} digits"
        ) from exc
    if key == "p":
        try:
            return validate_probability(val)
        except LQGObsError:
            raise ScenarioError(f"{where} must be in (0, 1], got {shown(value)}") from None
    if key == "noise_scale":
        if not (math.isfinite(val) and 0.0 <= val <= NOISE_SCALE_MAX):
            raise ScenarioError(f"{where} must be in [0, {NOISE_SCALE_MAX:g}], got {shown(value)}")
        return val
    if key == "duration":
        if not (math.isfinite(val) and 0.0 < val <= DURATION_MAX):
            raise ScenarioError(
                f"{where} must be in (0, {DURATION_MAX:g}] simulated seconds, got {shown(value)}"
            )
        return val
    raise ScenarioError(f"{where}: not a run setting ({', '.join(RUN_SETTINGS)})")


def scenario_from_dict(
    data, source: str = "<memory>", *, robots: RobotRegistry | None = None
) -> Scenario:
    """Validate a scenario mapping (as read from YAML); errors name the field and ``source``.

    Degenerate geometry: a ``start`` or goal (the path's last point) at which the
    robot would overlap or touch an obstacle (exact clearance ≤ ``CONTACT_TOLERANCE``) is
    refused with a ``ScenarioError``; a goal the robot could never occupy has no safe
    outcome. A guiding path through a wall, or a corridor narrower than the robot, is
    accepted: the selector never chooses a target past the obstruction, so the robot stops
    short of it without collision and the run reports ``reached_goal: false``.

    A ``goal`` instead of ``path`` is planned on use (``Scenario.plan``), not here: then an
    unreachable goal, or an explicit ``planning.margin`` that no path keeps, is a
    ``ScenarioError``; a default margin that no path keeps gives the largest that exists and
    ``Scenario.planning_warnings``. Paths are planned among the static obstacles only.

    A moving world: a moving obstacle that overlaps a robot's start at t = 0, two robots whose
    starts (or goals) are in contact (distance ≤ the sum of their radii) are refused.

    Limits: a robot's ``limits`` are validated by its type (each bad value is one error naming
    the field); a start velocity beyond them (above the speed limit) and ``input_limit``
    (replaced by ``limits``) are refused.
    """
    _check_top_level(data, source)
    spacing = _number(
        data.get("candidate_spacing", 0.05), "candidate_spacing", source, minimum=0.0, strict=True
    )
    registry = robots
    robots = _robots(data, source, spacing, registry)
    if not isinstance(data["obstacles"], list):
        raise ScenarioError(f"{source}: field 'obstacles' must be a list")
    parsed = [_obstacle(o, i, source, robots[0].dim) for i, o in enumerate(data["obstacles"])]
    static = tuple(o for o in parsed if not isinstance(o, MovingObstacleSpec))
    moving = tuple(o for o in parsed if isinstance(o, MovingObstacleSpec))
    settings = _settings(data, source)
    _check_world(robots, static, moving, source)
    scenario = with_robots(
        Scenario(
            robot=robots[0].spec,
            start=robots[0].start,
            path=robots[0].path,
            obstacles=static,
            candidate_spacing=spacing,
            source=source,
            moving=moving,
            **settings,
        ),
        robots,
    )
    return scenario


def load_scenario(name_or_path: str | Path, *, robots: RobotRegistry | None = None) -> Scenario:
    """Load a built-in scenario by name, or a scenario YAML file by path; ``robots``: the
    robot types its ``type`` fields may name beyond the built-ins (``robots.RobotRegistry``;
    an import string ``"module:attribute"`` needs none)."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        source, raw = str(path), _read_scenario_file(path, text)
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
    return scenario_from_dict(data, source, robots=robots)
