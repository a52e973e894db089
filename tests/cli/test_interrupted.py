"""kill -9 in the middle of a multi-worker `simulate` and `extend`: no process of the run survives
it, and a rerun writes the same bytes as a run that was never interrupted."""

from __future__ import annotations

import filecmp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCENES = "3"


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(") ", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def _cli(*argv: object) -> list[str]:
    return [sys.executable, "-m", "beyondsight.cli", *map(str, argv)]


def _kill_when_workers_run(argv: list[str], wait: float = 0.5) -> None:
    """Start ``argv``, SIGKILL it ``wait`` s after it has two worker processes, and check that they die too."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    kids: set[int] = set()
    while time.monotonic() < deadline and proc.poll() is None:
        kids = _children(proc.pid)
        if len(kids) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None and len(kids) >= 2, "the run ended before its workers started"
    time.sleep(wait)  # let the workers get into the work
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + 5.0
    while any(_alive(k) for k in kids) and time.monotonic() < end:
        time.sleep(0.05)
    assert not any(_alive(k) for k in kids), "pool workers outlived their parent"


def _same_tree(a: Path, b: Path) -> None:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b
    for rel in files_a:
        if rel.name in ("sim_stats.json", "stats.json"):
            continue  # they record the wall time
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.slow
def test_kill_9_during_simulate_and_extend_then_rerun_gives_the_same_bytes(tmp_path: Path) -> None:
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    ref, run = tmp_path / "ref", tmp_path / "run"
    subprocess.run(_cli("simulate", "--out", ref, "--scenes", SCENES, "--seed", 3, "--workers", 2), check=True,
                   env=env, capture_output=True)  # fmt: skip
    _kill_when_workers_run(_cli("simulate", "--out", run, "--scenes", SCENES, "--seed", 3, "--workers", 2))
    subprocess.run(_cli("simulate", "--out", run, "--scenes", SCENES, "--seed", 3, "--workers", 2), check=True,
                   env=env, capture_output=True)  # fmt: skip
    _same_tree(ref, run)
    assert not [p for p in run.rglob(".*") if ".tmp" in p.name]

    subprocess.run(_cli("extend", "--dataroot", ref, "--version", "v1.0-sim", "--workers", 2), check=True,
                   env=env, capture_output=True)  # fmt: skip
    perm = "v1.0-sim-permanence"
    for wait in (0.5, 0.1, 0.0):
        _kill_when_workers_run(
            _cli("extend", "--dataroot", run, "--version", "v1.0-sim", "--workers", 2), wait
        )
        if not (run / perm).exists():
            break  # killed mid-run: no partial version was left
        # on a loaded machine the run can finish inside the wait: then the version is whole (it is
        # renamed into place at once); it is removed and the kill tried earlier
        _same_tree(ref / perm, run / perm)
        shutil.rmtree(run / perm)
    else:
        pytest.fail("extend finished before every kill: the test never interrupted it")
    subprocess.run(_cli("extend", "--dataroot", run, "--version", "v1.0-sim", "--workers", 2), check=True,
                   env=env, capture_output=True)  # fmt: skip
    _same_tree(ref, run)
    assert not [p for p in run.rglob(".*") if ".tmp" in p.name or ".old-" in p.name]
