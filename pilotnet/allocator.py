"""The C allocator's settings for loops that free and reallocate buffers of megabytes."""

from __future__ import annotations

import ctypes
import sys

# glibc's mallopt parameters (malloc.h): give free memory at the heap's top back to the system
# only past this much, and serve allocations below this size from the heap, not maps of their own.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
TRIM_THRESHOLD = 64 * 2**20
MMAP_THRESHOLD = 32 * 2**20  # glibc's largest (HEAP_MAX_SIZE / 2 on 64-bit)


def keep_freed_memory(trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """Have the C allocator serve buffers of up to 32 MB from its heap and keep up to
    `trim_threshold` bytes of it when they are freed (glibc only; False elsewhere, where nothing
    changes).

    Over glibc's threshold an allocation is mapped on its own and unmapped when freed, and
    memory freed at the heap's top goes back to the system: the next buffer of the same size then
    pays a page fault for each 4 KiB it writes. A loop that makes the same buffers every turn
    (a monitor frame, a training step's activations and gradients) gets them back from the heap.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    trimmed = mallopt(_M_TRIM_THRESHOLD, int(trim_threshold))
    mapped = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
    return bool(trimmed and mapped)
