"""Output files: written atomically (temporary file, then rename), so that no half-written
recording, summary, CSV or figure is ever left behind."""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import tempfile
from pathlib import Path

import numpy as np

from .errors import LQGObsError


def refuse_special_file(path: str | os.PathLike, flag: str | None = None) -> None:
    """Refuse an output ``path`` that is a symbolic link or an existing file other than a
    regular one (a FIFO, a device, a socket): writing through a temporary file and a rename
    would silently put a regular file in its place. ``flag``: the option that named it, for
    the message. Raises ``LQGObsError``."""
    text = os.fspath(path)
    named = f"{flag} {text!r}" if flag else repr(text)
    try:
        mode = os.lstat(text).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # nothing there yet (its folder is checked by the caller)
    except OSError as exc:
        raise LQGObsError(f"{named}: cannot inspect it ({exc.strerror})") from exc
    if stat.S_ISLNK(mode):
        raise LQGObsError(
            f"{named} is a symbolic link: give the path of a regular file (it would be "
            "replaced by one, not written through)"
        )
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
        raise LQGObsError(f"{named} is {kind}: outputs are written to regular files only")


def write_bytes_atomically(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then
    ``os.replace`` it, so that a reader never sees a half-written file. Returns the path.

    A ``path`` that is a symbolic link or a special file is refused (``refuse_special_file``).
    An ``OSError`` while writing (a full disk: ``ENOSPC``) is raised again with ``path`` as
    its file name, so that the message names the file."""
    path = Path(path)
    refuse_special_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise naming_file(exc, path) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _jsonable(value):
    """``value`` with numpy scalars and arrays as Python values and inf/nan floats as None."""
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
        return value if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def to_strict_json(obj, *, indent: int | None = 2) -> str:
    """``obj`` as strict JSON text (RFC 8259: no ``NaN``/``Infinity`` tokens), ending in a newline.

    Float inf and nan (Python or numpy) become ``null``, numpy arrays lists, numpy integers and
    booleans Python ones, paths strings. Anything else that JSON cannot hold raises ``TypeError``.
    """
    return json.dumps(_jsonable(obj), indent=indent, allow_nan=False) + "\n"


def write_json_atomically(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as strict, indented JSON (see ``to_strict_json``), atomically."""
    return write_bytes_atomically(path, to_strict_json(obj).encode())


def check_output_path(path: str | os.PathLike, *, suffix: str, flag: str) -> Path:
    """Check, before any work, that the output file ``path`` (given with ``flag``) can be written.

    It must end in ``suffix`` (case-insensitive), must not be a directory, a symbolic link or
    a special file such as a FIFO (``refuse_special_file``), and its parent directory must
    exist (it is not created), be a directory, and be writable: checked with ``os.access``
    and by creating and deleting a temporary file there (which also catches file systems
    such as ``/proc``). Raises ``LQGObsError`` naming ``flag`` and ``path``.
    """
    text = os.fspath(path)
    out = Path(text)
    if not text or out.suffix.lower() != suffix.lower():
        raise LQGObsError(f"{flag} must name a {suffix} file, got {text!r}")
    if out.is_dir():
        raise LQGObsError(f"{flag} {text!r} is a directory, not a {suffix} file")
    refuse_special_file(out, flag)
    _check_writable_dir(out.parent, flag, text)
    return out


def check_output_dir(path: str | os.PathLike, *, flag: str) -> Path:
    """Check, before any work, that ``path`` (given with ``flag``) can take output files.

    An existing ``path`` must be a writable directory; a missing one is created later by the
    writer, so its parent must exist (missing parents are not created) and be writable.
    Raises ``LQGObsError`` naming ``flag`` and ``path``.
    """
    text = os.fspath(path)
    if not text:
        raise LQGObsError(f"{flag} must name a directory, got {text!r}")
    out = Path(text)
    if out.exists():
        if not out.is_dir():
            raise LQGObsError(f"{flag} {text!r} exists and is not a directory")
        _check_writable_dir(out, flag, text)
    else:
        _check_writable_dir(out.parent, flag, text)
    return out


def _check_writable_dir(folder: Path, flag: str, text: str) -> None:
    shown = str(folder)
    if not folder.exists():
        # Name the first ancestor that is in the way, if it is a file.
        for ancestor in folder.parents:
            if ancestor.exists():
                if not ancestor.is_dir():
                    raise LQGObsError(f"{flag} {text!r}: {str(ancestor)!r} is not a directory")
                break
        raise LQGObsError(f"{flag} {text!r}: directory {shown!r} does not exist (create it first)")
    if not folder.is_dir():
        raise LQGObsError(f"{flag} {text!r}: {shown!r} is not a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise LQGObsError(f"{flag} {text!r}: directory {shown!r} is not writable")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".lqgobs-probe.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            # It exists, yet no file can be made in it: a virtual file system (/proc, /sys).
            raise LQGObsError(
                f"{flag} {text!r}: {shown!r} is not a regular directory: no file can be "
                "created in it"
            ) from exc
        raise LQGObsError(
            f"{flag} {text!r}: directory {shown!r} is not writable ({reason})"
        ) from exc


def naming_file(exc: OSError, path: str | os.PathLike) -> OSError:
    """``exc`` with ``path`` as its file name when it has none (a write to an open file, a
    full disk: ``ENOSPC``), so that its message names the file; ``exc`` itself otherwise."""
    if exc.filename is not None:
        return exc
    named = OSError(exc.errno, exc.strerror or str(exc), os.fspath(path))
    named.__cause__ = exc
    return named


def write_text_atomically(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see ``write_bytes_atomically``)."""
    return write_bytes_atomically(path, text.encode())
