"""Output files: written atomically (temporary file, then rename), so that no half-written
recording, summary, CSV or figure is ever left behind."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def write_bytes_atomically(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then
    ``os.replace`` it, so that a reader never sees a half-written file. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        # JSON has no inf/nan: write null rather than an invalid token.
        return value if np.isfinite(value) else None
    return value


def write_json_atomically(path: str | os.PathLike, data: dict) -> Path:
    """Write ``data`` as indented JSON (numpy values converted, inf/nan as null)."""
    text = json.dumps(_jsonable(data), indent=2) + "\n"
    return write_bytes_atomically(path, text.encode())


def write_text_atomically(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see ``write_bytes_atomically``)."""
    return write_bytes_atomically(path, text.encode())
