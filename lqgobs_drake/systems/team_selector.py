"""The selectors of a team as one Drake system: the robots choose in a few events a period.

``TeamSelector`` runs the control cycle of every robot of a team (``systems.selector
.SelectorCycle``, the code a one-robot ``LQGObstacleSelector`` runs) in periodic discrete
updates, in the scenario file's order. The period is divided into ``slots`` instants (at most
``TEAM_SLOTS``, never more than the robots); slot s, at ``s · period / slots`` after each
period's start, holds a run of consecutive robots (``slot_of``), and runs their cycles one
after the other. Robot k's cycle is given the broadcasts (estimate, target, holding flag,
wished target; ``systems.selector.Peer``) of every other robot as it holds them at that
moment: robots earlier in the file have chosen in this period (earlier in this slot's event,
or in an earlier slot), later ones one period before. So each robot chooses on the freshest
choices of the others, and the robot that chooses last in a pair tests the pair of targets
being flown (docs/method.md §9, "Split of responsibility"). With no more robots than slots
every robot has its own instant, ``k · period / N``; a larger team keeps the number of
instants, hence of integrator stops, at ``slots`` a period.

Ports and state, per robot with its prefix (``"a/"``): inputs ``"a/x_hat"`` (n),
``"a/covariance"`` (n²), ``"a/degraded"`` (1) and, for a robot with tracked obstacles,
``"a/tracks"`` (Σ ``Track.size``); outputs (discrete state) ``"a/target"`` (d, m),
``"a/status"`` (``STATUS_FIELDS``: the robot's own cycle, its own compute time and counts),
``"a/holding"`` (1), ``"a/wish"`` (d, m) and, for a robot with loop cells,
``"a/linearization"``. One input ``"geometry_query"`` (the SceneGraph's query object) for
the team. ``member(name)`` gives a robot's view (``TeamMember``: its policy, period, world,
and its ports under their one-robot names), which the robot's loop is wired to as it would
be to its own selector (``diagram.add_robot_loop``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ..errors import ScenarioError
from .selector import (
    STATUS_FIELDS,
    CycleInputs,
    SelectorCycle,
    SelectorState,
    StateIndices,
    write_state,
)

#: How many instants a period the team's choices are spread over at most (``team_slots``).
TEAM_SLOTS = 8


def team_slots(count: int, slots: int = TEAM_SLOTS) -> int:
    """The number of slots of a team of ``count`` robots: ``min(slots, count)``;
    ``ScenarioError`` unless ``slots`` is a whole number >= 1."""
    whole = isinstance(slots, (int, np.integer)) and not isinstance(slots, bool)
    if not whole or slots < 1:
        raise ScenarioError(f"team slots must be a whole number >= 1, got {slots!r}")
    return min(int(slots), int(count))


@dataclass(frozen=True, eq=False)
class MemberSpec:
    """One robot of a ``TeamSelector``: its ``name`` (its peers' ``Peer.name``), ``prefix`` of
    its ports (``"a/"``), its ``cycle`` (``SelectorCycle``, whose ``peers`` name the other
    members), ``num_states`` n, ``initial_target`` (d, m) and ``initial_key`` (the loop
    cell's key as floats; empty for a robot without cells)."""

    name: str
    prefix: str
    cycle: SelectorCycle
    num_states: int
    initial_target: np.ndarray
    initial_key: tuple = ()


class TeamSelector(LeafSystem):
    """The selectors of a team in one system (module doc): ``members`` (``MemberSpec``, in the
    scenario file's order), all of one control ``period`` (s); ``slots`` (``team_slots``):
    one periodic discrete update per slot, at ``slot_offsets``."""

    def __init__(self, members, *, period: float, slots: int = TEAM_SLOTS):
        super().__init__()
        self.members = tuple(members)
        self.period = float(period)
        self._check()
        self.slots = team_slots(len(self.members), slots)
        self._index = {m.name: k for k, m in enumerate(self.members)}
        self.query_input = self.DeclareAbstractInputPort(
            name="geometry_query", model_value=AbstractValue.Make(QueryObject())
        )
        self._ports = [self._declare_member(m) for m in self.members]
        self._peer_members = [
            [self._index[peer.name] for peer in m.cycle.peers] for m in self.members
        ]
        for slot, offset in enumerate(self.slot_offsets()):
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=offset, update=self._slot_update(slot)
            )

    def _check(self) -> None:
        """Refuse members of another period, names twice, or peers that are not members."""
        names = [m.name for m in self.members]
        if len(set(names)) != len(names) or not names:
            raise ScenarioError(f"team selector members must have distinct names, got {names}")
        for m in self.members:
            if m.cycle.period != self.period:
                raise ScenarioError(
                    f"robot {m.name!r}: selector period {m.cycle.period!r} s, the team's is "
                    f"{self.period!r} s (one period for every robot of a team)"
                )
            unknown = [p.name for p in m.cycle.peers if p.name not in names or p.name == m.name]
            if unknown:
                raise ScenarioError(f"robot {m.name!r}: peers {unknown} are not other members")

    def _declare_member(self, m: MemberSpec) -> _MemberPorts:
        """Declare member ``m``'s input ports, discrete state and state output ports."""
        pre, n = m.prefix, m.num_states
        target = np.asarray(m.initial_target, dtype=float)
        key = np.asarray(m.initial_key, dtype=float).reshape(-1)
        x_hat = self.DeclareVectorInputPort(f"{pre}x_hat", n)
        covariance = self.DeclareVectorInputPort(f"{pre}covariance", n * n)
        degraded = self.DeclareVectorInputPort(f"{pre}degraded", 1)
        tracks = None
        if m.cycle.tracks:
            tracks = self.DeclareVectorInputPort(f"{pre}tracks", m.cycle.tracks_size)
        indices = StateIndices(
            target=self.DeclareDiscreteState(target),
            status=self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS))),
            holding=self.DeclareDiscreteState(np.zeros(1)),
            wish=self.DeclareDiscreteState(target),
            key=self.DeclareDiscreteState(key) if key.size else None,
        )
        outputs = {"target": indices.target, "status": indices.status}
        outputs.update(holding=indices.holding, wish=indices.wish)
        if indices.key is not None:
            outputs["linearization"] = indices.key
        for name, index in outputs.items():
            self.DeclareStateOutputPort(f"{pre}{name}", index)
        return _MemberPorts(x_hat, covariance, degraded, tracks, indices)

    def member(self, name: str) -> TeamMember:
        """Robot ``name``'s view of this system (``TeamMember``); ``ScenarioError`` for a
        name that is not a member."""
        if name not in self._index:
            raise ScenarioError(f"no robot {name!r} in the team selector: {list(self._index)}")
        return TeamMember(self, self._index[name])

    def release_caches(self) -> None:
        """Forget every member policy's memoised LQG-Obstacles
        (``SelectorCycle.release_caches``); answers are unchanged."""
        for m in self.members:
            m.cycle.release_caches()

    def held(self, context, k: int) -> SelectorState:
        """What member ``k`` (file index) holds in ``context`` (``SelectorState``)."""
        indices = self._ports[k].indices

        def value(index):
            return None if index is None else context.get_discrete_state(index).get_value()

        return SelectorState(
            target=value(indices.target),
            status=value(indices.status),
            holding=bool(value(indices.holding)[0] > 0.5),
            wish=value(indices.wish),
            key=value(indices.key),
        )

    def inputs(self, context, k: int, held=None, x_hats=None, query=None) -> CycleInputs:
        """What member ``k``'s cycle in ``context`` reads (``CycleInputs``): its own inputs and
        its peers' broadcasts from ``held`` (one ``SelectorState`` per member; default what
        ``context`` holds) and ``x_hats`` (each member's estimate; default the inputs').
        ``query``: the query object, if already evaluated."""
        ports, m = self._ports[k], self.members[k]
        if held is None:
            held = [self.held(context, j) for j in range(len(self.members))]
        if x_hats is None:
            x_hats = [p.x_hat.Eval(context) for p in self._ports]
        covariance = None
        if ports.degraded.HasValue(context) and ports.degraded.Eval(context)[0] > 0.5:
            covariance = ports.covariance.Eval(context).reshape(m.num_states, m.num_states)
        return CycleInputs(
            time=context.get_time(),
            x_hat=x_hats[k],
            query=self.query_input.Eval(context) if query is None else query,
            covariance=covariance,
            peers=self._peers_vector(k, held, x_hats),
            tracks=None if ports.tracks is None else ports.tracks.Eval(context),
        )

    def _peers_vector(self, k: int, held, x_hats) -> np.ndarray | None:
        """Member ``k``'s ``"peers"`` vector (``systems.selector.peer_broadcasts``): each of
        its peers' estimate, target, holding flag and wished target, from ``held`` and
        ``x_hats``."""
        if not self._peer_members[k]:
            return None
        parts = []
        for j in self._peer_members[k]:
            state = held[j]
            parts += [x_hats[j], state.target, [float(state.holding)], state.wish]
        return np.concatenate(parts).astype(float)

    def slot_of(self, k: int) -> int:
        """The slot (0 … ``slots`` − 1) of member ``k`` (file index): ``⌊k · slots / N⌋``,
        so the slots hold runs of consecutive members, as even as N allows."""
        return (int(k) * self.slots) // len(self.members)

    def slot_offsets(self) -> list[float]:
        """Each slot's phase in the period (s): slot s at ``s · period / slots``."""
        return [s * self.period / self.slots for s in range(self.slots)]

    def _slot_update(self, slot: int):
        members = [k for k in range(len(self.members)) if self.slot_of(k) == slot]

        def update(context, discrete_state):
            return self._update(context, discrete_state, members)

        return update

    def _update(self, context, discrete_state, members):
        """One slot's event: its ``members``' cycles in file order, each given the states its
        predecessors chose in this event, the other members' as they hold (module doc).
        ``discrete_state`` starts as a copy of the held state, so the others' are kept."""
        count = len(self.members)
        held = [self.held(context, j) for j in range(count)]
        x_hats = [p.x_hat.Eval(context) for p in self._ports]
        query = self.query_input.Eval(context)
        for k in members:
            inputs = self.inputs(context, k, held, x_hats, query)
            held[k] = self.members[k].cycle.step(inputs, held[k])
            write_state(discrete_state, self._ports[k].indices, held[k])
        return EventStatus.Succeeded()


@dataclass(frozen=True)
class _MemberPorts:
    """A member's input ports and where its state lives (``StateIndices``)."""

    x_hat: object
    covariance: object
    degraded: object
    tracks: object
    indices: StateIndices


class TeamMember:
    """One robot's view of a ``TeamSelector`` (``TeamSelector.member``): what a robot's own
    selector offers its loop and the diagnostics. ``system``: the team selector; ``name``,
    ``prefix``; ``cycle`` (``SelectorCycle``) and its ``policy``, ``reader``, ``period``,
    ``peers``, ``tracks``. Ports by their one-robot names (``GetInputPort("x_hat")`` is the
    team selector's ``"a/x_hat"``); contexts are the team selector's."""

    def __init__(self, system: TeamSelector, index: int):
        self.system = system
        self.index = int(index)
        spec = system.members[self.index]
        self.name, self.prefix, self.cycle = spec.name, spec.prefix, spec.cycle

    policy = property(lambda self: self.cycle.policy, doc="The selection policy.")
    reader = property(lambda self: self.cycle.reader, doc="The ``scene.ObstacleReader``.")
    period = property(lambda self: self.cycle.period, doc="The control period (s).")
    peers = property(lambda self: self.cycle.peers, doc="The other robots (``Peer``).")
    tracks = property(lambda self: self.cycle.tracks, doc="The tracked obstacles (``Track``).")

    @property
    def offset(self) -> float:
        """The phase (s) in the period at which the robot chooses (its slot's)."""
        return self.system.slot_offsets()[self.system.slot_of(self.index)]

    def _port_name(self, name: str) -> str:
        return name if name == "geometry_query" else f"{self.prefix}{name}"

    def HasInputPort(self, name: str) -> bool:  # noqa: N802 (Drake's System API)
        """Whether the robot has input ``name`` (one-robot name)."""
        return self.system.HasInputPort(self._port_name(name))

    def GetInputPort(self, name: str):  # noqa: N802 (Drake's System API)
        """The team selector's input port of the robot's ``name``."""
        return self.system.GetInputPort(self._port_name(name))

    def HasOutputPort(self, name: str) -> bool:  # noqa: N802 (Drake's System API)
        """Whether the robot has output ``name`` (one-robot name)."""
        return self.system.HasOutputPort(self._port_name(name))

    def GetOutputPort(self, name: str):  # noqa: N802 (Drake's System API)
        """The team selector's output port of the robot's ``name``."""
        return self.system.GetOutputPort(self._port_name(name))

    def GetMyContextFromRoot(self, root_context):  # noqa: N802 (Drake's System API)
        """The team selector's context in ``root_context``."""
        return self.system.GetMyContextFromRoot(root_context)

    def held(self, context) -> SelectorState:
        """What the robot's selector holds in the team selector's ``context``."""
        return self.system.held(context, self.index)

    def inputs(self, context) -> CycleInputs:
        """What a cycle of the robot in ``context`` reads, the peers as they hold now."""
        return self.system.inputs(context, self.index)

    def world(self, context):
        """The world (``core.selection.policy.World``) the robot's cycle sees in ``context``
        (the team selector's), its peers' broadcasts as they hold now (for diagnostics:
        ``simulate.stall_reason``)."""
        return self.cycle.world(self.inputs(context), self.held(context))

    def holding_flags(self, context) -> tuple[bool, bool]:
        """``(before, now)`` of a cycle of the robot in ``context``
        (``SelectorCycle.holding_flags``)."""
        return self.cycle.holding_flags(self.inputs(context), self.held(context))
