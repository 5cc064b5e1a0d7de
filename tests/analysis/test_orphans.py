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


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
def test_workers_of_a_killed_sweep_stop_at_their_next_seed(tmp_path):
    """Start a 2-worker process sweep of many short seeds in a child process, kill it hard
    (SIGKILL: no clean-up runs), and check that its pool workers (the forkserver's children)
    are gone within the time of a few seeds. The sweep's chunks (``sweep.SweepChunks``) run a
    toy task, a 0.2 s sleep a seed, in place of a simulation: the check before each seed is
    the chunk's, whatever the task, and a pool of toy tasks keeps Drake out of the pool."""
    script = tmp_path / "sweep.py"
    script.write_text(
        textwrap.dedent(
            """
            import os
            import time

            from lqgobs_drake.analysis.parallel import map_seeds
            from lqgobs_drake.analysis.sweep import SweepChunks, chunk_seeds, preload_workers


            class Sleepy:
                def rows(self, seed):
                    time.sleep(0.2)
                    return [{"seed": seed}]


            if __name__ == "__main__":
                preload_workers()  # the workers fork with the package loaded
                chunks = chunk_seeds(list(range(4000)), workers=2)
                task = SweepChunks(Sleepy(), chunks, parent=os.getpid())
                map_seeds(task, len(chunks), engine="process", workers=2)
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


@pytest.mark.parametrize(("engine", "watched"), [("process", True), ("dask", False)])
def test_a_sweep_gives_its_local_pool_the_pid_to_watch(monkeypatch, engine, watched):
    """``sweep`` hands its chunks this process's pid for a local pool (the check above) and
    none for Dask, whose workers may run on other machines. ``map_seeds`` is replaced by a
    serial loop that records the task: no pool is started."""
    from lqgobs_drake import load_scenario
    from lqgobs_drake.analysis import sweep as sweep_module

    seen = []

    def serial_map(task, seeds, **kwargs):
        seen.append(task)
        return [kwargs["on_row"](task(s)) for s in seeds]

    monkeypatch.setattr(sweep_module, "map_seeds", serial_map)
    rows = sweep_module.sweep(
        load_scenario("disc").with_overrides(duration=0.2), seeds=2, engine=engine,
        workers=2, progress=False,
    )  # fmt: skip
    assert [r["seed"] for r in rows] == [0, 1]
    assert [t.parent for t in seen] == [os.getpid() if watched else None]
