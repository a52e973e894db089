"""`core.allocator`: after tuning, a chunk of the size a training step allocates comes from the heap."""

from __future__ import annotations

import ctypes
import subprocess
import sys

import pytest

_PROBE = """
import ctypes, sys
from beyondsight.core.allocator import keep_freed_memory


class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
        "keepcost")]


libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "tuned":
    assert keep_freed_memory() and keep_freed_memory()  # once per process, the same answer again
before = libc.mallinfo2().hblkhd
chunk = libc.malloc(20 * 1024 * 1024)
mapped = libc.mallinfo2().hblkhd - before
libc.free(chunk)
print(mapped)
"""


def _glibc_has_mallinfo2() -> bool:
    try:
        return sys.platform.startswith("linux") and hasattr(ctypes.CDLL(None), "mallinfo2")
    except OSError:
        return False


@pytest.mark.skipif(not _glibc_has_mallinfo2(), reason="needs glibc >= 2.33 (mallinfo2)")
def test_a_20_mb_chunk_is_mmapped_by_default_and_served_from_the_heap_once_tuned() -> None:
    def mapped_bytes(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
        return int(out.stdout)

    assert mapped_bytes("default") >= 20 * 1024 * 1024  # glibc's default: a fresh mmap
    assert mapped_bytes("tuned") == 0
