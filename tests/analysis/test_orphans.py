"""A sweep killed from outside leaves no worker running: each local pool worker checks, before
every seed of its chunk, that the process that started the pool is alive
(``parallel.stop_if_orphaned``), and exits when it is not."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from lqgobs_drake.analysis.parallel import stop_if_orphaned


def test_a_live_parent_or_none_lets_the_worker_go_on():
    stop_if_orphaned(None)
    stop_if_orphaned(os.getpid())
    stop_if_orphaned(os.getppid())  # alive: returns


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purpose: read its state.
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _children() -> dict[int, list[int]]:
    """ppid → pids of the processes now running (from /proc)."""
    out: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as handle:
                    ppid = int(handle.read().rsplit(")", 1)[1].split()[1])
            except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
                continue
            out.setdefault(ppid, []).append(int(entry))
    return out


def _pool_workers(root: int) -> set[int]:
    """The grandchildren of ``root`` (its forkserver's workers)."""
    children = _children()
    return {g for c in children.get(root, []) for g in children.get(c, [])}


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
def test_workers_of_a_killed_sweep_stop_at_their_next_seed(tmp_path):
    """Start a 2-worker process sweep of many short runs in a child process, kill it hard
    (SIGKILL: no clean-up runs), and check that its pool workers (the forkserver's children)
    are gone within the time of a few runs (a run of the 1 s disc takes well under 5 s)."""
    script = tmp_path / "sweep.py"
    script.write_text(
        textwrap.dedent(
            """
            from lqgobs_drake import load_scenario
            from lqgobs_drake.analysis.sweep import sweep

            if __name__ == "__main__":
                sweep(load_scenario("disc").with_overrides(duration=1.0), seeds=400,
                      engine="process", workers=2, progress=False)
            """
        )
    )
    child = subprocess.Popen([sys.executable, str(script)])
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(workers) < 2:
            workers = _pool_workers(child.pid)
            time.sleep(0.5)
        assert len(workers) >= 2, "the pool did not start"
        time.sleep(3.0)  # let them start their chunks
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.5)
    left = [p for p in workers if _alive(p)]
    for p in left:  # do not leave them behind if the check failed
        os.kill(p, signal.SIGKILL)
    assert not left, f"workers {left} outlived their sweep"
