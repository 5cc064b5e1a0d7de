"""How the package's numba kernels are compiled and where their machine code is cached.

``jit`` compiles a function as ``numba.njit(nogil=True)`` does and caches the machine code
(numba's index ``.nbi`` and data ``.nbc`` files) in a per-user folder, never inside the
installed package: a cache written into ``site-packages`` would outlive ``pip uninstall`` and
turn the package folder it leaves behind into an empty namespace package.

The folder (``cache_root``): ``$LQGOBS_DRAKE_CACHE_DIR`` if that environment variable is set
(an empty value turns the cache off: every process compiles again), else
``$XDG_CACHE_HOME/lqgobs_drake/numba`` (``~/.cache/lqgobs_drake/numba`` without
``XDG_CACHE_HOME``), with a subfolder per package version and install location
(``cache_folder``), so that two installs never share entries. numba checks each entry against
a hash of its source file and its own version before using it.

Nothing here changes numba process-wide: no ``NUMBA_*`` variable is set and numba's own
locators are left alone; the kernels decorated with ``jit`` get a cache whose only locator
(``PackageCacheLocator``) answers for this package's source files. A folder that cannot be
created or written leaves the kernel uncached (it compiles in each process) rather than failing.
"""

from __future__ import annotations

import hashlib
import os
import sys
from importlib import metadata
from pathlib import Path

import numba
from numba.core.caching import CompileResultCacheImpl, FunctionCache, UserWideCacheLocator

__all__ = [
    "CACHE_ENV",
    "PackageCacheLocator",
    "cache_folder",
    "cache_root",
    "jit",
    "package_dir",
]

#: The environment variable that names the cache's root folder (empty: no cache).
CACHE_ENV = "LQGOBS_DRAKE_CACHE_DIR"


def package_dir() -> Path:
    """The folder of the installed ``lqgobs_drake`` package (resolved)."""
    return Path(__file__).resolve().parents[2]


def cache_root(environ=None) -> Path | None:
    """The root folder of the kernels' cache (module doc) from ``environ`` (default
    ``os.environ``); None when ``LQGOBS_DRAKE_CACHE_DIR`` is set empty (no cache)."""
    environ = os.environ if environ is None else environ
    if CACHE_ENV in environ:
        given = environ[CACHE_ENV]
        return Path(given).expanduser() if given else None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache")
    return Path(base) / "lqgobs_drake" / "numba"


def _version() -> str:
    try:
        return metadata.version("lqgobs_drake")
    except metadata.PackageNotFoundError:
        return "unknown"


def cache_folder(root: str | os.PathLike) -> Path:
    """The subfolder of ``root`` for this install: ``<version>-<hash>``, the hash (12 hex
    digits of SHA-1) of the package folder, numba's version and Python's."""
    key = f"{package_dir()}|{numba.__version__}|{sys.version}".encode()
    return Path(root) / f"{_version()}-{hashlib.sha1(key).hexdigest()[:12]}"


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


class PackageCacheLocator(UserWideCacheLocator):
    """numba's cache locator for a function of this package: its entries go to
    ``cache_folder(root)/<source folder name>`` (the root given to ``jit``, or
    ``cache_root()``). It answers for source files inside the package only, and only when the
    folder can be created and written (numba's user-wide locator with another folder)."""

    def __init__(self, py_func, py_file, root: Path):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        sub = Path(py_file).resolve().parent.relative_to(package_dir())
        self._cache_path = os.fspath(cache_folder(root) / "lqgobs_drake" / sub)

    def get_cache_path(self):
        return self._cache_path

    @classmethod
    def for_root(cls, root: Path | None):
        """A locator class bound to ``root`` (numba builds locators from the class)."""

        def from_function(_cls, py_func, py_file):
            source = Path(py_file).resolve()
            if root is None or not source.is_file() or not _inside(source, package_dir()):
                return None
            locator = cls(py_func, py_file, root)
            if _inside(Path(locator.get_cache_path()).resolve(), package_dir()):
                return None  # never inside the package, whatever the root
            try:
                locator.ensure_cache_path()
            except OSError:
                return None
            return locator

        return type(cls.__name__, (cls,), {"from_function": classmethod(from_function)})


def _function_cache(py_func, root: Path | None):
    """numba's ``FunctionCache`` of ``py_func`` with ``PackageCacheLocator`` its only locator
    (None when it has no location)."""
    locator = PackageCacheLocator.for_root(root)
    impl = type("PackageCacheImpl", (CompileResultCacheImpl,), {"_locator_classes": [locator]})
    cache = type("PackageFunctionCache", (FunctionCache,), {"_impl_class": impl})
    try:
        return cache(py_func)
    except RuntimeError:  # numba's "no locator available"
        return None


def jit(func=None, *, cache_dir: str | os.PathLike | None = None, **options):
    """``numba.njit(nogil=True, **options)`` with this package's cache (module doc).

    Use as ``@jit`` or ``@jit(...)``. ``cache_dir``: the cache's root folder (default
    ``cache_root()``, read when the kernel is decorated). Returns numba's dispatcher."""
    if func is None:
        return lambda f: jit(f, cache_dir=cache_dir, **options)
    options.setdefault("nogil", True)
    dispatcher = numba.njit(**options)(func)
    root = cache_root() if cache_dir is None else Path(cache_dir)
    cache = _function_cache(dispatcher.py_func, root)
    if cache is not None:
        dispatcher._cache = cache  # as ``Dispatcher.enable_caching`` does, with our locator
    return dispatcher
