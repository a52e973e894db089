"""Worker processes that die with their parent, and temp folders that a later run can clean up.

Why: a `ProcessPoolExecutor` worker whose parent is killed (kill -9, an OOM kill) stays blocked on
its pipe for good, holding its memory, and the hidden temp folder the parent was writing is never
removed. On Linux each worker asks the kernel for SIGKILL when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, no library wraps it, so it is called here through ctypes), and temp
folders carry the pid of the process that made them, so a rerun removes those of dead processes.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """Pool initializer: SIGKILL this process when the parent dies (Linux; elsewhere a no-op)."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            return
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def worker_pool(n_workers: int, start_method: str = "fork") -> ProcessPoolExecutor:
    """A process pool whose workers die with this process."""
    return ProcessPoolExecutor(
        n_workers, mp_context=get_context(start_method), initializer=_die_with_parent, initargs=(os.getpid(),)
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def make_temp_dir(folder: Path, name: str) -> Path:
    """A new hidden temp folder ``folder/.NAME.tmp-PID-XXXX``, after removing those that earlier
    runs left behind (their pid no longer runs)."""
    prefix = f".{name}.tmp-"
    for old in folder.glob(f"{prefix}*"):
        pid = old.name[len(prefix) :].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)) and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=folder))
