"""Will a scenario's robot get along its guiding path? A check before any run.

``check_scenario(scenario)`` reports, without simulating:

* per path segment, its configuration-space clearance (exact: the primitives' signed
  distances minus the robot's radius, least along the segment) beside the margin the robot
  needs there: the extent of its steady-state 1 − p ellipsoid (``r_p √(nᵀ Σ_q(∞) n)``, with
  ``n`` the unit direction from the nearest obstacle's closest point to the segment's tightest
  point, the normal across the segment). With that clearance a robot at rest there has its
  1 − p ellipsoid on its side of the obstacle's supporting plane, so the ellipsoid bound
  keeps it below p (van den Berg et al., ICRA 2012); with isotropic noise it is the radius
  ``m_ss`` (the ellipsoid's largest, ``scenario.planning_margin``). A segment is flagged
  when it comes closer, except for the first (take-off) and last (landing) segments as long
  as, for every obstacle, their least clearance is the start's (goal's) own: the robot leaves
  (reaches) its point without coming closer to anything than it already is there (the
  start's and goal's clearances are reported on their own lines). Planned paths keep
  ``PLANNING_SLACK · m_ss`` along their corridor, which is shown too;
* the start's and goal's clearance, and the planned path when the scenario plans one;
* the first place where the robot will stop, found with the selector's own test
  (``core.obstacle.obstacle.LQGObstacle``, van den Berg et al., ICRA 2012, §IV; docs/method.md
  §4–5): the robot is put at rest at the path's candidates in turn, with its estimate equal to its
  state, and it stops at the first one where every candidate from there to ``lookahead`` m
  further along the path is inside the LQG-Obstacle. The primitive blamed is the one that puts
  most of those candidates inside, ties broken by the least Mahalanobis distance. A place
  within the scenario's ``goal_tolerance`` of the goal is not a stop: the robot has arrived.

Every robot of a ``robots:`` file is checked (``FeasibilityReport.robots``: one report each,
their warnings prefixed by the robot's name), and so are the robots' starts and goals against
each other: two starts, or two goals, closer than the sum of the robots' radii and needed
margins are a warning.

Problems found are ``warnings`` (one line each); ``exit_code`` is 0 without, 1 with them.
Moving obstacles (known or tracked, docs/method.md §9) are not checked: the clearances and the
stop test are against the static obstacles; each is listed in ``unchecked`` (one line each,
not a warning).
Input errors (a goal inside an obstacle, an unreachable goal, a margin no path keeps) are
raised as ``ScenarioError`` while loading, before a report exists.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from .core.geometry.shapes import Box
from .core.obstacle.obstacle import LQGObstacle
from .core.selection.policy import SelectionPolicy, rest_limits_problem
from .core.selection.selection import GuidingPath
from .planning import PlannedPath, segment_clearance
from .scenario import PLANNING_SLACK, Scenario, clearance_of, planning_margin

#: m, step of the central difference that gives an obstacle's outward direction at a point.
_NORMAL_STEP = 1e-6

#: m, how far along the path ahead of a resting robot candidates are offered by the stop test:
#: a robot that crawls forward stops where even the next half metre of its path is refused.
STOP_LOOKAHEAD = 0.5
#: m, slack on a segment's clearance before it counts as below the needed margin (the planner
#: keeps its margin plus a 0.1 mm pad, and its segment search is exact to ~1e-12 m).
CLEARANCE_TOL = 1e-6


def _fmt(point) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.asarray(point, dtype=float)) + "]"


def _num(value: float):
    return float(value) if np.isfinite(value) else None


@dataclass(frozen=True)
class SegmentReport:
    """Segment ``index`` of the path, from ``start`` (d,) to ``end`` (d,) m. ``clearance``
    (m): least exact clearance along it beyond the robot's radius, reached at ``point`` (d,)
    next to ``obstacle`` (index into the scenario's obstacles; −1 without obstacles), where
    the robot needs ``needed`` (m, its steady-state ellipsoid's extent towards that obstacle;
    for a segment flagged, the obstacle with the largest shortfall). ``ok``: no obstacle comes
    closer than the robot needs, or closer than it is at the start (``role`` ``"take-off"``,
    segment 0) or at the goal (``"landing"``, the last segment); ``role`` is ``""`` for a
    segment that keeps the needed margin from everything."""

    index: int
    start: np.ndarray
    end: np.ndarray
    clearance: float
    point: np.ndarray
    obstacle: int
    ok: bool
    needed: float = 0.0
    role: str = ""

    def to_dict(self) -> dict:
        """JSON-ready (lists, floats, ``None`` for an infinite clearance or no obstacle)."""
        return {
            "index": self.index,
            "start": self.start.tolist(),
            "end": self.end.tolist(),
            "clearance_m": _num(self.clearance),
            "needed_m": float(self.needed),
            "point": self.point.tolist(),
            "obstacle": None if self.obstacle < 0 else self.obstacle,
            "ok": self.ok,
            "role": self.role,
        }


@dataclass(frozen=True)
class StopPlace:
    """Where the robot will stop: at ``point`` (d,) m, ``arc_length`` m along the path, on
    segment ``segment``, blocked by ``obstacle`` (index into the scenario's obstacles), whose
    least Mahalanobis distance to the offered candidates' means is ``mahalanobis`` (against
    the ellipsoid radius ``r_p``); ``risk`` is the matching ``1 − χ²_d(D²)``; ``candidates``
    the number of candidates offered, all inside."""

    point: np.ndarray
    arc_length: float
    segment: int
    obstacle: int
    mahalanobis: float
    r_p: float
    risk: float
    candidates: int

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "point": self.point.tolist(),
            "arc_length_m": float(self.arc_length),
            "segment": self.segment,
            "obstacle": self.obstacle,
            "mahalanobis": float(self.mahalanobis),
            "r_p": float(self.r_p),
            "risk": float(self.risk),
            "candidates": self.candidates,
        }


@dataclass(frozen=True)
class FeasibilityReport:
    """The outcome of ``check_scenario``. Margins and clearances in m: ``needed_margin``
    (the robot's steady-state 1 − p radius at the start) and ``planning_margin`` (``slack``
    times it, what a planned path keeps);
    ``start_clearance``/``goal_clearance`` with their nearest obstacles (−1: none);
    ``segments``; ``stop`` (None: the robot is never blocked at rest on the path);
    ``planned`` (None for a given path); ``warnings``, one line each (every robot's and the
    robots' against each other); ``unchecked``: one line per moving obstacle, which the check
    leaves out. ``robot``: the robot's name; ``robots``: in a file of several robots, one
    report per robot (the fields above are the first robot's), empty for one robot."""

    scenario: str
    source: str
    p: float
    noise_scale: float
    bound: str
    radius: float
    needed_margin: float
    planning_margin: float
    slack: float
    start_clearance: float
    start_obstacle: int
    goal_clearance: float
    goal_obstacle: int
    segments: tuple
    stop: StopPlace | None
    planned: PlannedPath | None
    lookahead: float
    warnings: tuple
    unchecked: tuple = ()
    robot: str = ""
    robots: tuple = ()

    @property
    def feasible(self) -> bool:
        """No warnings."""
        return not self.warnings

    @property
    def exit_code(self) -> int:
        """0 when feasible, 1 with warnings (errors never get a report: exit 2)."""
        return 0 if self.feasible else 1

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "scenario": self.scenario,
            "source": self.source,
            "p": self.p,
            "noise_scale": self.noise_scale,
            "bound": self.bound,
            "radius_m": self.radius,
            "needed_margin_m": self.needed_margin,
            "planning_margin_m": self.planning_margin,
            "slack": self.slack,
            "start_clearance_m": _num(self.start_clearance),
            "start_obstacle": None if self.start_obstacle < 0 else self.start_obstacle,
            "goal_clearance_m": _num(self.goal_clearance),
            "goal_obstacle": None if self.goal_obstacle < 0 else self.goal_obstacle,
            "segments": [s.to_dict() for s in self.segments],
            "stop": None if self.stop is None else self.stop.to_dict(),
            "planned": None if self.planned is None else self.planned.to_dict(),
            "lookahead_m": self.lookahead,
            "feasible": self.feasible,
            "warnings": list(self.warnings),
            "unchecked": list(self.unchecked),
            "robot": self.robot,
            "robots": [r.to_dict() for r in self.robots],
        }

    def lines(self) -> list[str]:
        """The report as text lines (what ``lqgobs check`` prints on stdout)."""
        out = [
            f"{self.scenario} ({self.source}): p={self.p:g}, noise x{self.noise_scale:g}, "
            f"bound {self.bound}" + ("" if self.robots else f", robot radius {self.radius:g} m")
        ]
        for r in self.robots or (self,):
            if self.robots:
                out.append(f"robot {r.robot}: radius {r.radius:g} m")
            out.extend(r.robot_lines())
        out.extend(f"not checked: {u}" for u in self.unchecked)
        out.extend(f"warning: {w}" for w in self.warnings)
        out.append("feasible" if self.feasible else f"{len(self.warnings)} warning(s)")
        return out

    def robot_lines(self) -> list[str]:
        """This robot's part of ``lines``: margins, its start's and goal's clearances, the
        planned path, the segments and the stop test."""

        def m(v):
            return "n/a" if not np.isfinite(v) else f"{v:.3f}"

        def end(label, c, i):
            if i < 0:
                return f"{label} clearance n/a (no obstacles)"
            return f"{label} clearance {m(c)} m (obstacles[{i}])"

        out = [
            f"margin needed {self.needed_margin:.3f} m (steady-state 1 - p radius; across a "
            f"segment the ellipsoid's extent there); a planned path keeps {self.slack:g} x "
            f"that = {self.planning_margin:.3f} m",
            end("start", self.start_clearance, self.start_obstacle),
            end("goal", self.goal_clearance, self.goal_obstacle),
        ]
        if self.planned is not None:
            pl = self.planned
            ramps = [w for w, k in (("take-off", pl.take_off), ("landing", pl.landing)) if k]
            out.append(
                f"planned path: {len(pl.points)} points, margin {pl.margin:.3f} m "
                f"({'full' if pl.full_margin else 'reduced'}"
                + ("; across each face the noise ellipse's extent" if pl.shaped else "")
                + "), corridor clearance "
                f"{m(pl.clearance)} m"
                + (
                    f" (beside its {' and '.join(ramps)} segment{'s' * (len(ramps) > 1)})"
                    if ramps
                    else ""
                )
                + f", {pl.regions} regions"
            )
        out.append("segment  from -> to  clearance (m)  needed (m)  nearest")
        for s in self.segments:
            nearest = "-" if s.obstacle < 0 else f"obstacles[{s.obstacle}]"
            note = "  TOO CLOSE" if not s.ok else (f"  ({s.role})" if s.role else "")
            out.append(
                f"  {s.index:3d}  {_fmt(s.start)} -> {_fmt(s.end)}  {m(s.clearance)}  "
                f"{s.needed:.3f}  {nearest}{note}"
            )
        if self.stop is None:
            out.append(f"stop test: never blocked at rest on the path ({self.lookahead:g} m ahead)")
        return out


def _outward(obs, point: np.ndarray) -> np.ndarray | None:
    """Unit gradient (d,) of ``obs``'s signed distance at ``point`` (central differences):
    the direction from its closest point to ``point``; ``None`` where it vanishes."""
    steps = np.eye(point.size) * _NORMAL_STEP
    grad = np.array(
        [float(obs.signed_distance(point + e) - obs.signed_distance(point - e)) for e in steps]
    )
    norm = float(np.linalg.norm(grad))
    return grad / norm if norm > 0 else None


def _extent(sigma: np.ndarray, r_p: float, obs, point: np.ndarray) -> float:
    """Extent (m) of the steady-state 1 − p ellipsoid ``r_p``, ``sigma`` (d, d) m² towards
    ``obs`` from ``point``: ``r_p √(nᵀ Σ n)`` along its outward direction ``n`` there (the
    largest radius where there is none)."""
    n = _outward(obs, point)
    if n is None:
        return r_p * float(np.sqrt(max(np.linalg.eigvalsh(sigma)[-1], 0.0)))
    return r_p * float(np.sqrt(max(n @ sigma @ n, 0.0)))


def _keeps_off(obs, point: np.ndarray, value: float, sigma, r_p: float, radius: float):
    """``(ok, need)``: whether a robot resting at ``point`` (d,), ``value`` m clear of ``obs``
    beyond its ``radius``, has its 1 − p ellipsoid on its side of a plane that supports the
    obstacle: the plane across the outward direction (clearance ≥ ``need``, the ellipsoid's
    extent along it, ``_extent``), or for a box one of its faces' planes (the excess beyond a
    face at least the extent along its normal)."""
    need = _extent(sigma, r_p, obs, point)
    if value >= need - CLEARANCE_TOL:
        return True, need
    if isinstance(obs, Box):
        R = obs.rotation
        excess = np.abs(R.T @ (point - obs.center)) - obs.half_size - radius
        reach = r_p * np.sqrt(np.maximum(np.diag(R.T @ sigma @ R), 0.0))
        if np.any(excess >= reach - CLEARANCE_TOL):
            return True, need
    return False, need


def _segments(scenario: Scenario, sigma: np.ndarray, r_p: float) -> tuple:
    """The ``SegmentReport`` of every segment of the scenario's path (module doc)."""
    pts = np.asarray(scenario.path, dtype=float)
    if len(pts) < 2:
        return ()
    obstacles, radius = list(scenario.obstacles), scenario.robot_radius
    n = len(pts) - 1
    if not obstacles:
        largest = r_p * float(np.sqrt(max(np.linalg.eigvalsh(sigma)[-1], 0.0)))
        return tuple(
            SegmentReport(s, pts[s], pts[s + 1], np.inf, pts[s].copy(), -1, True, largest)
            for s in range(n)
        )
    _, pairs = segment_clearance(obstacles, pts, radius)
    own = [
        [float(o.signed_distance(pts[0])) - radius for o in obstacles],
        [float(o.signed_distance(pts[-1])) - radius for o in obstacles],
    ]
    k = len(obstacles)
    out = []

    def clear_of(i, q):  # obstacle i keeps the robot's ellipsoid off at q (d,)
        c = float(obstacles[i].signed_distance(q)) - radius
        return _keeps_off(obstacles[i], q, c, sigma, r_p, radius)[0]

    for s in range(n):
        rows = pairs[s * k : (s + 1) * k]
        short, roles = [], set()
        for value, point, i in rows:
            ok, need = _keeps_off(obstacles[i], np.asarray(point), value, sigma, r_p, radius)
            if ok:
                continue
            # a take-off (landing) segment: nothing comes closer than at the start (goal),
            # and at its other end the robot keeps what it needs (unless that is the goal)
            if s == 0 and value >= own[0][i] - 1e-9 and (n == 1 or clear_of(i, pts[1])):
                roles.add("take-off")
            elif s == n - 1 and value >= own[1][i] - 1e-9 and clear_of(i, pts[-2]):
                roles.add("landing")
            else:
                short.append((value - need, value, point, i, need))
        if short:
            _, value, point, index, need = min(short, key=lambda e: e[0])
        else:
            value, point, index = min(rows, key=lambda e: e[0])
            need = _extent(sigma, r_p, obstacles[index], np.asarray(point))
        role = "take-off" if "take-off" in roles else ("landing" if roles else "")
        out.append(
            SegmentReport(
                s, pts[s], pts[s + 1], value, np.array(point), int(index), not short, need, role
            )
        )
    return tuple(out)


def _blame(obstacle: LQGObstacle, scenario: Scenario, x_lin, cands, point) -> tuple:
    """(index, least D) of the primitive that puts most of ``cands`` inside."""
    reach = obstacle.reach + STOP_LOOKAHEAD + float(np.max(np.linalg.norm(cands - point, axis=1)))
    near = [
        i
        for i, o in enumerate(scenario.obstacles)
        if float(o.signed_distance(point)) - scenario.robot_radius <= reach
    ]
    if not near:
        return -1, np.inf
    sub = obstacle.with_obstacles([scenario.obstacles[i] for i in near])
    dist = sub.mahalanobis_distances(sub.means(x_lin, cands)).min(axis=1)  # (P, k)
    counts = np.sum(dist < sub.radius, axis=1)
    least = dist.min(axis=1)
    best = min(range(len(near)), key=lambda j: (-counts[j], least[j]))
    return near[best], float(least[best])


def _stop_place(scenario: Scenario, lookahead: float) -> StopPlace | None:
    """The first candidate of the path at which a resting robot is blocked (module doc)."""
    model = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    cands, arc = path.candidates, path.arc_length
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path.points, axis=0), axis=1))])
    obstacles = list(scenario.obstacles)
    memo: dict = {}
    zero = np.zeros(scenario.dim)
    goal = np.asarray(scenario.path[-1], dtype=float)
    for i, (point, s) in enumerate(zip(cands, arc, strict=True)):
        if float(np.linalg.norm(point - goal)) <= scenario.goal_tolerance:
            continue  # a robot resting here has arrived
        x = model.initial_state(point, zero)
        cell = model.cell_at(x)
        obstacle = memo.get(cell.key)
        if obstacle is None:
            obstacle = LQGObstacle(
                cell, obstacles, p=scenario.p, bound=scenario.bound, tables=cell.tables
            )
            memo[cell.key] = obstacle
        ahead = cands[i : i + 1 + int(np.searchsorted(arc[i + 1 :], s + lookahead, "right"))]
        x_lin = model.linear_coordinates(x)
        if not np.all(obstacle.contains(x_lin, ahead)):
            continue
        index, least = _blame(obstacle, scenario, x_lin, ahead, point)
        segment = int(np.clip(np.searchsorted(cum, s, "right") - 1, 0, max(len(cum) - 2, 0)))
        return StopPlace(
            point=point.copy(),
            arc_length=float(s),
            segment=segment,
            obstacle=index,
            mahalanobis=least,
            r_p=obstacle.radius,
            risk=float(chi2.sf(least**2, scenario.dim)) if np.isfinite(least) else 0.0,
            candidates=len(ahead),
        )
    return None


def unchecked_moving(scenario: Scenario) -> tuple:
    """One line per moving obstacle of ``scenario`` (``Scenario.moving``), which
    ``check_scenario`` does not check: its file entry, whether the robot knows its motion or
    tracks it, and the motion."""
    out = []
    for spec in scenario.moving:
        motion = "a velocity" if spec.velocity is not None else "waypoints"
        how = "known" if spec.known else "tracked"
        out.append(
            f"{scenario.source}: {spec.name} moves ({how}, {motion}); the clearances and the "
            "stop test are against the static obstacles only"
        )
    return tuple(out)


def check_scenario(scenario: Scenario, *, lookahead: float = STOP_LOOKAHEAD) -> FeasibilityReport:
    """Check ``scenario`` (at its own p and noise scale; use ``with_overrides`` to change
    them) without simulating it, every robot of it; see the module doc. ``lookahead`` (m)
    for the stop test."""
    if len(scenario.robots) == 1:
        return _check_robot(scenario, float(lookahead), scenario.robots[0].name, "")
    reports = [
        _check_robot(scenario.robot_scenario(e.name), float(lookahead), e.name, f"robot {e.name}: ")
        for e in scenario.robots
    ]
    warnings = [w for r in reports for w in r.warnings]
    warnings.extend(_pair_warnings(scenario, [r.needed_margin for r in reports]))
    return dataclasses.replace(
        reports[0],
        warnings=tuple(warnings),
        unchecked=unchecked_moving(scenario),
        robots=tuple(reports),
    )


def _pair_warnings(scenario: Scenario, needed) -> list[str]:
    """One line per two robots whose starts, or goals, are closer than the sum of their
    radii and needed margins ``needed`` (m, one per robot)."""
    robots, out = scenario.robots, []
    for a in range(len(robots)):
        for b in range(a + 1, len(robots)):
            ra, rb = robots[a], robots[b]
            need = ra.spec.radius + rb.spec.radius + needed[a] + needed[b]
            for label, pa, pb in (("starts", ra.start, rb.start), ("goals", ra.goal, rb.goal)):
                gap = float(np.linalg.norm(np.asarray(pa) - np.asarray(pb)))
                if gap < need:
                    out.append(
                        f"{scenario.source}: robots {ra.name} and {rb.name}: their {label} "
                        f"{_fmt(pa)} and {_fmt(pb)} are {gap:.3f} m apart, closer than their "
                        f"radii and needed margins ({need:.3f} m)"
                    )
    return out


def _rest_problem(scenario: Scenario, model, x0) -> str | None:
    """``core.selection.policy.rest_limits_problem`` of the scenario's robot ``model`` at
    rest at ``x0`` (None without limits)."""
    if getattr(model, "limits", None) is None:
        return None
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policy = SelectionPolicy(model, path, p=scenario.p, bound=scenario.bound, limits=model.limits)
    return rest_limits_problem(policy, x0)


def _check_robot(scenario: Scenario, lookahead: float, name: str, prefix: str):
    """The ``FeasibilityReport`` of single-robot ``scenario`` (robot ``name``), its warnings
    prefixed by ``prefix``."""
    needed, planned_margin = planning_margin(scenario)
    model = scenario.robot_model()
    x0 = model.initial_state(scenario.start, np.zeros(scenario.dim))
    sigma = np.asarray(model.cell_at(x0).tables.Sigma_q[-1], dtype=float)
    r_p = 0.0 if scenario.p >= 1.0 else float(np.sqrt(chi2.ppf(1.0 - scenario.p, scenario.dim)))
    radius = scenario.robot_radius
    start_c, start_i = clearance_of(scenario.start, scenario.obstacles, radius)
    goal_c, goal_i = clearance_of(scenario.path[-1], scenario.obstacles, radius)
    segments = _segments(scenario, 0.5 * (sigma + sigma.T), r_p)
    stop = _stop_place(scenario, lookahead)
    warnings = [prefix + w for w in scenario.planning_warnings()]
    src = scenario.source
    for s in segments:
        if not s.ok:
            what = (
                f"passes {s.clearance:.3f} m from"
                if s.clearance >= 0
                else f"runs into (clearance {s.clearance:.3f} m)"
            )
            warnings.append(
                f"{prefix}{src}: path segment {s.index} ({_fmt(s.start)} -> {_fmt(s.end)}) "
                f"{what} obstacles[{s.obstacle}] at {_fmt(s.point)}, below the {s.needed:.3f} m "
                "the robot needs there (its steady-state 1 - p ellipsoid's extent)"
            )
    problem = _rest_problem(scenario, model, x0)
    if problem is not None:
        warnings.append(
            f"{prefix}{src}: at noise_scale {scenario.noise_scale:g} {problem}: a run is refused"
        )
    if stop is not None:
        blame = "no obstacle" if stop.obstacle < 0 else f"obstacles[{stop.obstacle}]"
        warnings.append(
            f"{prefix}{src}: the robot will stop at {_fmt(stop.point)} ({stop.arc_length:.2f} m "
            f"along the path, segment {stop.segment}): every target within {lookahead:g} m "
            f"ahead is inside the LQG-Obstacle, blocked by {blame} (Mahalanobis distance "
            f"{stop.mahalanobis:.2f} < {stop.r_p:.2f})"
        )
    return FeasibilityReport(
        scenario=scenario.name,
        source=src,
        p=float(scenario.p),
        noise_scale=float(scenario.noise_scale),
        bound=scenario.bound,
        radius=float(radius),
        needed_margin=float(needed),
        planning_margin=float(planned_margin),
        slack=PLANNING_SLACK,
        start_clearance=float(start_c),
        start_obstacle=int(start_i),
        goal_clearance=float(goal_c),
        goal_obstacle=int(goal_i),
        segments=segments,
        stop=stop,
        planned=scenario.planned,
        lookahead=lookahead,
        warnings=tuple(warnings),
        unchecked=unchecked_moving(scenario),
        robot=name,
    )
