"""The LQG-Obstacle selector as a Drake system: one for every robot.

Every ``period`` s from t = 0 the selector reads the estimate and the world (the obstacles,
from the SceneGraph's query port, so that geometry that moves needs no other change), calls
its policy (``core.selection.policy.SelectionPolicy``) and holds the chosen target in discrete
state.

Overruns. A cycle whose computation took longer than ``period`` of wall-clock time is an
overrun and is counted (``status`` field ``overrun_cycles``). The simulated clock does not
wait for the computation, so by default the result is still applied at its instant: runs stay
deterministic for a seed, whatever the machine's load. With ``discard_late=True`` (real-time
emulation) a late result is discarded and the held target kept, as a real-time executor must;
the prediction behind the held target assumed it held, so the guarantee is kept. The cycles
``injected_overruns`` (0-based) are made to take ``overrun_delay_s`` and are always discarded.

Several robots (``team``; docs/method.md §9, the reciprocal setting of the LQR-Obstacles
papers). A selector given ``peers`` has an input ``"peers"``: each other robot's estimate and
held target, concatenated. At each cycle it reads every other robot b's broadcast (its
estimate, its target, b's prediction tables at its estimate from b's model, b's radius, the
cycle's time) and adds the peers, as ``core.moving.moving.MovingBalls`` (``peer_balls``: the
robots of one model and cell in one batch), to the world's moving obstacles: b as an
uncertain moving obstacle under its chosen target, with covariance Σ_a + Σ_b, at the share
of the pairwise budget its ``Peer.responsibility`` gives (the two shares of a pair add up to
at most 1; ``team.pair_share``). Who yields: the selectors' updates are staggered
(``offset``: robot k of N at k·period/N), so no two choose at once; each chooses on the
freshest targets of the others, and a robot whose path ahead is covered by a peer's certified
motion holds back (a blocked cycle) while the one that chose first goes on.

Giving way at the goal (docs/method.md §9). A selector of a team keeps a flag in discrete
state, output ``"holding"``: whether its robot holds its goal
(``core.selection.yielding.holds_goal``, from the policy's ``yielding`` rule; always 0
without one), broadcast with its estimate and target. Each pair's share then follows both
flags (``peer_shares``: the robot holding its goal yields to one on its way; a change lowers
the robot's share at once and raises it one cycle later), and the policy is told the flag
(``holding=``), so that a robot at its goal steps aside round it when a peer comes. Each
selector also broadcasts the target it wishes for (output ``"wish"``: its target, or, after a
blocked cycle, ``SelectionPolicy.wish``), and a robot holding its goal makes way for the
peers' wishes too (``wished=``: the world with each peer heading for its wish); what it flies
is certified against the real broadcasts.

Tracked obstacles (docs/method.md §9, "Tracking an obstacle"). A selector given ``tracks``
(``systems.tracker.Track``) has an input ``"tracks"``: the ``track`` output of each of the
robot's ``ObstacleTracker`` s, concatenated. At each cycle it predicts every track to the
cycle's time (``systems.tracker.track_obstacles``) and adds the uncertain ``MovingObstacle`` s
to the world's moving obstacles; its reader leaves their geometry out (the SceneGraph poses it
along the true motion, which only the ground truth sees).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ..core.moving.moving import RECIPROCAL_RESPONSIBILITY, peer_balls
from ..core.moving.peer_reach import broadcast_groups, cell_tables
from ..core.selection.selection import Selection
from ..core.selection.yielding import holds_goal, shares_for
from .tracker import track_obstacles

#: Layout of the selector's ``"status"`` output and discrete state.
STATUS_FIELDS = (
    "blocked",
    "candidate_index",
    "compute_ms",
    "cycles",
    "blocked_cycles",
    "overrun_cycles",
)


def status_record(selection: Selection, elapsed_ms: float, overrun: bool, previous) -> list:
    """The selector's next ``status`` (``STATUS_FIELDS``) after ``selection``, given the
    ``previous`` status vector: blocked flag, candidate index, compute time, running counts."""
    return [
        float(selection.blocked),
        float(selection.index),
        elapsed_ms,
        previous[3] + 1,
        previous[4] + float(selection.blocked),
        previous[5] + float(overrun),
    ]


@dataclass(frozen=True, eq=False)
class Peer:
    """Another robot as a selector sees it: its ``name``, robot ``model``
    (``robots.RobotModel``: its prediction tables at an estimate, its radius) and the
    ``responsibility`` this robot takes for the pair (its share of the pairwise budget,
    ``core.moving.moving.peer_obstacle``; the pair's two shares add up to at most 1) while
    neither or both of them hold their goals (docs/method.md §9, "Giving way at the goal":
    otherwise ``core.selection.yielding.pair_share_now`` gives the share)."""

    name: str
    model: object
    responsibility: float = RECIPROCAL_RESPONSIBILITY

    @property
    def size(self) -> int:
        """Entries of this peer in the ``"peers"`` input: its estimate (n), target (d),
        holding flag (1: 1.0 while it holds its goal, else 0.0) and wished target (d)."""
        return self.model.num_states + 2 * self.model.dim + 1


def peer_broadcasts(peers, values) -> list:
    """``(peer, x_hat (n,), target (d,), holding, wish (d,))`` for each of ``peers`` from the
    ``"peers"`` input ``values`` (Σ ``Peer.size``: each estimate, target, flag and wished
    target in turn; read as arrays, ``core.moving.peer_reach.broadcast_groups``)."""
    out = [None] * len(peers)
    layouts = [(peer.model.num_states, peer.model.dim) for peer in peers]
    for group in broadcast_groups(layouts, values):
        for j, i in enumerate(group.index.tolist()):
            row = (group.x_hats[j], group.targets[j], bool(group.holding[j]), group.wishes[j])
            out[i] = (peers[i], *row)
    return out


def peer_obstacles(peers, values, now: float, shares=None, wished: bool = False) -> tuple:
    """The other robots of a team as ``core.moving.moving.MovingBalls`` (one per prediction
    tables: the peers of one robot model and loop cell together; each ball is the
    ``core.moving.moving.peer_obstacle`` of its broadcast) from the ``"peers"`` input ``values``
    (``peer_broadcasts``) at ``now`` s. ``shares`` (one per peer): this robot's share of each
    pair's budget (default each ``Peer.responsibility``). ``wished``: each peer heading for
    its wished target instead of its target."""
    if shares is None:
        shares = [peer.responsibility for peer in peers]
    shares = np.asarray(shares, dtype=float).reshape(-1)
    batches: dict = {}  # id(tables) → (tables, the group, its rows), by first peer
    layouts = [(peer.model.num_states, peer.model.dim) for peer in peers]
    for group in broadcast_groups(layouts, values):
        models = [peers[i].model for i in group.index.tolist()]
        for j, tables in enumerate(cell_tables(models, group.x_hats)):
            batches.setdefault(id(tables), (tables, group, []))[2].append(j)
    out = []
    for tables, group, rows in sorted(batches.values(), key=lambda b: b[1].index[b[2][0]]):
        index = group.index[rows]
        members = [peers[i] for i in index.tolist()]
        goals = group.wishes if wished else group.targets
        out.append(
            peer_balls(
                tables,
                group.x_hats[rows],
                goals[rows],
                [peer.model.radius for peer in members],
                time=now,
                responsibilities=shares[index],
                names=[f"robot {peer.name}" for peer in members],
            )
        )
    return tuple(out)


def peer_shares(peers, values, before: bool, now: bool, rule) -> list:
    """This robot's share of each pair's budget this cycle (``core.selection.yielding
    .pair_share_now``) from its holding flags ``before`` (its last cycle's) and ``now`` and
    each peer's broadcast flag; ``rule``: its ``GoalYielding`` (None: the fixed
    ``Peer.responsibility``)."""
    base = [peer.responsibility for peer in peers]
    if rule is None:
        return base
    base = np.array(base, dtype=float)
    holding = np.zeros(len(peers), dtype=bool)
    layouts = [(peer.model.num_states, peer.model.dim) for peer in peers]
    for group in broadcast_groups(layouts, values):
        holding[group.index] = group.holding
    shares = np.minimum(
        shares_for(base, before, holding, rule.yield_share),
        shares_for(base, now, holding, rule.yield_share),
    )
    return shares.tolist()


def held_selection(last_target) -> Selection:
    """What a discarded (late) cycle yields: the held target and the held cell key."""
    return Selection(np.array(last_target, dtype=float), -1, False, "overrun", key=None)


class LQGObstacleSelector(LeafSystem):
    """Picks a target outside the LQG-Obstacle every ``period`` s and holds it.

    ``policy(x_hat, last_target, world, covariance) -> Selection`` (``core.selection.policy``);
    ``reader``: a ``scene.ObstacleReader`` turning the query object into the world.
    Input ports ``"x_hat"`` (n), ``"geometry_query"`` (the SceneGraph's query object) and,
    optional, ``"covariance"`` (n²) and ``"degraded"`` (1): while degraded the policy is given
    the estimate's covariance. Output ports (discrete state): ``"target"`` (d, m), ``"status"``
    (``STATUS_FIELDS``: blocked flag, candidate index, the cycle's wall-clock compute time in
    ms (reading the world, the peers and tracks included), running counts of cycles, blocked
    cycles and overruns) and, when
    ``linearization_size`` > 0, ``"linearization"``: the key of the loop cell the cycle used
    (the estimator's next update applies it). ``peers`` (``Peer``): the other robots of a
    team, read from the input ``"peers"`` (module doc), with the outputs ``"holding"`` (1: 1.0
    while the robot holds its goal) and ``"wish"`` (d, m: the target it wishes for; module
    doc); ``tracks``
    (``systems.tracker.Track``): the robot's tracked obstacles, read from the input
    ``"tracks"`` (Σ ``Track.size``; module doc); ``offset`` (s, in [0, period)): the phase of
    the periodic update.
    """

    def __init__(
        self,
        policy,
        reader,
        *,
        num_states: int,
        initial_target,
        initial_key=(),
        period: float = 1.0 / 30.0,
        discard_late: bool = False,
        injected_overruns=(),
        overrun_delay_s: float = 0.05,
        peers=(),
        tracks=(),
        offset: float = 0.0,
    ):
        super().__init__()
        self.policy = policy
        self.reader = reader
        self.period = float(period)
        self.discard_late = bool(discard_late)
        self.injected_overruns = frozenset(int(c) for c in injected_overruns)
        self.overrun_delay_s = float(overrun_delay_s)
        self.peers = tuple(peers)
        self.tracks = tuple(tracks)
        self.offset = float(offset)
        if not 0.0 <= self.offset < self.period:
            raise ValueError(f"offset must be in [0, period), got {offset!r}")
        initial_key = np.asarray(initial_key, dtype=float).reshape(-1)
        self.x_hat_input = self.DeclareVectorInputPort(name="x_hat", size=num_states)
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self.covariance_input = self.DeclareVectorInputPort("covariance", num_states**2)
        self.degraded_input = self.DeclareVectorInputPort("degraded", 1)
        self.peers_input = None
        if self.peers:
            size = sum(peer.size for peer in self.peers)
            self.peers_input = self.DeclareVectorInputPort("peers", size)
        self.tracks_input = None
        if self.tracks:
            size = sum(track.size for track in self.tracks)
            self.tracks_input = self.DeclareVectorInputPort("tracks", size)
        self._target_index = self.DeclareDiscreteState(np.asarray(initial_target, dtype=float))
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=self.offset, update=self._update
        )
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
        self.yielding = getattr(policy, "yielding", None) if self.peers else None
        self._holding_index = self._wish_index = None
        if self.peers:
            self._holding_index = self.DeclareDiscreteState(np.zeros(1))
            self.DeclareStateOutputPort("holding", self._holding_index)
            self._wish_index = self.DeclareDiscreteState(np.asarray(initial_target, float))
            self.DeclareStateOutputPort("wish", self._wish_index)
        self._key_index = None
        if initial_key.size:
            self._key_index = self.DeclareDiscreteState(initial_key)
            self.DeclareStateOutputPort("linearization", self._key_index)

    def release_caches(self) -> None:
        """Forget the policy's memoised LQG-Obstacles (``SelectionPolicy.clear_memos``; a
        wrapped policy without memos is left alone). Answers are unchanged: they are rebuilt
        on demand."""
        clear = getattr(self.policy, "clear_memos", None)
        if clear is not None:
            clear()

    def _covariance(self, context):
        if self.degraded_input.HasValue(context) and self.degraded_input.Eval(context)[0] > 0.5:
            n = self.x_hat_input.size()
            return self.covariance_input.Eval(context).reshape(n, n)
        return None

    def world(self, context):
        """The world (``core.selection.policy.World``) this selector sees in its ``context``: what a
        cycle at that instant is given (for diagnostics: ``simulate.stall_reason``)."""
        return self._world(context)

    def holding_flags(self, context) -> tuple[bool, bool]:
        """``(before, now)``: whether the robot held its goal at its last cycle (the
        ``"holding"`` state its peers see) and whether it holds it at a cycle in ``context``
        (``core.selection.yielding.holds_goal`` at the estimate; False without the policy's
        ``yielding`` rule)."""
        if self._holding_index is None:
            return False, False
        before = bool(context.get_discrete_state(self._holding_index).get_value()[0] > 0.5)
        if self.yielding is None:
            return before, False
        position = self.policy.robot.configuration(self.x_hat_input.Eval(context))
        return before, holds_goal(position, before, self.yielding)

    def _some_wish_differs(self, context) -> bool:
        """Whether some peer wishes for another target than the one it flies (a world with
        the wishes is then another world)."""
        values = self.peers_input.Eval(context)
        return any(
            not np.array_equal(wish, target)
            for _, _, target, _, wish in peer_broadcasts(self.peers, values)
        )

    def _world(self, context, flags=None, wished: bool = False):
        """The world of this cycle: the SceneGraph's obstacles, the tracked obstacles and,
        for a team, the peers at this cycle's shares (``peer_shares`` of the holding
        ``flags``, default ``holding_flags``), each heading for its wished target if
        ``wished``."""
        return self._with_peers(self._scene_world(context), context, flags, wished)

    def _scene_world(self, context):
        """The world of this cycle without the peers: the SceneGraph's obstacles and the
        tracked obstacles."""
        now = context.get_time()
        world = self.reader.read(self.query_input.Eval(context), now)
        if self.tracks_input is None:
            return world
        tracked = track_obstacles(self.tracks, self.tracks_input.Eval(context), now)
        return dataclasses.replace(world, moving=tuple(world.moving) + tracked, time=now)

    def _with_peers(self, world, context, flags=None, wished: bool = False):
        """``world`` (``_scene_world``) with the peers of a team added (``_world``)."""
        if self.peers_input is None:
            return world
        now = context.get_time()
        values = self.peers_input.Eval(context)
        before, holding = self.holding_flags(context) if flags is None else flags
        shares = peer_shares(self.peers, values, before, holding, self.yielding)
        peers = peer_obstacles(self.peers, values, now, shares, wished=wished)
        return dataclasses.replace(world, moving=tuple(world.moving) + peers, time=now)

    def _update(self, context, discrete_state):
        x_hat = self.x_hat_input.Eval(context)
        last = context.get_discrete_state(self._target_index).get_value()
        status = context.get_discrete_state(self._status_index).get_value()
        covariance = self._covariance(context)
        injected = int(status[3]) in self.injected_overruns
        start = time.perf_counter()
        flags = self.holding_flags(context)
        scene = self._scene_world(context)
        world = self._with_peers(scene, context, flags)
        if self.yielding is None:
            selection = self.policy(x_hat, last, world, covariance)
        else:
            wished = None
            if flags[1] and self._some_wish_differs(context):
                wished = self._with_peers(scene, context, flags, wished=True)
            selection = self.policy(x_hat, last, world, covariance, holding=flags[1], wished=wished)
        if injected:
            while time.perf_counter() - start < self.overrun_delay_s:
                time.sleep(0.002)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        overrun = injected or elapsed_ms > 1e3 * self.period
        discarded = injected or (overrun and self.discard_late)
        if discarded:
            selection = held_selection(last)
            flags = (flags[0], flags[0])  # the held target's share: the flag stays
        discrete_state.get_mutable_vector(self._target_index).SetFromVector(selection.target)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            status_record(selection, elapsed_ms, overrun, status)
        )
        if self._holding_index is not None:
            discrete_state.get_mutable_vector(self._holding_index).SetFromVector([float(flags[1])])
            wish = selection.target
            if self.yielding is not None and not discarded:
                wish = self.policy.wish(x_hat, selection)
            discrete_state.get_mutable_vector(self._wish_index).SetFromVector(wish)
        if self._key_index is not None and selection.key is not None:
            discrete_state.get_mutable_vector(self._key_index).SetFromVector(
                np.asarray(selection.key, dtype=float)
            )
        return EventStatus.Succeeded()
