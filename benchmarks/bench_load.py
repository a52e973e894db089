"""Speed of reading a version's tables, as every command does (`nuscenes.reader.load_nuscenes`).

Timed, ``--repeats`` times each, alternated:
- the devkit's own ``NuScenes(...)`` construction, for reference;
- `load_nuscenes` with the table checks (the record of validated versions removed first);
- `load_nuscenes` again, the record in place (`nuscenes.validated`): the checks are skipped.

Usage: ``python benchmarks/bench_load.py --dataroot D --version V [--repeats 2]``. The record of
``V`` is left in place afterwards, as a command would leave it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import time

from nuscenes.nuscenes import NuScenes

from beyondsight.nuscenes.reader import load_nuscenes
from beyondsight.nuscenes.validated import record_path


def _seconds(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--version", required=True)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    record = record_path(args.dataroot, args.version)

    def devkit():
        with contextlib.redirect_stdout(io.StringIO()):
            NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)

    def checked():
        record.unlink(missing_ok=True)
        load_nuscenes(args.dataroot, args.version)

    def recorded():
        load_nuscenes(args.dataroot, args.version)

    times: dict[str, list[float]] = {"devkit NuScenes(...)": [], "load_nuscenes, checked": [],
                                     "load_nuscenes, recorded": []}  # fmt: skip
    for _ in range(args.repeats):
        for fn, name in zip((devkit, checked, recorded), times, strict=True):
            times[name].append(_seconds(fn))
    folder = os.path.join(args.dataroot, args.version)
    mb = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder) if f.endswith(".json"))
    print(f"{args.version}: {mb / 1e6:.0f} MB of JSON; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}")  # fmt: skip
    print("| load | seconds (each run) |\n|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {', '.join(f'{t:.1f}' for t in ts)} |")


if __name__ == "__main__":
    main()
