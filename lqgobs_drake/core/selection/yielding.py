"""Giving way at the goal: a robot of a team that has arrived yields to those on their way,
steps aside round its goal when one comes, and returns (docs/method.md §9, "Giving way at the
goal"). Free of any simulation.

Three parts, each a pure function of its arguments:

* ``holds_goal``: whether a robot holds its goal this cycle (its estimated position within
  ``arrive_radius`` of the goal, or within ``keep_radius`` if it held it at its last cycle).
* ``pair_share_now``: the share of a pair's budget a robot takes this cycle, from the pair's
  fixed split and both robots' flags. A robot holding its goal takes ``yield_share`` of its
  pair with a robot on its way, which takes the rest. A robot whose own flag changes this
  cycle takes the lesser of its shares under its old and new flag: it lowers its share at
  once and raises it one cycle later, when every peer has seen the change.
* ``select_at_goal``: the cycle's choice for a robot holding its goal: the goal if the
  LQG-Obstacle leaves it free, else the nearest free target of a ring round the goal
  (``yield_targets``), never near another robot's goal; None when neither is free (the usual
  selection then runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import LQGObsError
from .lateral import DEFAULT_WIDTHS_IN_RADII, right_normals
from .selection import Selection

#: A robot holds its goal once its estimated position is within this many robot radii of it.
ARRIVE_RADII = 2.0
#: A robot on its way stands in another's way within this many robot radii beyond the
#: clearance of the other's guiding path (``clear_way_targets``).
WAY_MARGIN_RADII = 3.0
#: The ring of ``clear_way_targets`` has the offsets of the goal's ring up to this many robot
#: radii: a robot steps out of the way, not far from where it stands.
CLEAR_WAY_RADII = 6.0
#: Directions of the ring round the goal, in degrees from the right of travel at the goal
#: (counter-clockwise: +90 is the direction of travel), in order of preference at one offset.
RING_ANGLES_DEG = (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0)


@dataclass(frozen=True, eq=False)
class GoalYielding:
    """How one robot gives way at its goal (module doc).

    ``goal`` (d,) m: the last candidate of its guiding path. ``targets`` (m, d) m: the targets
    round the goal it may step aside to, in order of preference (least offset first; at one
    offset in the order of ``RING_ANGLES_DEG``), those near another robot's goal left out;
    ``offsets`` (m,) m: their distances from the goal. ``arrive_radius``, ``keep_radius`` (m):
    ``holds_goal``'s. ``yield_share`` in (0, 0.5]: the share of a pair's budget a robot
    holding its goal takes against one on its way.

    For ``clear_way_targets`` (a blocked robot on its way standing in another's way):
    ``widths`` (w,) m the ring's offsets; ``other_goals`` (g, d) m, ``other_paths`` (g
    polylines) and ``clearances`` (g,) m the other robots' goals, guiding paths and the
    clearance kept from each; ``way_margin`` (m) added to the clearances from the paths;
    ``radius`` (m) the robot's.
    """

    goal: np.ndarray
    targets: np.ndarray
    offsets: np.ndarray
    arrive_radius: float
    keep_radius: float
    yield_share: float
    widths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    other_goals: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    other_paths: tuple = ()
    clearances: np.ndarray = field(default_factory=lambda: np.zeros(0))
    way_margin: float = 0.0
    radius: float = 0.0

    def __post_init__(self):
        if not 0.0 < self.yield_share <= 0.5:
            raise LQGObsError(f"yield_share must be in (0, 0.5], got {self.yield_share!r}")
        if not 0.0 < self.arrive_radius <= self.keep_radius:
            raise LQGObsError(
                f"arrive_radius must be > 0 m and at most keep_radius, got "
                f"{self.arrive_radius!r} and {self.keep_radius!r}"
            )


def ring_directions(tangent, angles_deg=RING_ANGLES_DEG) -> np.ndarray:
    """Unit vectors (a, d) at ``angles_deg`` from the right of the unit ``tangent`` (d,),
    counter-clockwise towards the direction of travel; in 3-D in the horizontal plane (the
    right is ``lateral.right_normals``'; a vertical tangent takes +x as its right)."""
    t = np.asarray(tangent, dtype=float).reshape(1, -1)
    right = right_normals(t)[0]
    if not np.any(right):
        right = np.zeros(t.shape[1])
        right[0] = 1.0
    ahead = np.zeros_like(right)
    ahead[0], ahead[1] = -right[1], right[0]
    theta = np.radians(np.asarray(angles_deg, dtype=float))
    return np.cos(theta)[:, None] * right[None, :] + np.sin(theta)[:, None] * ahead[None, :]


def yield_targets(goal, tangent, widths, angles_deg=RING_ANGLES_DEG):
    """The ring round ``goal`` (d,) m: for each offset of ``widths`` (w,) m, ascending, a
    target at every direction of ``ring_directions(tangent, angles_deg)``. Returns
    ``(targets (w·a, d), offsets (w·a,))`` by least offset first, then in the order of
    ``angles_deg``."""
    goal = np.asarray(goal, dtype=float)
    widths = np.sort(np.asarray(widths, dtype=float))
    if widths.size == 0 or not np.all(np.isfinite(widths) & (widths > 0)):
        raise LQGObsError(f"yield offsets must be finite and > 0 m, got {widths.tolist()}")
    dirs = ring_directions(tangent, angles_deg)
    targets = goal[None, None, :] + widths[:, None, None] * dirs[None, :, :]
    return targets.reshape(-1, goal.size), np.repeat(widths, dirs.shape[0])


def clear_of_goals(targets, goals, clearances) -> np.ndarray:
    """(m,) bool: which of ``targets`` (m, d) lie farther than ``clearances`` (g,) m from
    every one of ``goals`` (g, d) (other robots' goals; none: all True)."""
    targets = np.asarray(targets, dtype=float)
    goals = np.asarray(goals, dtype=float).reshape(-1, targets.shape[1])
    if goals.shape[0] == 0:
        return np.ones(targets.shape[0], dtype=bool)
    dist = np.linalg.norm(targets[:, None, :] - goals[None, :, :], axis=2)
    return np.all(dist > np.asarray(clearances, dtype=float)[None, :], axis=1)


def polyline_distance(points, polyline) -> np.ndarray:
    """(m,) m: the distance of each of ``points`` (m, d) from the ``polyline`` (w, d)."""
    points = np.asarray(points, dtype=float)
    line = np.asarray(polyline, dtype=float).reshape(-1, points.shape[1])
    if line.shape[0] == 1:
        return np.linalg.norm(points - line[0], axis=1)
    a, b = line[:-1], line[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("sd,sd->s", ab, ab), 1e-300)
    s = np.einsum("msd,sd->ms", points[:, None, :] - a[None], ab) / length2
    nearest = a[None] + np.clip(s, 0.0, 1.0)[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)


def off_paths(targets, paths, clearances) -> np.ndarray:
    """(m,) bool: which of ``targets`` (m, d) lie farther than ``clearances`` (g,) m from
    every one of the polylines ``paths`` (g of them, each (w, d); none: all True)."""
    targets = np.asarray(targets, dtype=float)
    keep = np.ones(targets.shape[0], dtype=bool)
    for line, clearance in zip(paths, clearances, strict=True):
        keep &= polyline_distance(targets, line) > float(clearance)
    return keep


def goal_yielding(path, radius: float, *, other_goals=(), clearances=(), other_paths=(),
                  widths=None, arrive_radius=None,
                  yield_share: float = 0.25) -> GoalYielding:  # fmt: skip
    """The ``GoalYielding`` of a robot of ``radius`` m on ``path`` (``selection.GuidingPath``).

    ``other_goals`` (g, d) m and ``clearances`` (g,) m: the other robots' goals and how far
    from each a target must stay (the two radii plus the goal tolerance, say): targets nearer
    are left out. ``other_paths``: the other robots' guiding paths (g polylines, same order):
    targets within the same clearances of one are left out too (a robot steps out of the
    others' way, not along it). ``widths`` (m):
    the ring's offsets (default ``lateral.DEFAULT_WIDTHS_IN_RADII`` robot radii);
    ``arrive_radius`` (m; default ``ARRIVE_RADII`` radii). ``keep_radius`` is the largest
    offset plus ``arrive_radius``, so a robot stepped aside still holds its goal."""
    radius = float(radius)
    if widths is None:
        widths = radius * np.asarray(DEFAULT_WIDTHS_IN_RADII, dtype=float)
    arrive = ARRIVE_RADII * radius if arrive_radius is None else float(arrive_radius)
    goal = np.asarray(path.goal, dtype=float)
    targets, offsets = yield_targets(goal, path.tangents[-1], widths)
    other_goals = np.asarray(other_goals, dtype=float).reshape(-1, goal.size)
    clearances = np.asarray(clearances, dtype=float).reshape(-1)
    other_paths = tuple(np.asarray(line, dtype=float) for line in other_paths)
    keep = clear_of_goals(targets, other_goals, clearances)
    if len(other_paths):
        keep &= off_paths(targets, other_paths, clearances)
    return GoalYielding(
        goal=goal,
        targets=targets[keep],
        offsets=offsets[keep],
        arrive_radius=arrive,
        keep_radius=float(np.max(offsets)) + arrive,
        yield_share=float(yield_share),
        widths=np.sort(np.asarray(widths, dtype=float)),
        other_goals=other_goals,
        other_paths=other_paths,
        clearances=clearances,
        way_margin=WAY_MARGIN_RADII * radius,
        radius=radius,
    )


def holds_goal(position, was_holding: bool, rule: GoalYielding) -> bool:
    """Whether a robot at estimated ``position`` (d,) m holds its goal this cycle: within
    ``rule.arrive_radius`` of it, or within ``rule.keep_radius`` if it ``was_holding`` at its
    last cycle (a robot stepped aside round its goal still holds it)."""
    dist = float(np.linalg.norm(np.asarray(position, dtype=float) - rule.goal))
    return dist <= (rule.keep_radius if was_holding else rule.arrive_radius)


def share_for(base: float, own: bool, peer: bool, yield_share: float) -> float:
    """A robot's share of its pair's budget for the flags ``own`` and ``peer`` (holding the
    goal): ``yield_share`` when only it holds, ``1 − yield_share`` when only the peer does,
    else the pair's fixed ``base`` share. For the peer (flags swapped, base ``1 − base``) the
    two add up to 1."""
    if own and not peer:
        return yield_share
    if peer and not own:
        return 1.0 - yield_share
    return base


def shares_for(base, own: bool, peers, yield_share: float) -> np.ndarray:
    """``share_for`` of B pairs at once (B,): the pairs' fixed shares ``base`` (B,), the
    robot's own flag ``own`` and each peer's flag ``peers`` (B,) bool."""
    base = np.asarray(base, dtype=float)
    peers = np.asarray(peers, dtype=bool)
    if own:
        return np.where(peers, base, yield_share)
    return np.where(peers, 1.0 - yield_share, base)


def pair_share_now(base: float, own_before: bool, own_now: bool, peer: bool,
                   yield_share: float) -> float:  # fmt: skip
    """The share a robot takes this cycle (module doc): the lesser of ``share_for`` under its
    flag at its last cycle (``own_before``, what the peer has seen) and under its flag now
    (``own_now``, what the peer sees next), against the peer's broadcast flag ``peer``."""
    return min(
        share_for(base, own_before, peer, yield_share),
        share_for(base, own_now, peer, yield_share),
    )


def pair_shares_now(base, own_before: bool, own_now: bool, peers,
                    yield_share: float) -> np.ndarray:  # fmt: skip
    """``pair_share_now`` of B pairs at once (B,): the pairs' fixed shares ``base`` (B,), the
    robot's flags ``own_before`` and ``own_now`` and each peer's broadcast flag ``peers``
    (B,) bool."""
    return np.minimum(
        shares_for(base, own_before, peers, yield_share),
        shares_for(base, own_now, peers, yield_share),
    )


def select_at_goal(obstacle, x_lin, rule: GoalYielding, goal_index: int,
                   wished=None) -> Selection | None:  # fmt: skip
    """The choice of a robot holding its goal (module doc), or None.

    ``obstacle``: the cycle's whole LQG-Obstacle, which certifies the choice; ``wished``
    (optional): the same with every peer heading for the target it wishes
    (``SelectionPolicy.wish``: a blocked peer, the path candidate it waits for). The goal is
    kept if both leave it free. Else the first target of ``rule.targets`` free of both is
    taken; else the goal if ``obstacle`` leaves it free; else the first target free of
    ``obstacle``; else None. The ``index`` is ``goal_index`` (the goal's path index) and a
    ring target's ``Selection.lateral`` its offset from the goal."""
    goal = rule.goal[None, :]
    goal_free = not obstacle.contains(x_lin, goal)[0]
    if goal_free and (wished is None or not wished.contains(x_lin, goal)[0]):
        return Selection(rule.goal.copy(), goal_index, False)
    if rule.targets.shape[0]:
        free = ~obstacle.contains(x_lin, rule.targets)
        if wished is not None and free.any():
            both = np.flatnonzero(free & ~wished.contains(x_lin, rule.targets))
            if both.size:
                return _ring_choice(rule, int(both[0]), goal_index)
    if goal_free:
        return Selection(rule.goal.copy(), goal_index, False)
    if rule.targets.shape[0] == 0 or not free.any():
        return None
    return _ring_choice(rule, int(np.flatnonzero(free)[0]), goal_index)


def _ring_choice(rule: GoalYielding, k: int, goal_index: int) -> Selection:
    return Selection(rule.targets[k].copy(), goal_index, False, "", lateral=float(rule.offsets[k]))


def clear_way_targets(here, tangent, rule: GoalYielding):
    """The targets a blocked robot on its way at ``here`` (d,) m, its path heading along
    ``tangent`` (d,), is offered to step out of the other robots' way (docs/method.md §9,
    "Gridlock"), or None when ``here`` is in nobody's way. ``here`` is in the way of robot b
    when it lies within ``clearances[b] + way_margin`` of b's guiding path or within
    ``clearances[b]`` of b's goal. The targets: the ring ``yield_targets(here, tangent,
    rule.widths)`` less those in anybody's way, in the ring's order (least offset first)."""
    if not rule.other_paths or rule.widths.size == 0:
        return None
    here = np.asarray(here, dtype=float).reshape(1, -1)
    margins = rule.clearances + rule.way_margin
    if (
        off_paths(here, rule.other_paths, margins)[0]
        and clear_of_goals(here, rule.other_goals, rule.clearances)[0]
    ):
        return None
    widths = rule.widths[rule.widths <= CLEAR_WAY_RADII * rule.radius + 1e-12]
    targets, _ = yield_targets(here[0], tangent, widths)
    keep = off_paths(targets, rule.other_paths, margins)
    keep &= clear_of_goals(targets, rule.other_goals, rule.clearances)
    return targets[keep]
