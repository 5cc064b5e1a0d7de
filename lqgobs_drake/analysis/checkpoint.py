"""A comparison's rows file: every finished chunk of runs on disk as it arrives, to resume from.

``lqgobs compare --rows FILE.jsonl`` appends one line of strict JSON per finished chunk of seeds
(``CompareChunks``: every method's run of each of its seeds), after a first line that signs the
file with everything that decides a row (``compare_signature``: the scenario, the methods, the
peers' options, the run options; not the seeds, engine or workers). ``--resume`` reads the
rows back (``read_rows``) and runs only the seeds the file does not hold for every method.

A row's cells are stored as the sweep's CSV stores them (``parallel.format_cell``, read back
with ``parse_cell``), so that inf and nan survive strict JSON and a resumed row equals a fresh
one (``sweep.normalised_row``); its per-cycle times (``cycle_ms``) are finite floats, stored as
they are. A last line cut short by a kill is ignored, and overwritten by the next chunk.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path

from ..errors import LQGObsError
from ..files import naming_file
from ..peers.factory import MpcOptions
from ..scenario import Scenario
from .parallel import format_cell, make_signature, parse_cell
from .sweep import sweep_signature

__all__ = ["ROWS_FORMAT", "RowsFile", "compare_signature", "read_rows"]

#: The ``format`` of a rows file's first line.
ROWS_FORMAT = "lqgobs-compare-rows/1"
#: Row entries kept as they are (lists of finite floats), not as CSV cells.
_RAW = ("cycle_ms", "build_ms", "qp_ms")


def compare_signature(
    scenario: Scenario,
    methods: Sequence[str],
    mpc: MpcOptions | None,
    run_kwargs: dict | None = None,
) -> dict:
    """``{"scenario": name, "settings_sha256": ...}`` of what decides a comparison's rows: the
    sweep's signature of the scenario and run options (``sweep.sweep_signature``), the methods
    and the peers' options."""
    settings = {
        "sweep": sweep_signature(scenario, run_kwargs),
        "methods": [str(m) for m in methods],
        "mpc": dataclasses.asdict(mpc or MpcOptions()),
    }
    return make_signature(scenario.name, settings)


def _encoded(row: dict) -> dict:
    return {k: (v if k in _RAW else format_cell(v)) for k, v in row.items()}


def _decoded(row: dict) -> dict:
    return {k: (v if k in _RAW else parse_cell(v)) for k, v in row.items()}


def _lines(path: Path) -> tuple[list[str], int]:
    """The file's complete lines and the byte length they take (a cut last line excluded)."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    return data[:end].decode().splitlines(), end


def read_rows(
    path: str | os.PathLike, signature: dict, methods: Sequence[str]
) -> dict[int, list[dict]]:
    """The rows (decoded) of the seeds that ``path`` holds for every one of ``methods``, by seed,
    each seed's rows in ``methods`` order; ``{}`` for a missing or empty file. A file signed for
    another comparison raises ``LQGObsError`` naming the file and both signatures."""
    path = Path(path)
    if not path.exists():
        return {}
    lines, _ = _lines(path)
    if not lines:
        return {}
    try:
        head = json.loads(lines[0])
    except json.JSONDecodeError:
        head = None
    if not isinstance(head, dict) or head.get("format") != ROWS_FORMAT:
        raise LQGObsError(f"{path}: not a rows file of lqgobs compare (first line: {ROWS_FORMAT})")
    if head.get("signature") != signature:
        found = head.get("signature") or {}
        raise LQGObsError(
            f"{path}: rows of another comparison (scenario {found.get('scenario')!r}, settings "
            f"{found.get('settings_sha256')}), not of scenario {signature['scenario']!r} with "
            f"settings {signature['settings_sha256']}"
        )
    by_seed: dict[int, dict[str, dict]] = {}
    for number, line in enumerate(lines[1:], start=2):
        try:
            chunk = json.loads(line)
            rows = [_decoded(r) for r in chunk["rows"]]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise LQGObsError(f"{path}: line {number} is not a chunk of rows ({exc})") from None
        for row in rows:
            by_seed.setdefault(int(row["seed"]), {})[str(row["method"])] = row
    return {
        seed: [got[m] for m in methods]
        for seed, got in sorted(by_seed.items())
        if all(m in got for m in methods)
    }


class RowsFile:
    """Appends chunks of rows to a rows file: a new file (or ``append=False``) starts with the
    signature line; ``append=True`` continues an existing one after its last complete line.
    Each chunk is one line, flushed and synced before ``write`` returns."""

    def __init__(self, path: str | os.PathLike, signature: dict, *, append: bool = False):
        self.path = Path(path)
        if append and self.path.exists() and self.path.stat().st_size > 0:
            _, end = _lines(self.path)
            self._file = open(self.path, "r+b")  # noqa: SIM115 (closed by close())
            self._file.truncate(end)
            self._file.seek(end)
        else:
            self._file = open(self.path, "wb")  # noqa: SIM115
            self._line({"format": ROWS_FORMAT, "signature": signature})

    def _line(self, obj: dict) -> None:
        try:
            self._file.write(
                (json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n").encode()
            )
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:  # a full disk: name the file
            raise naming_file(exc, self.path) from exc

    def write(self, rows: Sequence[dict]) -> None:
        """Append one chunk of rows."""
        self._line({"rows": [_encoded(r) for r in rows]})

    def close(self) -> None:
        self._file.close()
