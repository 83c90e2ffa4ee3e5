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

The main process of a pool wants the opposite (`return_freed_memory()`): it decodes a
4 MB session chunk at a time, and glibc's own adaptive threshold, raised to 4 MB by the
first chunk freed, then serves every later chunk from the heap, where the image
payloads cut out of it (~100 KB each, held until their pair is done) keep the heap
from shrinking (measured over 2700 frames of 720p, its anonymous memory rose by 5 MB,
by 2.5 MB with this). A fixed threshold maps each chunk and unmaps it when done.
"""

from __future__ import annotations

import ctypes

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 16 << 20  # blocks under this come from the heap
TRIM_THRESHOLD = 64 << 20  # free memory at the heap's top kept up to this
# the main process: a chunk (4 MB) is mapped, an image payload (~100 KB) is not
MAIN_MMAP_THRESHOLD = 1 << 20
MAIN_TRIM_THRESHOLD = 1 << 20


def keep_freed_memory() -> bool:
    """True if the C library took the settings."""
    return _set(MMAP_THRESHOLD, TRIM_THRESHOLD)


def return_freed_memory() -> bool:
    """Fixed, low thresholds (see the module's doc); True if the C library took them."""
    return _set(MAIN_MMAP_THRESHOLD, MAIN_TRIM_THRESHOLD)


def _set(mmap_threshold: int, trim_threshold: int) -> bool:
    try:
        # the process's own symbols, which hold the C library's: find_library("c")
        # would run `ldconfig -p` in a subprocess in every worker as it starts
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, mmap_threshold) == 1
    return mallopt(M_TRIM_THRESHOLD, trim_threshold) == 1 and ok
