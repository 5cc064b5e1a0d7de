"""Target selection along a guiding path (docs/method.md §5), free of any simulation.

``GuidingPath`` samples candidate targets along a polyline; ``select_target`` picks the one
furthest along that lies outside the LQG-Obstacle, and when none does, falls back to a safe
choice and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import LQGObsError
from ..obstacle.obstacle import HALFSPACE_CULL_DISTANCE

#: Most candidate targets a guiding path may have (length / spacing).
MAX_CANDIDATES = 100_000
#: The least-risk fallback weighs the held target, the stop point and at most this many path
#: candidates (``fallback_options``; docs/method.md §5): its cost is then bounded whatever the
#: number of candidates offered (every candidate of a long path was ≈ 30 ms a cycle).
FALLBACK_CANDIDATES = 24


class GuidingPath:
    """A polyline through free space, ``points`` (w, d), sampled every ``spacing`` m.

    ``candidates`` (k, d) are ordered from the first point to the last (the goal, always
    included); ``arc_length`` (k,) is each candidate's distance along the path (m);
    ``tangents`` (k, d) the unit direction of the path at each candidate.
    """

    def __init__(self, points, spacing: float = 0.05):
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(
                f"guiding path points must be a list of 2-D or 3-D points, got {points!r}"
            ) from exc
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise LQGObsError("the guiding path is empty: give at least one point")
        if pts.shape[1] not in (2, 3) or not np.all(np.isfinite(pts)):
            raise LQGObsError(
                f"guiding path points must be finite 2-D or 3-D, got shape {pts.shape}"
            )
        try:
            spacing = float(spacing)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"candidate spacing must be a number, got {spacing!r}") from exc
        if not (np.isfinite(spacing) and spacing > 0):
            raise LQGObsError(f"candidate spacing must be > 0, got {spacing!r}")
        self.points = pts
        self.spacing = spacing
        self._projection = None  # nearest_arc_length's segment arrays, on first use
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(cum[-1])
        if not np.isfinite(self.length) or self.length / spacing > MAX_CANDIDATES:
            raise LQGObsError(
                f"the guiding path ({self.length:.6g} m) at spacing {spacing:g} m would give more "
                f"than {MAX_CANDIDATES} candidates: use a larger spacing"
            )
        s = np.arange(0.0, self.length, spacing)
        s = np.append(s, self.length) if self.length > 0 else np.zeros(1)
        s = s[np.concatenate([np.diff(s) > 1e-9, [True]])]
        if seg.size == 0:
            cand = np.repeat(pts[:1], s.size, axis=0)
        else:
            idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, seg.size - 1)
            frac = np.where(seg[idx] > 0, (s - cum[idx]) / np.where(seg[idx] > 0, seg[idx], 1), 0)
            cand = pts[idx] + frac[:, None] * (pts[idx + 1] - pts[idx])
            cand[-1] = pts[-1]  # the goal exactly, not up to round-off
        self.candidates = cand
        self.arc_length = s
        self.tangents = _tangents(
            pts, seg, np.clip(np.searchsorted(cum, s, side="right") - 1, 0, max(seg.size - 1, 0))
        )

    @property
    def goal(self) -> np.ndarray:
        """The path's last point (d,)."""
        return self.points[-1]

    def nearest_arc_length(self, q) -> float:
        """Arc length (m) along the path of its point nearest ``q`` (d,) (0 for a path of one
        point). The segments' arrays are computed once, on first use: a run's stall detector
        asks at every integrator step."""
        q = np.asarray(q, dtype=float)
        if self.points.shape[0] == 1:
            return 0.0
        if self._projection is None:
            a = self.points[:-1]
            seg = self.points[1:] - a
            length2 = np.einsum("ij,ij->i", seg, seg)
            root = np.sqrt(length2)
            cum = np.concatenate([[0.0], np.cumsum(root)])
            self._projection = (a, seg, np.where(length2 > 0, length2, 1.0), root, cum)
        a, seg, denom, root, cum = self._projection
        u = np.clip(np.einsum("ij,ij->i", q - a, seg) / denom, 0, 1)
        dist = np.linalg.norm(a + u[:, None] * seg - q, axis=1)
        i = int(np.argmin(dist))
        return float(cum[i] + u[i] * root[i])


def _tangents(pts, seg, idx) -> np.ndarray:
    """Unit direction (k, d) of the segment each candidate lies on (``idx`` (k,), the segment
    starting at a joint); a zero-length segment takes its neighbours' direction; all zero for
    a path of one point."""
    if seg.size == 0:
        return np.zeros((idx.size, pts.shape[1]))
    unit = np.zeros((seg.size, pts.shape[1]))
    ok = np.flatnonzero(seg > 0)
    if ok.size == 0:
        return np.zeros((idx.size, pts.shape[1]))
    unit[ok] = np.diff(pts, axis=0)[ok] / seg[ok, None]
    # Each zero-length segment takes the direction of the nearest non-degenerate one before
    # it, else after it.
    before = np.maximum.accumulate(np.where(seg > 0, np.arange(seg.size), -1))
    fill = np.where(before >= 0, before, ok[0])
    return unit[fill][idx]


@dataclass(frozen=True)
class Selection:
    """The outcome of one selection: ``target`` (d,), the candidate ``index`` (−1 when no
    path candidate was free), ``blocked`` (no path candidate was free) and ``fallback`` (what
    was chosen then: ``"approach"``, ``"clear_way"`` (a robot of a team stepping out of
    another's way, ``core.selection.yielding.clear_way_targets``), ``"last_target"``,
    ``"stop"``, ``"least_risk"``, or ``"overrun"`` for a late result that was discarded);
    ``key``: the loop cell the selection used (``()`` for a single linear model; None: keep
    the held one); ``lateral`` (m): 0 for a path candidate, else the offset of a lateral
    candidate (``core.lateral``) from its station, the path candidate ``index``
    (docs/method.md §9, "Stepping aside")."""

    target: np.ndarray
    index: int
    blocked: bool
    fallback: str = ""
    key: tuple | None = ()
    lateral: float = 0.0


def select_target(obstacle, path, x_hat, last_target) -> Selection:
    """Choose the candidate furthest along ``path`` outside ``obstacle``'s LQG-Obstacle.

    ``path``: a ``GuidingPath`` or its candidates (k, d), ordered towards the goal.

    When every path candidate is inside (a *blocked* cycle), the robot must still do
    something safe, in this order:

    0. ``"approach"``, with limits only (an obstacle with a ``region``): a target part of the
       way from the stop point to a path candidate ahead that the collision obstacle leaves
       free, outside both obstacles (``approach_selection``): a robot whose every candidate
       lies beyond what its limits reach from where it is (after a detour round a peer, say)
       goes towards them in steps it can make, instead of holding a target forever;
    1. ``"last_target"``: keep the target it holds if that is still outside the obstacle
       (the prediction behind it assumed it held forever, so holding it keeps the guarantee);
    2. ``"stop"``: else stop where it estimates it is (target ``C x̂``) if that is outside;
    3. ``"least_risk"``: else (nothing certified is left) the target of least risk
       (``fallback_risk``) among the held target, the stop point and at most
       ``FALLBACK_CANDIDATES`` path candidates, near the stop point and spread along the path
       (``fallback_options``), so that a noisy robot pressed against a wall aims away from
       it; ties go to the first in that order. With limits (an obstacle with a ``region``,
       ``core.region.LimitedObstacle``) the braking targets ahead along the robot's velocity
       towards which it slows are weighed too (``braking_options``, ``braking``) and the
       choice is lexicographic (``limited_least_risk``): the least collision risk among the
       options within the limits' share, else the least risk of violating the limits.

    With limits, 1 and 2 hold only targets outside the region obstacle too (their membership
    is the union's).

    All of them count as blocked (``status.blocked_cycles``). Degenerate scenarios end here: a
    guiding path through a wall, or a corridor narrower than the robot, leaves candidates
    before the obstruction free, so the robot stops short of it (not blocked); a path whose
    every candidate lies beyond an obstruction blocks every cycle and the robot holds its
    start (fallback 1). Neither collides; both report ``reached_goal: false``.
    """
    candidates = path.candidates if isinstance(path, GuidingPath) else np.asarray(path, float)
    found = None
    if hasattr(obstacle, "search"):  # with limits: what the search learnt is reused
        found = obstacle.search(x_hat, candidates)
        index = found.index
    else:
        index = obstacle.furthest_free(x_hat, candidates)
    if index >= 0:
        return Selection(candidates[index].copy(), index, False)
    last = np.asarray(last_target, dtype=float)
    here = stop_point(obstacle, x_hat)
    inside = obstacle.contains(x_hat, np.vstack([last, here]))
    return blocked_selection(obstacle, x_hat, candidates, last, here, inside, found)


def stop_point(obstacle, x_hat) -> np.ndarray:
    """The target (d,) that stops the robot where it estimates it is: ``C x̂`` of
    ``obstacle``'s robot for the estimate ``x_hat`` (n,) in its coordinates."""
    return obstacle.robot.closed_loop.model.C @ np.asarray(x_hat, dtype=float)


def blocked_selection(obstacle, x_hat, candidates, last, here, inside, found=None) -> Selection:
    """``select_target``'s fallbacks for a blocked cycle (every path candidate (k, d)
    inside): the held target ``last`` (d,), else the stop point ``here`` (d,)
    (``stop_point``), whichever ``inside`` (2,) bool (their membership, in that order) says
    is free, else the least-risk choice; with limits an approach target first
    (``approach_selection``). ``found``: the blocked search of the candidates
    (``core.obstacle.region.UnionSearch``, index −1), whose verdicts are reused rather than
    tested again (the same answers); None: none."""
    limited = getattr(obstacle, "region", None) is not None
    if limited:
        known = None if found is None else found.collision_inside
        toward = approach_selection(obstacle, x_hat, candidates, here, known)
        if toward is not None:
            return toward
    if not inside[0]:
        return Selection(last.copy(), -1, True, "last_target")
    if not inside[1]:
        return Selection(here, -1, True, "stop")
    picked = fallback_indices(candidates, here)
    options = np.vstack([last, here, np.asarray(candidates, dtype=float)[picked]])
    if not limited:
        best, _ = least_risk(obstacle, x_hat, options)
        return Selection(options[best].copy(), -1, True, "least_risk")
    slowing = braking(obstacle, x_hat, braking_options(obstacle, x_hat, here))
    known = np.zeros(options.shape[0] + slowing.shape[0], dtype=bool)
    known[:2] = True  # the held target and the stop point: inside (above)
    if found is not None:
        known[2 : options.shape[0]] = found.inside[picked]
    options = np.vstack([options, slowing])
    best = limited_least_risk(obstacle, x_hat, options, known)
    return Selection(options[best].copy(), -1, True, "least_risk")


#: Fractions of the way from the stop point to a path candidate at which ``approach_targets``
#: lie, ascending (the nearest the candidate is preferred).
APPROACH_FRACTIONS = (0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875)


def approach_stations(candidates, here, count: int = FALLBACK_CANDIDATES) -> np.ndarray:
    """Indices (ascending) of the path candidates (k, d) an approach may head for: those from
    the one nearest the stop point ``here`` (d,) (Euclidean, ties to the earlier) to the last,
    at most ``count`` of them, evenly spread with the last always kept."""
    candidates = np.asarray(candidates, dtype=float).reshape(-1, np.size(here))
    first = int(np.argmin(np.linalg.norm(candidates - here[None, :], axis=1)))
    ahead = np.arange(first, candidates.shape[0])
    if ahead.size <= count:
        return ahead
    return np.unique(ahead[np.round(np.linspace(0, ahead.size - 1, count)).astype(int)])


def approach_targets(stations, here, fractions=APPROACH_FRACTIONS) -> np.ndarray:
    """Targets (s · f, d) ``here + λ (c − here)`` for each station ``c`` of ``stations``
    (s, d), in their order, and each fraction λ of ``fractions`` (f,), ascending within a
    station: ordered by increasing preference, so that the last free one is the choice
    (``furthest_free``)."""
    stations = np.asarray(stations, dtype=float)
    lam = np.asarray(fractions, dtype=float)
    steps = here[None, None, :] + lam[None, :, None] * (stations - here[None, :])[:, None, :]
    return steps.reshape(-1, stations.shape[1])


def approach_selection(obstacle, x_hat, candidates, here, known=None) -> Selection | None:
    """A blocked cycle's approach target for an obstacle with limits (``obstacle.region`` and
    ``obstacle.collision``, ``core.region.LimitedObstacle``), or None.

    When every path candidate (k, d) is inside the union, some may be inside only because
    the limits cannot reach them from the estimate ``x_hat`` (n,): the LQR's step towards a
    far target asks more than the input bounds (its input at t = 0, ``−L x̂ + E c``, is
    certain), although the way there is free of collision. The stations ahead
    (``approach_stations``) that the collision obstacle leaves free get targets part of the
    way there from the stop point ``here`` (d,) (``approach_targets``), and the last of them
    outside both obstacles, by ``furthest_free`` (the furthest station, then the largest
    step), is the choice: certified exactly as a path candidate is. None when no station is
    free of collision or no target is outside both (docs/method.md, "Limits and the trusted
    region"). ``known`` (k,) bool: candidates known inside the collision obstacle (not
    tested again); None: none."""
    candidates = np.asarray(candidates, dtype=float).reshape(-1, np.size(here))
    picked = approach_stations(candidates, here)
    if known is not None:
        picked = picked[~np.asarray(known, dtype=bool)[picked]]
    stations = candidates[picked]
    if stations.shape[0]:
        stations = stations[~np.asarray(obstacle.collision.contains(x_hat, stations), bool)]
    if stations.shape[0] == 0:
        return None
    targets = approach_targets(stations, here)
    k = obstacle.furthest_free(x_hat, targets)
    if k < 0:
        return None
    return Selection(targets[k].copy(), -1, True, "approach")


#: Times (s) over which the braking fallbacks bring the robot to rest at a constant
#: deceleration: the target ``here + v τ / 2`` for each τ (``braking_options``).
BRAKING_TIMES = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
#: Relative allowance on the present speed in ``braking``'s test (the mean's finite
#: differences between tabulated times, against the speed at t = 0).
BRAKING_RTOL = 1e-6


def braking_options(obstacle, x_hat, here, times=BRAKING_TIMES) -> np.ndarray:
    """Targets (len(times), d) ahead of the stop point ``here`` (d,) along the robot's
    configuration velocity ``v = C A x̂`` (the loop model's, linear coordinates ``x_hat``
    (n,)): ``here + v τ / 2``, where a constant deceleration ``|v| / τ`` comes to rest. A fast
    robot that cannot stop at ``here`` within its limits may stop at one of them."""
    model = obstacle.robot.closed_loop.model
    v = np.asarray(model.C, dtype=float) @ (np.asarray(model.A, dtype=float) @ x_hat)
    return here[None, :] + 0.5 * np.asarray(times, dtype=float)[:, None] * v[None, :]


def braking(obstacle, x_hat, options) -> np.ndarray:
    """The ``options`` (k, d) (``braking_options``) towards which the robot of ``obstacle``
    really brakes: along its predicted mean (the tables of ``obstacle.robot``, at their finite
    times) the speed along the present configuration velocity ``v`` never exceeds ``|v|``.
    A target far ahead (τ long against the loop's own time constants) makes the LQR speed up
    before it settles; taken cycle after cycle, it would carry a blocked robot on along its
    velocity, away from its path, instead of slowing it."""
    model = obstacle.robot.closed_loop.model
    v = np.asarray(model.C, dtype=float) @ (np.asarray(model.A, dtype=float) @ x_hat)
    speed = float(np.linalg.norm(v))
    if speed == 0.0 or options.shape[0] == 0:
        return options
    tables = obstacle.robot.tables
    finite = np.flatnonzero(np.isfinite(tables.times))
    means = tables.means_cm(x_hat, options, times=finite)  # (d, J', k)
    step = np.diff(means, axis=1)  # (d, J' - 1, k)
    along = np.einsum("d,djk->jk", v / speed, step) / np.diff(tables.times[finite])[:, None]
    return options[along.max(axis=0) <= speed * (1.0 + BRAKING_RTOL)]


def limited_least_risk(obstacle, x_hat, options, known=None) -> int:
    """Index of the option (k, d) a blocked cycle takes for an obstacle with limits
    (``obstacle.region`` and ``obstacle.collision``, ``core.region.LimitedObstacle``).

    1. An option outside both obstacles (a braking target ahead: ``braking_options``) is
       certified: the one of least collision risk (``fallback_risk``) among them.
    2. Else the option of least ``K + R``: its collision risk ``K`` (``fallback_risk``) plus
       its region risk ``R``, the Boole sum of the limits' tails maximised over the
       configuration times after t = 0 (``coarse_risk``; the t = 0 term is the same for every
       target). ``K + R`` bounds the probability of a collision or a limit violated at one
       instant (Boole), the event the selector's guarantee is about, so a fast robot that
       cannot brake within its limits still brakes when going on is riskier: its input then
       saturates, which the bound counts, rather than its collision risk being ignored.
    3. When even the least ``K + R`` is 1 or more (the bound says nothing, as at a very large
       noise), the least collision risk alone, as without limits.

    Ties go to the first (docs/method.md, "Limits and the trusted region"). ``known`` (k,)
    bool: options known inside the union (not tested again); None: none."""
    region = obstacle.region
    inside = np.zeros(options.shape[0], dtype=bool) if known is None else known.copy()
    test = np.flatnonzero(~inside)
    if test.size:
        inside[test] = obstacle.contains(x_hat, options[test])
    free = np.flatnonzero(~inside)
    if free.size:
        return int(free[least_risk(obstacle.collision, x_hat, options[free])[0]])
    limit_risk = region.coarse_max_risk(x_hat, options)
    best, below = least_risk(obstacle.collision, x_hat, options, limit_risk, below=1.0)
    if below:
        return best
    # Every option's bound is 1 or more: it says nothing. Rank by collision risk alone, as
    # without limits (ties to the first: the held target).
    return least_risk(obstacle.collision, x_hat, options)[0]


def fallback_options(candidates, last, here, count: int = FALLBACK_CANDIDATES) -> np.ndarray:
    """The targets (2 + m, d) the least-risk fallback weighs: the held target ``last`` (d,),
    the stop point ``here`` (d,), then the candidates (k, d) of ``fallback_indices``."""
    candidates = np.asarray(candidates, dtype=float).reshape(-1, np.size(here))
    return np.vstack([last, here, candidates[fallback_indices(candidates, here, count)]])


def fallback_indices(candidates, here, count: int = FALLBACK_CANDIDATES) -> np.ndarray:
    """Indices (m,) ascending of at most ``count`` of the candidates (k, d), the ones the
    least-risk fallback weighs (``fallback_options``): all of them when k ≤ count, else the
    ``count // 2`` nearest to ``here`` (d,) (Euclidean, ties to the earlier) and the rest
    spread evenly over the candidates, first and last included, so that a way out farther
    along (or back) stays weighed."""
    candidates = np.asarray(candidates, dtype=float).reshape(-1, np.size(here))
    k = candidates.shape[0]
    if k <= count:
        return np.arange(k)
    dist = np.linalg.norm(candidates - here[None, :], axis=1)
    nearest = np.argsort(dist, kind="stable")[: count // 2]
    spread = np.round(np.linspace(0, k - 1, count - nearest.size)).astype(int)
    return np.union1d(nearest, spread)


def fallback_risk(obstacle, x_hat, targets, offset=None) -> np.ndarray:
    """Risk (k,) of targets (k, d) inside the LQG-Obstacle: ``obstacle.risk`` maximised over
    the tabulated times ``t_j``, j ≥ 1 (docs/method.md §4, §5), exact for the targets that can
    have the least of it; for the others a lower bound that already exceeds that least.
    ``offset`` (k,): a per-target amount added to each risk before the least is sought (the
    limits' risk of ``limited_least_risk``); None: 0.

    The t = 0 entry is left out: ``μ(0, c) = C x̂`` and ``Σ_q(0)`` do not depend on the target,
    so it adds the same value to every target and, once the robot's present ellipsoid touches
    a wall, would tie them all; leaving it out keeps every strict order of the full maximum.
    Only the primitives within the culling reach of the targets' means can matter (beyond it
    ``D ≥ r_p`` at every time, or the half-space term is exactly 0.0). The Euclidean bracket
    ``d_E √λ_min(W) ≤ D ≤ d_E √λ_max(W)`` bounds each (time, target) risk; exact distances are
    computed only where the bounds leave the least maximum open, and, under the ellipsoid
    bound (whose risk is that of the least distance over the times and primitives), only for
    the (primitive, time) pairs whose bracket can hold that least distance.
    """
    targets = np.asarray(targets, dtype=float)
    k = targets.shape[0]
    offset = np.zeros(k) if offset is None else np.asarray(offset, dtype=float).reshape(k)
    if not hasattr(obstacle, "broadphase") or not hasattr(obstacle, "obstacles"):
        if hasattr(obstacle, "risk_bounds"):  # a world of moving obstacles
            return _least_risk_search(obstacle, x_hat, targets, offset)
        risk = np.asarray(obstacle.risk(x_hat, targets), dtype=float)  # a stand-in
        return (risk[1:].max(axis=0) if risk.shape[0] > 1 else risk.max(axis=0)) + offset
    idx = nearby_primitives(obstacle, x_hat, targets)
    if idx.size == 0:
        return offset.copy()
    means = obstacle.means(x_hat, targets)  # (J, k, d)
    late = slice(1, None) if means.shape[0] > 1 else slice(None)
    metric = obstacle.tables.metric
    coords = np.moveaxis(means[late], -1, 0)  # (d, J', k)
    grown = obstacle.obstacles
    d_e = np.array([grown[i].euclidean_distance_cm(coords) for i in idx])  # (S, J', k)
    d_e = np.maximum(d_e, 0.0)
    lo = obstacle.risk_of_distances(d_e * metric.sqrt_w_max[late][None, :, None])  # (J', k)
    hi = obstacle.risk_of_distances(d_e * metric.sqrt_w_min[late][None, :, None])
    out = lo.max(axis=0) + offset
    best = (hi.max(axis=0) + offset).min()  # the least maximum is at most this
    times = np.arange(means.shape[0])[late]
    # Branch and bound, in order of the lower bounds: stop once none can beat the best.
    for c in np.argsort(out, kind="stable"):
        if out[c] > best:
            break
        if obstacle.bound == "ellipsoid":
            # The risk is that of the least distance over the times and primitives: only the
            # (primitive, time) pairs whose bracket can hold it are computed exactly.
            lo_d = d_e[:, :, c] * metric.sqrt_w_min[late][None, :]
            hi_d = d_e[:, :, c] * metric.sqrt_w_max[late][None, :]
            keep = lo_d <= hi_d.min() * (1.0 + PRUNE_RTOL)
            t_keep = np.flatnonzero(keep.any(axis=0))
            p_keep = np.flatnonzero(keep.any(axis=1))
            exact = obstacle.mahalanobis_distances(
                means[late][t_keep][:, [c]], idx[p_keep], times=times[t_keep]
            )
        else:
            # (S, J', 1) exact distances to the nearby primitives, at the metric's times.
            exact = obstacle.mahalanobis_distances(means[:, [c]], idx)[:, late]
        out[c] = obstacle.risk_of_distances(exact)[:, 0].max() + offset[c]
        best = min(best, out[c])
    return out


#: Relative allowance on the Euclidean bracket's least upper distance in ``fallback_risk``
#: (a pair whose lower distance exceeds it cannot hold the least distance, round-off aside).
PRUNE_RTOL = 1e-9
#: Relative allowance on the upper end of a target's risk interval in ``least_risk`` (the
#: round-off of the sums it bounds).
SLACK_RTOL = 1e-9
#: ``least_risk`` builds the tests of a moving world when at most this many that matter are
#: not built yet (their bounds would cost more exact evaluations than they save).
BUILD_FEW = 2


def least_risk(obstacle, x_hat, targets, offset=None, below=None) -> tuple[int, bool]:
    """``(index, under)``: the target (k, d) of least ``fallback_risk`` (plus ``offset``
    (k,); ties to the first), and whether that least is below ``below`` (None: True).

    For a world of moving obstacles (``partial_risk``) the tests not built yet are not built
    to rank the targets: a target's risk lies in ``[r, (r + s)(1 + SLACK_RTOL)]``, ``r`` its
    risk without them and ``s`` a bound on what they add (``MovingWorldObstacle.
    partial_risk``), exact where ``s`` is 0 (when at most ``BUILD_FEW`` tests that matter
    are unbuilt, they are built and ``fallback_risk`` ranks). Branch and bound on those
    intervals, from the lower bounds without the unbuilt tests: the targets whose lower end
    lies above the least upper end cannot be the least; only when several can, or when the
    interval of the one left straddles ``below``, are their exact risks computed. The answer
    is that of the exact risks (docs/method.md §9, "Culling by reach")."""
    targets = np.asarray(targets, dtype=float)
    if not hasattr(obstacle, "partial_risk") or (
        obstacle.unbuilt_near(x_hat, targets) <= BUILD_FEW
    ):
        risk = fallback_risk(obstacle, x_hat, targets, offset)
        best = int(np.argmin(risk))
        return best, below is None or bool(risk[best] < below)
    k = targets.shape[0]
    offset = np.zeros(k) if offset is None else np.asarray(offset, dtype=float).reshape(k)
    lower, _ = obstacle.risk_bounds(x_hat, targets, upper=False, built_only=True)
    late = slice(1, None) if lower.shape[0] > 1 else slice(None)
    lo = lower[late].max(axis=0) + offset
    hi = np.full(k, np.inf)
    least = np.inf
    for c in np.argsort(lo, kind="stable"):
        if lo[c] > least:
            break
        risk, slack = obstacle.partial_risk(x_hat, targets[[c]])
        lo[c] = risk[late, 0].max() + offset[c]
        hi[c] = lo[c] if slack[0] == 0.0 else (lo[c] + slack[0]) * (1.0 + SLACK_RTOL)
        least = min(least, hi[c])
    refreshed = False
    while True:
        able = np.flatnonzero(lo <= least)  # the targets that can hold the least
        loose = able[hi[able] > lo[able]]
        best = int(able[int(np.argmin(lo[able]))])
        settled = below is None or hi[best] < below or lo[best] >= below
        if loose.size == 0 or (able.size == 1 and settled):
            return best, below is None or bool(lo[best] < below)
        c = int(loose[int(np.argmin(lo[loose]))])  # the loose one of least lower end first
        exact = np.asarray(obstacle.risk(x_hat, targets[[c]]), dtype=float)[late, 0].max()
        lo[c] = hi[c] = exact + offset[c]
        least = min(least, hi[c])
        if not refreshed:
            # That built the tests near c: the lower ends of the others rise with them.
            refreshed = True
            rest = loose[loose != c]
            if rest.size:
                lower, _ = obstacle.risk_bounds(x_hat, targets[rest], upper=False, built_only=True)
                lo[rest] = np.maximum(lo[rest], lower[late].max(axis=0) + offset[rest])


def _least_risk_search(obstacle, x_hat, targets, offset) -> np.ndarray:
    """``fallback_risk`` for an obstacle with ``risk_bounds`` and ``risk`` (a world of moving
    obstacles): branch and bound on the maximum over the times j ≥ 1 of the lower bounds,
    with the exact ``risk`` computed target by target in order of them, until none left can
    beat the least found: exact (``risk`` of that target) for the targets that can have the
    least, a lower bound above it for the others. (An upper bound would only stop the search
    sooner, never change its answer: the target whose upper bound is the least is reached
    before the search could stop, and its exact risk is below that bound.) ``offset`` (k,)
    is added to every target's risk, bounds and exact alike."""
    lower, _ = obstacle.risk_bounds(x_hat, targets, upper=False)
    late = slice(1, None) if lower.shape[0] > 1 else slice(None)
    out = lower[late].max(axis=0) + offset
    best = np.inf
    for c in np.argsort(out, kind="stable"):
        if out[c] > best:
            break
        risk = np.asarray(obstacle.risk(x_hat, targets[[c]]), dtype=float)[late, 0].max()
        out[c] = risk + offset[c]
        best = min(best, out[c])
    return out


def nearby_primitives(obstacle, x_hat, targets) -> np.ndarray:
    """Indices (ascending) of ``obstacle``'s primitives within its culling reach (the
    half-space one for ``bound="halfspace"`` or ``"exact"``) of the box around the means of
    ``targets`` (k, d) under ``x_hat`` (n,): the only ones that can put a target inside
    (docs/method.md §4, "Culling far primitives")."""
    means = obstacle.means(x_hat, targets)  # (J, k, d)
    lo, hi = means.min(axis=(0, 1)), means.max(axis=(0, 1))  # the box of every mean
    reach = obstacle.reach
    if obstacle.bound in ("halfspace", "exact"):
        radius = max(obstacle.radius, obstacle.halfspace_radius)
        reach = max(reach, reach * HALFSPACE_CULL_DISTANCE / radius) if radius > 0 else reach
    return obstacle.broadphase.query(lo, hi, reach)
