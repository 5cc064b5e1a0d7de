"""Guiding paths through free space: IRIS regions and a shortest path through them (GCS).

The LQG-Obstacle selector (van den Berg et al., ICRA 2012) picks its targets along a guiding
path; where that path passes closer to an obstacle than the robot's steady-state 1 − p ellipsoid
needs, the robot parks. ``plan_guiding_path`` plans a polyline that keeps ``radius + margin``
from every obstacle, with ``margin`` typically ``steady_state_margin(Σ(∞), p)`` plus some slack:

1. The obstacles are grown by ``radius + margin`` (plus a 0.1 mm pad for solver tolerances) and
   turned into Drake convex sets (boxes → ``HPolyhedron``, discs/spheres → ``Hyperellipsoid``).
2. A grid over the domain holds the clearance of every cell centre. Its connected components
   prove a margin infeasible (a path with clearance m passes through cells whose centres have
   clearance ≥ m − half the cell diagonal) and its breadth-first path from start to goal gives
   IRIS seeds inside the narrow passages (windows, gaps) that random samples rarely hit.
3. IRIS regions (``pydrake.geometry.optimization.Iris``) are seeded at the start, the goal and
   grid-path points not yet covered (lifted by Nelder–Mead to a local maximum of the clearance
   where the cells straddle a passage too narrow for their centres) until the start's and
   goal's regions connect; failing that, at random free points (seeded ``numpy`` generator)
   until they do or ``max_regions`` is reached.
4. ``GcsTrajectoryOptimization`` (order 1, path-length cost) finds the shortest path through the
   intersecting regions; its control points, near-collinear ones dropped, are the polyline.
5. A start or goal closer to an obstacle than the margin first leaves it (take-off; landing
   at the goal) along a straight segment on which no obstacle comes closer than it is at the
   point itself, until the clearance reaches the margin; the corridor between is planned from
   there with the full margin, so the ends' own clearance never caps it.
6. Each path's exact clearance is checked against the primitives themselves (signed distance
   minimised along each segment; it is convex along a line). If the requested margin cannot be
   kept (the grid's bound says so at once), the margin is bisected down to 1 mm, each attempt
   counting for the clearance its own corridor verifiably keeps, and the best path found is
   returned: a path that falls a hair short of the margin it was planned with keeps what it
   keeps, and a reachable goal is never refused.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from dataclasses import dataclass

import numpy as np
from pydrake.geometry.optimization import (
    GraphOfConvexSetsOptions,
    HPolyhedron,
    Hyperellipsoid,
    Iris,
    IrisOptions,
    Point,
)
from pydrake.planning import GcsTrajectoryOptimization
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order
from scipy.stats import chi2

from .core.geometry.shapes import Ball, Box
from .errors import ScenarioError

#: m, extra growth of the IRIS obstacles beyond radius + margin, so that solver tolerances
#: (~1e-6 m) never let the verified clearance fall below the margin.
_PAD = 1e-4
#: At most this many bisection steps on the margin when the requested one fails; they stop
#: once the bracket is narrower than ``_MARGIN_TOL`` (m).
_BISECT_STEPS = 12
_MARGIN_TOL = 1e-3
#: m, slack on a path's verified clearance against the margin it was planned with.
_VERIFY_TOL = 1e-6
#: Directions tried for a take-off or landing segment (besides the clearance's gradient), and
#: the longest such segment, in units of the clearance it has to gain.
_TAKE_OFF_DIRECTIONS = {2: 72, 3: 240}
_TAKE_OFF_REACH = 4.0
#: Near-collinear polyline points closer than this (m) to the chord of their neighbours go.
_COLLINEAR_TOL = 1e-6
#: The shortest-path search over the IRIS regions keeps the regions whose seed lies on a route
#: at most this factor longer than the shortest one (``_near_shortest``), at most
#: ``_GCS_MAX_REGIONS`` of them: GCS on every region of a densely overlapping set took ~6 s.
_DETOUR = 1.25
#: Lattice refinements of a lifted seed (``_lift``).
_LIFT_ROUNDS = 4
_GCS_MAX_REGIONS = 12
#: Golden-section iterations of the exact segment clearance (the interval shrinks 0.618^n).
_GOLDEN_ITERS = 48


@dataclass(frozen=True)
class PlannedPath:
    """A guiding path planned by ``plan_guiding_path``.

    ``points`` (w, d): polyline from the start to the goal (both exact), in m. Its first
    ``take_off`` segments (0 or 1) leave the start and its last ``landing`` segments (0 or 1)
    reach the goal when the start's or goal's own clearance is below the margin: along such a
    segment no obstacle comes closer than it is at the start (goal) or than the margin, so the
    clearance ramps from the point's own, ``start_clearance`` / ``goal_clearance`` (m), up to
    the margin. ``margin`` (m): clearance kept beyond the robot radius by the segments between
    (the corridor; the largest found if less than ``requested_margin``); ``full_margin``:
    ``margin >= requested_margin``. ``clearance`` (m): the least exact clearance of the
    corridor from the obstacles grown by the radius (at least ``margin``).
    ``tight_point`` (d,) and ``tight_obstacle`` (index into the obstacles): where the corridor
    is tightest and which obstacle makes it so (``None`` with the full margin; the obstacle is
    ``None`` too when a given domain's wall is what limits the margin).
    ``regions``: the number of convex free regions used. ``shaped``: the margin is kept
    only across each box face by the extent of the noise ellipse whose largest radius it is
    (``plan_guiding_path``'s ``margin_shape``); ``margin`` and the tight place are in those
    units, ``clearance`` stays the plain distance.
    """

    points: np.ndarray
    margin: float
    requested_margin: float
    full_margin: bool
    clearance: float
    tight_point: np.ndarray | None
    tight_obstacle: int | None
    regions: int
    take_off: int = 0
    landing: int = 0
    start_clearance: float = np.inf
    goal_clearance: float = np.inf
    shaped: bool = False

    def to_dict(self) -> dict:
        """JSON-ready summary: lists, floats, bools, ints and ``None`` (also for the infinite
        clearance of a world without obstacles)."""
        return {
            "points": np.asarray(self.points, dtype=float).tolist(),
            "margin": float(self.margin),
            "requested_margin": float(self.requested_margin),
            "full_margin": bool(self.full_margin),
            "clearance": _finite_or_none(self.clearance),
            "tight_point": (
                None if self.tight_point is None else np.asarray(self.tight_point).tolist()
            ),
            "tight_obstacle": None if self.tight_obstacle is None else int(self.tight_obstacle),
            "regions": int(self.regions),
            "take_off": int(self.take_off),
            "landing": int(self.landing),
            "start_clearance": _finite_or_none(self.start_clearance),
            "goal_clearance": _finite_or_none(self.goal_clearance),
            "shaped": bool(self.shaped),
        }


def _finite_or_none(value: float):
    return float(value) if np.isfinite(value) else None


def steady_state_margin(sigma_inf, p: float) -> float:
    """Radius (m) of the 1 − p contour of a (d, d) position covariance ``sigma_inf`` (m²).

    ``r_p · sqrt(λ_max(Σ))`` with ``r_p = sqrt(chi2.ppf(1 − p, d))``, and 0 for ``p = 1``: the
    least clearance a guiding path needs so that a robot resting on it at steady state keeps
    collision probability below ``p`` (van den Berg et al., ICRA 2012).
    """
    sigma = np.asarray(sigma_inf, dtype=float)
    if sigma.ndim != 2 or sigma.shape[0] != sigma.shape[1] or sigma.shape[0] < 1:
        raise ScenarioError(f"sigma_inf must be a square (d, d) matrix, got shape {sigma.shape}")
    if not np.all(np.isfinite(sigma)):
        raise ScenarioError("sigma_inf must be finite")
    p = float(p)
    if not 0.0 < p <= 1.0:
        raise ScenarioError(f"p must be in (0, 1], got {p!r}")
    if p == 1.0:
        return 0.0
    eig = np.linalg.eigvalsh(0.5 * (sigma + sigma.T))
    if eig[0] < -1e-12 * max(1.0, abs(eig[-1])):
        raise ScenarioError(f"sigma_inf must be positive semidefinite (eigenvalue {eig[0]:.3g})")
    return float(np.sqrt(chi2.ppf(1.0 - p, sigma.shape[0])) * np.sqrt(max(eig[-1], 0.0)))


@contextlib.contextmanager
def _quiet_drake():
    """Raise the ``drake`` logger to WARNING for the duration (GCS logs its rounding at INFO)."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(level)


def _fmt(point) -> str:
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(point, dtype=float)) + "]"


# --- exact clearances from the primitives --------------------------------------------------


def _distance_field(obstacles, d: int, *, exact: bool):
    """A function: points (n, d) → least signed distance (n,) to the ``obstacles``, vectorised
    over them (for the many single-point calls of ``_lift``). ``exact``: the exact signed
    distance; else the sharp one of a box, the largest of its per-axis distances, whose
    g-superlevel set is outside ``box.grown(g)`` with sharp corners."""
    balls = [o for o in obstacles if isinstance(o, Ball)]
    boxes = [o for o in obstacles if not isinstance(o, Ball)]
    bc = np.array([o.center for o in balls]).reshape(-1, d)
    br = np.array([o.radius for o in balls])
    xc = np.array([o.center for o in boxes]).reshape(-1, d)
    xh = np.array([o.half_size for o in boxes]).reshape(-1, d)
    xr = np.array([o.rotation for o in boxes]).reshape(-1, d, d)

    def field(points: np.ndarray) -> np.ndarray:
        out = np.full(len(points), np.inf)
        if len(balls):
            dist = np.linalg.norm(points[:, None] - bc, axis=-1) - br
            out = np.minimum(out, dist.min(axis=1))
        if len(boxes):
            ex = np.abs(np.einsum("nbd,bde->nbe", points[:, None] - xc, xr)) - xh
            if exact:
                outside = np.sqrt(np.sum(np.maximum(ex, 0.0) ** 2, axis=-1))
                box = np.where(np.all(ex <= 0, axis=-1), ex.max(axis=-1), outside)
            else:
                box = ex.max(axis=-1)
            out = np.minimum(out, box.min(axis=1))
        return out

    return field


def _domain_distance(domain, points: np.ndarray) -> np.ndarray:
    """Distance (...,) of ``points`` inside the box ``domain = (lo, hi)`` to its walls."""
    lo, hi = domain
    return np.min(np.minimum(points - lo, hi - points), axis=-1)


def clearance_of(point: np.ndarray, obstacles, radius: float) -> tuple[float, int]:
    """Exact clearance (m) of a robot of ``radius`` (m) at ``point`` (d,) from the workspace
    ``obstacles`` (not grown), and the index of the nearest one; ``(inf, -1)`` without
    obstacles."""
    point = np.asarray(point, dtype=float)
    dists = [float(o.signed_distance(point)) - radius for o in obstacles]
    if not dists:
        return np.inf, -1
    i = int(np.argmin(dists))
    return dists[i], i


def segment_clearance(obstacles, points: np.ndarray, radius: float):
    """Least exact clearance of the polyline ``points`` (w, d) from the obstacles grown by
    ``radius``: ``(clearance, pairs)`` with ``pairs`` a list of (value, point, index), one per
    segment and obstacle. The signed distance of a convex set is convex, so along a segment it
    is minimised exactly (balls) or by golden-section search (boxes, to 0.618^48 of the
    segment length, then the better of that point and the two ends)."""
    a, b = points[:-1], points[1:]
    ab = b - a
    n = len(a)
    pairs = []
    balls = [i for i, o in enumerate(obstacles) if isinstance(o, Ball)]
    boxes = [i for i, o in enumerate(obstacles) if not isinstance(o, Ball)]
    values = np.full((n, len(obstacles)), np.inf)
    where = np.zeros((n, len(obstacles), points.shape[1]))
    if balls:
        c = np.array([obstacles[i].center for i in balls])  # (B, d)
        r = np.array([obstacles[i].radius for i in balls])
        den = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)[:, None]
        t = np.clip(np.einsum("sbd,sd->sb", c[None] - a[:, None], ab) / den, 0.0, 1.0)
        pts = a[:, None] + t[..., None] * ab[:, None]
        values[:, balls] = np.linalg.norm(pts - c[None], axis=-1) - r - radius
        where[:, balls] = pts
    if boxes:
        c = np.array([obstacles[i].center for i in boxes])
        h = np.array([obstacles[i].half_size for i in boxes])
        rot = np.array([obstacles[i].rotation for i in boxes])

        def sd(t):  # (S, B) signed distance at parameters t (S, B)
            local = np.einsum("sbd,bde->sbe", a[:, None] + t[..., None] * ab[:, None] - c, rot)
            ex = np.abs(local) - h
            out = np.sqrt(np.sum(np.maximum(ex, 0.0) ** 2, axis=-1))
            return np.where(np.all(ex <= 0, axis=-1), np.max(ex, axis=-1), out)

        lo_t, hi_t = np.zeros((n, len(boxes))), np.ones((n, len(boxes)))
        ratio = (np.sqrt(5.0) - 1.0) / 2.0
        for _ in range(_GOLDEN_ITERS):
            m1 = hi_t - ratio * (hi_t - lo_t)
            m2 = lo_t + ratio * (hi_t - lo_t)
            left = sd(m1) <= sd(m2)
            hi_t = np.where(left, m2, hi_t)
            lo_t = np.where(left, lo_t, m1)
        cands = [np.zeros_like(lo_t), 0.5 * (lo_t + hi_t), np.ones_like(lo_t)]
        vals = np.stack([sd(t) for t in cands])  # (3, S, B)
        pick = np.argmin(vals, axis=0)
        t = np.choose(pick, cands)
        values[:, boxes] = np.min(vals, axis=0) - radius
        where[:, boxes] = a[:, None] + t[..., None] * ab[:, None]
    for s in range(n):
        for i in range(len(obstacles)):
            pairs.append((float(values[s, i]), where[s, i], i))
    clearance = float(values.min()) if values.size else np.inf
    return clearance, pairs


# --- the grid -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Grid:
    """Cell centres over the domain box and their clearances (sharp: from grown boxes)."""

    lo: np.ndarray
    step: np.ndarray
    shape: tuple
    exact: np.ndarray  # clearance (shape) from the exact grown obstacles
    sharp: np.ndarray  # clearance (shape) from the sharp-cornered grown obstacles

    @property
    def half_diagonal(self) -> float:
        return 0.5 * float(np.linalg.norm(self.step))

    def cell_of(self, point: np.ndarray) -> tuple:
        idx = np.floor((point - self.lo) / self.step).astype(int)
        return tuple(np.clip(idx, 0, np.array(self.shape) - 1))

    def center(self, flat: np.ndarray) -> np.ndarray:
        idx = np.stack(np.unravel_index(flat, self.shape), axis=-1)
        return self.lo + (idx + 0.5) * self.step


def _make_grid(obstacles, lo, hi, radius, user_domain, max_cells: int, weights=None) -> _Grid:
    """The grid; with ``weights`` (``_axis_weights``) its sharp clearance of a box is in
    margin units (``_margin_field``)."""
    d = lo.size
    extent = hi - lo
    cell = (np.prod(extent) / max_cells) ** (1.0 / d)
    shape = tuple(int(n) for n in np.maximum(np.ceil(extent / cell), 2))
    step = extent / np.array(shape)
    axes = [lo[k] + (np.arange(shape[k]) + 0.5) * step[k] for k in range(d)]

    def along(k, values):  # a 1-D array along axis k, broadcastable over the grid
        return values.reshape([-1 if a == k else 1 for a in range(d)])

    exact = np.full(shape, np.inf)
    sharp = np.full(shape, np.inf)
    full_pts = None
    for i, obs in enumerate(obstacles):
        if isinstance(obs, Ball):
            sq = sum(along(k, (axes[k] - obs.center[k]) ** 2) for k in range(d))
            dist = np.sqrt(sq) - obs.radius
            np.minimum(exact, dist, out=exact)
            np.minimum(sharp, dist, out=sharp)
            continue
        if np.array_equal(obs.rotation, np.eye(d)):  # separable: 1-D excess per axis
            ex = [along(k, np.abs(axes[k] - obs.center[k]) - obs.half_size[k]) for k in range(d)]
            top = ex[0]
            for e in ex[1:]:
                top = np.maximum(top, e)
            out = np.sqrt(sum(np.maximum(e, 0.0) ** 2 for e in ex))
        else:
            if full_pts is None:
                full_pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
            ex = np.abs(obs.to_box_frame(full_pts)) - obs.half_size
            top = np.max(ex, axis=-1)
            out = np.sqrt(np.sum(np.maximum(ex, 0.0) ** 2, axis=-1))
            ex = [ex[..., k] for k in range(d)]
        np.minimum(exact, np.where(top > 0, out, top), out=exact)
        if weights is not None:  # max_k (ex_k - radius) / w_k, stored beyond the radius
            w = weights[i]
            top = functools.reduce(np.maximum, [(e - radius) / w[k] for k, e in enumerate(ex)])
            top = top + radius
        np.minimum(sharp, top, out=sharp)
    if user_domain:
        wall = np.full(shape, np.inf)
        for k in range(d):
            wall = np.minimum(wall, along(k, np.minimum(axes[k] - lo[k], hi[k] - axes[k])))
        np.minimum(exact, wall, out=exact)
        np.minimum(sharp, wall, out=sharp)
    return _Grid(lo, step, shape, exact - radius, sharp - radius)


def _grid_connected(field, threshold, ends, full: bool, zone=None) -> bool:
    """Whether the two end cells connect through cells with ``field >= threshold`` (or in
    the boolean mask ``zone``)."""
    mask = field >= threshold
    if zone is not None:
        mask |= zone
    for e in ends:
        mask[e] = True
    structure = ndimage.generate_binary_structure(field.ndim, field.ndim if full else 1)
    labels, _ = ndimage.label(mask, structure=structure)
    return labels[ends[0]] == labels[ends[1]]


def _grid_path(grid: _Grid, threshold: float, ends, zone=None) -> np.ndarray | None:
    """Cell centres (n, d) of a breadth-first path (face neighbours) from ``ends[0]`` to
    ``ends[1]`` through cells with sharp clearance > ``threshold`` (or in the boolean mask
    ``zone``); ``None`` if there is none."""
    mask = grid.sharp > threshold
    if zone is not None:
        mask |= zone
    for e in ends:
        mask[e] = True
    free = np.flatnonzero(mask.reshape(-1))
    node = np.full(mask.size, -1)
    node[free] = np.arange(free.size)
    rows, cols = [], []
    strides = np.array([int(np.prod(grid.shape[k + 1 :])) for k in range(len(grid.shape))])
    idx = np.stack(np.unravel_index(free, grid.shape), axis=-1)
    for k in range(len(grid.shape)):
        ok = idx[:, k] + 1 < grid.shape[k]
        nb = node[free[ok] + strides[k]]
        keep = nb >= 0
        rows.append(node[free[ok]][keep])
        cols.append(nb[keep])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(free.size, free.size)).tocsr()
    s = node[np.ravel_multi_index(ends[0], grid.shape)]
    g = node[np.ravel_multi_index(ends[1], grid.shape)]
    _, pred = breadth_first_order(graph, s, directed=False, return_predecessors=True)
    if g != s and pred[g] < 0:
        return None
    chain = [g]
    while chain[-1] != s:
        chain.append(pred[chain[-1]])
    return grid.center(free[np.array(chain[::-1])])


def _grid_bottleneck(field, ends, hi: float, tol: float, full: bool = False, zone=None) -> float:
    """Largest threshold t <= ``hi`` (to ``tol``) at which the end cells still connect through
    cells with ``field >= t`` or in ``zone`` (face neighbours, or all with ``full``); -inf if
    never."""
    lo = float(np.min(field))
    if not _grid_connected(field, lo, ends, full, zone):
        return -np.inf
    if _grid_connected(field, hi, ends, full, zone):
        return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _grid_connected(field, mid, ends, full, zone):
            lo = mid
        else:
            hi = mid
    return lo


# --- one planning attempt at a fixed margin -----------------------------------------------


def _convex_sets(obstacles, grow: float, m: float = 0.0, weights=None):
    """Drake convex sets of the obstacles grown by ``grow`` (sharp-cornered boxes), and by
    ``m`` more (m), times each box axis's weight with ``weights`` (``_axis_weights``)."""
    sets = []
    for i, obs in enumerate(obstacles):
        extra = m if weights is None or weights[i] is None else m * weights[i]
        if isinstance(obs, Box):
            # |Rᵀ(x − c)| <= h + g, the same set as HPolyhedron(VPolytope(corners)), exactly.
            R, h = obs.rotation, obs.half_size + grow + extra
            A = np.vstack([R.T, -R.T])
            b = np.concatenate([h + R.T @ obs.center, h - R.T @ obs.center])
            sets.append(HPolyhedron(A, b))
        else:
            sets.append(Hyperellipsoid.MakeHypersphere(obs.radius + grow + m, obs.center))
    return sets


def _axis_weights(obstacles, shape) -> list | None:
    """Per obstacle, the margin's fraction (d,) along each box axis, ``√(rₖᵀ S rₖ / λ_max)``
    for the (d, d) ``shape`` S (the extent of its ellipse across the face of normal rₖ); 1 for
    a ball (its largest, in every direction); ``None`` without a shape."""
    if shape is None:
        return None
    top = float(np.linalg.eigvalsh(shape)[-1])
    out = []
    for obs in obstacles:
        if isinstance(obs, Box):
            R = obs.rotation
            w = np.sqrt(np.clip(np.diag(R.T @ shape @ R) / top, 0.0, 1.0))
            out.append(np.maximum(w, 1e-6))
        else:
            out.append(None)
    return out


def _margin_field(obstacles, d: int, weights):
    """A function ``(points (n, d), off)`` → least sharp clearance (n,) beyond ``off`` (m) in
    margin units: a ball's distance, a box's ``max_k (|lₖ| − hₖ − off) / wₖ`` (``weights``),
    so that the points of value ≥ m lie outside every obstacle grown as ``_convex_sets``."""
    balls = [o for o in obstacles if isinstance(o, Ball)]
    boxes = [(o, weights[i]) for i, o in enumerate(obstacles) if not isinstance(o, Ball)]
    bc = np.array([o.center for o in balls]).reshape(-1, d)
    br = np.array([o.radius for o in balls])
    xc = np.array([o.center for o, _ in boxes]).reshape(-1, d)
    xh = np.array([o.half_size for o, _ in boxes]).reshape(-1, d)
    xr = np.array([o.rotation for o, _ in boxes]).reshape(-1, d, d)
    xw = np.array([w for _, w in boxes]).reshape(-1, d)

    def field(points: np.ndarray, off: float) -> np.ndarray:
        out = np.full(len(points), np.inf)
        if len(balls):
            dist = np.linalg.norm(points[:, None] - bc, axis=-1) - br - off
            out = np.minimum(out, dist.min(axis=1))
        if len(boxes):
            local = np.abs(np.einsum("nbd,bde->nbe", points[:, None] - xc, xr))
            out = np.minimum(out, ((local - xh - off) / xw).max(axis=-1).min(axis=1))
        return out

    return field


def shaped_segment_clearance(obstacles, weights, points: np.ndarray, off: float):
    """Per segment of the polyline ``points`` (w, d) and obstacle, the least of that
    obstacle's ``_margin_field`` (beyond ``off`` m) along the segment: ``(least, pairs)``, as
    ``segment_clearance``. Each obstacle's field is convex along a line (a max of convex
    functions), minimised by golden-section search to 0.618^48 of the segment."""
    a, b = points[:-1], points[1:]
    ab = b - a
    d = points.shape[1]
    fields = [_margin_field([o], d, [w]) for o, w in zip(obstacles, weights, strict=True)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    pairs, least = [], np.inf
    for s in range(len(a)):
        for i, f in enumerate(fields):

            def at(t, s=s, f=f):
                return float(f((a[s] + t * ab[s])[None], off)[0])

            lo_t, hi_t = 0.0, 1.0
            for _ in range(_GOLDEN_ITERS):
                m1, m2 = hi_t - ratio * (hi_t - lo_t), lo_t + ratio * (hi_t - lo_t)
                if at(m1) <= at(m2):
                    hi_t = m2
                else:
                    lo_t = m1
            t = min((0.0, 0.5 * (lo_t + hi_t), 1.0), key=at)
            value = at(t)
            pairs.append((value, a[s] + t * ab[s], i))
            least = min(least, value)
    return least, pairs


def _covered(regions_ab, points: np.ndarray) -> np.ndarray:
    """Boolean (n,): which ``points`` (n, d) lie in some region (given as (A, b) pairs)."""
    out = np.zeros(len(points), dtype=bool)
    for A, b in regions_ab:
        out |= np.all(points @ A.T <= b + 1e-9, axis=-1)
    return out


def _near_shortest(seeds: np.ndarray, edges, start, goal, a: list, b: list) -> list[int]:
    """Regions (indices into ``seeds`` (n, d), each region's seed point) on near-shortest
    routes from ``start`` to ``goal`` through the overlap graph ``edges``: a route enters at a
    region of ``a`` (containing the start), moves seed to seed along overlaps and leaves at a
    region of ``b``; its length is the polyline's. Kept: every region v with ``d(start, v) +
    d(v, goal) ≤ _DETOUR`` × the shortest route (Dijkstra both ways), best first, at most
    ``_GCS_MAX_REGIONS``, always including one shortest route's regions."""
    import heapq

    n = len(seeds)
    adj = [[] for _ in range(n)]
    for i, j in edges:
        w = float(np.linalg.norm(seeds[i] - seeds[j]))
        adj[i].append((j, w))
        adj[j].append((i, w))

    def dijkstra(ends, point):
        dist, prev = np.full(n, np.inf), np.full(n, -1)
        heap = []
        for i in ends:
            dist[i] = float(np.linalg.norm(seeds[i] - point))
            heap.append((dist[i], i))
        heapq.heapify(heap)
        while heap:
            du, u = heapq.heappop(heap)
            if du > dist[u]:
                continue
            for v, w in adj[u]:
                if du + w < dist[v]:
                    dist[v], prev[v] = du + w, u
                    heapq.heappush(heap, (du + w, v))
        return dist, prev

    from_start, prev = dijkstra(a, start)
    to_goal, prev_goal = dijkstra(b, goal)
    through = from_start + to_goal
    best = int(np.argmin(through))
    route = []
    v = best
    while v >= 0:  # the shortest route's regions, back from its best meeting point
        route.append(v)
        v = int(prev[v])
    # ... and on to the goal along the goal-side tree.
    v = int(prev_goal[best])
    while v >= 0:
        route.append(v)
        v = int(prev_goal[v])
    order = np.argsort(through, kind="stable")
    near = [int(i) for i in order if through[i] <= _DETOUR * through[best]]
    keep = list(dict.fromkeys(route))
    for i in near:
        if len(keep) >= max(_GCS_MAX_REGIONS, len(route)):
            break
        if i not in keep:
            keep.append(i)
    return sorted(keep)


def _components_connected(n: int, edges, a: list, b: list) -> bool:
    adj = [[] for _ in range(n)]
    for i, j in edges:
        adj[i].append(j)
        adj[j].append(i)
    seen, stack = set(a), list(a)
    while stack:
        for j in adj[stack.pop()]:
            if j not in seen:
                seen.add(j)
                stack.append(j)
    return any(j in seen for j in b)


@dataclass(frozen=True)
class _Failure:
    """A failed attempt; ``where`` (d,) is a seed that could not be lifted into free space."""

    where: np.ndarray | None


def _lift(clearance_at, point: np.ndarray, step: np.ndarray) -> np.ndarray:
    """A local maximiser (d,) of ``clearance_at`` near ``point``: the best of a 9-point-per-axis
    lattice of ±2 grid steps ``step`` (d,) about it, then of lattices a quarter as wide about
    each best in turn (``_LIFT_ROUNDS`` in all, so the last spacing is ``step / 4^(rounds−1)
    / 2``); each lattice is one vectorised call of ``clearance_at``. Returns ``point`` itself
    when nothing beats it."""
    offsets = np.linspace(-1.0, 1.0, 9)
    lattice = np.stack(np.meshgrid(*([offsets] * point.size), indexing="ij"), -1)
    lattice = lattice.reshape(-1, point.size)
    best, best_value = point, float(clearance_at(point[None])[0])
    half_width = 2.0 * np.asarray(step, dtype=float)
    for _ in range(_LIFT_ROUNDS):
        candidates = best + lattice * half_width
        values = clearance_at(candidates)
        k = int(np.argmax(values))
        if values[k] > best_value:
            best, best_value = candidates[k], float(values[k])
        half_width = half_width / 4.0
    return best


class _RegionSet:
    """The IRIS regions of one attempt: each seeded at a point of free space among the grown
    obstacles ``sets`` inside the box ``domain``, with their seeds, their overlaps (``edges``)
    and which of them contain the ``start`` and the ``goal``."""

    def __init__(self, sets, domain, start, goal):
        self.sets, self.domain, self.start, self.goal = sets, domain, start, goal
        self.options = IrisOptions()
        self.options.iteration_limit = 4
        self.options.relative_termination_threshold = 0.02
        self.options.require_sample_point_is_contained = True
        self.regions, self.ab, self.seeds, self.edges = [], [], [], []
        self.at_start, self.at_goal = [], []

    def __len__(self) -> int:
        return len(self.regions)

    def add(self, seed) -> bool:
        """Grow a region from ``seed`` (d,); False when IRIS fails there."""
        try:
            region = Iris(self.sets, seed, self.domain, self.options)
        except RuntimeError:
            return False
        n = len(self.regions)
        self.edges.extend((i, n) for i in range(n) if self.regions[i].IntersectsWith(region))
        self.regions.append(region)
        A, b = region.A(), region.b()
        self.ab.append((A, b))
        self.seeds.append(np.asarray(seed, dtype=float))
        for point, found in ((self.start, self.at_start), (self.goal, self.at_goal)):
            if np.all(A @ point <= b + 1e-9):
                found.append(n)
        return True

    def connected(self) -> bool:
        """Whether a chain of overlapping regions joins the start's and the goal's."""
        return _components_connected(len(self), self.edges, self.at_start, self.at_goal)


def _attempt(ctx, m: float, random_fallback: bool):
    """Plan at margin ``m``: ``(points, n_regions)``, or a ``_Failure``."""
    obstacles, start, goal, radius = ctx["obstacles"], ctx["start"], ctx["goal"], ctx["radius"]
    pad, weights, sharp = ctx["pad"], ctx["weights"], ctx["sharp"]
    grow = radius + m + pad
    lo, hi = ctx["lo"], ctx["hi"]
    if ctx["user_domain"]:
        lo, hi = lo + grow, hi - grow
        if np.any(lo >= hi):
            return _Failure(None)
    if weights is None:
        sets = _convex_sets(obstacles, grow)
    else:  # boxes grown by radius + pad, and m along each axis's weight
        sets = _convex_sets(obstacles, radius + pad, m, weights)

    def clearance_at(points):  # sharp clearance (n,) beyond radius + m + pad, domain included
        if weights is not None:
            inner = ctx["shaped"](points, radius + pad) - m
            return np.minimum(inner, _domain_distance((lo, hi), points))
        return np.minimum(sharp(points) - grow, _domain_distance((lo, hi), points))

    rs = _RegionSet(sets, HPolyhedron.MakeBox(lo, hi), start, goal)
    if not (rs.add(start) and rs.add(goal)):
        return _Failure(None)
    failure = _seed_along_grid(ctx, rs, m, clearance_at, random_fallback)
    if failure is not None:
        return failure
    rng = np.random.default_rng(ctx["seed"])
    tries = 0
    while not rs.connected():
        if len(rs) >= ctx["max_regions"] or tries > 50 * ctx["max_regions"]:
            return _Failure(None)
        tries += 1
        samples = rng.uniform(lo, hi, size=(256, start.size))
        samples = samples[(clearance_at(samples) > 1e-9) & ~_covered(rs.ab, samples)]
        if samples.size:
            rs.add(samples[0])
    keep = _near_shortest(np.array(rs.seeds), rs.edges, start, goal, rs.at_start, rs.at_goal)
    points = _shortest_path(rs.regions, rs.edges, keep, start, goal)
    return _Failure(None) if points is None else (points, len(rs))


def _seed_along_grid(ctx, rs: _RegionSet, m: float, clearance_at, random_fallback: bool):
    """Seed regions of ``rs`` along the shortest grid path through cells free at the margin
    ``m``; above the widest grid path's clearance, along that path with its points lifted to
    a local maximum of ``clearance_at`` (the centre of a window the cells straddle). Returns a
    ``_Failure`` (without ``random_fallback``) or ``None`` to go on."""
    slack = ctx["widest"] - m - ctx["pad"]
    threshold = m + ctx["pad"] if slack > 0 else ctx["widest"] - 1e-9
    path = _grid_path(ctx["grid"], threshold, ctx["ends"]) if np.isfinite(threshold) else None
    if path is None:
        return None if random_fallback else _Failure(None)
    k = 0
    while not rs.connected() and len(rs) < ctx["max_regions"]:
        uncovered = np.flatnonzero(~_covered(rs.ab, path[k:]))
        if uncovered.size == 0:
            break
        k += int(uncovered[0])
        seed = path[k]
        k += 1
        if not clearance_at(seed[None])[0] > 1e-9:
            if k == 1 or k == len(path):  # the start's or goal's cell: seeded already
                continue
            seed = _lift(clearance_at, seed, ctx["grid"].step)
            if not clearance_at(seed[None])[0] > 1e-9:
                if not random_fallback:
                    return _Failure(seed)
                continue
            if _covered(rs.ab, seed[None])[0]:
                continue
        rs.add(seed)
    return None


def _shortest_path(regions, edges, keep: list, start, goal) -> np.ndarray | None:
    """The shortest polyline (w, d) from ``start`` to ``goal`` through the IRIS ``regions``
    of ``keep`` (indices) and their overlaps ``edges`` (GCS, order 1, path-length cost), near
    collinear points dropped; ``None`` when GCS fails."""
    d = start.size
    index = {r: k for k, r in enumerate(keep)}
    kept = [(index[i], index[j]) for i, j in edges if i in index and j in index]
    gcs = GcsTrajectoryOptimization(d)
    both = kept + [(j, i) for i, j in kept]
    main = gcs.AddRegions([regions[i] for i in keep], both, order=1)
    src = gcs.AddRegions([Point(start)], order=0)
    dst = gcs.AddRegions([Point(goal)], order=0)
    gcs.AddEdges(src, main)
    gcs.AddEdges(main, dst)
    gcs.AddPathLengthCost()
    opts = GraphOfConvexSetsOptions()
    opts.max_rounded_paths = 5
    traj, result = gcs.SolvePath(src, dst, opts)
    if not result.is_success():
        return None
    pts = [start]
    for i in range(traj.get_number_of_segments()):
        cp = np.asarray(traj.segment(i).control_points()).T
        pts.extend(cp)
    pts.append(goal)
    return _simplify(np.array(pts), start, goal)


def _simplify(points: np.ndarray, start, goal) -> np.ndarray:
    """Drop repeated and near-collinear points; the ends become exactly ``start``, ``goal``."""
    points = points.copy()
    points[0], points[-1] = start, goal
    keep = [points[0]]
    for k in range(1, len(points) - 1):
        a, p, b = keep[-1], points[k], points[k + 1]
        ab = b - a
        den = float(ab @ ab)
        t = 0.0 if den == 0.0 else np.clip(float((p - a) @ ab) / den, 0.0, 1.0)
        if np.linalg.norm(a + t * ab - p) > _COLLINEAR_TOL:
            keep.append(p)
    keep.append(points[-1])
    return np.array(keep)


# --- the planner --------------------------------------------------------------------------


def _check_obstacles(obstacles, d: int) -> list:
    out = list(obstacles)
    for i, obs in enumerate(out):
        if not isinstance(obs, (Ball, Box)):
            raise ScenarioError(f"obstacles[{i}] is a {type(obs).__name__}, not a Ball or Box")
        if obs.dim != d:
            raise ScenarioError(f"obstacles[{i}] is {obs.dim}-D but the start is {d}-D")
    return out


def _point(value, name: str, d: int | None = None) -> np.ndarray:
    try:
        vec = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{name} must be a list of numbers, got {value!r}") from exc
    if vec.size not in (2, 3) or (d is not None and vec.size != d):
        raise ScenarioError(f"{name} must have {d or '2 or 3'} entries, got {vec.size}")
    if not np.all(np.isfinite(vec)):
        raise ScenarioError(f"{name} must be finite, got {vec.tolist()}")
    return vec


def _bounds(obstacles, start, goal):
    lo, hi = np.minimum(start, goal), np.maximum(start, goal)
    for obs in obstacles:
        half = obs.radius if isinstance(obs, Ball) else np.abs(obs.rotation) @ obs.half_size
        lo, hi = np.minimum(lo, obs.center - half), np.maximum(hi, obs.center + half)
    return lo, hi


def _directions(d: int, n: int) -> np.ndarray:
    """``n`` unit vectors (n, d) spread evenly over the circle (d = 2) or the sphere (a
    Fibonacci lattice, d = 3)."""
    if d == 2:
        angle = 2.0 * np.pi * np.arange(n) / n
        return np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + np.sqrt(5.0)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _ramps_up(ctx, point: np.ndarray, far: np.ndarray, target: float) -> bool:
    """Whether along the segment ``point`` → ``far`` no obstacle (and no wall of a given
    domain) comes closer, beyond the radius, than the smaller of its clearance at ``point``
    and ``target`` (m): the clearance ramps from ``point``'s own up to ``target``. Exact: a
    convex set's distance is convex along a line (``segment_clearance``)."""
    obstacles, radius, weights = ctx["obstacles"], ctx["radius"], ctx["weights"]
    if obstacles and weights is None:
        _, pairs = segment_clearance(obstacles, np.array([point, far]), radius)
        for value, _, i in pairs:
            own = float(obstacles[i].signed_distance(point)) - radius
            if value < min(own, target) - 1e-9:
                return False
    elif obstacles:  # in margin units
        _, pairs = shaped_segment_clearance(obstacles, weights, np.array([point, far]), radius)
        d = point.size
        for value, _, i in pairs:
            own = float(_margin_field([obstacles[i]], d, [weights[i]])(point[None], radius)[0])
            if value < min(own, target) - 1e-9:
                return False
    if ctx["user_domain"]:  # each wall's distance is linear along the segment
        lo, hi = ctx["lo"], ctx["hi"]
        for a, b in ((point - lo, far - lo), (hi - point, hi - far)):
            if np.any(b - radius < np.minimum(a - radius, target) - 1e-9):
                return False
    return True


def _take_off(ctx, point: np.ndarray, target: float) -> np.ndarray | None:
    """The far end (d,) of the shortest straight segment found from ``point`` to a point of
    sharp clearance ``target`` (m beyond the radius; walls of a given domain included) along
    which the clearance ramps up (``_ramps_up``): rays along the clearance's gradient and
    ``_TAKE_OFF_DIRECTIONS`` even directions, sampled every 1/8 of the clearance to gain, up
    to ``_TAKE_OFF_REACH`` times it. ``point`` itself when it is that clear already; ``None``
    when no ray gets there."""
    clear = ctx["clear"]
    own = float(clear(point[None])[0])
    if own >= target:
        return point
    d = point.size
    exact, eps = ctx["exact"], 1e-6
    grad = np.array(
        [
            float(exact((point + eps * e)[None])[0] - exact((point - eps * e)[None])[0])
            for e in np.eye(d)
        ]
    )
    dirs = _directions(d, _TAKE_OFF_DIRECTIONS[d])
    if np.linalg.norm(grad) > 0:
        dirs = np.vstack([grad / np.linalg.norm(grad), dirs])
    rise = target - own
    steps = rise / 8.0 * np.arange(1, int(8 * _TAKE_OFF_REACH) + 1)
    pts = point + dirs[:, None, :] * steps[None, :, None]  # (D, K, d)
    ok = (clear(pts.reshape(-1, d)) >= target).reshape(len(dirs), len(steps))
    reach = np.where(ok.any(axis=1), ok.argmax(axis=1), len(steps))
    for j in np.argsort(reach, kind="stable")[:24]:
        if reach[j] == len(steps):
            break
        far = pts[j, reach[j]]
        if _ramps_up(ctx, point, far, target):
            return far
    return None


def _plan_at(ctx, m: float, random_fallback: bool):
    """Plan at margin ``m``: ``(points, n_regions, take_off, landing)`` with the take-off and
    landing segments (0 or 1 each) that lift the start and goal to clearance ``m`` first, or
    a ``_Failure``."""
    start, goal, grid = ctx["start"], ctx["goal"], ctx["grid"]
    target = m + 2.0 * ctx["pad"]
    lifted = []
    for point in (start, goal):
        far = _take_off(ctx, point, target)
        if far is None:
            return _Failure(point)
        lifted.append(far)
    s1, g1 = lifted
    ends = (grid.cell_of(s1), grid.cell_of(g1))
    widest = _grid_bottleneck(grid.sharp, ends, m + 1.0, tol=1e-3)  # between the lifted ends
    sub = dict(ctx, start=s1, goal=g1, ends=ends, widest=widest)
    res = _attempt(sub, m, random_fallback)
    if isinstance(res, _Failure):
        return res
    corridor, n_regions = res
    up, down = int(s1 is not start), int(g1 is not goal)
    points = np.vstack([[start]] * up + [corridor] + [[goal]] * down)
    return points, n_regions, up, down


def _corridor(points: np.ndarray, up: int, down: int) -> np.ndarray:
    """The polyline ``points`` without its take-off and landing segments."""
    return points[up : len(points) - down]


def _kept(ctx, corridor: np.ndarray) -> float:
    """The margin (m) the polyline ``corridor`` keeps: its least exact clearance, or with a
    margin shape its least ``_margin_field``; inf without obstacles."""
    obstacles, radius, weights = ctx["obstacles"], ctx["radius"], ctx["weights"]
    if not obstacles:
        return np.inf
    if weights is None:
        return segment_clearance(obstacles, corridor, radius)[0]
    return shaped_segment_clearance(obstacles, weights, corridor, radius)[0]


def _search(ctx, margin: float, first: float):
    """The path that keeps the largest margin found, at most ``margin`` (m): the first
    attempt at ``first``, then a bisection on the margin, each attempt's own verified corridor
    clearance counting (a path planned at m but a hair below it keeps what it keeps). Returns
    ``(kept, points, n_regions, take_off, landing, failures)``, ``points`` ``None`` if no
    attempt succeeded."""
    failures = []
    best = [0.0, None, 0, 0, 0]

    def run(m: float, random_fallback: bool = False) -> float | None:
        res = _plan_at(ctx, m, random_fallback)
        if isinstance(res, _Failure):
            failures.append((m, res.where))
            return None
        points, n_regions, up, down = res
        c = _kept(ctx, _corridor(points, up, down))
        kept = m if c >= m - _VERIFY_TOL else min(margin, c)
        if kept < m:
            failures.append((m, None))
        if kept >= 0.0 and (best[1] is None or kept > best[0]):
            best[:] = [kept, points, n_regions, up, down]
        return kept

    with _quiet_drake():
        kept = run(first) if first >= 0.0 else None
        if kept is None or kept < first:
            lo_m, hi_m = max(kept or 0.0, 0.0), max(first, 0.0)
            cells = min(first, ctx["widest"] - 2 * ctx["pad"])  # a margin the cells carry
            if lo_m < cells < first and (k := run(cells)) is not None:
                lo_m = max(lo_m, k)
                if k < cells:
                    hi_m = cells
            for _ in range(_BISECT_STEPS):
                if hi_m - lo_m <= _MARGIN_TOL:
                    break
                mid = 0.5 * (lo_m + hi_m)
                k = run(mid)
                if k is not None:
                    lo_m = max(lo_m, k)
                if k is None or k < mid:
                    hi_m = mid
            if best[1] is None:
                run(0.0, random_fallback=True)
    return (*best, failures)


def plan_guiding_path(
    obstacles,
    start,
    goal,
    *,
    radius: float,
    margin: float,
    domain: tuple[np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
    max_regions: int = 64,
    margin_shape=None,
) -> PlannedPath:
    """Plan a polyline from ``start`` (d,) to ``goal`` (d,) (m; d = 2 or 3) that keeps
    ``radius + margin`` (m) from every obstacle in ``obstacles`` (``Disc``/``Sphere``/``Box``).

    ``domain = (lo, hi)`` (d,) each: the free workspace box (the robot keeps ``radius +
    margin`` from its walls too); by default the obstacles', start's and goal's bounding box
    padded by ``radius + margin + 1`` m (open space). ``seed`` seeds the free-point sampler;
    at most ``max_regions`` IRIS regions per attempt. If no path keeps ``margin``, the largest
    margin that works is returned with ``full_margin`` False (see ``PlannedPath``). Raises
    ``ScenarioError`` if the start or goal is inside an obstacle or no collision-free path
    exists even at margin 0.

    ``margin_shape`` (d, d), positive semidefinite and not isotropic (e.g. the steady-state
    position covariance Σ_q(∞), m²): when no path keeps ``margin`` in every direction, the
    path is planned again keeping only the extent of the ellipse of that shape whose largest
    radius is ``margin`` across each box face (``margin · √(nᵀ S n / λ_max(S))`` for the face
    normal n; the full ``margin`` from a ball), and that plan is returned if it keeps more of
    it (``PlannedPath.shaped``; its ``margin`` is then that ellipse's largest radius).
    """
    start = _point(start, "start")
    d = start.size
    goal = _point(goal, "goal", d)
    obstacles = _check_obstacles(obstacles, d)
    radius, margin = _check_sizes(radius, margin, max_regions)
    shape = _check_shape(margin_shape, d)
    args = (obstacles, start, goal, radius, margin, domain, int(seed), int(max_regions))
    plan = _plan(*args, None)
    if plan.full_margin or shape is None:
        return plan
    shaped = _plan(*args, _axis_weights(obstacles, shape))
    return shaped if shaped.margin > plan.margin else plan


def _plan(obstacles, start, goal, radius, margin, domain, seed, max_regions, weights):
    """``plan_guiding_path`` with checked arguments; ``weights``: ``_axis_weights`` or
    ``None`` (the margin in every direction)."""
    d = start.size
    lo, hi, user_domain = _workspace(domain, obstacles, start, goal, radius + margin + 1.0)
    end_clear = [
        _end_clearance(obstacles, label, point, radius, (lo, hi) if user_domain else None)
        for label, point in (("start", start), ("goal", goal))
    ]
    no_path = ScenarioError(
        f"no collision-free guiding path from {_fmt(start)} to {_fmt(goal)} for a robot of "
        f"radius {radius:g} m"
    )
    max_cells = 40_000 if d == 2 else 150_000
    grid = _make_grid(obstacles, lo, hi, radius, user_domain, max_cells, weights)
    ends = (grid.cell_of(start), grid.cell_of(goal))
    # Proof: a path with clearance >= 0 visits (8/26-neighbour) cells whose centres have exact
    # clearance >= -half diagonal; none connecting the end cells means there is no path.
    if not _grid_connected(grid.exact, -grid.half_diagonal, ends, full=True):
        raise no_path

    pad = min(_PAD, 0.25 * min(c for c, _, _ in end_clear))  # a close start still gets one
    # The take-off and landing segments may pass cells below the margin near the ends: the
    # grid's bounds leave those cells out of the question.
    reach = [_TAKE_OFF_REACH * max(0.0, margin + 2 * pad - c) for c, _, _ in end_clear]
    zone = _end_zones(
        grid, [(e[2], r + grid.half_diagonal) for e, r in zip(end_clear, reach, strict=True)]
    )
    widest = _grid_bottleneck(grid.sharp, ends, margin + 1.0, tol=1e-3, zone=zone)
    sharp, shaped = _distance_field(obstacles, d, exact=False), None
    if weights is not None:
        shaped = _margin_field(obstacles, d, weights)

    def clear(points):  # sharp clearance (n,) beyond the radius, a given domain's walls too
        out = sharp(points) - radius if shaped is None else shaped(points, radius)
        return np.minimum(out, _domain_distance((lo, hi), points) - radius) if user_domain else out

    ctx = dict(
        obstacles=obstacles, start=start, goal=goal, radius=radius, lo=lo, hi=hi,
        user_domain=user_domain, grid=grid, ends=ends, seed=int(seed), widest=widest,
        sharp=sharp, clear=clear, exact=_distance_field(obstacles, d, exact=True), pad=pad,
        max_regions=int(max_regions), weights=weights, shaped=shaped,
    )  # fmt: skip
    first = margin
    if (
        widest < first + 2 * pad and weights is None
    ):  # the cell centres do not carry the margin: bound it
        # a corridor with clearance m visits (8/26-neighbour) cells whose centres have exact
        # clearance >= m - half diagonal: no more than that bottleneck + half diagonal works
        delta = grid.half_diagonal
        exact = _grid_bottleneck(grid.exact, ends, first - delta, tol=1e-3, full=True, zone=zone)
        first = min(first, exact + delta + 1e-3)
    kept, points, n_regions, up, down, failures = _search(ctx, margin, first)
    if points is None:
        raise no_path
    return _result(ctx, margin, kept, points, n_regions, (up, down), failures, end_clear, zone)


def _check_shape(shape, d: int) -> np.ndarray | None:
    """``margin_shape`` as a symmetric (d, d) array with a positive largest eigenvalue, or
    ``None``; isotropic shapes are ``None`` too (the plain margin)."""
    if shape is None:
        return None
    S = np.asarray(shape, dtype=float)
    if S.shape != (d, d) or not np.all(np.isfinite(S)):
        raise ScenarioError(f"margin_shape must be a finite ({d}, {d}) matrix, got {S.shape}")
    S = 0.5 * (S + S.T)
    eig = np.linalg.eigvalsh(S)
    if eig[-1] <= 0 or eig[0] < -1e-12 * eig[-1]:
        raise ScenarioError(f"margin_shape must be positive semidefinite, eigenvalues {eig}")
    return None if eig[0] >= eig[-1] * (1.0 - 1e-6) else S


def _check_sizes(radius, margin, max_regions) -> tuple[float, float]:
    """``(radius, margin)`` as floats, both finite and >= 0; ``max_regions`` at least 2."""
    try:
        radius, margin = float(radius), float(margin)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"radius and margin must be numbers: {radius!r}, {margin!r}") from exc
    if not (np.isfinite(radius) and radius >= 0):
        raise ScenarioError(f"radius must be a number >= 0, got {radius!r}")
    if not (np.isfinite(margin) and margin >= 0):
        raise ScenarioError(f"margin must be a number >= 0, got {margin!r}")
    if int(max_regions) < 2:
        raise ScenarioError(f"max_regions must be at least 2, got {max_regions!r}")
    return radius, margin


def _workspace(domain, obstacles, start, goal, pad: float):
    """``(lo, hi, user_domain)``: the given ``domain`` box checked, or the bounding box of
    the obstacles, start and goal padded by ``pad`` (m)."""
    d = start.size
    if domain is not None:
        lo, hi = (_point(v, f"domain[{k}]", d) for k, v in enumerate(domain))
        if np.any(lo >= hi):
            raise ScenarioError(f"domain must have lo < hi, got {_fmt(lo)} and {_fmt(hi)}")
        return lo, hi, True
    lo, hi = _bounds(obstacles, start, goal)
    return lo - pad, hi + pad, False


def _end_clearance(obstacles, label: str, point, radius: float, domain) -> tuple:
    """``(clearance, obstacle, point)`` of the start or goal (``label``): the obstacle index,
    or ``None`` when a given ``domain``'s wall is nearer; raises when it is not free."""
    c, i = clearance_of(point, obstacles, radius)
    if c <= 0.0:
        raise ScenarioError(
            f"{label} {_fmt(point)} is inside obstacles[{i}] for a robot of radius "
            f"{radius:g} m (clearance {c:.3g} m)"
        )
    if domain is not None:
        w = float(_domain_distance(domain, point)) - radius
        if w <= 0.0:
            raise ScenarioError(
                f"{label} {_fmt(point)} is outside the domain for a robot of radius {radius:g} m"
            )
        if w < c:
            c, i = w, None
    return c, i, point


def _end_zones(grid: _Grid, balls) -> np.ndarray:
    """Boolean mask (grid shape) of the cells whose centres lie within one of the ``balls``,
    ``(centre (d,), radius m)`` pairs."""
    zone = np.zeros(grid.shape, dtype=bool)
    flat = np.arange(zone.size)
    centers = grid.center(flat)
    for c, r in balls:
        zone.reshape(-1)[np.linalg.norm(centers - c, axis=-1) <= r] = True
    return zone


def _result(ctx, margin, kept, points, n_regions, ramps, failures, end_clear, zone):
    """The ``PlannedPath`` of the search's best path, with its tight place when reduced."""
    obstacles, radius, grid, ends = ctx["obstacles"], ctx["radius"], ctx["grid"], ctx["ends"]
    up, down = ramps
    corridor = _corridor(points, up, down)
    if obstacles:
        clearance, pairs = segment_clearance(obstacles, corridor, radius)
    else:
        clearance, pairs = np.inf, []
    if obstacles and ctx["weights"] is not None:  # the tight place in margin units
        kept_c, pairs = shaped_segment_clearance(obstacles, ctx["weights"], corridor, radius)
    else:
        kept_c = clearance
    full = kept >= margin
    tight_point = tight_obstacle = None
    if not full and pairs:
        # The corridor touches its margin at several corners; report the one at the
        # bottleneck: where a seed for the least failed margin could not be lifted into free
        # space, or else the least-clearance cell of the widest grid path.
        above = [(m, w) for m, w in failures if w is not None and m > kept]
        where = min(above, key=lambda f: f[0])[1] if above else None
        cells = None if where is not None else _grid_path(grid, ctx["widest"] - 1e-9, ends, zone)
        if cells is not None:
            outside = [q for q in cells if not zone[grid.cell_of(q)]] or list(cells)
            where = outside[int(np.argmin([grid.sharp[grid.cell_of(q)] for q in outside]))]
        near = [p for p in pairs if p[0] <= kept_c + 1e-3]
        if where is None:
            best = min(near, key=lambda p: p[0])
        else:
            best = min(near, key=lambda p: float(np.linalg.norm(p[1] - where)))
        tight_point, tight_obstacle = np.array(best[1]), int(best[2])
    return PlannedPath(
        points=points,
        margin=float(min(kept, margin)),
        requested_margin=margin,
        full_margin=bool(full),
        clearance=float(clearance),
        tight_point=tight_point,
        tight_obstacle=tight_obstacle,
        regions=int(n_regions),
        take_off=int(up),
        landing=int(down),
        start_clearance=float(end_clear[0][0]),
        goal_clearance=float(end_clear[1][0]),
        shaped=ctx["weights"] is not None,
    )
