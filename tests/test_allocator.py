"""``allocator.keep_freed_memory``: it sets glibc's trim, top-pad and mmap thresholds (and
nothing elsewhere), so that arrays freed and allocated again reuse the heap's pages. The page
faults saved are measured by ``analysis.memory.allocator_page_faults``, not here: they depend
on the C library and the kernel. It is opt-in: ``run_scenario`` leaves the process's allocator
alone unless asked, the ``lqgobs run`` command asks."""

import platform

import pytest

from lqgobs_drake import allocator, load_scenario
from lqgobs_drake.cli import main
from lqgobs_drake.simulate import run_scenario

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
    reason="the setting applies to glibc's allocator only",
)


class FakeMallopt:
    """Stands in for libc's ``mallopt`` function: records each ``(param, value)`` call and
    answers ``result`` (glibc's 1 for success, 0 for a refused setting)."""

    def __init__(self, result=1):
        self.calls = []
        self.result = result

    def __call__(self, param, value):
        self.calls.append((param, value))
        return self.result


class FakeLibc:
    """Stands in for ``ctypes.CDLL("libc")``."""

    def __init__(self, result=1):
        self.mallopt = FakeMallopt(result)
        self.calls = self.mallopt.calls


@glibc_only
def test_keep_freed_memory_sets_the_three_thresholds(monkeypatch):
    # glibc's malloc.h: M_TRIM_THRESHOLD = -1, M_TOP_PAD = -2, M_MMAP_THRESHOLD = -3. The page
    # faults this saves depend on the machine: a benchmark, analysis.memory.allocator_page_faults.
    libc = FakeLibc()
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda name: libc)
    assert allocator.keep_freed_memory() is True
    assert libc.calls == [(-1, 512 * 2**20), (-2, 64 * 2**20), (-3, 32 * 2**20)]
    refused = FakeLibc(result=0)
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda name: refused)
    assert allocator.keep_freed_memory() is False


def test_keep_freed_memory_does_nothing_off_glibc(monkeypatch):
    libc = FakeLibc()
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda name: libc)
    monkeypatch.setattr(allocator.platform, "libc_ver", lambda: ("musl", "1.2"))
    assert allocator.keep_freed_memory() is False
    monkeypatch.setattr(allocator.platform, "system", lambda: "Darwin")
    assert allocator.keep_freed_memory() is False
    assert libc.calls == []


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
