"""``allocator.keep_freed_memory``: with it, arrays freed and allocated again reuse the heap's
pages instead of taking new ones from the kernel. Counted in page faults (``getrusage``'s
minor faults: each new page is zeroed on its first touch), not timed, in fresh interpreters
(the setting holds for a whole process). It is opt-in: ``run_scenario`` leaves the process's
allocator alone unless asked, the ``lqgobs run`` command asks."""

import json
import platform
import subprocess
import sys

import pytest

from lqgobs_drake import allocator, load_scenario
from lqgobs_drake.cli import main
from lqgobs_drake.simulate import run_scenario

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
    reason="the setting applies to glibc's allocator only",
)

#: A selector cycle's pattern, reduced: a few arrays of 1 MiB allocated, touched and freed,
#: over and over. With glibc's defaults the first 1 MiB array is mapped on its own and, once
#: freed, sets the dynamic thresholds (mmap 1 MiB, trim 2 MiB): later arrays come from the
#: heap's top, and freeing three of them leaves 3 MiB there, which is handed back to the
#: kernel, so the next round faults all its pages in again.
_MEASURE = """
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


def _faults(mode: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, mode], capture_output=True, text=True, timeout=120,
        check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@glibc_only
def test_freed_arrays_reuse_their_pages():
    # 50 rounds of 3 MiB (768 pages). Measured: 24,210 faults with the defaults (most rounds
    # fault their pages in afresh), 512 with the setting (the first round's). The bounds: at
    # least a third of the rounds' pages with the defaults, at most two rounds' with the
    # setting.
    default, kept = _faults("default"), _faults("keep")
    assert kept["took"] is True
    assert default["faults"] > 50 * 768 / 3, default
    assert kept["faults"] < 2 * 768, kept


def test_run_scenario_sets_the_allocator_only_when_asked(monkeypatch):
    calls = []
    monkeypatch.setattr(allocator, "keep_freed_memory", lambda: calls.append(1) or True)
    scenario = load_scenario("disc").with_overrides(duration=0.1)
    run_scenario(scenario, seed=0)
    assert calls == []
    run_scenario(scenario, seed=0, keep_freed_memory=True)
    assert calls == [1]
    assert main(["run", "disc", "--duration", "0.1"]) == 0
    assert calls == [1, 1]
