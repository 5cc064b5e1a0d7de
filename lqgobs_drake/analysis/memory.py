"""Memory benchmarks: what finished runs keep resident, and what the allocator setting saves.

Both depend on the machine (the C library, the kernel, what the process allocated before),
so they are measurements, not tests; each runs in a fresh interpreter (``python -m
lqgobs_drake.analysis.memory`` prints both as JSON).

* ``released_run_memory``: resident megabytes (``VmRSS`` from Linux ``/proc``) kept per run of
  ``forest-1k`` (1,000 proximity obstacles) by ``run_scenario``, which releases the run's
  caches and geometry (``simulate.release_caches``), against a diagram built and simulated
  without that release, whose SceneGraph's collision filter grows with the square of the
  number of obstacles.
* ``allocator_page_faults``: minor page faults (``getrusage``; each new page is zeroed on its
  first touch) of a selector cycle's allocation pattern, reduced to three 1 MiB arrays made
  and freed 50 times, with glibc's default settings and with ``allocator.keep_freed_memory``.
"""

from __future__ import annotations

import json
import subprocess
import sys

_RESIDENT = """
import gc, json, sys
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

runs, builds = int(sys.argv[1]), int(sys.argv[2])
scenario = load_scenario("forest-1k").with_overrides(duration=0.2)
robot = scenario.robot_model()
run_scenario(scenario, seed=0, robot=robot)  # imports, caches and the robot's first cells
before = rss_mb()
for seed in range(1, runs + 1):
    run_scenario(scenario, seed=seed, robot=robot)
kept = (rss_mb() - before) / runs
before = rss_mb()
for _ in range(builds):
    diagram, _setup = build_diagram(scenario, robot=robot, warm=False)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.05)
    del diagram, _setup, simulator
unreleased = (rss_mb() - before) / builds
print(json.dumps({"released_mb_per_run": kept, "unreleased_mb_per_run": unreleased}))
"""

_FAULTS = """
import json, resource, sys
import numpy as np
from lqgobs_drake.allocator import keep_freed_memory
took = keep_freed_memory() if sys.argv[1] == "keep" else None
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(2**17)
del a
before = faults()
for _ in range(50):
    arrays = [np.ones(2**17) for _ in range(3)]
    del arrays
print(json.dumps({"took": took, "faults": faults() - before}))
"""


def _fresh(script: str, *args: str, timeout: float) -> dict:
    """Run ``script`` in a new interpreter; its last stdout line, parsed as JSON."""
    done = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=timeout,
        check=True,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def released_run_memory(runs: int = 3, builds: int = 2) -> dict:
    """Resident MB kept per ``run_scenario`` of forest-1k (0.2 simulated s; ``runs`` runs after
    a first one) and per diagram built and simulated 0.05 s without the release (``builds``):
    ``{"released_mb_per_run": float, "unreleased_mb_per_run": float}``. Linux only."""
    return _fresh(_RESIDENT, str(int(runs)), str(int(builds)), timeout=1200)


def allocator_page_faults() -> dict:
    """Minor page faults of 50 rounds of three 1 MiB arrays (768 pages a round), with glibc's
    defaults and with ``keep_freed_memory``: ``{"default": int, "keep": int, "took": bool}``
    (``took``: whether the setting applied; False off glibc)."""
    default, keep = _fresh(_FAULTS, "default", timeout=120), _fresh(_FAULTS, "keep", timeout=120)
    return {"default": default["faults"], "keep": keep["faults"], "took": keep["took"]}


if __name__ == "__main__":
    print(json.dumps({"resident": released_run_memory(), "page_faults": allocator_page_faults()}))
