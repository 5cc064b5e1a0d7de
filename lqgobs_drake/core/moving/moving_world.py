"""The LQG-Obstacle of a world of static and moving obstacles at one instant (docs/method.md
§9; the risk split and relative tables of ``core.moving.moving``).

``moving_world(static, moving, now=)`` splits the probability between the static obstacle and
the moving ones (``core.moving.moving.risk_split``), gives every moving obstacle its test on
relative tables (``core.moving.moving.moving_obstacle_test``) and the balls of a
``core.moving.moving.MovingBalls`` (the peers of a team) their test in groups
(``core.moving.ball_group.BallGroup``), and returns the ``MovingWorldObstacle``: their union, with
``contains``, ``furthest_free``, ``risk`` and ``risk_bounds`` as
``core.obstacle.obstacle.LQGObstacle`` has them, for the robot's own estimate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...errors import LQGObsError
from ..geometry.shapes import Ball, ball_distance_cm, balls_mahalanobis
from ..obstacle.obstacle import LQGObstacle, validate_probability
from .ball_group import BallGroup
from .moving import (
    BUDGET_RTOL,
    DEFAULT_UNCERTAIN_SHARE,
    MovingBalls,
    MovingObstacle,
    budget_members,
    extend_estimate,
    risk_split,
)
from .reach import PendingTests

__all__ = ["MovingWorldObstacle", "moving_world"]


class MovingWorldObstacle:
    """The LQG-Obstacle of a world of static and moving obstacles (module doc).

    ``static``: the static obstacle (its p is the shared group's), or None; ``moving``:
    relative-tables obstacles (``moving_obstacle_test``) and ``pending`` (a
    ``core.moving.reach.PendingTests``: moving obstacles whose tests are built on first use
    and culled by reach in ``contains`` and ``furthest_free``, with the same answers), after
    them in order; ``shared[i]`` True when obstacle i (of both, in that order) is a known one
    that shares the robot's ellipsoid with the static group (then its p must be the group's);
    ``groups``: ``BallGroup`` s, each ball its own separate group at the group's p. The
    constructor checks ``p_shared + Σ_separate p_i ≤ p``. ``contains`` and ``risk`` take the
    robot's estimate ``x_hat`` (n,) and append the 1 themselves; ``robot``: the robot's model
    (default the static obstacle's). ``moving``: every relative-tables test, in order (the
    pending ones built).
    """

    def __init__(
        self,
        static: LQGObstacle | None,
        moving: Sequence[LQGObstacle] = (),
        *,
        p: float,
        shared: Sequence[bool] | None = None,
        robot=None,
        groups: Sequence[BallGroup] = (),
        pending: PendingTests | None = None,
    ):
        self.p = validate_probability(p)
        #: The robot's own model (n states), for the selection's fallbacks (default: the
        #: static obstacle's).
        self.robot = robot if robot is not None else getattr(static, "robot", None)
        self.static = static
        self._built = list(moving)
        self._pending = pending if pending is not None and len(pending) else None
        self._probs = [o.p for o in self._built]
        if self._pending is not None:
            self._probs += self._pending.probs
        self.groups = list(groups)
        count = len(self._probs)
        self.shared = [False] * count if shared is None else [bool(s) for s in shared]
        if len(self.shared) != count:
            raise LQGObsError("shared must have one flag per moving obstacle")
        tests = self._built + [g.test for g in self.groups]
        if static is None and not tests and self._pending is None:
            raise LQGObsError("a world needs a static obstacle or a moving one")
        if static is not None:
            first = static
            self.num_states = static.robot.closed_loop.model.num_states
        elif tests:
            first = tests[0]
            self.num_states = first.robot.closed_loop.model.num_states - 1
        else:
            first = self._pending.static
            self.num_states = first.robot.closed_loop.model.num_states
        self.bound, self.dim = first.bound, first.dim
        for i, obs in enumerate(tests):
            if obs.bound != self.bound or obs.dim != self.dim:
                raise LQGObsError(f"moving obstacle {i} has another bound or dimension")
            if obs.tables.CF.shape[-1] != self.num_states + 1:
                raise LQGObsError(f"moving obstacle {i} is not on relative tables of this robot")
        #: A test on relative tables, which checks the extended estimate and targets.
        self._checker = tests[0] if tests else None
        if self._pending is not None and self._pending.static.bound != self.bound:
            raise LQGObsError("the pending moving obstacles have another bound")
        self._check_budget()

    @property
    def pending(self) -> PendingTests | None:
        """The moving obstacles whose tests are built on first use and culled by reach
        (``core.moving.reach.PendingTests``), or None."""
        return self._pending

    @property
    def moving(self) -> list[LQGObstacle]:
        """Every moving obstacle's relative-tables test, in order (the pending ones built)."""
        if self._pending is None:
            return self._built
        return self._built + self._pending.all_tests()

    def _check_budget(self) -> None:
        shared = [q for q, s in zip(self._probs, self.shared, strict=True) if s]
        if self.static is not None:
            shared.append(self.static.p)
        if shared and max(shared) != min(shared):
            raise LQGObsError(f"the shared group's obstacles have different p: {shared}")
        if self.bound == "halfspace" and any(self.shared):
            raise LQGObsError("with bound='halfspace' every moving obstacle is its own group")
        total = (shared[0] if shared else 0.0) + sum(
            q for q, s in zip(self._probs, self.shared, strict=True) if not s
        )
        total += sum(g.budget for g in self.groups)
        if total > self.p * (1 + BUDGET_RTOL):
            raise LQGObsError(f"the obstacles' probabilities add to {total}, above p = {self.p}")

    def _inputs(self, x_hat, targets):
        """``(x_hat (n,), x_ext (n + 1,) or None, targets (k, d))``, checked."""
        x_hat = np.asarray(x_hat, dtype=float)
        targets = np.asarray(targets, dtype=float)
        targets = targets[None] if targets.ndim == 1 else targets
        if x_hat.shape != (self.num_states,):
            raise LQGObsError(f"x_hat must have shape ({self.num_states},), got {x_hat.shape}")
        if self._checker is not None:
            check = self._checker.internals().check_inputs
            x_ext, targets = check(extend_estimate(x_hat), targets)
        elif self._pending is not None:
            # The same checks as a relative test's, on x̂ (finite iff [x̂, 1] is).
            x_hat, targets = self._pending.static.internals().check_inputs(x_hat, targets)
            x_ext = extend_estimate(x_hat)
        else:
            return x_hat, None, targets
        return x_hat, x_ext, targets

    def contains(self, x_hat, targets) -> np.ndarray:
        """Which ``targets`` (k, d) are inside for the robot's estimate ``x_hat`` (n,): (k,)
        bool, the union of the static and moving obstacles (each tested where still free)."""
        return self._contains(*self._inputs(x_hat, targets))

    def _contains(self, x_hat, x_ext, targets) -> np.ndarray:
        inside = np.zeros(targets.shape[0], dtype=bool)
        if self.static is not None:
            inside = self.static.contains(x_hat, targets)
        tests = [obs.internals().contains_checked for obs in self._built]
        if self._pending is not None:
            # Culled by reach (core.moving.reach): the others would leave every target free.
            tests += [self._pending_contains(i) for i in self._pending.near(x_ext, targets)]
        tests += [g.contains for g in self.groups]
        for test in tests:
            free = np.flatnonzero(~inside)
            if free.size == 0:
                break
            inside[free[test(x_ext, targets[free])]] = True
        return inside

    def _pending_contains(self, i: int):
        """The membership test of pending obstacle ``i``, its test built on the first call."""
        pending = self._pending

        def contains(x_ext, targets):
            return pending.test(i).internals().contains_checked(x_ext, targets)

        return contains

    def furthest_free(self, x_hat, targets, *, chunk: int = 24) -> int:
        """Index of the last free target of ``targets`` (k, d), or −1: the last ``chunk``
        targets are tested first (where the free stretch usually ends), and only when none
        of them is free all the others at once (the order of the search, not its answer: a
        blocked stretch tends to be long, and one call costs less than several)."""
        x_hat, x_ext, targets = self._inputs(x_hat, targets)
        stop = targets.shape[0]
        for start in (max(0, stop - max(1, int(chunk))), 0):
            if start >= stop:
                break
            free = np.flatnonzero(~self._contains(x_hat, x_ext, targets[start:stop]))
            if free.size:
                return int(start + free[-1])
            stop = start
        return -1

    def risk(self, x_hat, targets) -> np.ndarray:
        """Per-time bounds (J, k) on the probability of a collision with any obstacle (the
        tabulated times, for diagnostics): the shared group's ellipsoid risk (the largest of
        its obstacles', ``1 − χ²_d(min D²)``) plus every separate group's, capped at 1."""
        x_hat, x_ext, targets = self._inputs(x_hat, targets)
        static = None if self.static is None else self.static.risk(x_hat, targets)
        groups = [g.risk(x_ext, targets) for g in self.groups]
        return self._combined(static, self._moving_risks(x_ext, targets), groups)

    def partial_risk(self, x_hat, targets) -> tuple[np.ndarray, np.ndarray]:
        """``(risk, slack)``: ``risk`` (J, k) as ``risk`` computes it with the moving
        obstacles whose tests are not built yet left out (a lower bound of ``risk``, which
        only grows with each part, to the bit), and ``slack`` (k,) an upper bound on what
        they add at any time (``PendingTests.risk_slack``; a shared group's largest term is
        at most the others' plus theirs): ``risk ≤ self.risk ≤ risk + slack``, up to the
        round-off of the sums. No test is built."""
        x_hat, x_ext, targets = self._inputs(x_hat, targets)
        static = None if self.static is None else self.static.risk(x_hat, targets)
        groups = [g.risk(x_ext, targets) for g in self.groups]
        risk = self._combined(static, self._moving_risks(x_ext, targets, built_only=True), groups)
        slack = np.zeros(targets.shape[0])
        if self._pending is not None:
            left = np.flatnonzero(~self._pending.built())
            if left.size:
                near = np.intersect1d(left, self._pending.risk_near(x_ext, targets))
                slack = self._pending.risk_slack(x_ext, targets, near)
        return risk, slack

    def unbuilt_near(self, x_hat, targets) -> int:
        """How many moving obstacles whose risks may be other than 0.0 for ``targets`` (k, d)
        (``PendingTests.risk_near``) have no test built yet."""
        if self._pending is None:
            return 0
        x_hat, x_ext, targets = self._inputs(x_hat, targets)
        near = self._pending.risk_near(x_ext, targets)
        return int(np.count_nonzero(~self._pending.built()[near]))

    def risk_bounds(self, x_hat, targets, *, upper: bool = True, built_only: bool = False):
        """Lower and upper bounds (J, k) on ``risk``: every obstacle's from its Euclidean
        bracket (``LQGObstacle.risk_bounds``; a moving one on its relative tables), combined
        as ``risk`` combines them (which only grows with each part). ``upper=False``: the
        lower bound alone (the upper is None). ``built_only`` (with ``upper=False``): the
        moving obstacles whose tests are not built yet left out (still a lower bound; no
        test is built)."""
        if built_only and upper:
            raise LQGObsError("risk_bounds(built_only=True) gives the lower bound only")
        x_hat, x_ext, targets = self._inputs(x_hat, targets)
        parts = self._moving_risk_bounds(x_ext, targets, built_only=built_only)
        groups = [g.risk_bounds(x_ext, targets, upper=upper) for g in self.groups]
        static = (None, None)
        if self.static is not None:
            static = self.static.risk_bounds(x_hat, targets, upper=upper)
        lower = self._combined(static[0], [lo for lo, _ in parts], [lo for lo, _ in groups])
        if not upper:
            return lower, None
        upper = self._combined(static[1], [up for _, up in parts], [up for _, up in groups])
        return lower, upper

    def _risk_tests(self, x_ext, targets, built_only: bool = False) -> list:
        """Every moving obstacle's relative-tables test, in order, with None for a pending one
        whose risks are 0.0 to the bit for ``targets`` (``PendingTests.risk_near``): its test
        is not built. ``built_only``: None also for a pending one whose test is not built."""
        if self._pending is None:
            return list(self._built)
        near = np.zeros(len(self._pending), dtype=bool)
        near[self._pending.risk_near(x_ext, targets)] = True
        if built_only:
            near &= self._pending.built()
        pending = [self._pending.test(i) if near[i] else None for i in range(near.size)]
        return self._built + pending

    def _zero_risk(self, targets) -> np.ndarray:
        """(J, k) zeros: the risk of a moving obstacle culled by ``_risk_tests``."""
        return np.zeros((self._pending.static.tables.num_times, targets.shape[0]))

    def _moving_risk_bounds(
        self, x_ext, targets, built_only: bool = False
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every moving obstacle's ``LQGObstacle.risk_bounds`` for ``[x̂, 1]`` (n + 1,), in
        order. The single balls among them (tracked discs, peers given one by one) under the
        ellipsoid or half-space bound get theirs in one pass over all of them, the same numbers
        to the bit: the same Euclidean distances and risk terms, elementwise. A ball beyond the
        half-space reach of every mean, which ``risk_bounds`` leaves out as 0.0, has ``D ≥ 40``
        here too, whose terms are 0.0 as well; so has a test ``_risk_tests`` does not build
        (``built_only``: as there)."""
        moving = self._risk_tests(x_ext, targets, built_only)
        balls = self._single_balls(moving)
        out: list = [None] * len(moving)
        if len(balls) > 1:
            tests = [moving[i] for i in balls]
            # (d, B, J, k): every ball's relative means, coordinate-major.
            coords = np.stack([obs.tables.means_cm(x_ext, targets) for obs in tests], axis=1)
            centers = np.stack([obs.obstacles[0].center for obs in tests], axis=1)  # (d, B)
            radii = np.array([obs.obstacles[0].radius for obs in tests])
            d_e = ball_distance_cm(coords, centers[:, :, None, None], radii[:, None, None])
            s_max = np.stack([obs.tables.metric.sqrt_w_max for obs in tests])[:, :, None]
            s_min = np.stack([obs.tables.metric.sqrt_w_min for obs in tests])[:, :, None]
            # One primitive per obstacle: its risk of distances, elementwise over (B, J, k).
            lower = tests[0].risk_of_distances((d_e * s_max)[None])
            upper = tests[0].risk_of_distances((d_e * s_min)[None])
            for b, i in enumerate(balls):
                out[i] = (lower[b], upper[b])
        for i, obs in enumerate(moving):
            if out[i] is None and obs is None:
                out[i] = (self._zero_risk(targets), self._zero_risk(targets))
        return [
            part if part is not None else obs.risk_bounds(x_ext, targets)
            for part, obs in zip(out, moving, strict=True)
        ]

    @staticmethod
    def _single_balls(moving) -> list[int]:
        """The moving obstacles whose tests hold one ball under the ellipsoid or half-space
        bound (tracked discs, peers given one by one), of the tests ``moving``: their risks and
        risk bounds are computed in one pass."""
        return [
            i
            for i, obs in enumerate(moving)
            if obs is not None
            and obs.bound != "exact"
            and len(obs.obstacles) == 1
            and isinstance(obs.obstacles[0], Ball)
        ]

    def _moving_risks(self, x_ext, targets, built_only: bool = False) -> list[np.ndarray]:
        """Every moving obstacle's ``LQGObstacle.risk`` for ``[x̂, 1]``, in order. The single
        balls among them get their exact distances in one batch (``geometry.balls_mahalanobis``,
        each ball converging on its own: the same numbers to the bit), and a ball that
        ``risk`` leaves out (beyond the half-space reach of every mean) is 0.0 as there, and
        so is one whose test ``_risk_tests`` does not build (``built_only``: as there)."""
        moving = self._risk_tests(x_ext, targets, built_only)
        balls = self._single_balls(moving)
        out: list = [None] * len(moving)
        if len(balls) > 1:
            tests = [moving[i] for i in balls]
            means = [obs.tables.means(x_ext, targets) for obs in tests]  # (J, k, d) each
            y = np.stack(
                [
                    np.einsum(
                        "jba,jkb->jka", obs.internals().metric_eig[1], m - obs.obstacles[0].center
                    )
                    for obs, m in zip(tests, means, strict=True)
                ]
            )
            w = np.stack([obs.internals().metric_eig[0] for obs in tests])
            radii = np.array([obs.obstacles[0].radius for obs in tests])
            dist = balls_mahalanobis(y, w, radii)
            for b, (i, obs) in enumerate(zip(balls, tests, strict=True)):
                culled = obs.internals().risk_primitives(means[b]).size == 0
                zeros = np.zeros(means[b].shape[:2])
                out[i] = zeros if culled else obs.risk_of_distances(dist[b][None])
        for i, obs in enumerate(moving):
            if out[i] is None and obs is None:
                out[i] = self._zero_risk(targets)
        return [
            part if part is not None else obs.risk(x_ext, targets)
            for part, obs in zip(out, moving, strict=True)
        ]

    def _combined(self, static, moving, groups=()) -> np.ndarray:
        """The shared group's largest risk plus each separate group's, capped at 1, from the
        static obstacle's (J, k) (None: none), the moving obstacles' risks (J, k) each and the
        ball groups', each a list of its slots' (B_t, J, k) (every ball a separate group)."""
        shared, separate = [], []
        if static is not None:
            (shared if self.bound == "ellipsoid" else separate).append(static)
        for part, s in zip(moving, self.shared, strict=True):
            (shared if s else separate).append(part)
        out = np.max(shared, axis=0) if shared else 0.0
        for part in separate:
            out = out + part
        for slots in groups:
            for part in slots:
                out = out + part.sum(axis=0)
        return np.minimum(out, 1.0)


def _groupable(static: LQGObstacle, balls: MovingBalls, now: float) -> bool:
    """Whether ``balls`` can be tested as ``BallGroup`` s beside ``static``: predicted at
    ``now`` on its robot's table times, in its dimension, under the ellipsoid or half-space
    bound (the exact bound's risk is computed per obstacle)."""
    return (
        static.bound != "exact"
        and balls.dim == static.dim
        and balls.epoch == now
        and np.array_equal(balls.times, static.tables.times)
    )


def moving_world(
    static: LQGObstacle,
    moving: Sequence[MovingObstacle | MovingBalls],
    *,
    now: float,
    p: float | None = None,
    uncertain_share: float = DEFAULT_UNCERTAIN_SHARE,
    compiled: bool = True,
) -> MovingWorldObstacle:
    """The ``MovingWorldObstacle`` at ``now`` s of ``static`` (its robot, tables, bound and
    options; it may have no primitives) and ``moving`` (``MovingObstacle`` s and
    ``MovingBalls``, each ball of which counts as an uncertain obstacle), with the risk split
    ``risk_split`` of ``p`` (default ``static.p``). The static obstacle is rebuilt at the
    shared group's p when that differs from its own (keep one per value to avoid it).
    ``compiled``: the ball groups' first pass compiled (``BallGroup``; the same answers)."""
    p = static.p if p is None else validate_probability(p)
    singles, batches = [], []
    for m in moving:
        if not isinstance(m, MovingBalls):
            singles.append(m)
        elif _groupable(static, m, now):
            batches.append(m)
        else:
            singles.extend(m.members())  # tested one by one (which checks them)
    known = [m for m in singles if not m.uncertain]
    uncertain = [m for m in singles if m.uncertain]
    has_static = bool(static.obstacles)
    # The singles' uncertain weights in order, then every batch's balls': as the tests below.
    num_known, weights = budget_members([*singles, *batches])
    p_static, p_known, p_unc = risk_split(
        p,
        bound=static.bound,
        has_static=has_static,
        known=num_known,
        uncertain_weights=weights,
        uncertain_share=uncertain_share,
    )
    base = static
    if has_static and p_static != static.p:
        base = LQGObstacle(
            static.robot,
            static.workspace_obstacles,
            p=p_static,
            bound=static.bound,
            tables=static.tables,
            culling=static.culling,
            between_samples=static.between_samples,
        )
    pending = PendingTests(static, known + uncertain, p_known + p_unc[: len(uncertain)], now=now)
    shared = [static.bound == "ellipsoid"] * len(known) + [False] * len(uncertain)
    groups = _ball_groups(static, batches, p_unc[len(uncertain) :], compiled)
    return MovingWorldObstacle(
        base if has_static else None,
        p=p,
        shared=shared,
        robot=static.robot,
        groups=groups,
        pending=pending,
    )


def _ball_groups(
    static: LQGObstacle, batches: Sequence[MovingBalls], slots, compiled: bool = True
) -> list[BallGroup]:
    """The ``BallGroup`` s of ``batches``, whose balls take the probabilities ``slots`` in
    order: in each batch, one group per radius (its balls at their own p)."""
    groups, pos = [], 0
    for batch in batches:
        members: dict = {}  # radius → its balls and their p, in the order of the balls
        mine = slots[pos : pos + len(batch)]
        for b, (q, r) in enumerate(zip(mine, batch.radii.tolist(), strict=True)):
            balls, probs = members.setdefault(r, ([], []))
            balls.append(b)
            probs.append(float(q))
        pos += len(batch)
        groups += [
            BallGroup(static, batch, idx, p=probs, compiled=compiled)
            for idx, probs in members.values()
        ]
    return groups
