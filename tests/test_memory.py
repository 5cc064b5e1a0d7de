"""What a finished run leaves behind in its process.

pydrake 1.51 never frees a diagram that holds Python systems, so ``run_scenario`` releases
what it can when a run ends (``simulate.release_caches``): the systems' caches, the
simulator's monitor and the SceneGraph's geometry, whose collision filter grows with the
square of the number of proximity obstacles. These tests measure the process's resident
memory (Linux ``/proc``) around runs in a world of 1,000 proximity obstacles, where an
unreleased diagram keeps about 0.12 GB.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.analysis.bench import brute_force_cycles, reachable_primitives
from lqgobs_drake.core.geometry.shapes import Box
from lqgobs_drake.core.selection.policy import SelectionPolicy, World
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import release_caches

STATUS = Path("/proc/self/status")
pytestmark = pytest.mark.skipif(not STATUS.exists(), reason="resident memory read from /proc")


def test_release_empties_the_scene_graph_and_the_caches():
    scenario = load_scenario("disc")
    diagram, setup = build_diagram(scenario, warm=False)
    inspector = setup.scene_graph.model_inspector()
    assert inspector.num_geometries() == 2  # the disc and the robot
    assert release_caches(diagram) == 1  # the selector holds the only caches
    assert inspector.num_geometries() == 0


#: The measurement of ``test_runs_in_one_process_do_not_keep_their_worlds``, run in a fresh
#: interpreter: in a test worker that ran other tests first, the allocator hands the control's
#: diagrams memory those tests freed, and its resident size need not grow (seen under
#: ``pytest -n 2``: 0.5 MB a diagram).
_MEASURE = """
import gc, json
from pathlib import Path
from pydrake.systems.analysis import Simulator
from lqgobs_drake import load_scenario
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import run_scenario

def rss_mb():
    gc.collect()
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise SystemExit("no VmRSS in /proc/self/status")

scenario = load_scenario("forest-1k").with_overrides(duration=0.2)
robot = scenario.robot_model()
run_scenario(scenario, seed=0, robot=robot)  # imports, caches and the robot's first cells
before = rss_mb()
for seed in range(1, 4):
    run_scenario(scenario, seed=seed, robot=robot)
kept = rss_mb() - before
before = rss_mb()
for _ in range(2):
    diagram, _setup = build_diagram(scenario, robot=robot, warm=False)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.05)
    del diagram, _setup, simulator
print(json.dumps({"kept": kept, "unreleased": (rss_mb() - before) / 2}))
"""


def test_runs_in_one_process_do_not_keep_their_worlds():
    # forest-1k registers its 1,000 primitives with proximity roles. With run_scenario's
    # release, three more runs keep < 25 MB in all (measured: about 2 MB a run). The control:
    # building and simulating its diagram without the release keeps > 40 MB a run (measured:
    # 60-120 MB, less when the allocator reuses what the released runs freed), so the
    # measurement can tell the two apart. Tolerances: a run's own allocations (logs, arrays)
    # come and go, and the allocator keeps some of them. Both are measured in one fresh
    # process (``_MEASURE``), whatever this worker ran before.
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE], capture_output=True, text=True, timeout=600, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    measured = json.loads(done.stdout.strip().splitlines()[-1])
    kept, unreleased = measured["kept"], measured["unreleased"]
    assert kept < 25.0, f"three released runs kept {kept:.0f} MB"
    assert unreleased > 40.0, f"an unreleased diagram kept only {unreleased:.0f} MB"


def _far_boxes(rng, count):
    """``count`` randomly rotated 0.3 m boxes 40-80 m from the L-corridor."""
    angle = rng.uniform(0.0, 2.0 * np.pi, count)
    dist = rng.uniform(40.0, 80.0, count)
    centers = np.column_stack([np.cos(angle), np.sin(angle)]) * dist[:, None] + [4.0, 4.0]
    yaws = rng.uniform(-3.0, 3.0, count)
    return [Box(c, [0.3, 0.2], yaw=y) for c, y in zip(centers, yaws, strict=True)]


def test_the_brute_force_holds_only_the_primitives_its_ellipsoids_reach(rng):
    # Drake's collision filter keeps a record per pair of a SceneGraph's geometries, so the
    # brute force of bench must not hold the far boxes: its scenes hold at most the corridor's
    # six walls and one ellipsoid per tabulated time. Oracle for its answers: the vectorised
    # grid test over the whole world, which must choose the same candidate on every cycle.
    base = load_scenario("l-corridor")
    scenario = base.with_overrides(obstacles=tuple(base.obstacles) + tuple(_far_boxes(rng, 500)))
    robot = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    robot.warm_along(path.points)
    policy = SelectionPolicy(robot, path, p=scenario.p, bound=scenario.bound)
    world = World(tuple(scenario.obstacles))
    calls = []
    for q in ([0.0, 0.0], [4.0, 0.3], [7.5, 1.0], [8.2, 5.0]):
        x_hat = robot.initial_state(np.array(q), np.zeros(2))
        calls.append((x_hat, np.array(q), world, None))
    cycles = brute_force_cycles(policy, calls)
    assert len(cycles) == len(calls)
    for brute, grid, x_lin, _, cands in cycles:
        held = brute.scene_graph.model_inspector().num_geometries()
        assert held <= len(base.obstacles) + grid.tables.num_times
        assert len(grid.obstacles) == len(scenario.obstacles)
        assert brute.furthest_free(x_lin, cands) == grid.furthest_free(x_lin, cands)
    near = reachable_primitives(cycles[0][1], cycles[0][2], cycles[0][4])
    assert 0 < near.size <= len(base.obstacles)
    assert near.max() < len(base.obstacles)  # the walls come first; no far box is reachable
