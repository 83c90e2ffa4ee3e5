"""Keep freed memory for reuse instead of handing it back to the kernel.

The per-pair work allocates and frees the same few dozen arrays of 0.1-3 MB for every
pair (decoded frames, float planes of a crop, integral images). glibc serves blocks of
that size with mmap and unmaps them on free, so every pair takes each page again as a
fresh page fault (zeroed by the kernel): measured on the seed search of a 320x180
frame, 900 faults and ~40 % of its CPU time. Raising the mmap and trim thresholds keeps
those blocks in the heap, where the next pair reuses them: the working set of a pair
is a few tens of MB, so the resident size stays what the peak already was.

`keep_freed_memory()` sets this for the calling process (and the processes it forks);
a no-op where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 16 << 20  # blocks under this come from the heap
TRIM_THRESHOLD = 64 << 20  # free memory at the heap's top kept up to this


def keep_freed_memory() -> bool:
    """True if the C library took the settings."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    return mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
