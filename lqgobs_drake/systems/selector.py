"""The LQG-Obstacle selector as a Drake system, and the control cycle it runs.

Every ``period`` s from t = 0 the selector reads the estimate and the world (the obstacles,
from the SceneGraph's query port, so that geometry that moves needs no other change), calls
its policy (``core.selection.policy.SelectionPolicy``) and holds the chosen target in discrete
state. The cycle itself is ``SelectorCycle.step``, free of Drake's system machinery: from what
the cycle reads (``CycleInputs``) and what the selector held (``SelectorState``) to the new
state. ``LQGObstacleSelector`` runs it for one robot; the team selector
(``systems.team_selector``) runs it for every robot of a team, one after the other.

Overruns. A cycle whose computation took longer than ``period`` of wall-clock time is an
overrun and is counted (``status`` field ``overrun_cycles``). The simulated clock does not
wait for the computation, so by default the result is still applied at its instant: runs stay
deterministic for a seed, whatever the machine's load. With ``discard_late=True`` (real-time
emulation) a late result is discarded and the held target kept, as a real-time executor must;
the prediction behind the held target assumed it held, so the guarantee is kept. The cycles
``injected_overruns`` (0-based) are made to take ``overrun_delay_s`` and are always discarded.

Several robots (``team``; docs/method.md §9, the reciprocal setting of the LQR-Obstacles
papers). A cycle given ``peers`` reads a ``"peers"`` vector: each other robot's estimate,
held target, holding flag and wished target, concatenated (``peer_broadcasts``). From each
other robot b's broadcast (its estimate, its target, b's prediction tables at its estimate
from b's model, b's radius, the cycle's time) it adds the peers, as
``core.moving.moving.MovingBalls`` (``peer_balls``: the robots of one model and cell in one
batch), to the world's moving obstacles: b as an uncertain moving obstacle under its chosen
target, with covariance Σ_a + Σ_b, at the share of the pairwise budget its
``Peer.responsibility`` gives (the two shares of a pair add up to at most 1;
``team.pair_share``). Who yields: the robots of a team choose one after the other
(``systems.team_selector``), so no two choose at once; each chooses on the freshest targets
of the others, and a robot whose path ahead is covered by a peer's certified motion holds
back (a blocked cycle) while the one that chose first goes on. A one-robot selector given
``peers`` has an input ``"peers"`` carrying the vector.

Giving way at the goal (docs/method.md §9). The selector of a robot of a team keeps a flag in
discrete state, output ``"holding"``: whether its robot holds its goal
(``core.selection.yielding.holds_goal``, from the policy's ``yielding`` rule; always 0
without one), broadcast with its estimate and target. Each pair's share then follows both
flags (``peer_shares``: the robot holding its goal yields to one on its way; a change lowers
the robot's share at once and raises it one cycle later), and the policy is told the flag
(``holding=``), so that a robot at its goal steps aside round it when a peer comes. Each
robot also broadcasts the target it wishes for (output ``"wish"``: its target, or, after a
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
from ..core.selection.yielding import holds_goal, pair_shares_now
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


def peer_groups(peers, values) -> list:
    """The ``"peers"`` input ``values`` of ``peers`` as arrays, one
    ``core.moving.peer_reach.BroadcastGroup`` per robot layout (n, d)."""
    return broadcast_groups([(peer.model.num_states, peer.model.dim) for peer in peers], values)


def peer_broadcasts(peers, values) -> list:
    """``(peer, x_hat (n,), target (d,), holding, wish (d,))`` for each of ``peers`` from the
    ``"peers"`` input ``values`` (Σ ``Peer.size``: each estimate, target, flag and wished
    target in turn; read as arrays, ``core.moving.peer_reach.broadcast_groups``)."""
    out = [None] * len(peers)
    for group in peer_groups(peers, values):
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
    for group in peer_groups(peers, values):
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
    for group in peer_groups(peers, values):
        holding[group.index] = group.holding
    return pair_shares_now(base, before, now, holding, rule.yield_share).tolist()


def held_selection(last_target) -> Selection:
    """What a discarded (late) cycle yields: the held target and the held cell key."""
    return Selection(np.array(last_target, dtype=float), -1, False, "overrun", key=None)


@dataclass(frozen=True, eq=False)
class SelectorState:
    """What a robot's selector holds between cycles (its discrete state): ``target`` (d, m),
    ``status`` (``STATUS_FIELDS``), ``holding`` (whether the robot held its goal at its last
    cycle; False outside a team), ``wish`` (d, m: the target it wishes for; None outside a
    team) and ``key`` (the loop cell's key as floats; None for a robot without cells)."""

    target: np.ndarray
    status: np.ndarray
    holding: bool = False
    wish: np.ndarray | None = None
    key: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class CycleInputs:
    """What a robot's cycle reads at its instant: ``time`` (s), ``x_hat`` (n,), ``query``
    (the SceneGraph's ``QueryObject``), ``covariance`` ((n, n) while the estimate is degraded,
    else None), ``peers`` (the ``"peers"`` vector, ``peer_broadcasts``; None without peers)
    and ``tracks`` (Σ ``Track.size``; None without tracks)."""

    time: float
    x_hat: np.ndarray
    query: object
    covariance: np.ndarray | None = None
    peers: np.ndarray | None = None
    tracks: np.ndarray | None = None


class SelectorCycle:
    """One robot's control cycle, free of Drake's system machinery: from what the cycle reads
    (``CycleInputs``) and what the selector held (``SelectorState``) it builds the world,
    calls the policy and returns the new state (``step``). ``LQGObstacleSelector`` runs one
    for its robot; ``systems.team_selector.TeamSelector`` runs one per robot of a team.

    ``policy``, ``reader``, ``period`` (s), ``discard_late``, ``injected_overruns``,
    ``overrun_delay_s``, ``peers`` and ``tracks``: as ``LQGObstacleSelector`` 's (module doc).
    """

    def __init__(
        self,
        policy,
        reader,
        *,
        period: float,
        discard_late: bool = False,
        injected_overruns=(),
        overrun_delay_s: float = 0.05,
        peers=(),
        tracks=(),
    ):
        self.policy = policy
        self.reader = reader
        self.period = float(period)
        self.discard_late = bool(discard_late)
        self.injected_overruns = frozenset(int(c) for c in injected_overruns)
        self.overrun_delay_s = float(overrun_delay_s)
        self.peers = tuple(peers)
        self.tracks = tuple(tracks)
        self.yielding = getattr(policy, "yielding", None) if self.peers else None

    @property
    def peers_size(self) -> int:
        """Entries of the ``"peers"`` vector (Σ ``Peer.size``; 0 without peers)."""
        return sum(peer.size for peer in self.peers)

    @property
    def tracks_size(self) -> int:
        """Entries of the ``"tracks"`` vector (Σ ``Track.size``; 0 without tracks)."""
        return sum(track.size for track in self.tracks)

    def release_caches(self) -> None:
        """Forget the policy's memoised LQG-Obstacles (``SelectionPolicy.clear_memos``; a
        wrapped policy without memos is left alone). Answers are unchanged: they are rebuilt
        on demand."""
        clear = getattr(self.policy, "clear_memos", None)
        if clear is not None:
            clear()

    def holding_flags(self, inputs: CycleInputs, held: SelectorState) -> tuple[bool, bool]:
        """``(before, now)``: whether the robot held its goal at its last cycle
        (``held.holding``, the flag its peers see) and whether it holds it at this cycle
        (``core.selection.yielding.holds_goal`` at the estimate; False without peers or
        without the policy's ``yielding`` rule)."""
        if not self.peers:
            return False, False
        before = bool(held.holding)
        if self.yielding is None:
            return before, False
        position = self.policy.robot.configuration(inputs.x_hat)
        return before, holds_goal(position, before, self.yielding)

    def scene_world(self, inputs: CycleInputs):
        """The world of this cycle without the peers: the SceneGraph's obstacles and the
        tracked obstacles, predicted to the cycle's time."""
        now = inputs.time
        world = self.reader.read(inputs.query, now)
        if not self.tracks:
            return world
        tracked = track_obstacles(self.tracks, inputs.tracks, now)
        return dataclasses.replace(world, moving=tuple(world.moving) + tracked, time=now)

    def with_peers(self, world, inputs: CycleInputs, flags, wished: bool = False):
        """``world`` (``scene_world``) with the peers of a team added at this cycle's shares
        (``peer_shares`` of the holding ``flags``), each heading for its wished target if
        ``wished``."""
        if not self.peers:
            return world
        now = inputs.time
        before, holding = flags
        shares = peer_shares(self.peers, inputs.peers, before, holding, self.yielding)
        peers = peer_obstacles(self.peers, inputs.peers, now, shares, wished=wished)
        return dataclasses.replace(world, moving=tuple(world.moving) + peers, time=now)

    def world(self, inputs: CycleInputs, held: SelectorState):
        """The world (``core.selection.policy.World``) a cycle on ``inputs`` is given: the
        scene, the tracked obstacles and the peers."""
        flags = self.holding_flags(inputs, held)
        return self.with_peers(self.scene_world(inputs), inputs, flags)

    def _some_wish_differs(self, inputs: CycleInputs) -> bool:
        """Whether some peer wishes for another target than the one it flies (a world with
        the wishes is then another world)."""
        return any(
            not np.array_equal(wish, target)
            for _, _, target, _, wish in peer_broadcasts(self.peers, inputs.peers)
        )

    def _select(self, inputs: CycleInputs, held: SelectorState, flags) -> Selection:
        """The policy's selection on this cycle's world (and, for a robot holding its goal
        while some peer wishes otherwise, the world of the peers' wishes)."""
        scene = self.scene_world(inputs)
        world = self.with_peers(scene, inputs, flags)
        x_hat, last, covariance = inputs.x_hat, held.target, inputs.covariance
        if self.yielding is None:
            return self.policy(x_hat, last, world, covariance)
        wished = None
        if flags[1] and self._some_wish_differs(inputs):
            wished = self.with_peers(scene, inputs, flags, wished=True)
        return self.policy(x_hat, last, world, covariance, holding=flags[1], wished=wished)

    def step(self, inputs: CycleInputs, held: SelectorState) -> SelectorState:
        """One cycle: the state the selector holds after it (module doc: overruns, peers,
        tracks). Its ``status`` counts this cycle, its compute time the wall-clock time of
        reading the world and the policy's call."""
        status = held.status
        injected = int(status[3]) in self.injected_overruns
        start = time.perf_counter()
        flags = self.holding_flags(inputs, held)
        selection = self._select(inputs, held, flags)
        if injected:
            while time.perf_counter() - start < self.overrun_delay_s:
                time.sleep(0.002)
        elapsed_ms = (time.perf_counter() - start) * 1e3
        overrun = injected or elapsed_ms > 1e3 * self.period
        discarded = injected or (overrun and self.discard_late)
        if discarded:
            selection = held_selection(held.target)
            flags = (flags[0], flags[0])  # the held target's share: the flag stays
        wish = None
        if self.peers:
            wish = selection.target
            if self.yielding is not None and not discarded:
                wish = self.policy.wish(inputs.x_hat, selection)
        key = held.key
        if key is not None and selection.key is not None:
            key = np.asarray(selection.key, dtype=float)
        return SelectorState(
            target=np.asarray(selection.target, dtype=float),
            status=np.asarray(status_record(selection, elapsed_ms, overrun, status), float),
            holding=bool(flags[1]),
            wish=None if wish is None else np.asarray(wish, dtype=float),
            key=key,
        )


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
    the periodic update. Each cycle is one ``SelectorCycle.step``.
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
        self.cycle = SelectorCycle(
            policy, reader, period=period, discard_late=discard_late,
            injected_overruns=injected_overruns, overrun_delay_s=overrun_delay_s,
            peers=peers, tracks=tracks,
        )  # fmt: skip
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
            self.peers_input = self.DeclareVectorInputPort("peers", self.cycle.peers_size)
        self.tracks_input = None
        if self.tracks:
            self.tracks_input = self.DeclareVectorInputPort("tracks", self.cycle.tracks_size)
        self._target_index = self.DeclareDiscreteState(np.asarray(initial_target, dtype=float))
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=self.offset, update=self._update
        )
        self.target_output = self.DeclareStateOutputPort("target", self._target_index)
        self.status_output = self.DeclareStateOutputPort("status", self._status_index)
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

    policy = property(lambda self: self.cycle.policy, doc="The selection policy.")
    reader = property(lambda self: self.cycle.reader, doc="The ``scene.ObstacleReader``.")
    period = property(lambda self: self.cycle.period, doc="The control period (s).")
    peers = property(lambda self: self.cycle.peers, doc="The team's other robots (``Peer``).")
    tracks = property(lambda self: self.cycle.tracks, doc="The tracked obstacles (``Track``).")
    yielding = property(lambda self: self.cycle.yielding, doc="The policy's ``GoalYielding``.")

    def release_caches(self) -> None:
        """Forget the policy's memoised LQG-Obstacles (``SelectorCycle.release_caches``)."""
        self.cycle.release_caches()

    def _covariance(self, context):
        if self.degraded_input.HasValue(context) and self.degraded_input.Eval(context)[0] > 0.5:
            n = self.x_hat_input.size()
            return self.covariance_input.Eval(context).reshape(n, n)
        return None

    def inputs(self, context) -> CycleInputs:
        """What a cycle in ``context`` reads (``CycleInputs``)."""
        return CycleInputs(
            time=context.get_time(),
            x_hat=self.x_hat_input.Eval(context),
            query=self.query_input.Eval(context),
            covariance=self._covariance(context),
            peers=None if self.peers_input is None else self.peers_input.Eval(context),
            tracks=None if self.tracks_input is None else self.tracks_input.Eval(context),
        )

    def held(self, context) -> SelectorState:
        """What the selector holds in ``context`` (``SelectorState``)."""

        def value(index):
            if index is None:
                return None
            return context.get_discrete_state(index).get_value()

        holding = value(self._holding_index)
        return SelectorState(
            target=value(self._target_index),
            status=value(self._status_index),
            holding=holding is not None and bool(holding[0] > 0.5),
            wish=value(self._wish_index),
            key=value(self._key_index),
        )

    def world(self, context):
        """The world (``core.selection.policy.World``) this selector sees in its ``context``: what a
        cycle at that instant is given (for diagnostics: ``simulate.stall_reason``)."""
        return self.cycle.world(self.inputs(context), self.held(context))

    def holding_flags(self, context) -> tuple[bool, bool]:
        """``(before, now)`` of a cycle in ``context`` (``SelectorCycle.holding_flags``)."""
        return self.cycle.holding_flags(self.inputs(context), self.held(context))

    def _update(self, context, discrete_state):
        state = self.cycle.step(self.inputs(context), self.held(context))
        write_state(discrete_state, self._indices(), state)
        return EventStatus.Succeeded()

    def _indices(self) -> StateIndices:
        return StateIndices(
            self._target_index, self._status_index, self._holding_index, self._wish_index,
            self._key_index,
        )  # fmt: skip


@dataclass(frozen=True)
class StateIndices:
    """Where a robot's ``SelectorState`` lives in a system's discrete state: the group index
    of ``target``, ``status``, ``holding``, ``wish`` and ``key`` (None: not held)."""

    target: int
    status: int
    holding: int | None = None
    wish: int | None = None
    key: int | None = None


def write_state(discrete_state, indices: StateIndices, state: SelectorState) -> None:
    """Write ``state`` into ``discrete_state`` (a Drake ``DiscreteValues``) at ``indices``; a
    part the state does not hold (None) is left as it is."""
    discrete_state.get_mutable_vector(indices.target).SetFromVector(state.target)
    discrete_state.get_mutable_vector(indices.status).SetFromVector(state.status)
    if indices.holding is not None:
        discrete_state.get_mutable_vector(indices.holding).SetFromVector([float(state.holding)])
    if indices.wish is not None and state.wish is not None:
        discrete_state.get_mutable_vector(indices.wish).SetFromVector(state.wish)
    if indices.key is not None and state.key is not None:
        discrete_state.get_mutable_vector(indices.key).SetFromVector(state.key)
