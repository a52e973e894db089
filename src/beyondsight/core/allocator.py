"""Keep freed memory in the process: glibc's allocator tuned for training steps on a CPU.

Why: a training step allocates and frees tensors of 10-30 MB (the sampler's flattened maps and
their gradients). glibc serves chunks that size with fresh ``mmap`` pages and gives them back on
``free``, so every step pays the kernel's page faults and zeroing again: the zero-fill of one
gradient table took 19 ms instead of 9, a transposing copy 9 ms instead of 2-3
(benchmarks/README.md). PyTorch's CPU tuning guide suggests swapping in jemalloc or tcmalloc; the
same effect with nothing to install is glibc's own ``mallopt`` (no library wraps it, so it is
called through ctypes): serve chunks up to 32 MB from the heap, and keep up to 2 GiB
of freed heap.
"""

from __future__ import annotations

import ctypes
import sys

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
#: glibc's largest mmap threshold on 64-bit (``HEAP_MAX_SIZE / 2``); larger values are refused.
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
#: extra heap asked of the kernel at each growth, so a step's tensors do not grow it piece by piece
_TOP_PAD = 256 * 1024 * 1024
#: trim the heap only above 2 GiB free at its top (the largest value ``mallopt``'s int takes).
_TRIM_THRESHOLD = 2**31 - 1

_tuned: bool | None = None


def keep_freed_memory() -> bool:
    """Tune glibc's ``malloc`` as above (once per process); False where it is not glibc's."""
    global _tuned
    if _tuned is None:
        _tuned = False
        if sys.platform.startswith("linux"):
            try:
                mallopt = ctypes.CDLL(None).mallopt
            except (OSError, AttributeError):  # musl and other C libraries have no mallopt
                return False
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            _tuned = all(
                mallopt(param, value) == 1
                for param, value in (
                    (_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX),
                    (_M_TRIM_THRESHOLD, _TRIM_THRESHOLD),
                    (_M_TOP_PAD, _TOP_PAD),
                )
            )
    return _tuned
