"""The team selector (``systems.team_selector``): the robots' cycles in file order, in one
event per slot, robot k seeing what robots 0 … k−1 chose in this period and robots k+1 …
from the period before (docs/method.md §9, "Split of responsibility")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lqgobs_drake.errors import ScenarioError
from lqgobs_drake.systems.selector import CycleInputs
from lqgobs_drake.team import TEAM_SELECTOR, build_team_diagram, circle_team

NAMES = ("r0", "r1", "r2")


@pytest.fixture(scope="module")
def team():
    """Three planar robots on a 2 m circle, each to its antipode straight through the centre:
    they cover each other's way from the first cycle; one slot, so all three choose in one
    event (the order within an event is what is tested). Returns the diagram, its team
    selector, the root context at t = 0 and the team selector's context in it."""
    scenario = circle_team(3, radius=2.0, keep_right=0.0)
    diagram, _ = build_team_diagram(scenario, warm=False, slots=1)
    selector = diagram.GetSubsystemByName(TEAM_SELECTOR)
    root = diagram.CreateDefaultContext()
    return diagram, selector, root, selector.GetMyContextFromRoot(root)


def _recorded_event(selector, context):
    """The team selector's update at ``context`` with each member's ``step`` recorded:
    returns the new discrete state and, per robot in call order, (name, inputs, held)."""
    calls = []
    for name in NAMES:
        cycle = selector.member(name).cycle
        step = cycle.step

        def record(inputs, held, step=step, name=name):
            calls.append((name, inputs, held))
            return step(inputs, held)

        cycle.step = record
    try:
        return selector.EvalUniquePeriodicDiscreteUpdate(context), calls
    finally:
        for name in NAMES:
            del selector.member(name).cycle.step  # the class's method again


def _after(selector, root, values):
    """A copy of ``root`` with the team selector's discrete state set to ``values``: the
    copy and the team selector's context in it."""
    copy = root.Clone()
    context = selector.GetMyMutableContextFromRoot(copy)
    context.SetDiscreteState(values)
    return copy, context


def _broadcast(x_hat, state) -> list:
    """One peer's entries of a ``"peers"`` vector, by hand: estimate, target, holding flag
    (1.0 or 0.0) and wished target."""
    return [*x_hat, *state.target, 1.0 if state.holding else 0.0, *state.wish]


def test_each_robot_sees_the_earlier_robots_new_choices_and_the_later_ones_old(team):
    """Oracle: robot k's peers vector built by hand from robots 0 … k−1's states after the
    event and robots k+1 …'s before it (estimates: the estimators' outputs at the event's
    instant), equal to the vector its cycle was given, bit for bit; and the policy's choice on
    the hand-built inputs (``SelectorCycle.step`` called by hand) is the target the event
    set. The test can fail: on the previous period's choices alone (every robot choosing at
    once) the targets of r1 and r2 differ by more than a metre."""
    diagram, selector, root, context = team
    new_values, calls = _recorded_event(selector, context)
    assert [c[0] for c in calls] == list(NAMES)  # one cycle per robot, in file order
    _, after = _after(selector, root, new_values)
    old = {n: selector.member(n).held(context) for n in NAMES}
    new = {n: selector.member(n).held(after) for n in NAMES}
    x_hat = {n: diagram.GetOutputPort(f"{n}/x_hat").Eval(root) for n in NAMES}
    assert all(not np.array_equal(old[n].target, new[n].target) for n in NAMES[:2])
    simultaneous = {}
    for k, (name, inputs, held) in enumerate(calls):
        seen = [new[n] if j < k else old[n] for j, n in enumerate(NAMES)]
        by_hand = np.array(
            [v for j, n in enumerate(NAMES) if j != k for v in _broadcast(x_hat[n], seen[j])]
        )
        np.testing.assert_array_equal(inputs.peers, by_hand)
        np.testing.assert_array_equal(held.target, old[name].target)
        np.testing.assert_array_equal(inputs.x_hat, x_hat[name])
        cycle = selector.member(name).cycle
        mine = CycleInputs(0.0, x_hat[name], inputs.query, inputs.covariance, by_hand)
        np.testing.assert_array_equal(cycle.step(mine, old[name]).target, new[name].target)
        all_old = np.array([v for n in NAMES if n != name for v in _broadcast(x_hat[n], old[n])])
        simultaneous[name] = cycle.step(dataclasses.replace(mine, peers=all_old), old[name]).target
    np.testing.assert_array_equal(simultaneous["r0"], new["r0"].target)  # r0 chose first
    for name in NAMES[1:]:
        assert np.linalg.norm(simultaneous[name] - new[name].target) > 1.0


def test_each_robot_keeps_its_own_status_and_counts(team):
    """Each robot's status counts its own cycles (one per event) and times its own compute;
    the outputs are the robot's state under its prefix."""
    _, selector, root, context = team
    new_values, _ = _recorded_event(selector, context)
    _, after = _after(selector, root, new_values)
    for name in NAMES:
        member = selector.member(name)
        status = member.GetOutputPort("status").Eval(after)
        assert status[3] == 1.0  # cycles
        assert status[2] > 0.0  # its own compute time, ms
        np.testing.assert_array_equal(
            member.GetOutputPort("target").Eval(after), member.held(after).target
        )
        assert member.GetOutputPort("target").get_name() == f"{name}/target"


def test_slots_hold_runs_of_consecutive_robots_at_even_phases():
    """``slot_of`` = ⌊k · slots / N⌋ and ``slot_offsets`` = s · period / slots, with at most
    as many slots as robots (closed forms)."""
    from lqgobs_drake.systems.team_selector import team_slots

    assert team_slots(32, 8) == 8 and team_slots(3, 8) == 3 and team_slots(5, 1) == 1
    for bad in (0, 1.5, True):
        with pytest.raises(ScenarioError, match="team slots"):
            team_slots(4, bad)
    diagram, _ = build_team_diagram(circle_team(10, radius=4.0), warm=False, slots=4)
    selector = diagram.GetSubsystemByName(TEAM_SELECTOR)
    assert [selector.slot_of(k) for k in range(10)] == [0, 0, 0, 1, 1, 2, 2, 2, 3, 3]
    np.testing.assert_allclose(
        selector.slot_offsets(), [s * selector.period / 4 for s in range(4)], rtol=0, atol=0
    )
    assert selector.member("r4").offset == selector.slot_offsets()[1]


def test_a_slots_event_updates_its_robots_only():
    """Three robots, three slots: a third of a period in, robots r0 and r1 have chosen once
    (at 0 and period/3) and r2 not yet; after one period every robot has chosen once more
    (cycle counts from the status, Simulator-driven)."""
    from pydrake.systems.analysis import Simulator

    diagram, _ = build_team_diagram(circle_team(3, radius=2.0), warm=False)
    selector = diagram.GetSubsystemByName(TEAM_SELECTOR)
    period = selector.period
    sim = Simulator(diagram)
    sim.Initialize()

    def cycles():
        ctx = selector.GetMyContextFromRoot(sim.get_context())
        return [selector.member(n).held(ctx).status[3] for n in NAMES]

    sim.AdvanceTo(0.5 * period)
    assert cycles() == [1.0, 1.0, 0.0]
    sim.AdvanceTo(1.5 * period)
    assert cycles() == [2.0, 2.0, 1.0]


def test_member_of_an_unknown_robot_is_refused(team):
    _, selector, _, _ = team
    with pytest.raises(ScenarioError, match=r"no robot 'zz' in the team selector"):
        selector.member("zz")


def test_a_robot_loop_on_a_shared_selector_refuses_the_selectors_own_options():
    """``add_robot_loop(selector=)`` wires the robot to its member of a team selector, whose
    cycle already holds the policy's wrapping and the overrun options: giving them again, or a
    period other than the member's, is refused by name."""
    from pydrake.systems.framework import DiagramBuilder

    from lqgobs_drake.diagram import add_robot_loop, add_scene
    from lqgobs_drake.systems.team_selector import MemberSpec, TeamSelector

    scenario = circle_team(2, radius=2.0)
    builder = DiagramBuilder()
    scene = add_scene(builder, scenario)
    view = scenario.robot_scenario("r0")
    model = view.robot_model()
    diagram, _ = build_team_diagram(scenario, warm=False)
    cycle = diagram.GetSubsystemByName(TEAM_SELECTOR).member("r0").cycle
    spec = MemberSpec("r0", "r0/", _without_peers(cycle), model.num_states, view.start)
    shared = builder.AddNamedSystem("shared", TeamSelector([spec], period=cycle.period))
    member = shared.member("r0")
    with pytest.raises(ScenarioError, match=r"robot 'r0': wrap_policy concern the selector"):
        add_robot_loop(builder, scene, view, model, warm=False, selector=member,
                       wrap_policy=lambda p: p)  # fmt: skip
    with pytest.raises(ScenarioError, match=r"robot 'r0': selector period 0.1 s"):
        add_robot_loop(builder, scene, view, model, warm=False, selector=member,
                       selector_period=0.1)  # fmt: skip


def _without_peers(cycle):
    """``cycle`` (a ``SelectorCycle``) for a robot alone."""
    from lqgobs_drake.systems.selector import SelectorCycle

    return SelectorCycle(cycle.policy, cycle.reader, period=cycle.period)
