"""One control cycle's numerics, the same for every robot (free of any simulation).

``SelectionPolicy(robot, path, p=, bound=)`` is what the diagram's selector calls each cycle:
``policy(x_hat, last_target, world, covariance=None) -> Selection``. It asks the robot model
for the loop cell at the estimate (a single linear model, or a relinearisation cached per
position cell), builds (and memoises per cell and world) the ``LQGObstacle`` of the world's
primitives, offers the guiding-path candidates within the robot's look-ahead, and runs
``selection.select_target``. The ``Selection`` carries the cell key, which a relinearised
robot's estimator applies at its next update.

``covariance``: the estimate's actual error covariance P (n, n) when the estimator runs
degraded (after a sensor fault); the tables' Σ_q(t_j) = C̃ Y_j C̃ᵀ is linear in the initial
``Y_0 = diag(P, 0)``, so it gains ``C̃ F^j diag(P − P_cell, 0) F^jᵀ C̃ᵀ`` with F the tables'
one-step transition: targets chosen during an outage are certified for the estimate the
robot really has (``docs/method.md``, "Faults").
"""

from __future__ import annotations

import copy
import dataclasses
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ...errors import LQGObsError
from ..model.input_limit import validate_input_limit
from ..model.limits import DEFAULT_LIMIT_SHARE, Limits
from ..model.prediction import PredictionTables
from ..moving.moving import budget_members, risk_split
from ..moving.moving_world import moving_world
from ..obstacle.obstacle import LQGObstacle
from ..obstacle.region import (
    DEFAULT_REFINE,
    LimitedObstacle,
    RegionObstacle,
    flow_parts,
    region_obstacle,
    region_rows,
    split_risk,
    symmetric_input_limits,
)
from .lateral import LateralOptions, select_or_step_aside
from .selection import GuidingPath, Selection, select_target
from .yielding import GoalYielding, clear_way_targets, select_at_goal

#: How many (cell, world) LQG-Obstacles a policy memoises: above the ≈ 220 cells the quadrotor
#: warms in its tube around a guiding path (docs/method.md §5), with room for a long path, so
#: that the start's cells are not evicted. The cells of one world share its grown primitives
#: and broad phase (``LQGObstacle.with_tables``), and the boxes' matrices are kept per
#: rotation, so an entry costs little beyond its cell's own tables.
MEMO_SIZE = 2048
#: How many region obstacles (limits) a policy memoises, least recently used first out, and
#: how many of the built cells ``SelectionPolicy.warm`` builds them for: a quadrotor cell's
#: region holds its own covariance tables (a few MB beside the parts its flow shares), so
#: the ≈ 220 cells of a path are not all kept; the others are built when a cycle first needs
#: them.
REGION_MEMO_SIZE = 64
#: How many worlds (version, size) a policy keeps the grown primitives of.
WORLD_MEMO_SIZE = 4
#: How many flows a policy keeps the region's shared parts of (``region.FlowParts``: the
#: flow's bounds and steps, the rows' drift and series terms, the mean tables; a few MB each):
#: the cells of a relinearised robot share one flow.
FLOW_MEMO_SIZE = 4


@dataclass(frozen=True)
class World:
    """The obstacles a selector sees in one cycle: workspace ``primitives`` (not grown) and a
    ``version`` that changes whenever a primitive's pose does (0 for a static world).

    ``moving``: obstacles whose motion is predicted (``core.moving.MovingObstacle``: a known
    velocity or timed waypoints, or a tracked estimate), tested on relative tables at ``time``
    (s, the cycle's simulated time) beside the ``primitives`` (docs/method.md §9). A moving
    primitive without a predicted motion is one of the ``primitives``, at its present pose.
    """

    primitives: tuple
    version: object = 0
    moving: tuple = ()
    time: float = 0.0


class PolicyMemo:
    """What a ``SelectionPolicy`` memoises, as an object several policies can share: the
    LQG-Obstacles per (cell, world version, size, p) (``obstacles``), one per world with its
    grown primitives and broad phase (``worlds``), the cells' covariance rows (``rows``) and
    control obstacles (``controls``), the region obstacles per loop (``regions``) and what the
    regions of one flow share (``flows``: ``region.FlowParts``).

    Every entry is a function of its key, of the robot model's cell and of the policy's
    settings, so policies of one robot model, one scenario (one world) and the same settings
    may share a memo and find what the others built: a sweep's runs of one scenario share one
    (``analysis.sweep.SweepTask``), and a quadrotor run then skips building an LQG-Obstacle per
    linearisation cell. ``claim`` refuses a policy of another robot, scenario or settings.
    """

    def __init__(self):
        self.obstacles: OrderedDict = OrderedDict()
        self.worlds: OrderedDict = OrderedDict()  # world key → an LQGObstacle of it
        self.rows: dict = {}
        self.controls: OrderedDict = OrderedDict()  # cell key → the cell's RegionObstacle
        self.regions: OrderedDict = OrderedDict()  # a loop's matrices (bytes) → its region
        self.flows: OrderedDict = OrderedDict()  # a flow, rows and grid → its FlowParts
        self._owner: tuple | None = None
        self._keep: tuple = ()  # the owner's objects, so that their ids stay theirs

    def claim(self, robot, scope, settings: tuple) -> None:
        """Bind this memo to ``robot`` (a robot model), ``scope`` (what fixes the world, such
        as the scenario; None: unspecified) and the policy ``settings``; raise
        ``LQGObsError`` if it is bound to others."""
        owner = (id(robot), id(scope), settings)
        if self._owner is None:
            self._owner, self._keep = owner, (robot, scope)
        elif self._owner != owner:
            raise LQGObsError(
                "a PolicyMemo is shared only between policies of one robot model and scenario "
                "with the same p, bound, between_samples and input limit "
                f"(bound to {self._owner[2]}, asked for {settings})"
            )


def resolve_limits(robot, limits, input_limit) -> Limits | None:
    """The policy's ``Limits`` from its ``limits`` and ``input_limit`` keywords (at most one),
    None when neither is given or the limits bound nothing."""
    if limits is not None and input_limit is not None:
        raise LQGObsError("give limits or input_limit, not both")
    if input_limit is not None:
        m = np.asarray(robot.controller_gains()[3], dtype=float).size
        limits = symmetric_input_limits(
            validate_input_limit(input_limit, m), m, DEFAULT_LIMIT_SHARE
        )
    if limits is None:
        return None
    if not isinstance(limits, Limits):
        raise LQGObsError(f"limits must be a Limits or None, got {limits!r}")
    return limits if limits.active else None


def initial_covariance_rows(tables: PredictionTables, C: np.ndarray) -> np.ndarray:
    """(C̃ F^j)[:, :n] (J − 1, d, n): how an initial estimation error reaches the configuration
    at each finite tabulated time (``C`` (d, n), F the tables' one-step transition)."""
    F = tables.step[0]
    n = F.shape[0] // 2
    Ct = np.hstack([np.asarray(C, dtype=float), np.zeros((C.shape[0], n))])
    rows = np.empty((tables.num_times - 1, C.shape[0], n))
    for j in range(rows.shape[0]):
        rows[j] = Ct[:, :n]
        Ct = Ct @ F
    return rows


def tables_with_initial_covariance(tables, rows, P_nominal, P) -> PredictionTables:
    """``tables`` with Σ_q(t_j) for the initial covariance ``P`` (n, n) instead of
    ``P_nominal``; ``rows`` from ``initial_covariance_rows``. The ∞ entry is unchanged."""
    dP = np.asarray(P, dtype=float) - np.asarray(P_nominal, dtype=float)
    sigma = tables.Sigma_q.copy()
    sigma[:-1] += np.einsum("jan,nm,jbm->jab", rows, dP, rows)
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
    # Also updates the covariance that bounds Σ_q between the tabulated times.
    return tables.with_initial_covariance_change(sigma, dP)


class SelectionPolicy:
    """Target selection for ``robot`` (a ``robots.RobotModel``) along ``path``.

    ``p``, ``bound``: the LQG-Obstacle's. ``lookahead`` (m; default the robot's): only the
    candidates within this distance of the estimated configuration are offered (at least the
    nearest). ``between_samples``: the LQG-Obstacles' (default True; False tests the
    tabulated grid only, as ``lqgobs bench`` does to compare the bounds there). The memo of
    LQG-Obstacles and covariance rows is keyed by (cell, world version) and changes no answer;
    ``memo`` (a ``PolicyMemo``; default a new one) may be shared with other policies of the
    same robot model, settings and world, which ``memo_scope`` (the scenario, say) names.
    ``limits`` (a ``core.limits.Limits``; None: none): the targets whose predicted input or
    state leaves the limits with probability above ``share · p`` at some instant (the region
    obstacle, ``core.region``; docs/method.md, "Limits and the trusted region") are excluded
    together with the LQG-Obstacle, which then keeps ``(1 − share) p`` (``split_risk``): by
    Boole's inequality P(collision or some limit violated, at an instant) ≤ p. The blocked
    cycles' fallbacks obey the limits too (``selection.blocked_selection``). ``input_limit``
    (a number or one per input, in the input's units) is the symmetric input-only
    ``Limits(−u_max, u_max)`` at the default share; give one of the two.
    """

    def __init__(
        self,
        robot,
        path: GuidingPath,
        *,
        p: float,
        bound: str,
        lookahead=None,
        between_samples: bool = True,
        limits: Limits | None = None,
        input_limit=None,
        lateral: LateralOptions | None = None,
        memo: PolicyMemo | None = None,
        memo_scope=None,
    ):
        self.robot = robot
        if lateral is not None and not isinstance(lateral, LateralOptions):
            raise LQGObsError(f"lateral must be a LateralOptions or None, got {lateral!r}")
        self.lateral = lateral
        self.yielding: GoalYielding | None = None
        self.path = path
        self.p = p
        self.bound = bound
        self.between_samples = bool(between_samples)
        look = robot.lookahead if lookahead is None else lookahead
        if look is not None and not float(look) > 0:
            raise LQGObsError(f"lookahead must be > 0 m, got {look!r}")
        self.lookahead = None if look is None else float(look)
        self.limits = resolve_limits(robot, limits, input_limit)
        self.collision_p = self.p
        if self.limits is not None:
            self.collision_p, self.region_p = split_risk(self.p, self.limits.share)
        if memo is None:
            memo = PolicyMemo()
        elif not isinstance(memo, PolicyMemo):
            raise LQGObsError(f"memo must be a PolicyMemo or None, got {memo!r}")
        limit = None if self.limits is None else self.limits.key()
        memo.claim(robot, memo_scope, (self.p, self.bound, self.between_samples, limit))
        self.memo = memo

    def clear_memos(self) -> None:
        """Let go of the memo (LQG-Obstacles, covariance rows, control obstacles; they are
        rebuilt on demand, with the same answers) and start an empty one: what
        ``simulate.run_scenario`` calls when a run ends, since a Drake diagram holding Python
        systems is not freed (see ``simulate.release_caches``). A memo shared with other
        policies is left as it is for them."""
        self.memo = PolicyMemo()

    def static_p(self, world: World) -> float:
        """The part of ``p`` the primitives of ``world`` keep beside its ``moving`` obstacles
        (``core.moving.risk_split``; all of p without moving obstacles)."""
        if not world.moving:
            return self.collision_p
        known, uncertain = budget_members(world.moving)
        p_static, _, _ = risk_split(
            self.collision_p,
            bound=self.bound,
            has_static=bool(world.primitives),
            known=known,
            uncertain_weights=uncertain,
        )
        return p_static or self.collision_p

    def obstacle(self, cell, world: World) -> LQGObstacle:
        """The LQG-Obstacle of ``world``'s primitives for the loop ``cell`` (memoised), at
        ``static_p(world)``."""
        p = self.static_p(world)
        key = (cell.key, world.version, len(world.primitives), p)
        memo = self.memo.obstacles
        found = memo.get(key)
        if found is not None:
            memo.move_to_end(key)
            return found
        built = self._for_world(world, cell, cell.tables, p)
        memo[key] = built
        while len(memo) > MEMO_SIZE:
            memo.popitem(last=False)
        return built

    def _for_world(self, world: World, cell, tables, p: float) -> LQGObstacle:
        """A new LQG-Obstacle of ``world`` on ``tables`` at ``p``: from a kept one of the same
        world (sharing its grown primitives and broad phase) when there is one."""
        wkey = (world.version, len(world.primitives), p)
        worlds = self.memo.worlds
        base = worlds.get(wkey)
        if base is not None:
            worlds.move_to_end(wkey)
            return base.with_tables(cell, tables)
        built = LQGObstacle(
            cell,
            world.primitives,
            p=p,
            bound=self.bound,
            tables=tables,
            between_samples=self.between_samples,
        )
        worlds[wkey] = built
        while len(worlds) > WORLD_MEMO_SIZE:
            worlds.popitem(last=False)
        return built

    def warm(self, world: World) -> int:
        """Build the LQG-Obstacles of ``world`` for every loop cell the robot has built (after
        ``robot.warm_along``), so that cycles along the path find them; returns how many."""
        keys = self.robot.cached_keys()
        for i, key in enumerate(keys):
            cell = self.robot.cell(key)
            self.obstacle(cell, world).prepare()
            if self.limits is not None and i < REGION_MEMO_SIZE:
                self.region_obstacle(cell)
        return len(keys)

    def degraded_obstacle(self, cell, world: World, covariance) -> LQGObstacle:
        """The LQG-Obstacle of ``cell`` for an estimate of error covariance ``covariance``."""
        rows = self.memo.rows.get(cell.key)
        if rows is None:
            rows = initial_covariance_rows(cell.tables, cell.closed_loop.model.C)
            self.memo.rows[cell.key] = rows
        tables = tables_with_initial_covariance(cell.tables, rows, cell.closed_loop.P, covariance)
        return self._for_world(world, cell, tables, self.static_p(world))

    def region_obstacle(self, cell, covariance=None) -> RegionObstacle:
        """The region obstacle of the loop ``cell`` at ``share · p`` (memoised per cell; for
        an estimate of error covariance ``covariance`` (n, n), built anew from the cell's).
        Cells of one loop share it (``PolicyMemo.regions``)."""
        memo = self.memo.controls
        found = memo.get(cell.key)
        if found is None:
            found = self._build_region(cell)
            memo[cell.key] = found
            while len(memo) > REGION_MEMO_SIZE:
                memo.popitem(last=False)
        else:
            memo.move_to_end(cell.key)
        if covariance is None:
            return found
        tables = found.tables.with_initial_covariance(cell.closed_loop.P, covariance)
        return RegionObstacle(
            tables, found.lower, found.upper, found.p,
            between_samples=self.between_samples, names=found.names,
        )  # fmt: skip

    def _build_region(self, cell) -> RegionObstacle:
        """The region obstacle of ``cell``, or the one already built for a cell of the same
        loop (its flow, one-step transition, initial covariance and grid equal to the bit:
        the quadrotor's hover cells share them), whose tables would be the same. Cells of one
        flow, rows and grid share its ``region.FlowParts`` (``PolicyMemo.flows``), so that a new
        cell computes little beyond its covariances."""
        _, _, x_bar, u_bar = self.robot.controller_gains()
        loop, tables = cell.closed_loop, cell.tables
        parts = (loop.A_aug, loop.B_aug, loop.M_aug, loop.P, loop.L, loop.E, *tables.step)
        key = tuple(np.asarray(a, dtype=float).tobytes() for a in parts)
        key += (tables.time_step, tables.num_times)
        found = self.memo.regions.get(key)
        if found is not None:
            self.memo.regions.move_to_end(key)
            return found
        # What depends on the flow alone (with the means, unless the cell's step acts on
        # them otherwise: ``region.row_tables``) is shared by the cells of one flow.
        rows = region_rows(loop, self.limits, x_bar, u_bar)
        parts = (loop.A_aug, loop.B_aug, loop.M_aug, rows.rows, rows.scale)
        fkey = tuple(np.asarray(a, dtype=float).tobytes() for a in parts)
        fkey += (tables.time_step, tables.num_times, self.between_samples)
        flows = self.memo.flows
        shared = flows.get(fkey)
        if shared is None:
            shared = flows[fkey] = flow_parts(
                loop, rows, tables.time_step, tables.num_times, refine=DEFAULT_REFINE,
                between_samples=self.between_samples,
            )  # fmt: skip
            while len(flows) > FLOW_MEMO_SIZE:
                flows.popitem(last=False)
        else:
            flows.move_to_end(fkey)
        found = region_obstacle(
            loop, tables, self.limits, self.region_p, x_bar=x_bar, u_bar=u_bar,
            between_samples=self.between_samples, parts=shared,
        )  # fmt: skip
        self.memo.regions[key] = found
        while len(self.memo.regions) > REGION_MEMO_SIZE:
            self.memo.regions.popitem(last=False)
        return found

    def rest_risk(self, x_rest) -> tuple[float, str]:
        """``(risk, name)`` for a robot settled at rest at the configuration of ``x_rest``
        (n): the region obstacle's stationary (t = ∞) Boole bound on P(some limit violated)
        with its target where it rests, capped at 1, and the name of the bound whose tails
        are largest. Above ``region_p`` no target can be certified: the robot's own noise at
        rest already spends the limits' share of p (docs/method.md, "Limits and the trusted
        region"). Needs ``limits``."""
        if self.limits is None:
            raise LQGObsError("rest_risk needs a policy with limits")
        x_rest = np.asarray(x_rest, dtype=float)
        region = self.region_obstacle(self.robot.cell_at(x_rest))
        x_lin = self.robot.linear_coordinates(x_rest)
        rest = np.asarray(self.robot.configuration(x_rest), dtype=float)[None]
        last = region.num_fine - 1  # the t = ∞ entry: the fine times only, no sub-steps
        z_hi, z_lo = region.margins(x_lin, rest, fine=last)
        tails = ndtr(-z_hi[last, 0]) + ndtr(-z_lo[last, 0])
        return float(min(tails.sum(), 1.0)), region.names[int(np.argmax(tails))]

    def offered(self, position) -> np.ndarray:
        """Indices (ascending) of the path candidates offered at ``position`` (d,)."""
        cands = self.path.candidates
        if self.lookahead is None:
            return np.arange(cands.shape[0])
        dist = np.linalg.norm(cands - np.asarray(position, dtype=float)[None, :], axis=1)
        idx = np.flatnonzero(dist <= self.lookahead)
        return idx if idx.size else np.array([int(np.argmin(dist))])

    def with_lateral(self, lateral: LateralOptions | None) -> SelectionPolicy:
        """This policy with lateral candidates ``lateral`` (None: off), sharing its memos."""
        if lateral is not None and not isinstance(lateral, LateralOptions):
            raise LQGObsError(f"lateral must be a LateralOptions or None, got {lateral!r}")
        other = copy.copy(self)
        other.lateral = lateral
        return other

    def with_yielding(self, yielding: GoalYielding | None) -> SelectionPolicy:
        """This policy with the rule ``yielding`` (``core.selection.yielding.GoalYielding``;
        None: off) for the cycles it is told its robot holds its goal, sharing its memos."""
        if yielding is not None and not isinstance(yielding, GoalYielding):
            raise LQGObsError(f"yielding must be a GoalYielding or None, got {yielding!r}")
        other = copy.copy(self)
        other.yielding = yielding
        return other

    def obstacles_at(self, x_hat, world: World, covariance=None):
        """What a cycle at estimate ``x_hat`` (n,) tests: ``(cell, obstacle, static)``, the
        loop cell, the union of everything certified (the LQG-Obstacle of the world's
        primitives and moving obstacles at ``collision_p``, and the region of the limits at
        their share) and the same without the moving obstacles."""
        cell = self.robot.cell_at(x_hat)
        if covariance is None:
            static = self.obstacle(cell, world)
        else:
            static = self.degraded_obstacle(cell, world, covariance)
        obstacle = static
        if world.moving:
            obstacle = moving_world(static, world.moving, now=world.time, p=self.collision_p)
        if self.limits is not None:
            region = self.region_obstacle(cell, covariance)
            obstacle = LimitedObstacle(obstacle, region)
            static = LimitedObstacle(static, region)
        return cell, obstacle, static

    def contains(self, x_hat, targets, world: World, covariance=None) -> np.ndarray:
        """(k,) bool: which of ``targets`` (k, d) a cycle at estimate ``x_hat`` (n,) in
        ``world`` would refuse (``obstacles_at``)."""
        _, obstacle, _ = self.obstacles_at(x_hat, world, covariance)
        x_lin = self.robot.linear_coordinates(x_hat)
        targets = np.asarray(targets, dtype=float).reshape(-1, np.size(self.path.goal))
        return obstacle.contains(x_lin, targets)

    def __call__(self, x_hat, last_target, world: World, covariance=None, *,
                 holding: bool = False, wished: World | None = None) -> Selection:  # fmt: skip
        """Choose the target for estimate ``x_hat`` (n,) holding ``last_target`` (d,).
        ``holding``: the robot holds its goal (``core.selection.yielding.holds_goal``); with
        a ``yielding`` rule it then keeps its goal or steps aside round it
        (``select_at_goal``; docs/method.md §9, "Giving way at the goal") before the usual
        selection; ``wished``: ``world`` with each peer heading for the target it wishes
        (``wish``), which a robot holding its goal also makes way for."""
        cell, obstacle, static = self.obstacles_at(x_hat, world, covariance)
        x_lin = self.robot.linear_coordinates(x_hat)
        if holding and self.yielding is not None:
            last = self.path.candidates.shape[0] - 1
            hoped = None if wished is None else self.obstacles_at(x_hat, wished, covariance)[1]
            sel = select_at_goal(obstacle, x_lin, self.yielding, last, hoped)
            if sel is not None:
                return dataclasses.replace(sel, key=cell.key)
        position = self.robot.configuration(x_hat)
        idx = self.offered(position)
        if self.lateral is None or not world.moving:
            sel = select_target(obstacle, self.path.candidates[idx], x_lin, last_target)
            index = int(idx[sel.index]) if sel.index >= 0 else -1
            return dataclasses.replace(sel, index=index, key=cell.key)
        here = int(idx[np.argmin(np.linalg.norm(self.path.candidates[idx] - position, axis=1))])
        sel = select_or_step_aside(
            obstacle, static, x_lin, self.path, idx, here, last_target, self.lateral,
            radius=self.robot.radius,
        )  # fmt: skip
        if sel.blocked and sel.fallback != "approach" and self.yielding is not None:
            sel = self._clear_way(obstacle, x_lin, position, here, sel)
        return dataclasses.replace(sel, key=cell.key)

    def wish(self, x_hat, selection: Selection) -> np.ndarray:
        """The target (d,) the robot at estimate ``x_hat`` (n,) wishes for after
        ``selection``: its target, or, for a blocked cycle, the furthest path candidate
        offered (``offered``), which peers holding their goals make way for
        (``yielding.select_at_goal``)."""
        if not selection.blocked:
            return np.asarray(selection.target, dtype=float).copy()
        idx = self.offered(self.robot.configuration(x_hat))
        return self.path.candidates[int(idx[-1])].copy()

    def _clear_way(self, obstacle, x_lin, position, here: int, sel: Selection) -> Selection:
        """A blocked cycle's choice when the robot stands in another robot's way: the first
        free target of ``yielding.clear_way_targets`` (``fallback`` ``"clear_way"``), else
        ``sel`` (docs/method.md §9, "Gridlock")."""
        targets = clear_way_targets(position, self.path.tangents[here], self.yielding)
        if targets is None or targets.shape[0] == 0:
            return sel
        free = np.flatnonzero(~obstacle.contains(x_lin, targets))
        if free.size == 0:
            return sel
        return Selection(targets[int(free[0])].copy(), -1, True, "clear_way")


def rest_limits_problem(policy: SelectionPolicy, x_rest) -> str | None:
    """None when ``policy``'s robot can rest at the configuration of ``x_rest`` (n) within
    its limits (``SelectionPolicy.rest_risk`` at most the limits' share of p, or no limits);
    else a sentence saying which bound it leaves and how often."""
    if policy.limits is None:
        return None
    risk, name = policy.rest_risk(x_rest)
    if risk <= policy.region_p:
        return None
    return (
        f"the robot cannot rest within its limits: at rest it leaves them (worst: {name}) "
        f"with probability {risk:.3g} per instant, above their share of p ({policy.region_p:.3g})"
    )
