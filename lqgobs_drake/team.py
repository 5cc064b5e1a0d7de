"""Several robots in one Drake diagram, avoiding each other by broadcast (docs/method.md §9).

``build_team_diagram(scenario)`` returns ``(diagram, setup)`` for a scenario of several robots:
one ``scene_graph`` with the static and moving obstacles and every robot's sphere, one
``team_selector`` (``TEAM_SELECTOR``, ``systems.team_selector.TeamSelector``) that chooses
every robot's target, and per robot the rest of the loop of ``diagram.add_robot_loop``
(plant, noise, sensors, estimator, controller, ground truth, loggers), every subsystem and
exported port named with the prefix ``"<robot name>/"`` (``a/plant``, ``a/state``;
``PREFIX_SEPARATOR``), the team selector's ports too (``a/x_hat``, ``a/target``). A robot's
selector is its member of the team selector (``TeamSetup.member(name).cycle(diagram)``: its
policy, period and world). Each robot's ground-truth ``clearance`` is against the obstacles
only; the distance between robots is measured from their logged true positions
(``robot_distances``).

Robot–robot avoidance (the reciprocal setting of the LQR-Obstacles papers): each robot's cycle
is given every other robot's broadcast (estimate, held target, holding flag, wished target),
which the team selector assembles from its inputs and state, and treats each as an uncertain
moving obstacle (``systems.selector.peer_obstacles``: the peers of one model as one
``core.moving.moving.peer_balls`` batch, tested in one pass by ``core.moving.ball_group``) at its
share of the pairwise budget (``pair_share``). The robots choose one after the other in file
order, at up to ``TEAM_SLOTS`` instants a period (``slots``; one robot an instant in a team
that small, a run of consecutive robots an instant in a larger one): robot k sees the
choices robots 0 … k−1 made in this period and those of robots k+1 … from the period before,
so each chooses on the freshest choices of the others, the condition under which the split
keeps the pairwise guarantee (docs/method.md §9); the robot that chooses first in a conflict
goes on and the later one holds back. The robots of a team share one control period
(``team_period``).

Crossing paths: a robot whose path ahead is covered by a peer's certified motion is also
offered candidates beside its path, to the right of its travel (``core.selection.lateral``,
``TEAM_LATERAL``; docs/method.md §9, "Stepping aside"), tested by the same LQG-Obstacle as its
path candidates: robots meeting head-on both step to their right and pass, several meeting at
one point turn the same way round it, and each returns to its path once the path ahead is free.

Giving way at the goal (``goal_rules``, ``core.selection.yielding``; docs/method.md §9): a
robot holding its goal broadcasts the flag (its ``"holding"`` output, the third entry of each
peer's broadcast), takes the yielding share of its pairs with the robots on
their way, and steps aside round its goal when one comes, to a target clear of the other
robots' goals and paths; it returns when its goal is free.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.systems.framework import Diagram, DiagramBuilder

from .core.selection.lateral import LateralOptions
from .core.selection.yielding import goal_yielding
from .diagram import (
    DiagramSetup,
    Scene,
    add_robot_loop,
    add_scene,
    add_visualizer,
    initial_target,
    read_world,
    robot_policy,
    scene_tracks,
    selector_period_of,
)
from .errors import ScenarioError
from .scenario import Scenario, with_robots
from .systems.noise import NOISE_SAMPLE_PERIOD
from .systems.selector import Peer, SelectorCycle
from .systems.team_selector import TEAM_SLOTS, MemberSpec, TeamSelector

#: Between a robot's name and its subsystems' names (``a/plant``); Drake accepts it in names.
PREFIX_SEPARATOR = "/"

#: The name of the team's one selector system (``systems.team_selector.TeamSelector``).
TEAM_SELECTOR = "team_selector"


#: The share of a pair's budget the robot later in the file takes (it yields); the earlier one
#: takes the rest (``pair_share``). 0.5 is the even split of docs/method.md §9.
YIELD_SHARE = 0.25


#: Path candidates offered to a robot of a team (m from its estimated position): it follows
#: its guiding path (and so keeps right) instead of aiming straight at a far free target across
#: the others' paths.
TEAM_LOOKAHEAD = None

#: How a robot of a team steps aside from its path when a peer blocks it (module doc): the
#: default offsets, to the right of travel.
TEAM_LATERAL = LateralOptions()


def pair_share(k: int, j: int, yield_share: float = YIELD_SHARE) -> float:
    """The share of the pairwise budget robot ``k`` takes for its pair with robot ``j`` (file
    indices): ``yield_share`` when k comes after j, the rest when before; the two add to 1."""
    if not 0.0 < yield_share <= 0.5:
        raise ScenarioError(f"yield_share must be in (0, 0.5], got {yield_share!r}")
    return yield_share if k > j else 1.0 - yield_share


def robot_prefix(name: str) -> str:
    """The prefix of robot ``name``'s subsystems and ports (``"a/"``)."""
    return f"{name}{PREFIX_SEPARATOR}"


@dataclass
class TeamSetup:
    """What ``build_team_diagram`` made besides the diagram: the ``scenario``, ``members``
    (one ``diagram.DiagramSetup`` per robot, in file order, each with its ``prefix``), the
    shared ``scene`` (``diagram.Scene``) and the ``visualizer`` (or None)."""

    scenario: Scenario
    members: list[DiagramSetup]
    scene: Scene
    visualizer: MeshcatVisualizer | None = None
    names: tuple[str, ...] = field(default=())

    def member(self, name: str) -> DiagramSetup:
        """The setup of robot ``name``."""
        return self.members[self.names.index(name)]


def _spec_key(spec) -> tuple:
    return (spec.type, float(spec.radius), repr(sorted(spec.options.items())))


def team_models(scenario: Scenario, robot=None) -> dict:
    """One robot model per distinct robot spec of ``scenario`` (keyed by spec; the robots of
    one spec share a model and its caches, which change no answer). ``robot``: a prebuilt
    model of the first robot's spec, reused."""
    models = {}
    if robot is not None:
        models[_spec_key(scenario.robots[0].spec)] = robot
    for name in scenario.robot_names:
        view = scenario.robot_scenario(name)
        key = _spec_key(view.robot)
        if key not in models:
            models[key] = view.robot_model()
    return models


def build_team_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    robot=None,
    simulated_noise_scale: float | None = None,
    log_period: float = 0.0,
    selector_period: float | None = None,
    noise_sample_period: float = NOISE_SAMPLE_PERIOD,
    warm: bool = True,
    yield_share: float = YIELD_SHARE,
    lookahead: float | None = TEAM_LOOKAHEAD,
    lateral: LateralOptions | None = TEAM_LATERAL,
    yielding: bool = True,
    slots: int = TEAM_SLOTS,
) -> tuple[Diagram, TeamSetup]:
    """The closed-loop diagram of a scenario of several robots (module doc); returns
    ``(diagram, setup)``. The options are ``diagram.build_diagram``'s, for every robot;
    ``robot``: a prebuilt model of the first robot's spec (``team_models``); ``lateral``:
    every robot's lateral candidates (``core.selection.lateral.LateralOptions``; None: path
    candidates only). ``yielding``: a robot holding its goal gives way (``goal_rules``;
    docs/method.md §9, "Giving way at the goal"; False: it holds its goal whatever comes).
    ``slots``: the instants a period the robots' choices are spread over, at most
    (``systems.team_selector.team_slots``; the integrator stops once per slot).
    The selectors run ``member.policy.with_lateral(lateral)`` (``.with_yielding(...)``)."""
    names = scenario.robot_names
    if len(names) < 2:
        raise ScenarioError(f"{scenario.source}: a team needs two robots or more, got {names}")
    models = team_models(scenario, robot)
    views = [scenario.robot_scenario(name) for name in names]
    own = [models[_spec_key(v.robot)] for v in views]
    period = team_period(names, own, selector_period)
    builder = DiagramBuilder()
    scene = add_scene(builder, scenario)
    policies = [
        robot_policy(view, model, lookahead=lookahead)
        for view, model in zip(views, own, strict=True)
    ]
    rules = [
        _with_team_rules(lateral, goal_rules(scenario, k, yield_share) if yielding else None)
        for k in range(len(names))
    ]
    specs = _member_specs(scene, scenario, views, own, policies, rules, period, yield_share)
    selector = builder.AddNamedSystem(
        TEAM_SELECTOR, TeamSelector(specs, period=period, slots=slots)
    )
    builder.Connect(
        scene.scene_graph.get_query_output_port(), selector.GetInputPort("geometry_query")
    )
    members = []
    for view, model, policy in zip(views, own, policies, strict=True):
        name = view.robot_names[0]
        members.append(
            add_robot_loop(
                builder,
                scene,
                view,
                model,
                simulated_noise_scale=simulated_noise_scale,
                log_period=log_period,
                selector_period=period,
                noise_sample_period=noise_sample_period,
                prefix=robot_prefix(name),
                warm=warm,
                lookahead=lookahead,
                policy=policy,
                selector=selector.member(name),
            )  # fmt: skip
        )
    visualizer = add_visualizer(builder, scene.scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"lqgobs_{scenario.name}")
    return diagram, TeamSetup(scenario, members, scene, visualizer, tuple(names))


def team_period(names, models, selector_period: float | None) -> float:
    """The team's one control period (s): every robot's (``diagram.selector_period_of``);
    ``ScenarioError`` naming the robots when they differ (the team chooses in one event a
    period, and the pairwise argument of docs/method.md §9 needs one period)."""
    periods = [selector_period_of(model, selector_period) for model in models]
    if any(p != periods[0] for p in periods):
        listed = ", ".join(f"{n} {p:.6g} s" for n, p in zip(names, periods, strict=True))
        raise ScenarioError(f"the robots of a team need one selector period, got {listed}")
    return periods[0]


def _member_specs(scene, scenario, views, models, policies, rules, period, yield_share):
    """One ``systems.team_selector.MemberSpec`` per robot, in file order: its cycle runs its
    policy wrapped by its ``rules`` (``_with_team_rules``), with every other robot as a
    ``Peer`` at its share (``pair_share``) and the scene's tracked obstacles."""
    names = scenario.robot_names
    reader, _ = read_world(scene, scenario)
    tracks = scene_tracks(scene)
    specs = []
    for k, (view, model, policy) in enumerate(zip(views, models, policies, strict=True)):
        peers = [
            Peer(n, m, pair_share(k, j, yield_share))
            for j, (n, m) in enumerate(zip(names, models, strict=True))
            if j != k
        ]
        cycle = SelectorCycle(rules[k](policy), reader, period=period, peers=peers, tracks=tracks)
        x0 = model.initial_state(view.start, view.start_velocity)
        specs.append(
            MemberSpec(
                names[k],
                robot_prefix(names[k]),
                cycle,
                model.num_states,
                initial_target(view, model),
                model.cell_key(x0),
            )  # fmt: skip
        )
    return specs


def goal_rules(scenario: Scenario, k: int, yield_share: float = YIELD_SHARE):
    """``rules(policy) -> GoalYielding`` for robot ``k`` (file index) of ``scenario``
    (``core.selection.yielding.goal_yielding`` on the policy's path): its ring round its goal
    keeps clear of every other robot's goal and guiding path by the two radii plus the goal
    tolerance."""
    robots = scenario.robots
    own = robots[k].spec.radius
    others = [r for j, r in enumerate(robots) if j != k]
    goals = np.array([r.goal for r in others], dtype=float)
    paths = [np.asarray(r.path, dtype=float) for r in others]
    clearances = np.array([own + r.spec.radius + scenario.goal_tolerance for r in others])

    def rules(policy):
        return goal_yielding(
            policy.path, own, other_goals=goals, clearances=clearances, other_paths=paths,
            yield_share=yield_share,
        )  # fmt: skip

    return rules


def _with_team_rules(lateral: LateralOptions | None, rules):
    """The ``wrap_policy`` that gives a selector's policy the lateral candidates ``lateral``
    and, unless ``rules`` is None, the ``GoalYielding`` that ``rules(policy)`` makes."""

    def wrap(policy):
        policy = policy.with_lateral(lateral)
        return policy if rules is None else policy.with_yielding(rules(policy))

    return wrap


def robot_distances(positions, radii) -> np.ndarray:
    """Surface distance (m) of every pair of robots at each sample: ``positions`` (R, N, d)
    of R robots at N common times, ``radii`` (R,) m; returns (R, R, N), ``|q_a − q_b| − r_a −
    r_b`` (the diagonal is +∞). Negative: the two robots' spheres overlap."""
    q = np.asarray(positions, dtype=float)
    r = np.asarray(radii, dtype=float)
    gaps = np.linalg.norm(q[:, None] - q[None, :], axis=-1) - (r[:, None] + r[None, :])[..., None]
    idx = np.arange(q.shape[0])
    gaps[idx, idx] = np.inf
    return gaps


def circle_team(
    count: int, *, radius: float = 4.0, keep_right: float = 0.8, base: str = "swap-8"
) -> Scenario:
    """``count`` planar robots on a circle of ``radius`` m, each to the antipodal point, its
    guiding path passing the centre ``keep_right`` m to its right (module doc); the run
    settings and robot spec of the built-in ``base``."""
    from . import load_scenario

    template = load_scenario(base)
    first = template.robots[0]
    robots = []
    for k in range(count):
        angle = 2 * np.pi * k / count
        start = radius * np.array([np.cos(angle), np.sin(angle)])
        heading = -start / radius
        right = np.array([heading[1], -heading[0]])
        path = np.array([start, keep_right * right, -start])
        entry = type(first)(
            name=f"r{k}", spec=first.spec, start=start, path=path, start_velocity=np.zeros(2)
        )
        robots.append(entry)
    return with_robots(template, robots)
