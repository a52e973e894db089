"""Benchmark: `extend` at nuScenes scale (about 1.2 M annotations; target <= 10 minutes on 2 cores).

A large version is made by simulating ``--scenes`` scenes once and tiling their tables ``--copies``
times with fresh tokens (every copy is a new log, scene, instance and annotation; the work per box
is the same as for as many simulated scenes, without simulating 24 GB of LiDAR sweeps). Then the
extension runs on it, end to end (devkit load, validation, prior training, filling, writing).
Run: ``.venv/bin/python benchmarks/bench_extend.py [--copies 24] [--workers 2]``.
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

from beyondsight.nuscenes.schema import TABLE_NAMES, make_token
from beyondsight.nuscenes.writer import write_version
from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import simulate

SHARED = ("category", "attribute", "visibility", "sensor", "calibrated_sensor", "map")
TOKEN_FIELDS = ("token", "prev", "next", "log_token", "scene_token", "sample_token", "instance_token",
                "ego_pose_token", "first_sample_token", "last_sample_token", "first_annotation_token",
                "last_annotation_token")  # fmt: skip


def tile(src: Path, dst_root: Path, version: str, copies: int) -> int:
    tables = {t: json.loads((src / f"{t}.json").read_text()) for t in TABLE_NAMES}
    splits = json.loads((src / "splits.json").read_text())
    out = {t: (tables[t] if t in SHARED else []) for t in TABLE_NAMES}
    out["map"] = [dict(m, log_tokens=[]) for m in tables["map"]]
    out_splits = {k: [] for k in splits}
    for c in range(copies):

        def tok(t: str, c: int = c) -> str:
            return make_token("tile", c, t) if t else ""

        for name in TABLE_NAMES:
            if name in SHARED:
                continue
            for r in tables[name]:
                r2 = dict(r)
                for f in TOKEN_FIELDS:
                    if f in r2:
                        r2[f] = tok(r2[f])
                if name == "scene":
                    r2["name"] = f"{r['name']}-c{c:02d}"
                out[name].append(r2)
        for k, names in splits.items():
            out_splits[k] += [f"{n}-c{c:02d}" for n in names]
    log_of_map = {m["token"]: m for m in out["map"]}
    orig_logs = {lt: m["token"] for m in tables["map"] for lt in m["log_tokens"]}
    for c in range(copies):
        for lt, mt in orig_logs.items():
            log_of_map[mt]["log_tokens"].append(make_token("tile", c, lt))
    write_version(dst_root, version, out, extra={"splits.json": out_splits})
    return len(out["sample_annotation"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--copies", type=int, default=24)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-extend-"))
    try:
        base = simulate(tmp / "sim", scenes=args.scenes, seed=0, workers=args.workers)
        root = tmp / "big"
        root.mkdir()
        shutil.copytree(tmp / "sim" / "maps", root / "maps")
        n = tile(base, root, "v1.0-big", args.copies)
        t0 = time.perf_counter()
        out = extend(root, "v1.0-big", workers=args.workers)
        dt = time.perf_counter() - t0
        stats = json.loads((out / "stats.json").read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("| input annotations | output boxes | workers | wall (s) | boxes / s |")
    print("|---:|---:|---:|---:|---:|")
    print(f"| {n} | {stats['total']} | {args.workers} | {dt:.1f} | {stats['total'] / dt:,.0f} |")


if __name__ == "__main__":
    main()
