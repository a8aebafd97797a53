"""A long live run gives freed memory back to the OS (glibc only; elsewhere nothing is done).

glibc serves an allocation over its mmap threshold (128 kB) with its own mapping and unmaps
it when freed, but it then raises the threshold to that size (up to 32 MB), so the next ones
come from the heap, which is trimmed only past twice that. A periodic fit's multi-MB
temporaries thus stayed resident for minutes after each fit: the 30-minute live soak's
one-minute steps and peaks of +4-9 MB over a flat level (gone with MALLOC_MMAP_THRESHOLD_
set, unchanged with one arena). Setting both thresholds fixes them at their defaults and so
turns the raise off: big temporaries are mapped and unmapped each time (a few page faults a
fit), small ones come from the heap as before.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 128 * 1024  # glibc's default, now fixed
TRIM_THRESHOLD = 128 * 1024  # glibc's default too: a freed heap top past it goes back to the OS


def return_freed_memory() -> bool:
    """Fix glibc's mmap and trim thresholds for this process; False where there is no glibc."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl, macOS: no mallopt, nothing to fix
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
