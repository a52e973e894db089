"""Pool workers die with their parent; a rerun removes the temp folders of dead runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from beyondsight.core.workers import make_temp_dir

_PARENT = """
import os, sys, time
from beyondsight.core.workers import worker_pool
pool = worker_pool(2)
futures = [pool.submit(time.sleep, 60) for _ in range(2)]
time.sleep(1.0)
print(" ".join(str(p) for p in pool._processes), flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(pid, 0): count it as dead
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def test_workers_die_when_the_parent_is_killed() -> None:
    parent = subprocess.Popen([sys.executable, "-c", _PARENT], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    workers = [int(p) for p in parent.stdout.readline().split()]
    assert len(workers) == 2 and all(_alive(p) for p in workers)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 5.0
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers)


def test_temp_dirs_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / f".v1.0-x.tmp-{int(dead.stdout)}-abcd"
    stale.mkdir()
    mine = tmp_path / f".v1.0-x.tmp-{os.getpid()}-efgh"  # a live process's folder stays
    mine.mkdir()
    other = tmp_path / ".v1.0-y.tmp-1-zz"  # another name is not touched
    other.mkdir()
    new = make_temp_dir(tmp_path, "v1.0-x")
    assert new.is_dir() and new.name.startswith(f".v1.0-x.tmp-{os.getpid()}-")
    assert not stale.exists() and mine.exists() and other.exists()
