"""Several uncertain moving balls tested in one pass (docs/method.md §9, "Many peers").

A robot of a team tests each of the other robots as an uncertain moving ball
(``core.moving.moving.peer_balls``): the relative configuration
``z_b(t) = q(t) − (o_b(t) − o_b(now))`` against a ball at ``o_b(now)``, on relative tables
(``core.moving.moving.relative_tables``). When the balls share the relative covariance
``Σ_q + Σ_b`` (robots of one model) and the radius, their tests differ only in where the ball's
centre moves and in their probability: they are one test of one ball at the origin applied to
the B·k pairs (ball b, target c) with the coordinates

    z_b(t) − o_b(now) = μ(t, c) − μ_b(t),    μ_b(t) the ball's predicted centre,

which is ``LQGObstacle``'s own test, unchanged: the chords of ``μ(·, c) − μ_b`` are the
differences of the chords, their error bound the robot's plus the ball's
(``ObstaclePrediction.chord``), and the metrics are those of the shared covariance. The balls
of one probability form a *slot*, with its own reference test (its Mahalanobis radius, so its
thresholds and reach); in a team there are two, the 3/4 and 1/4 shares of the pairs' budgets.
``BallGroup`` builds those coordinates from the robot's own chords (computed once for the k
targets), leaves out the balls beyond the test's reach for every target
(``core.moving.peer_reach``) and then the pairs whose relative points lie beyond it (in a box
that holds the one the test's own culling draws), and runs the first pass and refinement of
the between-samples test (or the grid test) on the rest. Under the ellipsoid bound below
p = 1 the culling and the first pass of all the pairs, every slot at its own thresholds, are
one compiled loop (``core.kernels.pair_kernel``), each target's nearest ball first, a target left
alone once it is inside; otherwise numpy tests the slots one after the other, the nearest
ball's pairs first, then the others' on the targets still free. Its answers are the per-ball
tests' (``moving_obstacle_test``) up to the round-off of computing the same differences in
another order; risks and risk bounds come per slot, each ball's.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..geometry.broadphase import box_distance
from ..geometry.shapes import balls_mahalanobis
from ..kernels.pair_kernel import near_first_pass, pair_steps
from ..kernels.risk_kernel import scaled_distances
from ..model.prediction import BOUND_RTOL
from ..obstacle.between import BetweenPass
from ..obstacle.obstacle import LQGObstacle
from ..obstacle.terms import SUMMED_BOUNDS
from .moving import AugmentedRobot, MovingBalls, ball_primitive, checked_relative_tables
from .peer_reach import near_balls

__all__ = ["BallGroup", "ball_group_test"]

#: How many reference tests (one per covariance, p, radius) a static obstacle keeps.
_GROUP_MEMO_SIZE = 16


def ball_group_test(static: LQGObstacle, covariance, covariance_bound, *, p: float,
                    radius: float) -> LQGObstacle:  # fmt: skip
    """The ``LQGObstacle`` of one ball of ``radius`` m at the origin on the relative tables
    of ``static``'s robot for a centre of covariance ``covariance`` (J, d, d) m² (and
    ``covariance_bound`` (N, d, d) between the times) that does not move: the test every ball
    of a ``BallGroup`` shares. Memoised on ``static`` (the static obstacle a policy keeps per
    loop cell), by the covariances, p and radius: a team's covariances do not change from
    cycle to cycle."""
    key = (covariance.tobytes(), covariance_bound.tobytes(), float(p), float(radius))
    memo = vars(static).setdefault("_ball_group_tests", OrderedDict())
    found = memo.get(key)
    if found is not None:
        memo.move_to_end(key)
        return found
    tables = static.tables
    J, d = tables.CF.shape[:2]
    between = tables.between is not None
    rel = checked_relative_tables(
        tables,
        np.zeros((J, d)),
        covariance,
        np.zeros(J - 2) if between else None,
        covariance_bound if between else None,
    )
    built = LQGObstacle(
        AugmentedRobot(static.robot),
        [ball_primitive(np.zeros(d), radius)],
        p=p,
        bound=static.bound,
        tables=rel,
        culling=static.culling,
        between_samples=static.between_samples,
    )
    memo[key] = built
    while len(memo) > _GROUP_MEMO_SIZE:
        memo.popitem(last=False)
    return built


def _batch_arrays(balls: MovingBalls):
    """The centres' paths, chords and chord bounds of every ball of ``balls``, coordinate-
    major: ``(path (d, J, B), midpoints with the ∞ entry (d, N + 1, B), half-chords (d, N,
    B), chord errors (N, B), largest ρ (B,): half length plus error)``, computed once per
    batch (its groups share them)."""
    found = vars(balls).get("_group_arrays")
    if found is not None:
        return found
    path = balls.path  # (B, J, d)
    mid = np.concatenate([0.5 * (path[:, 1:-1] + path[:, :-2]), path[:, -1:]], axis=1)
    half_cm = np.ascontiguousarray((0.5 * (path[:, 1:-1] - path[:, :-2])).transpose(2, 1, 0))
    chord = np.ascontiguousarray(balls.chord.T * (1 + BOUND_RTOL))
    length = np.sqrt(np.einsum("djb,djb->jb", half_cm, half_cm))
    found = (
        np.ascontiguousarray(path.transpose(2, 1, 0)),
        np.ascontiguousarray(mid.transpose(2, 1, 0)),
        half_cm,
        chord,
        (length + chord).max(axis=0),
    )
    vars(balls)["_group_arrays"] = found
    return found


def _eigen_coordinates(U, coords) -> np.ndarray:
    """``y[b, j, c, a] = Σ_e U[j, e, a] coords[e, b, j, c]`` (B, J, k, d): points ``coords``
    (d, B, J, k) in the eigenbases ``U`` (J, d, d) of the metrics, as ``np.einsum`` computes
    it (the products summed over ``e`` in order) at a few times its speed for a few targets."""
    y = coords[0][..., None] * U[None, :, None, 0, :]
    for e in range(1, coords.shape[0]):
        y += coords[e][..., None] * U[None, :, None, e, :]
    return y


class BallGroup:
    """The balls ``index`` of ``balls`` (``core.moving.moving.MovingBalls``, predicted on the table
    times of ``static``'s robot at the cycle's time), all of one radius, each tested at its
    probability ``p`` (one for all, or one per ball; module doc). The balls are kept slot by
    slot (``p`` (B,) in that order), each slot with its test in ``tests``. ``static``: the
    robot's static ``LQGObstacle`` (its robot, tables, bound and options; it may have no
    primitives). ``compiled``: the ellipsoid bound's first pass compiled (the default) or in
    numpy (the same answers).

    ``contains(x_ext, targets)``: whether each target (k, d) is inside the LQG-Obstacle of some
    ball, for the extended estimate ``[x̂, 1]`` (n + 1,); ``risk`` and ``risk_bounds``: each
    ball's, as ``LQGObstacle.risk`` and ``risk_bounds`` of its own test give them, in a list of
    one (B_t, J, k) array per slot.
    """

    def __init__(self, static: LQGObstacle, balls: MovingBalls, index, *, p, compiled=True):
        index = np.asarray(index, dtype=np.intp).reshape(-1)
        radii = balls.radii[index]
        if index.size == 0 or np.any(radii != radii[0]):
            raise ValueError("a BallGroup needs one ball or more, all of one radius")
        probs = np.broadcast_to(np.asarray(p, dtype=float), index.shape)
        values = list(dict.fromkeys(probs.tolist()))  # the slots, in order of first use
        slot = np.array([values.index(q) for q in probs.tolist()], dtype=np.intp)
        order = np.argsort(slot, kind="stable")  # the balls slot by slot
        index, slot = index[order], slot[order]
        #: Each ball's probability (B,) and, per slot, its test (one ball at the origin).
        self.p = probs[order].copy()
        self.size = int(index.size)
        #: Whether the ellipsoid bound's first pass runs compiled (``core.kernels.pair_kernel``);
        #: the numpy pass, in stages, answers the same.
        self.compiled = bool(compiled)
        self._slot = slot
        self._slot_starts = np.searchsorted(slot, np.arange(len(values) + 1))
        self.tests = [
            ball_group_test(
                static, balls.covariance, balls.covariance_bound, p=q, radius=float(radii[0])
            )
            for q in values
        ]
        self.test = self.tests[0]  # what the slots share: tables, metric, ball, culling
        #: The first slot's test's internal interface (``ObstacleInternals``).
        self._shared = self.test.internals()
        self._static, self._balls, self._index = static, balls, index
        self._parts = None  # one group per slot, for the numpy tests (on first use)
        path_cm, mid_cm, half_cm, chord, rho_max = _batch_arrays(balls)
        self._path_cm = path_cm[:, :, index]  # (d, J, B): each centre at the table times
        # Each ball's half-space reach (its slot's), beyond which its risk is 0.0.
        self._halfspace_reach = np.array([t.internals().halfspace_reach for t in self.tests])[slot]
        if self.test.between_samples:
            # (contiguous: the compiled pass's layout)
            self._mid_cm = np.ascontiguousarray(mid_cm[:, :, index])  # (d, N + 1, B): ∞ last
            self._half_cm = np.ascontiguousarray(half_cm[:, :, index])  # (d, N, B)
            self._chord = np.ascontiguousarray(chord[:, index])  # (N, B), with a round-off margin
            self._rho_max = rho_max[index]  # (B,): the largest half length plus error
            # The compiled first pass: for the ellipsoid bound below p = 1 (the half-space
            # sums are the test's own).
            self._kernel = all(t.bound not in SUMMED_BOUNDS and t.p < 1.0 for t in self.tests)
            self._boxes = (  # the midpoints' boxes (d, B) and largest ρ (B,), for culling
                np.ascontiguousarray(self._mid_cm.min(axis=1)),
                np.ascontiguousarray(self._mid_cm.max(axis=1)),
                self._rho_max,
            )
            # The slots' thresholds (S, N + 1) and reaches (S,).
            self._slot_steps = (
                np.stack([t.internals().first_c_hi.reshape(-1) for t in self.tests]),
                self._shared.first_cond.reshape(-1),
                np.stack([t.internals().first_r_lo.reshape(-1) for t in self.tests]),
            )
            self._slot_reach = np.array([t.reach for t in self.tests])
            self._slot_radius = np.array([t.radius for t in self.tests])

    @property
    def budget(self) -> float:
        """The probabilities of the group's balls, added (each ball a separate group)."""
        return float(self.p.sum())

    def _slot_groups(self) -> list[BallGroup]:
        """One ``BallGroup`` per slot (its balls, at its p), for the tests in numpy."""
        if self._parts is None:
            starts = self._slot_starts
            self._parts = [
                BallGroup(
                    self._static, self._balls, self._index[a:b], p=t.p, compiled=self.compiled
                )
                for t, a, b in zip(self.tests, starts[:-1], starts[1:], strict=True)
            ]
        return self._parts

    # -- membership -----------------------------------------------------------------------
    def contains(self, x_ext: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(k,) bool: inside the LQG-Obstacle of some ball of the group (checked inputs)."""
        k = targets.shape[0]
        inside = np.zeros(k, dtype=bool)
        if k == 0:
            return inside
        compiled = self.test.between_samples and self._kernel and self.compiled
        if len(self.tests) > 1 and not compiled:  # slot by slot, each where still free
            for part in self._slot_groups():
                free = np.flatnonzero(~inside)
                if free.size == 0:
                    break
                inside[free[part.contains(x_ext, targets[free])]] = True
            return inside
        if self.test.between_samples:
            return self._contains_between(x_ext, targets, inside)
        means = self.test.tables.means_cm(x_ext, targets)  # (d, J, k)
        bb, kk, _ = self._near_pairs(means, self._path_cm, 0.0, 0.0)
        if bb.size:
            rel = means[:, :, kk] - self._path_cm[:, :, bb]  # (d, J, pairs)
            inside[kk[self._shared.inside(rel, self._shared.all_times)]] = True
        return inside

    def _contains_between(self, x_ext, targets, inside) -> np.ndarray:
        mid, half, err = self.test.tables.between_values(x_ext, targets)
        if self._kernel and self.compiled:
            self._test_compiled((mid, half, err), inside)
            return inside
        # Bounds on every pair's ρ (its chords' half lengths plus their errors): the robot's
        # largest for the target plus the ball's largest.
        rho_a = np.sqrt(np.einsum("djk,djk->jk", half, half)) + err  # (N, k)
        grow = 1.0 + self._shared.tube_cond
        bb, kk, gap = self._near_pairs(mid, self._mid_cm, rho_a.max(axis=0) * grow,
                                       self._rho_max * grow)  # fmt: skip
        if bb.size == 0:
            return inside
        # The nearest ball first, on all its pairs; the others only on the targets it left
        # free (a crowded cycle's nearest peer covers most targets): the order of the work.
        nearest = bb == int(np.argmin(gap.min(axis=1)))
        for stage in (nearest, ~nearest):
            pairs = np.flatnonzero(stage & ~inside[kk])
            if pairs.size:
                self._test_pairs(mid, half, err, bb[pairs], kk[pairs], inside)
        return inside

    def _test_compiled(self, robot, inside) -> None:
        """The between-samples test of every pair (ball, target) within reach with the
        compiled first pass (``core.kernels.pair_kernel.near_first_pass``), from the robot's chords
        ``robot`` = (mid, half, err) (``between_values``); marks ``inside`` (k,) in place.
        Undecided steps get the exact distance and flagged ones the refinement, as in
        ``LQGObstacle``'s first pass; each ball at its slot's thresholds."""
        test, shared = self.test, self._shared
        robot = tuple(np.ascontiguousarray(a) for a in robot)
        ball, boxes, slot = (self._mid_cm, self._half_cm, self._chord), self._boxes, self._slot
        radius = shared.primitive_radius[0]
        reach = (1.0 + shared.tube_cond, shared.bounds_lo[0], shared.bounds_hi[0],
                 self._slot_reach, test.culling)  # fmt: skip
        bb, kk, flagged, undecided = near_first_pass(
            robot, ball, boxes, reach, self._slot_steps, radius, inside, slot
        )
        undecided = undecided[:, ~inside[kk[undecided[0]]]]
        if undecided.shape[1]:
            points, _, length, err = pair_steps(robot, ball, bb, kk, undecided)
            step = undecided[1]
            r_p = self._slot_radius[slot[bb[undecided[0]]]]  # each pair's r_p
            thr = r_p + (length + err) * shared.first_s_max[step, 0]
            # (a ball's exact distance does not depend on p: the first slot's test gives it)
            lower, upper = shared.pair_tube_bounds(
                np.zeros(step.size, dtype=np.intp), points, shared.first_midx[step], thr
            )
            inside[kk[undecided[0, upper < r_p]]] = True
            flagged = np.concatenate([flagged, undecided[:, lower < thr]], axis=1)
        flagged = flagged[:, ~inside[kk[flagged[0]]]]
        N = test.tables.num_times - 2
        at_infinity = flagged[1] == N  # ρ = 0 there: a flagged ∞ entry is inside
        inside[kk[flagged[0, at_infinity]]] = True
        flagged = flagged[:, ~inside[kk[flagged[0]]]]
        slots = slot[bb[flagged[0]]]
        for t, own in enumerate(self.tests):
            mine = flagged[:, slots == t]
            if mine.shape[1]:
                self._refine_steps(own, robot, ball, bb, kk, mine, inside)

    def _refine_steps(self, test, robot, ball, bb, kk, flagged, inside) -> None:
        """The refinement (``ObstacleInternals.between_refine``) by ``test`` of the flagged
        steps ``flagged`` = (pair, step) (2, n) of the pairs ``(bb, kk)``, each pair a column of
        its own; marks ``inside``."""
        N = test.tables.num_times - 2
        pairs, owner = np.unique(flagged[0], return_inverse=True)
        step = flagged[1]
        points, half, length, err = pair_steps(robot, ball, bb, kk, flagged)
        d, u = points.shape[0], pairs.size
        full_points = np.empty((d, N + 1, u))
        full_half = np.empty((d, N, u))
        full_length = np.empty((N, u))
        full_err = np.empty((N, u))
        full_points[:, step, owner] = points
        full_half[:, step, owner] = half
        full_length[step, owner] = 2.0 * length  # the chords' lengths
        full_err[step, owner] = err
        near = (np.zeros(1, dtype=np.intp), [np.ones((1, u), dtype=bool)])
        first = BetweenPass(
            inside[kk[pairs]], step, owner, full_points, full_half, full_length, full_err, near
        )
        found = test.internals().between_refine(first, first.inside.copy())
        inside[kk[pairs[found]]] = True

    def _test_pairs(self, mid, half, err, bb, kk, inside) -> None:
        """The between-samples test of the pairs ``(bb, kk)`` (m,), from the robot's chords
        ``mid``, ``half``, ``err`` (``between_values``); marks ``inside`` (k,) in place. A
        target found inside by the first pass of one pair is not refined for its others."""
        points = mid[:, :, kk] - self._mid_cm[:, :, bb]  # (d, N + 1, pairs)
        rel_half = half[:, :, kk] - self._half_cm[:, :, bb]
        rel_err = err[:, kk] + self._chord[:, bb]
        first = self._shared.between_first_values(points, rel_half, rel_err)
        inside[kk[first.inside]] = True
        found = self._shared.between_refine(first, inside[kk])
        inside[kk[found]] = True

    def _near_pairs(self, points_cm, centres_cm, grow_k, grow_b):
        """The pairs ``(ball (m,), target (m,))`` whose relative points can come within the
        test's reach of its ball: the robot's points for target k are the columns k of
        ``points_cm`` (d, P, k) m, ball b's centre at the same instants those of
        ``centres_cm`` (d, P, B), and ``grow_k`` (k,) + ``grow_b`` (B,) m bounds the growth
        of the pair's box (module doc), and the gaps (B, k) m of every pair's box. A superset of
        the pairs the test's own culling keeps (``LQGObstacle._near_targets``), so leaving the
        others out changes no answer."""
        test = self.test
        k, B = points_cm.shape[2], centres_cm.shape[2]
        if not test.culling:
            return np.repeat(np.arange(B), k), np.tile(np.arange(k), B), np.zeros((B, k))
        summed = test.bound in ("halfspace", "exact") and test.p < 1.0
        reach = self._shared.halfspace_reach if summed else test.reach
        c_lo, c_hi = centres_cm.min(axis=1), centres_cm.max(axis=1)  # (d, B)
        grow_b = np.broadcast_to(np.asarray(grow_b, dtype=float), (B,))
        # The balls out of reach of every target first (core.moving.peer_reach): their gaps
        # exceed the reach, so they are given +inf and form no pair.
        near = near_balls(
            points_cm.min(axis=(1, 2)), points_cm.max(axis=(1, 2)), np.max(grow_k, initial=0.0),
            c_lo, c_hi, grow_b, self._shared.bounds_lo[0], self._shared.bounds_hi[0],
            np.full(B, reach),
        )  # fmt: skip
        gap = np.full((B, k), np.inf)
        if near.size == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp), gap
        c_lo, c_hi, grow_b = c_lo[:, near], c_hi[:, near], grow_b[near]
        grow = np.add.outer(grow_b, grow_k) if np.ndim(grow_k) else (grow_k + grow_b)[:, None]
        rel_lo = points_cm.min(axis=1)[:, None, :] - c_hi[:, :, None] - grow
        rel_hi = points_cm.max(axis=1)[:, None, :] - c_lo[:, :, None] + grow
        lo, hi = self._shared.bounds_lo[0][:, None, None], self._shared.bounds_hi[0][:, None, None]
        gap[near] = box_distance(lo, hi, rel_lo, rel_hi, axis=0)  # (B', k)
        bb, kk = np.nonzero(gap[near] <= reach)
        return near[bb], kk, gap

    # -- risk -----------------------------------------------------------------------------
    def _relative_means_cm(self, x_ext, targets) -> np.ndarray:
        """(d, B, J, k): every ball's relative means, with its centre at the origin."""
        means = self.test.tables.means_cm(x_ext, targets)  # (d, J, k)
        return means[:, None] - self._path_cm.transpose(0, 2, 1)[:, :, :, None]

    def _by_slot(self, values) -> list[np.ndarray]:
        """``values`` (B, ...) cut into the slots' balls (B_t, ...), in slot order."""
        starts = self._slot_starts
        return [values[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]

    def risk_bounds(self, x_ext, targets, *, upper: bool = True):
        """Each ball's ``LQGObstacle.risk_bounds`` (B_t, J, k) per slot, lower and upper
        (None when not ``upper``): the scaled distances compiled
        (``core.kernels.risk_kernel``), their risks numpy's (neither depends on p)."""
        test = self.test
        metric = test.tables.metric
        below, above = scaled_distances(
            test.tables.means_cm(x_ext, targets), self._path_cm, test.obstacles[0].radius,
            metric.sqrt_w_max, metric.sqrt_w_min,
        )  # fmt: skip
        lower = self._by_slot(test.risk_of_distances(below[None]))
        return lower, (self._by_slot(test.risk_of_distances(above[None])) if upper else None)

    def risk(self, x_ext, targets) -> list[np.ndarray]:
        """Each ball's ``LQGObstacle.risk`` (B_t, J, k) per slot: exact distances in one
        batch, 0.0 for a ball beyond the half-space reach (its slot's) of every mean (as
        there)."""
        test = self.test
        coords = self._relative_means_cm(x_ext, targets)  # (d, B, J, k)
        d, B, J, k = coords.shape
        flat = coords.reshape(d, B, -1)
        plo, phi = self._shared.bounds_lo[0][:, None], self._shared.bounds_hi[0][:, None]
        gap = box_distance(plo, phi, flat.min(axis=2), flat.max(axis=2), axis=0)
        near = np.flatnonzero(gap <= self._halfspace_reach)  # the others' risk is 0.0
        out = np.zeros((B, J, k))
        if near.size:
            w, U = self._shared.metric_eig
            y = _eigen_coordinates(U, coords[:, near])
            radius = test.obstacles[0].radius
            # (a ball's distances are the same alone or in a batch: leaving out the far ones
            # changes no bit of the others')
            dist = balls_mahalanobis(y, np.broadcast_to(w, (near.size,) + w.shape),
                                     np.full(near.size, radius))  # fmt: skip
            out[near] = test.risk_of_distances(dist[None])
        return self._by_slot(out)
