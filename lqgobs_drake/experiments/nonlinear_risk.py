"""The per-instant guarantee measured on the nonlinear quadrotor, started in flight.

The guarantee of docs/method.md §1-§3 (the paper §IV) is proven for the linear-Gaussian closed
loop: a target outside the LQG-Obstacle for ``p`` keeps the probability of collision at every
instant at most ``p``. The simulated quadrotor is the nonlinear 13-D model (docs/method.md §6),
its loop linearised about hover in the cell of its estimate. This experiment measures how
well the claim carries over, where the linearisation is worst: starts in flight at speed
towards a wall or an opening, tilted, and "blocked mid-flight" (pitched and accelerating
towards a wall that has just closed).

The robot's default limits (``robots.quadrotor.model.quadrotor_limits``: rotor force, body
rates, the tilt octagon; docs/method.md, "Limits and the trusted region") are on unless asked
off (``limits=False``): the selector then excludes the region obstacle's targets too, its
LQG-Obstacle keeping ``(1 − share) p``, and the plant's input is saturated at the bounds.

For each start case (``CASES``) the estimate ``x̂(0)`` is the case's state and the target
``c`` is chosen once, on the boundary of the selector's obstacle at ``x̂(0)`` (the LQG-Obstacle,
with the region obstacle of the robot's limits when they are on): the furthest target along
the case's ray that the obstacle's own ``contains`` leaves free, bisected against the next
inside one and taken on the free side (the selector's choice among targets on that line).
Which of the two obstacles decides it is recorded. The full Drake diagram
(``diagram.build_diagram(..., fixed_target=c)``: plant, motion and measurement noise,
sensors, discrete Kalman filter, LQG law, input saturation when the scenario has one) then
runs many seeded trials from ``x(0) ~ N(x̂(0), P)``, the loop held in the start's cell as the
prediction assumes.

Ground truth: Drake's signed distance (``systems.ground_truth.ClearanceMonitor``) logged at
every integrator step (third-order Runge-Kutta with fixed steps of the noise's 5 ms hold, and
shorter ones up to the camera frames; ``fixed_step=0`` uses Drake's error-controlled default
instead, which takes more and shorter steps). A trial is *in collision at t* when that
clearance, linearly interpolated between the steps, is negative at t, on a grid of
``GRID_STEP``; it has *ever* collided when any logged clearance is negative. Reported per case
and pooled: the largest over t of the fraction of trials in collision at t (a mixture of cases
keeps the per-instant bound too), with its Clopper-Pearson interval, the cumulative fraction,
the least commanded and applied rotor force and the largest tilt (the true one, and the
largest of the tilt octagon's rows that the limits bound). With the limits on, the same
counts of "in collision or outside the limits" (true state or applied input) are reported as
well, to be held to p: the limits' share of p joins the LQG-Obstacle's by Boole's inequality.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.statistics import rate_summary
from ..core.obstacle.region import split_risk
from ..core.selection.policy import SelectionPolicy, World
from ..core.selection.selection import GuidingPath
from ..errors import LQGObsError
from ..robots.quadrotor.model import TILT_OCTAGON
from ..scenario import Scenario, scenario_from_dict
from ..systems.noise import NOISE_SAMPLE_PERIOD
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "nonlinear-risk"
#: Trials in all (shared equally by the start cases).
DEFAULT_TRIALS = 2000
#: Simulated seconds per trial: every case's closest approach happens well before.
DEFAULT_DURATION = 3.0
#: s, the grid of instants at which the per-instant fractions are counted: the motion
#: noise's hold, so that no stretch of constant noise is skipped.
GRID_STEP = NOISE_SAMPLE_PERIOD
#: s, the step of the fixed-step third-order Runge-Kutta integrator of the trials: the motion
#: noise's hold, so that every step sees one noise sample (0 in a spec: Drake's default
#: error-controlled integrator).
FIXED_STEP = NOISE_SAMPLE_PERIOD
#: Trials per task of the parallel map (one diagram built per task).
DEFAULT_CHUNK = 25
#: m, bisection tolerance of the boundary target along a case's ray.
BOUNDARY_TOLERANCE = 1e-3
#: Points of the scan along a ray that brackets the boundary.
SCAN_POINTS = 65
#: Confidence of the Clopper-Pearson intervals.
CONFIDENCE = 0.95
#: The camera lab of the built-in quadrotor scenarios (3-window.yaml; docs/method.md §6):
#: floor, ceiling, south and north walls, 10 m x 5 m x 3.5 m.
LAB = (
    {"type": "box", "center": [5.0, 2.5, -0.1], "size": [10.4, 5.4, 0.2]},
    {"type": "box", "center": [5.0, 2.5, 3.6], "size": [10.4, 5.4, 0.2]},
    {"type": "box", "center": [5.0, -0.1, 1.75], "size": [10.4, 0.2, 3.5]},
    {"type": "box", "center": [5.0, 5.1, 1.75], "size": [10.4, 0.2, 3.5]},
)
#: A solid cross wall, 0.1 m thick, at x = 5 m.
WALL = ({"type": "box", "center": [5.0, 2.5, 1.75], "size": [0.1, 5.0, 3.5]},)
#: The cross wall with a 1.2 m square window centred at (5, 2.5, 1.5) m.
WINDOW = (
    {"type": "box", "center": [5.0, 0.95, 1.75], "size": [0.1, 1.9, 3.5]},
    {"type": "box", "center": [5.0, 4.05, 1.75], "size": [0.1, 1.9, 3.5]},
    {"type": "box", "center": [5.0, 2.5, 0.45], "size": [0.1, 1.2, 0.9]},
    {"type": "box", "center": [5.0, 2.5, 2.8], "size": [0.1, 1.2, 1.4]},
)
#: m, the robot's bounding sphere (that of the built-in quadrotor scenarios).
ROBOT_RADIUS = 0.3


@dataclass(frozen=True)
class StartCase:
    """One start in flight: its ``name``, a one-line ``description``, whether the cross wall
    has the ``window``; the estimate's ``position`` (3,) m, ``velocity`` (3,) m/s,
    ``rotation`` vector (3,) rad, ``body_rate`` (3,) rad/s and rotor force as a multiple of
    the hover force (``force_factor``); the ray ``free_end`` → ``inside_end`` (3,) m along
    which the boundary target is sought, and ``limited_ray`` (a pair of them; None: the same
    ray) the one sought with the robot's limits on, where the region obstacle leaves the
    first ray no free target."""

    name: str
    description: str
    window: bool
    position: tuple
    velocity: tuple
    free_end: tuple
    inside_end: tuple
    rotation: tuple = (0.0, 0.0, 0.0)
    body_rate: tuple = (0.0, 0.0, 0.0)
    force_factor: float = 1.0
    limited_ray: tuple | None = None

    def ray(self, limits: bool) -> tuple:
        """The ray ``(free_end, inside_end)`` searched with the robot's limits on
        (``limited_ray`` when the case has one) or off."""
        if limits and self.limited_ray is not None:
            return self.limited_ray
        return self.free_end, self.inside_end


_PITCH = np.deg2rad(25.0)
_ROLL = np.deg2rad(20.0)
#: The start cases: flying west (−x) at the cross wall of x = 5 m (its grown face at
#: x = 5.35 m), the target sought along x from behind the robot to the wall's grown face, or,
#: for the window, sideways beyond it (from the window's axis to past its edge): 1.5 m beyond
#: the wall with the limits off, 1 m with them on (a target further ahead of the robot at
#: 3 m/s asks for more tilt than the limits' region allows at every point of that line).
CASES = (
    StartCase(
        "wall-0", "at rest 1.65 m before a wall", False,
        (7.0, 2.5, 1.5), (0.0, 0.0, 0.0), (9.0, 2.5, 1.5), (5.36, 2.5, 1.5),
    ),
    StartCase(
        "wall-2", "2 m/s towards a wall 2.65 m ahead", False,
        (8.0, 2.5, 1.5), (-2.0, 0.0, 0.0), (9.5, 2.5, 1.5), (5.36, 2.5, 1.5),
    ),
    StartCase(
        "wall-4", "4 m/s towards a wall 3.15 m ahead", False,
        (8.5, 2.5, 1.5), (-4.0, 0.0, 0.0), (9.5, 2.5, 1.5), (5.36, 2.5, 1.5),
    ),
    StartCase(
        "window-3", "3 m/s at a 1.2 m window, the target beyond it off to the side", True,
        (8.0, 2.5, 1.5), (-3.0, 0.0, 0.0), (3.5, 2.5, 1.5), (3.5, 4.3, 1.5),
        limited_ray=((4.0, 2.5, 1.5), (4.0, 4.3, 1.5)),
    ),
    StartCase(
        "tilted-2", "2 m/s towards a wall, rolled 20° and rolling at 1 rad/s", False,
        (8.0, 2.5, 1.5), (-2.0, 0.0, 0.0), (9.5, 2.5, 1.5), (5.36, 2.5, 1.5),
        rotation=(_ROLL, 0.0, 0.0), body_rate=(1.0, 0.0, 0.0), force_factor=1.0 / np.cos(_ROLL),
    ),
    StartCase(
        "blocked-3", "3 m/s and pitched 25° towards a wall that has just closed", False,
        (8.0, 2.5, 1.5), (-3.0, 0.0, 0.0), (9.5, 2.5, 1.5), (5.36, 2.5, 1.5),
        rotation=(0.0, -_PITCH, 0.0), force_factor=1.0 / np.cos(_PITCH),
    ),
)  # fmt: skip
CASE_NAMES = tuple(c.name for c in CASES)


def case_scenario(
    case: StartCase, *, p: float, bound: str, duration: float, limits: bool = True
) -> dict:
    """The scenario (a plain dict, ``scenario.scenario_from_dict``'s input) of ``case``: the
    lab with its cross wall, the start and its velocity, a guiding path along the ray, the
    robot's default ``limits`` on (``limits: on``) or off."""
    return {
        "name": f"{NAME}-{case.name}",
        "description": case.description,
        "robot": {"type": "quadrotor", "radius": ROBOT_RADIUS, "limits": "on" if limits else "off"},
        "start": list(case.position),
        "start_velocity": list(case.velocity),
        "path": [list(case.position), list(case.ray(limits)[1])],
        "obstacles": [dict(o) for o in LAB + (WINDOW if case.window else WALL)],
        "p": float(p),
        "bound": bound,
        "duration": float(duration),
    }


def case_state(case: StartCase, robot) -> np.ndarray:
    """The estimate x̂(0) (13,) of ``case`` for the quadrotor model ``robot``."""
    x = robot.initial_state(np.asarray(case.position), np.asarray(case.velocity))
    x[6:9] = case.rotation
    x[9:12] = case.body_rate
    x[12] = case.force_factor * robot.params.hover_force()
    return x


# -- the selector's obstacle and the boundary target ------------------------------------------
def selector_policy(robot, scenario: Scenario) -> SelectionPolicy:
    """The selection policy the scenario's selector uses: its p and bound, and the robot's
    ``limits`` (``core.model.limits.Limits``; None: none)."""
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    return SelectionPolicy(
        robot, path, p=scenario.p, bound=scenario.bound, limits=getattr(robot, "limits", None)
    )


def obstacle_contains(policy: SelectionPolicy, x_hat, world: World):
    """``contains(targets (k, d)) -> (k,) bool`` of the selector's obstacle at the estimate
    ``x_hat`` (n,) in ``world``: the policy's own ``SelectionPolicy.contains``, the union of
    everything it certifies (the LQG-Obstacle and the region of the robot's limits)."""
    return lambda targets: np.asarray(policy.contains(x_hat, targets, world), dtype=bool)


def boundary_on_ray(
    contains, free_end, inside_end, *, points: int = SCAN_POINTS, tol: float = BOUNDARY_TOLERANCE
) -> tuple[np.ndarray, float]:
    """The furthest point (d,) from ``free_end`` towards ``inside_end`` (each (d,), m) that
    ``contains`` (targets (k, d) → (k,) bool) leaves free before it puts the next inside (the
    selector's choice among targets along the ray), bisected to ``tol`` m between the last
    free and the next inside point of a scan of ``points``, and returned on the free side,
    with its distance (m) from ``free_end``. The free points need not start at ``free_end``
    (the limits' region excludes targets far behind a fast robot).

    Raises ``LQGObsError`` when no scanned point is free or none after a free one is inside."""
    a, b = np.asarray(free_end, dtype=float), np.asarray(inside_end, dtype=float)
    length = float(np.linalg.norm(b - a))
    s = np.linspace(0.0, length, int(points))
    direction = (b - a) / length
    inside = np.asarray(contains(a[None, :] + s[:, None] * direction[None, :]), dtype=bool)
    if inside.all():
        raise LQGObsError(f"the ray {a.tolist()} -> {b.tolist()} has no free point")
    free = np.flatnonzero(~inside[:-1] & inside[1:])
    if free.size == 0:
        raise LQGObsError(f"the ray {a.tolist()} -> {b.tolist()} never enters the obstacle")
    k = int(free[-1])
    lo, hi = float(s[k]), float(s[k + 1])
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if contains((a + mid * direction)[None, :])[0]:
            hi = mid
        else:
            lo = mid
    return a + lo * direction, lo


@dataclass(frozen=True)
class CaseSetting:
    """A case made ready to run: its ``scenario`` (dict), estimate ``x_hat0`` (13,), boundary
    ``target`` (3,) m, the ``ray`` searched and the target's distance along it (m), the bound
    ``max_risk`` the selector's LQG-Obstacle gives the target at its worst tabulated instant
    (below ``p`` when the instants between them decide the boundary), whether the robot's
    ``limits`` were certified, the region obstacle's bound ``region_risk`` on P(some limit
    violated) at the target's worst instant (None without limits) and which obstacle puts the
    point just past the target inside (``boundary_of``: "collision", "region" or both,
    joined by "+")."""

    case: StartCase
    scenario: dict
    x_hat0: np.ndarray
    target: np.ndarray
    ray: tuple
    ray_distance: float
    max_risk: float
    limits: bool
    region_risk: float | None = None
    boundary_of: str = "collision"


def prepare_case(
    case: StartCase, *, p: float, bound: str, duration: float, limits: bool = True
) -> CaseSetting:
    """Find ``case``'s boundary target (module doc) for ``p`` and ``bound``, the robot's
    default limits on or off (``limits``)."""
    data = case_scenario(case, p=p, bound=bound, duration=duration, limits=limits)
    scenario = scenario_from_dict(data, source=f"<{NAME} {case.name}>")
    robot = scenario.robot_model()
    x_hat0 = case_state(case, robot)
    policy = selector_policy(robot, scenario)
    world = World(tuple(scenario.obstacles))
    contains = obstacle_contains(policy, x_hat0, world)
    ray = case.ray(limits)
    try:
        target, dist = boundary_on_ray(contains, *ray)
    except LQGObsError as exc:
        raise LQGObsError(f"case {case.name}: {exc}") from exc
    cell = robot.cell_at(x_hat0)
    x_lin = robot.linear_coordinates(x_hat0)
    collision = policy.obstacle(cell, world)
    risk = collision.risk(x_lin, target[None, :])
    direction = np.subtract(ray[1], ray[0]) / np.linalg.norm(np.subtract(ray[1], ray[0]))
    past = (target + 2.0 * BOUNDARY_TOLERANCE * direction)[None, :]
    deciding = ["collision"] if collision.contains(x_lin, past)[0] else []
    region_risk = None
    if policy.limits is not None:
        region = policy.region_obstacle(cell)
        region_risk = float(region.max_risk(x_lin, target[None, :])[0])
        if region.contains(x_lin, past)[0]:
            deciding.append("region")
    return CaseSetting(
        case, data, x_hat0, target, tuple(tuple(map(float, e)) for e in ray), dist,
        float(np.max(risk)), policy.limits is not None, region_risk, "+".join(deciding),
    )  # fmt: skip


# -- the trials (in worker processes: plain data in and out) ----------------------------------
def _psd_factor(mat: np.ndarray) -> np.ndarray:
    w, U = np.linalg.eigh(0.5 * (mat + mat.T))
    return U * np.sqrt(np.maximum(w, 0.0))


def tilt_angles(states: np.ndarray) -> np.ndarray:
    """Angle (rad) between the body's thrust axis and the world's vertical, per state
    (N, 13): ``arccos((R e3)_z)`` with ``R = exp([r])``."""
    r = np.asarray(states)[:, 6:9]
    theta2 = np.sum(r**2, axis=1)
    theta = np.sqrt(theta2)
    safe = np.where(theta2 > 1e-12, theta2, 1.0)
    cosc = np.where(theta2 > 1e-12, (1.0 - np.cos(theta)) / safe, 0.5 - theta2 / 24.0)
    cos_tilt = 1.0 - cosc * (r[:, 0] ** 2 + r[:, 1] ** 2)
    return np.arccos(np.clip(cos_tilt, -1.0, 1.0))


def limit_violations(limits, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Per logged step (N,), whether the true state (N, n) or the applied input (N, m) is
    outside ``limits`` (``core.model.limits.Limits``)."""
    out = np.any(inputs < limits.input_lower, axis=1) | np.any(inputs > limits.input_upper, axis=1)
    if limits.num_state_rows:
        values = states @ limits.state_rows.T
        out |= np.any(values < limits.state_lower, axis=1) | np.any(
            values > limits.state_upper, axis=1
        )
    return out


class TrialRunner:
    """One diagram of case ``spec["cases"][case]`` (``run_task``'s ``spec``), reused for many
    trials (a new diagram per trial would cost its build and, in pydrake, memory that is never
    freed)."""

    def __init__(self, spec: dict, case: int):
        from pydrake.systems.analysis import Simulator

        from ..diagram import build_diagram

        data = spec["cases"][case]
        self.scenario = scenario_from_dict(data["scenario"], source=f"<{NAME}>")
        self.robot = self.scenario.robot_model()
        self.x_hat0 = np.asarray(data["x_hat0"], dtype=float)
        self.target = np.asarray(data["target"], dtype=float)
        self.duration = float(spec["duration"])
        self.diagram, setup = build_diagram(
            self.scenario,
            robot=self.robot,
            fixed_target=self.target,
            log_period=float(spec.get("log_period", 0.0)),
            warm=False,
        )
        cell = self.robot.cell_at(self.x_hat0)
        self.p_factor = _psd_factor(cell.closed_loop.P)
        self.gains = self.robot.controller_gains()
        self.simulator = Simulator(self.diagram)
        step = float(spec.get("fixed_step", 0.0))
        if step > 0:
            from pydrake.systems.analysis import ResetIntegratorFromFlags

            ResetIntegratorFromFlags(self.simulator, "runge_kutta3", step)
            self.simulator.get_mutable_integrator().set_fixed_step_mode(True)
        self.context = self.simulator.get_mutable_context()
        self.plant = setup.subsystem(self.diagram, "plant")
        self.estimator = setup.subsystem(self.diagram, "estimator")
        self.logs = {
            n: self.diagram.GetSubsystemByName(f"{n}_log") for n in ("state", "x_hat", "clearance")
        }
        self.limits = getattr(self.robot, "limits", None)
        self.grid = np.arange(0.0, self.duration + 0.5 * GRID_STEP, GRID_STEP)

    def applied(self, commanded: np.ndarray) -> np.ndarray:
        """The input (N, m) that reaches the plant for the commanded (N, m)."""
        u = commanded
        if self.limits is not None:
            u = np.clip(u, self.limits.input_lower, self.limits.input_upper)
        return u

    def simulate(self, seed: int, rng: np.random.Generator):
        """One trial, its noise seeded by ``seed`` and x(0) ~ N(x̂(0), P) drawn from ``rng``:
        the logs at every integrator step, ``(times (N,) s, clearance (N,) m, states (N, 13),
        x_hat (N, 13))``."""
        from pydrake.common import RandomGenerator

        ctx = self.context
        ctx.SetTime(0.0)
        self.diagram.SetDefaultContext(ctx)
        self.diagram.SetRandomContext(ctx, RandomGenerator(int(seed)))
        x0 = self.x_hat0 + self.p_factor @ rng.standard_normal(self.x_hat0.size)
        self.plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(x0)
        self.estimator.GetMyMutableContextFromRoot(ctx).SetContinuousState(self.x_hat0)
        for logger in self.logs.values():
            logger.FindMutableLog(ctx).Clear()
        self.simulator.Initialize()
        self.simulator.AdvanceTo(self.duration)
        log = {n: logger.FindLog(ctx) for n, logger in self.logs.items()}
        return (
            log["clearance"].sample_times(),
            log["clearance"].data()[0],
            log["state"].data().T,
            log["x_hat"].data().T,
        )

    def run(self, seed: int, rng: np.random.Generator) -> dict:
        """One trial (``simulate``) reduced to its counts on the grid and its extremes."""
        times, clearance, states, x_hat = self.simulate(seed, rng)
        L, E, x_bar, u_bar = self.gains
        commanded = u_bar[None, :] - (x_hat - x_bar[None, :]) @ L.T + (E @ self.target)[None, :]
        applied = self.applied(commanded)
        hit = np.interp(self.grid, times, clearance) < 0.0
        either = hit.copy()
        ever_either = bool(np.any(clearance < 0.0))
        outside = saturated = False
        if self.limits is not None:
            bad = limit_violations(self.limits, states, applied)
            on_grid = np.interp(self.grid, times, bad.astype(float)) > 0.0
            either |= on_grid
            ever_either |= bool(bad.any())
            outside = bool(bad.any())
            saturated = bool(np.any(applied != commanded))
        return {
            "hit": hit,
            "either": either,
            "ever": bool(np.any(clearance < 0.0)),
            "ever_either": ever_either,
            "ever_outside": outside,
            "ever_saturated": saturated,
            "max_tilt_rows": float(np.max(np.abs(states[:, 6:8] @ TILT_OCTAGON.T))),
            "min_clearance": float(np.min(clearance)),
            "min_commanded_force": float(np.min(commanded[:, 3])),
            "min_applied_force": float(np.min(applied[:, 3])),
            "min_rotor_force": float(np.min(states[:, 12])),
            "max_tilt": float(np.max(tilt_angles(states))),
            "steps": int(times.size),
        }


def run_task(spec: dict, task: int) -> dict:
    """Task ``task`` of ``spec`` (``spec["tasks"][task]`` = (case, first trial, trials)): its
    trials' counts on the grid (lists) and per-trial extremes. Top level, for ``map_seeds``."""
    start, cpu = time.perf_counter(), time.process_time()
    case, first, size = spec["tasks"][task]
    trials = TrialRunner(spec, case)
    built = time.perf_counter() - start
    seeds = np.random.SeedSequence([spec["seed"], case]).generate_state(first + size)[first:]
    J = trials.grid.size
    hits, either = np.zeros(J, dtype=np.int64), np.zeros(J, dtype=np.int64)
    rows = []
    for k, seed in enumerate(seeds):
        rng = np.random.default_rng([spec["seed"], case, first + k])
        row = trials.run(int(seed), rng)
        hits += row.pop("hit")
        either += row.pop("either")
        rows.append(row)
    return {
        "case": int(case),
        "hits": hits.tolist(),
        "either": either.tolist(),
        "rows": rows,
        "build_seconds": built,
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu,
    }


# -- the experiment ---------------------------------------------------------------------------
def trial_spec(
    settings,
    counts,
    *,
    seed: int,
    duration: float,
    chunk: int = DEFAULT_CHUNK,
    log_period: float = 0.0,
    fixed_step: float = FIXED_STEP,
):
    """The plain-data description of the trials (``run_task``'s ``spec``): ``counts[i]``
    trials of ``settings[i]`` (``CaseSetting``), ``duration`` s each, in tasks of at most
    ``chunk`` trials; ``seed`` seeds every trial; ``log_period`` (s) of the state, estimate
    and clearance logs (0: every integrator step, the ground truth); ``fixed_step`` (s) of
    the integrator (0: Drake's default error-controlled one)."""
    tasks = [
        (case, first, min(int(chunk), n - first))
        for case, n in enumerate(counts)
        for first in range(0, n, int(chunk))
    ]
    return {
        "seed": int(seed),
        "duration": float(duration),
        "log_period": float(log_period),
        "fixed_step": float(fixed_step),
        "cases": [
            {"scenario": s.scenario, "x_hat0": s.x_hat0.tolist(), "target": s.target.tolist()}
            for s in settings
        ],
        "tasks": tasks,
    }


def _summary(name, hits, either, rows, grid, p, limits: bool) -> dict:
    """The statistics of one case (or of all pooled); ``max_instant_time_s`` is None when no
    trial collides."""
    n = len(rows)
    j = int(np.argmax(hits))
    out = {
        "name": name,
        "trials": n,
        "max_instant": rate_summary(int(hits[j]), n, CONFIDENCE),
        "max_instant_time_s": float(grid[j]) if hits[j] > 0 else None,
        "cumulative": rate_summary(sum(r["ever"] for r in rows), n, CONFIDENCE),
        "min_clearance_m": min(r["min_clearance"] for r in rows),
        "min_commanded_force_n": min(r["min_commanded_force"] for r in rows),
        "min_applied_force_n": min(r["min_applied_force"] for r in rows),
        "min_rotor_force_n": min(r["min_rotor_force"] for r in rows),
        "max_tilt_deg": float(np.rad2deg(max(r["max_tilt"] for r in rows))),
        "max_tilt_rad": max(r["max_tilt"] for r in rows),
        "max_tilt_rows_rad": max(r["max_tilt_rows"] for r in rows),
        "trials_commanded_force_below_0": sum(r["min_commanded_force"] < 0.0 for r in rows),
        "trials_applied_force_below_0": sum(r["min_applied_force"] < 0.0 for r in rows),
    }
    out["max_instant_below_p"] = bool(out["max_instant"]["upper_bound"] <= p)
    if limits:
        je = int(np.argmax(either))
        out["max_instant_with_limits"] = rate_summary(int(either[je]), n, CONFIDENCE)
        out["cumulative_with_limits"] = rate_summary(
            sum(r["ever_either"] for r in rows), n, CONFIDENCE
        )
        out["trials_outside_limits"] = sum(r["ever_outside"] for r in rows)
        out["trials_saturated"] = sum(r["ever_saturated"] for r in rows)
    return out


def check_options(*, scenario=None, trials=None, cases=CASE_NAMES) -> None:
    """Refuse, before any work, a ``scenario`` (the start cases build their own) and fewer
    ``trials`` than ``cases`` (names of ``CASES``), naming the flag."""
    if scenario is not None:
        raise LQGObsError(
            f"experiment {NAME} does not apply to {scenario}: its start cases build their own "
            "lab (give no --scenario)"
        )
    unknown = sorted(set(cases) - set(CASE_NAMES))
    if unknown or not cases:
        raise LQGObsError(f"cases must be among {list(CASE_NAMES)}, got {list(cases)!r}")
    if trials is not None and trials < len(cases):
        raise LQGObsError(f"--trials must be >= {len(cases)} (one per case), got {trials}")


def run_nonlinear_risk(
    *,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    workers: int = 1,
    p: float = 0.01,
    bound: str = "ellipsoid",
    duration: float = DEFAULT_DURATION,
    cases=CASE_NAMES,
    chunk: int = DEFAULT_CHUNK,
    log_period: float = 0.0,
    fixed_step: float = FIXED_STEP,
    limits: bool = True,
    progress: bool = True,
) -> dict:
    """Run the experiment (module doc): ``trials`` in all, shared equally by ``cases`` (names
    of ``CASES``), the robot's default ``limits`` on (certified by the selector's region
    obstacle, the plant's input saturated) or off, ``duration`` s each, on ``workers``
    processes (1: in this process), logged every ``log_period`` s (0: at every integrator
    step, the ground truth), integrated with a fixed step of ``fixed_step`` s (0: Drake's
    default error-controlled integrator). Returns the result dict: settings, per-case and
    pooled statistics (``_summary``), cost per trial, and the series (per-instant fractions on
    the grid, also of "in collision or outside the limits") under ``"series"``."""
    from ..analysis.parallel import map_seeds

    wall = time.perf_counter()
    check_options(trials=trials, cases=cases)
    chosen = [c for c in CASES if c.name in cases]
    if not (np.isfinite(duration) and duration > 0):
        raise LQGObsError(f"duration must be > 0 s, got {duration!r}")
    settings = [prepare_case(c, p=p, bound=bound, duration=duration, limits=limits) for c in chosen]
    counts = [trials // len(chosen) + (i < trials % len(chosen)) for i in range(len(chosen))]
    if not (np.isfinite(log_period) and 0.0 <= log_period <= GRID_STEP):
        raise LQGObsError(f"log_period must be in [0, {GRID_STEP:g}] s, got {log_period!r}")
    if not (np.isfinite(fixed_step) and 0.0 <= fixed_step <= GRID_STEP):
        raise LQGObsError(f"fixed_step must be in [0, {GRID_STEP:g}] s, got {fixed_step!r}")
    spec = trial_spec(
        settings, counts, seed=seed, duration=duration, chunk=chunk, log_period=log_period,
        fixed_step=fixed_step,
    )  # fmt: skip
    from tqdm.auto import tqdm

    bar = tqdm(total=trials, desc=NAME, unit="run", disable=not progress, leave=False)
    sim_start = time.perf_counter()
    parts = map_seeds(
        functools.partial(run_task, spec),
        len(spec["tasks"]),
        workers=workers,
        engine="serial" if workers == 1 else "process",
        on_row=lambda part: bar.update(len(part["rows"])),
    )
    bar.close()
    sim_seconds = time.perf_counter() - sim_start
    return _result(settings, parts, spec, p, bound, sim_seconds, wall, workers)


def _result(settings, parts, spec, p, bound, sim_seconds, wall, workers) -> dict:
    grid = np.arange(0.0, spec["duration"] + 0.5 * GRID_STEP, GRID_STEP)
    limits = any(s.limits for s in settings)
    per_case, series = [], {"times": grid, "with_limits": {}}
    all_hits, all_either, all_rows = np.zeros(grid.size), np.zeros(grid.size), []
    for i, s in enumerate(settings):
        mine = [part for part in parts if part["case"] == i]
        hits = np.sum([part["hits"] for part in mine], axis=0)
        either = np.sum([part["either"] for part in mine], axis=0)
        rows = [r for part in mine for r in part["rows"]]
        all_hits, all_either, all_rows = all_hits + hits, all_either + either, all_rows + rows
        summary = _summary(s.case.name, hits, either, rows, grid, p, limits)
        summary.update(
            description=s.case.description,
            x_hat0=s.x_hat0.tolist(),
            target=s.target.tolist(),
            ray=[list(e) for e in s.ray],
            ray_distance_m=s.ray_distance,
            bound_max_risk=s.max_risk,
            region_max_risk=s.region_risk,
            boundary_of=s.boundary_of,
        )
        per_case.append(summary)
        series[s.case.name] = hits / len(rows)
        series["with_limits"][s.case.name] = either / len(rows)
    pooled = _summary("all", all_hits, all_either, all_rows, grid, p, limits)
    series["all"] = all_hits / len(all_rows)
    series["with_limits"]["all"] = all_either / len(all_rows)
    n = len(all_rows)
    steps = [r["steps"] for r in all_rows]
    return {
        "experiment": NAME,
        "p": float(p),
        "bound": bound,
        "trials": n,
        "seed": spec["seed"],
        "duration_s": spec["duration"],
        "grid_step_s": GRID_STEP,
        "log_period_s": spec["log_period"],
        "fixed_step_s": spec["fixed_step"],
        "confidence": CONFIDENCE,
        "limits": "on" if limits else "off",
        "limits_certified": limits,
        **_limit_values(settings[0].scenario, p),
        "pooled": pooled,
        "cases": per_case,
        "workers": int(workers),
        "simulation_seconds": sim_seconds,
        "seconds_per_trial": float(sum(part["seconds"] for part in parts) / n),
        "cpu_seconds_per_trial": float(sum(part["cpu_seconds"] for part in parts) / n),
        "build_seconds_per_task": float(np.mean([part["build_seconds"] for part in parts])),
        "integrator_steps_per_trial": float(np.mean(steps)),
        "seconds": time.perf_counter() - wall,
        "series": series,
    }


def _limit_values(scenario: dict, p: float) -> dict:
    """The robot's limits the trials ran with (``scenario``'s robot): the rotor force's range
    (N), the tilt octagon's half-width (rad), the share of ``p``, and the LQG-Obstacle's and
    the region's parts of p; empty without limits."""
    robot = scenario_from_dict(scenario, source=f"<{NAME}>").robot_model()
    lim = getattr(robot, "limits", None)
    if lim is None:
        return {}
    collision_p, region_p = split_risk(p, lim.share)
    names = list(lim.state_names)
    return {
        "limit_values": {
            "thrust_n": [float(lim.input_lower[3]), float(lim.input_upper[3])],
            "body_rate_rad_s": float(lim.input_upper[0]),
            "tilt_rad": float(lim.state_upper[names.index("tilt_x")]),
            "share": float(lim.share),
            "hover_force_n": float(robot.params.hover_force()),
        },
        "collision_p": float(collision_p),
        "region_p": float(region_p),
    }


def plot_nonlinear_risk(result: dict, path) -> Path:
    """Write the PNG: per case and pooled, the fraction of trials in collision at each instant
    (log axis; a zero is drawn at half a trial of the pooled count), and p."""
    series = result["series"]
    t = np.asarray(series["times"])
    fig = new_figure(figsize=(7.2, 4.6), layout="constrained")
    ax = fig.add_subplot()
    floor = 0.5 / result["trials"]
    for i, case in enumerate(result["cases"]):
        ax.semilogy(
            t, np.maximum(series[case["name"]], floor), color=f"C{i}", lw=1.2, label=case["name"]
        )
    ax.semilogy(t, np.maximum(series["all"], floor), color="k", lw=1.8, label="all (pooled)")
    if result.get("limits") == "on":
        either = np.maximum(series["with_limits"]["all"], floor)
        ax.semilogy(t, either, color="k", lw=1.2, ls=":", label="all: collision or off limits")
    ax.axhline(result["p"], color="C3", lw=1.2, ls="--", label=f"p = {result['p']:g}")
    ax.set_ylim(min(floor, 0.1 * result["p"]) * 0.8, 1.0)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fraction of trials in collision")
    pooled = result["pooled"]["max_instant"]
    ax.set_title(
        f"Nonlinear quadrotor, targets on the p = {result['p']:g} boundary ({result['bound']}, "
        f"limits {result.get('limits', 'off')}), {result['trials']:,} trials\n"
        f"largest fraction at one instant {pooled['rate']:.2g} "
        f"(95% Clopper-Pearson interval {pooled['interval'][0]:.2g}-{pooled['interval'][1]:.2g})",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    return save_figure_atomically(fig, path)


def nonlinear_risk_experiment(out_dir, **options) -> tuple[Path, Path]:
    """Run the experiment (``run_nonlinear_risk``'s ``options``) and write
    ``out_dir/nonlinear-risk.{json,png}`` atomically; the JSON holds everything but the
    series. Returns ``(json_path, png_path)``."""
    out_dir = Path(out_dir)
    result = run_nonlinear_risk(**options)
    png = plot_nonlinear_risk(result, out_dir / f"{NAME}.png")
    summary = {k: v for k, v in result.items() if k != "series"}
    return write_json_atomically(out_dir / f"{NAME}.json", summary), png
