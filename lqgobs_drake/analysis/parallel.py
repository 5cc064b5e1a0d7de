"""Seed-parallel map for Monte Carlo sweeps, and a crash-safe row-by-row CSV for resuming.

``map_seeds(task, seeds, engine=...)`` runs ``task(seed) -> dict`` once per seed, serially, in
a pool of local processes or on a Dask cluster, and returns the rows in seed order. Nothing here
uses Drake: Drake objects do not pickle, so a task receives plain data (for example
``functools.partial(run_one, scenario_yaml_text)``) and builds its own diagram in the worker.

Start method of the "process" engine: ``forkserver`` (``spawn`` where forkserver is missing).
``fork`` did run a small Drake diagram here, but the parent is multi-threaded by the time a sweep
starts (numpy's and scipy's OpenBLAS pools: 3 threads once ``lqgobs_drake`` is imported; tqdm's
monitor thread, Meshcat's server), and forking a multi-threaded process can copy a lock held by
another thread and deadlock the child (Python 3.12 warns, 3.14 made forkserver the default).
Forkserver workers are forked from a clean single-threaded server. The cost is that each worker
imports the task's modules itself (about 1 s for ``lqgobs_drake`` on an idle machine), once per
pool; ``multiprocessing.set_forkserver_preload(["lqgobs_drake.simulate"])`` called before the
first pool makes the server import them once instead (worker start ~0.02 s; the server then
holds idle OpenBLAS threads, which OpenBLAS makes fork-safe). Tasks must pickle,
and a script that calls ``map_seeds`` needs the usual ``if __name__ == "__main__":`` guard.

``RowWriter`` appends one CSV line per finished run (flushed and fsynced) so that a killed sweep
loses at most the line being written; ``read_completed`` reads such a file back by seed so that a
rerun can skip the seeds already done.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import pickle
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from ..errors import LQGObsError

#: Engine names accepted by ``map_seeds``.
ENGINES = ("serial", "process", "dask")

#: Seconds ``map_seeds(engine="dask", scheduler=ADDRESS)`` waits to connect before giving up.
DASK_CONNECT_TIMEOUT_S = 5.0

#: First-line prefix of a ``RowWriter`` CSV carrying a signature (followed by one JSON object).
SIGNATURE_PREFIX = "# lqgobs-sweep "

_DASK_HINT = 'engine "dask" needs dask.distributed: pip install "lqgobs_drake[dask]"'


# --------------------------------------------------------------------------------------------
# map_seeds


def stop_if_orphaned(parent: int | None) -> None:
    """In a local pool worker: exit at once when the process ``parent`` (a pid on this machine,
    the one that started the pool) is gone, so that a sweep killed from outside leaves no
    worker running on (a forkserver's workers outlive their parent). None: no check (a remote
    Dask worker cannot see the client's pid)."""
    if parent is None or parent == os.getpid():
        return
    try:
        os.kill(parent, 0)
    except ProcessLookupError:
        os._exit(1)
    except PermissionError:  # alive, another user's
        return


def check_seeds(seeds) -> list[int]:
    """A count N (seeds 0..N−1) or distinct non-negative integers → a list of ints."""
    if isinstance(seeds, bool):
        raise LQGObsError(f"seeds must be a count or a list of integers, got {seeds!r}")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise LQGObsError(f"the number of seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    try:
        out = list(seeds)
    except TypeError as exc:
        raise LQGObsError(f"seeds must be a count or a list of integers, got {seeds!r}") from exc
    if not out:
        raise LQGObsError("seeds is empty: give at least one seed")
    for s in out:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise LQGObsError(f"seeds must be non-negative integers, got {s!r}")
    out = [int(s) for s in out]
    if len(set(out)) != len(out):
        dup = sorted({s for s in out if out.count(s) > 1})
        raise LQGObsError(f"seeds must be distinct, repeated: {dup}")
    return out


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise LQGObsError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise LQGObsError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _check_row(seed: int, row) -> dict:
    if not isinstance(row, dict):
        raise LQGObsError(f"the task must return a dict, got {type(row).__name__} for seed {seed}")
    return row


#: Tasks per worker process of one pool (a generation): the "process" engine gives a pool at
#: most ``workers × TASKS_PER_WORKER`` tasks, then starts a fresh pool for the next ones.
#: pydrake 1.51 never frees a diagram that holds Python systems, so a long-lived worker grows
#: with every run it simulates (``simulate.release_caches`` keeps that to the systems
#: themselves, without their caches or geometry: about 2-5 MB a run, whatever the world); fresh
#: processes every 8 tasks per worker (a sweep's task is a chunk of at most 16 seeds) bound the
#: growth at about 128 runs' worth, for a process start-up (about 2 s) and the wait for a
#: generation's last task. Not the executor's
#: ``max_tasks_per_child``: on Python 3.11 to 3.14 a pool that retires a worker with tasks
#: still queued may never start its replacement and hangs (CPython bug gh-115634).
TASKS_PER_WORKER = 8


def start_method() -> str:
    """The multiprocessing start method of the "process" engine (see the module docstring)."""
    methods = multiprocessing.get_all_start_methods()
    return "forkserver" if "forkserver" in methods else "spawn"


def map_seeds(
    task: Callable[[int], dict],
    seeds: int | Iterable[int],
    *,
    workers: int | None = None,
    engine: str = "process",
    scheduler: str | None = None,
    on_row: Callable[[dict], object] | None = None,
    max_retries: int = 2,
) -> list[dict]:
    """Run ``task(seed)`` for every seed; returns the rows (dicts) in seed order.

    ``seeds``: a count N (seeds 0..N−1) or distinct non-negative integers. ``task``: a picklable
    top-level callable. ``engine``: "serial" (a loop in this process), "process" (a local pool
    of ``workers`` processes, default ``os.cpu_count()``) or "dask" (an embedded
    ``LocalCluster`` of ``workers`` single-threaded processes if ``scheduler`` is None, else the
    existing cluster at the address ``scheduler``). ``on_row(row)`` is called here, in the
    calling process, as each row arrives (completion order). A seed whose worker process died
    is rerun, at most ``max_retries`` times, then ``LQGObsError``; an exception raised by the
    task itself is re-raised at once (the remaining seeds are cancelled).
    """
    if not callable(task):
        raise LQGObsError(f"task must be callable, got {task!r}")
    if on_row is not None and not callable(on_row):
        raise LQGObsError(f"on_row must be callable or None, got {on_row!r}")
    if engine not in ENGINES:
        raise LQGObsError(f"unknown engine {engine!r}: choose one of {', '.join(ENGINES)}")
    if workers is None:
        workers = os.cpu_count() or 1
    workers = _check_int("--workers", workers, 1)
    max_retries = _check_int("max_retries", max_retries, 0)
    if scheduler is not None and engine != "dask":
        raise LQGObsError(f"a scheduler address needs engine 'dask', got engine {engine!r}")
    seed_list = check_seeds(seeds)
    if engine == "process":
        try:
            pickle.dumps(task)
        except Exception as exc:
            raise LQGObsError(
                "the task must pickle for engine 'process' (a top-level function, or a "
                f"functools.partial of one with plain-data arguments): {exc}"
            ) from None
    emit = on_row if on_row is not None else (lambda row: None)

    if engine == "serial":
        rows = {}
        for seed in seed_list:
            rows[seed] = _check_row(seed, task(seed))
            emit(rows[seed])
    elif engine == "process":
        rows = _map_process(task, seed_list, workers, emit, max_retries)
    else:
        rows = _map_dask(task, seed_list, workers, scheduler, emit, max_retries)
    return [rows[s] for s in seed_list]


class _Tracked:
    """``task`` wrapped to leave a marker file named after the seed while it runs: written when
    it starts, removed when it returns (picklable). A worker that dies leaves the markers of
    the seeds it was running, and only those are charged with its death."""

    def __init__(self, task, marker_dir: str):
        self.task = task
        self.marker_dir = marker_dir

    def __call__(self, seed: int):
        marker = os.path.join(self.marker_dir, str(seed))
        with open(marker, "w"):
            pass
        row = self.task(seed)
        try:
            os.unlink(marker)
        except FileNotFoundError:
            pass
        return row


def _give_up(seeds: Sequence[int], max_retries: int) -> LQGObsError:
    return LQGObsError(
        f"a worker process died running seed(s) {sorted(seeds)} on each of {max_retries + 1} "
        f"attempt(s) (max_retries={max_retries}); giving up"
    )


def _map_process(task, seeds: list[int], workers: int, emit, max_retries: int) -> dict:
    """The "process" engine: generations of a ProcessPoolExecutor, each given at most
    ``workers × TASKS_PER_WORKER`` seeds, until every seed has a row; the seeds of a worker
    that died go to the next generation."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context(start_method())
    rows: dict[int, dict] = {}
    deaths = dict.fromkeys(seeds, 0)
    marker_dir = tempfile.mkdtemp(prefix="lqgobs-seeds-")
    try:
        tracked = _Tracked(task, marker_dir)
        todo = list(seeds)
        while todo:
            broken = []
            size = workers * TASKS_PER_WORKER
            batch, later = todo[:size], todo[size:]
            pool = ProcessPoolExecutor(max_workers=min(workers, len(batch)), mp_context=ctx)
            try:
                futures = {}
                try:
                    for seed in batch:
                        futures[pool.submit(tracked, seed)] = seed
                except BrokenProcessPool:  # a worker died while the seeds were being queued
                    broken.extend(batch[len(futures) :])
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in sorted(done, key=futures.__getitem__):
                        seed = futures[fut]
                        try:
                            row = fut.result()
                        except BrokenProcessPool:
                            broken.append(seed)
                            continue
                        rows[seed] = _check_row(seed, row)
                        emit(row)
            finally:
                # On a task error (or Ctrl-C) do not run the rest; the broken pool is dead anyway.
                pool.shutdown(wait=True, cancel_futures=True)
            # The seeds that had started in the dead pool are charged one death each; seeds
            # that were only queued are rerun free.
            started = {int(name) for name in os.listdir(marker_dir)}
            for name in os.listdir(marker_dir):
                os.unlink(os.path.join(marker_dir, name))
            charged = [s for s in broken if s in started]
            for s in charged:
                deaths[s] += 1
            over = [s for s in charged if deaths[s] > max_retries]
            if over:
                raise _give_up(over, max_retries)
            todo = broken + later
    finally:
        shutil.rmtree(marker_dir, ignore_errors=True)
    return rows


def _dask_key(seed: int) -> str:
    """A unique, readable Dask task key (a rerun gets a new one)."""
    return f"lqgobs-seed-{seed}-{uuid.uuid4().hex[:12]}"


def _map_dask(task, seeds: list[int], workers: int, scheduler, emit, max_retries: int) -> dict:
    """The "dask" engine: an embedded LocalCluster, or the cluster at ``scheduler``."""
    try:
        import dask
        from distributed import Client, LocalCluster, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError:
        raise LQGObsError(_DASK_HINT) from None

    cluster = None
    if scheduler is None:
        # allowed-failures=0: the scheduler reports each worker death at once (as KilledWorker
        # on the tasks that were processing there) and the retry count below is the only one.
        with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
            cluster = LocalCluster(
                n_workers=min(workers, len(seeds)),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
        try:
            client = Client(cluster, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    else:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise LQGObsError(
                f"scheduler must be an address like tcp://host:8786, got {scheduler!r}"
            )
        try:
            client = Client(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise LQGObsError(
                f"cannot reach the Dask scheduler at {scheduler} within "
                f"{DASK_CONNECT_TIMEOUT_S:g} s: {exc}"
            ) from None

    rows: dict[int, dict] = {}
    deaths = dict.fromkeys(seeds, 0)
    futures = {}
    # On an embedded cluster (this machine) the seeds a dead worker was really running are
    # known from their markers; the scheduler reports every task queued there as killed too,
    # and those are rerun free. On another cluster every killed task is charged.
    marker_dir = tempfile.mkdtemp(prefix="lqgobs-seeds-") if cluster is not None else None
    run = task if marker_dir is None else _Tracked(task, marker_dir)
    try:
        for seed in seeds:
            futures[client.submit(run, seed, key=_dask_key(seed))] = seed
        stream = as_completed(list(futures), loop=client.loop)
        for fut in stream:
            seed = futures.pop(fut)
            if fut.status == "error" and isinstance(fut.exception(), KilledWorker):
                marker = None if marker_dir is None else os.path.join(marker_dir, str(seed))
                if marker is None or os.path.exists(marker):
                    deaths[seed] += 1
                    if marker is not None:
                        os.unlink(marker)
                if deaths[seed] > max_retries:
                    raise _give_up([seed], max_retries)
                again = client.submit(run, seed, key=_dask_key(seed))
                futures[again] = seed
                stream.add(again)
                continue
            row = fut.result()  # re-raises the task's own exception
            rows[seed] = _check_row(seed, row)
            emit(row)
    finally:
        if futures:
            client.cancel(list(futures))
        client.close()
        if cluster is not None:
            cluster.close()
        if marker_dir is not None:
            shutil.rmtree(marker_dir, ignore_errors=True)
    return rows


# --------------------------------------------------------------------------------------------
# row-by-row CSV


def make_signature(scenario: str, settings: dict) -> dict:
    """``{"scenario": name, "settings_sha256": first 16 hex digits}`` of canonical JSON settings."""
    try:
        text = json.dumps(settings, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"settings must be JSON-serialisable: {exc}") from None
    return {
        "scenario": str(scenario),
        "settings_sha256": hashlib.sha256(text.encode()).hexdigest()[:16],
    }


def format_cell(value) -> str:
    """A CSV cell: None → "", booleans → true/false, floats by ``repr`` (shortest round trip)."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)


def parse_cell(text: str):
    """Inverse of ``format_cell``: int, float, bool or None when formatting it back gives ``text``
    exactly, else the string itself."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            value = kind(text)
        except ValueError:
            continue
        if format_cell(value) == text:
            return value
    return text


def _line(cells: Sequence[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def _canonical(signature) -> str | None:
    if signature is None:
        return None
    if not isinstance(signature, dict):
        raise LQGObsError(f"signature must be a dict or None, got {type(signature).__name__}")
    try:
        return json.dumps(signature, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"signature must be JSON-serialisable: {exc}") from None


def _scan(path) -> tuple[str | None, list[str] | None, list[list[str]], int]:
    """Parse a RowWriter CSV: (canonical signature, header, complete rows, bytes to keep).

    Only text up to the last newline counts (a line cut off by a kill is dropped); a last row
    with the wrong number of cells is dropped too, a bad row elsewhere is an error.
    """
    with open(path, "rb") as handle:
        data = handle.read()
    keep = data.rfind(b"\n") + 1
    lines = data[:keep].decode("utf-8").splitlines(keepends=True)
    signature = None
    if lines and lines[0].startswith(SIGNATURE_PREFIX):
        raw = lines.pop(0)[len(SIGNATURE_PREFIX) :]
        try:
            signature = _canonical(json.loads(raw))
        except (json.JSONDecodeError, LQGObsError) as exc:
            raise LQGObsError(f"{os.fspath(path)}: unreadable signature line: {exc}") from None
    records = list(csv.reader(lines))
    if not records:
        return signature, None, [], keep
    header, body = records[0], records[1:]
    if body and len(body[-1]) != len(header):
        body.pop()
        keep -= len(lines[-1].encode("utf-8"))
    for i, cells in enumerate(body):
        if len(cells) != len(header):
            raise LQGObsError(
                f"{os.fspath(path)}: data row {i + 1} has {len(cells)} cells, header has "
                f"{len(header)}: the file is corrupt"
            )
    return signature, header, body, keep


def _check_signature(path, found: str | None, wanted: str | None) -> None:
    if found != wanted:
        raise LQGObsError(
            f"{os.fspath(path)} belongs to another scenario/settings: its signature is {found}, "
            f"this sweep's is {wanted}; choose another --out file or delete it"
        )


def read_completed(path: str | os.PathLike, signature: dict | None) -> dict[int, dict]:
    """The rows already in a ``RowWriter`` CSV, by seed (cells parsed by ``parse_cell``).

    A missing file gives ``{}``; a truncated last line is dropped. ``signature`` must equal the
    one the file was written with (None: none), else ``LQGObsError``. A seed on two lines must
    have the same row on both (``read_completed_groups`` keeps several rows per seed).
    """
    out: dict[int, dict] = {}
    for seed, rows in read_completed_groups(path, signature).items():
        if any(row != rows[0] for row in rows[1:]):
            raise LQGObsError(f"{os.fspath(path)}: seed {seed} appears twice with different rows")
        out[seed] = rows[0]
    return out


def read_completed_groups(path: str | os.PathLike, signature: dict | None) -> dict[int, list[dict]]:
    """Every row of a ``RowWriter`` CSV, grouped by seed in file order (a run of several robots
    has one row per robot). Missing file, cut-off last line and signature: as
    ``read_completed``."""
    wanted = _canonical(signature)
    if not os.path.exists(path):
        return {}
    found, header, body, _ = _scan(path)
    if header is None:
        if found is not None:
            _check_signature(path, found, wanted)
        return {}
    _check_signature(path, found, wanted)
    if "seed" not in header:
        raise LQGObsError(f"{os.fspath(path)} has no 'seed' column: {header}")
    out: dict[int, list[dict]] = {}
    for cells in body:
        row = {k: parse_cell(v) for k, v in zip(header, cells, strict=True)}
        seed = row["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise LQGObsError(f"{os.fspath(path)}: bad seed cell {cells[header.index('seed')]!r}")
        out.setdefault(seed, []).append(row)
    return out


def csv_header(path: str | os.PathLike) -> list[str] | None:
    """The column header of a ``RowWriter`` CSV (None for a missing or empty file)."""
    if not os.path.exists(path):
        return None
    return _scan(path)[1]


class RowWriter:
    """Write rows (dicts) to a CSV one line at a time, each flushed and fsynced.

    ``columns``: the CSV columns in order (default: the first row's keys, in its order); a row
    with a key outside them is an error, a missing key is an empty cell. ``signature``: a
    JSON-serialisable dict written as the first line ``# lqgobs-sweep {json}``. ``append``:
    continue an existing file (its signature must match and its header becomes ``columns``;
    a cut-off last line is removed) instead of overwriting it; a missing file is created.
    Use as a context manager or call ``close()``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        columns: Sequence[str] | None = None,
        signature: dict | None = None,
        append: bool = False,
    ):
        self.path = os.fspath(path)
        self._signature = _canonical(signature)
        self.columns = None if columns is None else [str(c) for c in columns]
        if self.columns is not None and len(set(self.columns)) != len(self.columns):
            raise LQGObsError(f"columns must be distinct, got {self.columns}")
        header = None
        keep = 0
        if append and os.path.exists(self.path):
            found, header, _, keep = _scan(self.path)
            if header is not None or found is not None:
                _check_signature(self.path, found, self._signature)
            if header is not None and self.columns is not None and header != self.columns:
                raise LQGObsError(
                    f"{self.path} has columns {header}, this sweep writes {self.columns}"
                )
        if header is None:
            self._handle = open(self.path, "w", newline="", encoding="utf-8")
            if self._signature is not None:
                self._write(SIGNATURE_PREFIX + self._signature + "\n")
            self._header_written = False
        else:
            self._handle = open(self.path, "r+", newline="", encoding="utf-8")
            self._handle.truncate(keep)
            self._handle.seek(keep)
            self.columns = header
            self._header_written = True
        if self.columns is not None and not self._header_written:
            self._write_header()

    def _write(self, text: str) -> None:
        self._handle.write(text)
        self._handle.flush()
        os.fsync(self._handle.fileno())

    def _write_header(self) -> None:
        self._write(_line(self.columns))
        self._header_written = True

    def write(self, row: dict) -> None:
        """Append ``row`` as one CSV line (cells by ``format_cell``), then flush and fsync."""
        if self._handle.closed:
            raise LQGObsError(f"{self.path}: the RowWriter is closed")
        if not isinstance(row, dict):
            raise LQGObsError(f"a row must be a dict, got {type(row).__name__}")
        if self.columns is None:
            self.columns = [str(k) for k in row]
        if not self._header_written:
            self._write_header()
        extra = [k for k in row if k not in self.columns]
        if extra:
            raise LQGObsError(f"row has columns {extra} not in the CSV header {self.columns}")
        self._write(_line([format_cell(row.get(c)) for c in self.columns]))

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._handle.closed:
            self._handle.close()

    def __enter__(self) -> RowWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
