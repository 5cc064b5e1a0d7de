"""``allocator.keep_freed_memory``: with it, the arrays a simulation's selectors free are
reused from the heap instead of taken anew from the kernel. Counted in page faults
(``getrusage``'s minor faults: each new page is zeroed on its first touch), not timed, in
fresh interpreters (the setting holds for a whole process)."""

import json
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
    reason="the setting applies to glibc's allocator only",
)

_MEASURE = """
import json, resource, sys
import lqgobs_drake.simulate as simulate
from lqgobs_drake.allocator import keep_freed_memory
from lqgobs_drake.team import circle_team
if sys.argv[1] == "default":
    simulate.keep_freed_memory = lambda: None  # the run leaves glibc's defaults
scenario = circle_team(16).with_overrides(duration=0.3)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
simulate.run_scenario(scenario, seed=0, stall_seconds=None)
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
print(json.dumps({"faults": faults, "took": keep_freed_memory()}))
"""


def _faults(mode: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, mode], capture_output=True, text=True, timeout=300,
        check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_crowded_run_reuses_its_freed_pages():
    # 0.3 s of 16 robots on a circle (crowded, blocked cycles: the selector's largest
    # temporaries). Measured: ~93,000 page faults with glibc's defaults, ~23,000 with the
    # setting (the diagram's own memory and the first cycles' arrays). The bound between them
    # (2x) leaves room for another machine's allocator version and for noise in the counts.
    default, kept = _faults("default"), _faults("keep")
    assert kept["took"] is True
    assert default["faults"] > 2 * kept["faults"], (default, kept)
