"""Steady control cycles: the C allocator keeps the memory the arrays of a cycle free.

A selector's cycle allocates and frees many temporary arrays of 10 kB to 1 MB. With glibc's
default settings, ``free`` hands the top of the heap back to the kernel once more than the
trim threshold lies unused there, and arrays above the (dynamic) mmap threshold get pages of
their own; a later cycle then takes new pages, each zeroed by the kernel on first touch. In a
process's first simulation of a crowd, that happens at most cycles: measured on 1 s of 16
planar robots, 207,000 page faults and a median selector cycle of 3.5 ms with the defaults,
24,000 page faults and 2.2 ms with this module's settings.

``keep_freed_memory`` sets glibc's ``M_TRIM_THRESHOLD`` (512 MiB), ``M_TOP_PAD`` (64 MiB)
and ``M_MMAP_THRESHOLD`` (32 MiB, its largest value), so that freed memory stays in the
heap for the next cycle. It affects the whole process, only how soon freed memory goes back
to the kernel (the resident size of a long process can stay at its peak), and does nothing
elsewhere than on glibc. It is opt-in: ``simulate.run_scenario(..., keep_freed_memory=True)``
calls it (the ``lqgobs run`` command does), and so can a program that simulates a diagram by
hand; a library call leaves the process's allocator as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

__all__ = ["keep_freed_memory"]

#: glibc's mallopt parameters and the values set.
_SETTINGS = (
    (-1, 512 * 2**20),  # M_TRIM_THRESHOLD
    (-2, 64 * 2**20),  # M_TOP_PAD
    (-3, 32 * 2**20),  # M_MMAP_THRESHOLD (fixed: no dynamic threshold)
)


def keep_freed_memory() -> bool:
    """Set glibc's allocator to keep freed memory for reuse (module doc). Returns whether
    every setting took (False where the C library is not glibc). Calling it again is
    harmless."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    mallopt = ctypes.CDLL(name).mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in _SETTINGS)
