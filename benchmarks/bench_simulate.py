"""Benchmark: simulate the default 40 scenes (target: at most 2 minutes on 2 cores).

Prints the machine, the wall time, per-scene throughput and the realism figures of the foundation
issue. Run: ``.venv/bin/python benchmarks/bench_simulate.py [--scenes 40] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from beyondsight.sim.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))
    try:
        t0 = time.perf_counter()
        version = simulate(tmp / "data", scenes=args.scenes, seed=args.seed, workers=args.workers)
        dt = time.perf_counter() - t0
        stats = json.loads((version / "sim_stats.json").read_text())
        size = sum(p.stat().st_size for p in (tmp / "data").rglob("*") if p.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print("| scenes | workers | wall (s) | s / scene | output (MB) |")
    print("|---:|---:|---:|---:|---:|")
    print(f"| {args.scenes} | {args.workers} | {dt:.1f} | {dt / args.scenes:.2f} | {size / 1e6:.0f} |")
    print()
    print("| realism figure | value | target |")
    print("|---|---:|---|")
    print(
        f"| hidden share of once-seen actors within 50 m | {stats['hidden_fraction_near_seen']:.1%} | 15-40 % |"
    )
    print(
        f"| zero-point share of released boxes | {stats['zero_point_fraction_of_released']:.1%} | 10-30 % |"
    )
    print(f"| instances with an interior gap | {stats['instances_with_interior_gap']:.1%} | >= 5 % |")
    print(
        f"| instances ending while still in the scene | {stats['instances_ending_in_scene']:.1%} | >= 20 % |"
    )
    print(f"| released annotations | {int(stats['released_annotations'])} | |")


if __name__ == "__main__":
    main()
