"""The C allocator told to keep the memory a process frees, for the next tensor or array of that size.

glibc's malloc serves a large block (from 128 kB, a threshold it raises as such blocks are freed)
with a fresh mapping from the kernel and gives it back when it is freed, so a new activation,
gradient or raster buffer faults its pages in again, zeroed by the kernel. Measured
(`results/reference/probes/keep_freed_memory.py`, fresh processes each way, alternating): a
training step of the quick preset's full model had 5 000-9 000 page faults and 400-450, 1-11 %
of its time depending on what the process had allocated before; 500 world scenes in a fresh
process 232 000 and 21 000, time 0.90. With a fixed threshold of 32 MB (glibc's largest) and no
trimming of the heap's top, freed blocks stay in the process for the next. It changes no value,
only where memory comes from; a process keeps its peak heap until it exits, which a training
run or a world worker reaches anyway.
"""
from __future__ import annotations

import ctypes

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3   # mallopt's parameters (malloc.h)
SETTINGS = ((M_MMAP_THRESHOLD, 32 << 20), (M_TRIM_THRESHOLD, 1 << 30), (M_TOP_PAD, 64 << 20))


def keep_freed_memory() -> bool:
    """Set SETTINGS with mallopt for this process (and the processes it forks from now on); True
    where it took effect, False where the C library is not glibc (nothing changes there)."""
    try:  # the symbols the process already has, libc's among them: no library search (which runs a subprocess)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # a C library without mallopt (not glibc)
        return False
    return all(mallopt(parameter, value) == 1 for parameter, value in SETTINGS)
