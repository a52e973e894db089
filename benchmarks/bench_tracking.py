"""Speed of the tracking evaluation, fast engine (`beyondsight.eval.clear_mot`) against the devkit's.

Input: a gt.json and one model's results.json with ``tracking_id`` on its boxes (the demo's:
``beyondsight export-gt --dataroot work/demo/data --version v1.0-sim-permanence --split val --out
gt.json``, and ``work/demo/beyondsight/results.json`` (the default), which the demo evaluates). Timed: `evaluate_tracking` for
both subsets (``nuscenes`` and ``all``) with ``engine="devkit"`` (nuscenes-devkit 1.2.0's
`TrackingEval`, py-motmetrics underneath) and with ``engine="fast"`` (`clear_mot`), after the same
loading; then the largest absolute difference over every overall and per-class metric of both
subsets (NaN must match NaN).

Usage: ``python benchmarks/bench_tracking.py --gt GT [--results RESULTS] [--repeat 3]``
(the fast engine is timed ``--repeat`` times, the best kept; the devkit once).

Last run (2026-12-17, x86_64, 2 cores shared with other jobs, Python 3.11.7, numpy 1.26.4 with
OpenBLAS; demo: 10 scenes, 400 samples, 18,045 GT boxes, 40,000 predictions, defaults): devkit
105.2 s, fast 3.46 s, speed-up 30.4x, max abs difference 0 (bit for bit), no NaN mismatch.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from beyondsight.eval.inputs import load_gt, load_results
from beyondsight.eval.tracking import TRACKING_METRICS, evaluate_tracking

ROOT = Path(__file__).resolve().parents[1]


def max_abs_diff(a: dict[str, Any], b: dict[str, Any]) -> tuple[float, int]:
    """(largest |a - b| over every metric of every subset, number of NaN-pattern mismatches)."""
    worst, nan_mismatch = 0.0, 0
    for s in b:
        pairs = [(a[s][m], b[s][m]) for m in TRACKING_METRICS]
        for m, per_class in b[s]["label_metrics"].items():
            pairs += [(a[s]["label_metrics"][m][c], v) for c, v in per_class.items()]
        for x, y in pairs:
            if math.isnan(x) or math.isnan(y):
                nan_mismatch += math.isnan(x) != math.isnan(y)
            else:
                worst = max(worst, abs(x - y))
    return worst, nan_mismatch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", required=True, help="gt.json (beyondsight export-gt of the demo's val split)")
    ap.add_argument("--results", default=str(ROOT / "work/demo/beyondsight/results.json"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    gt_raw = json.loads(Path(args.gt).read_text())
    res_raw = json.loads(Path(args.results).read_text())
    g = load_gt(gt_raw, need=("timeline",))
    p = load_results(res_raw, g)

    def run(engine: str) -> tuple[dict[str, Any], float]:
        t0 = time.perf_counter()
        out = evaluate_tracking(g, p, engine=engine)
        return out, time.perf_counter() - t0

    fast, t_fast = run("fast")
    for _ in range(args.repeat - 1):
        t_fast = min(t_fast, run("fast")[1])
    devkit, t_devkit = run("devkit")
    diff, nan_mismatch = max_abs_diff(fast, devkit)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; python {platform.python_version()}")
    print(
        f"gt {args.gt}: {len(g.sample_tokens)} samples, {len(g.boxes)} GT boxes; results {args.results}: {len(p)} predictions"
    )
    print("| engine (both subsets) | seconds |")
    print("|-----------------------|---------|")
    print(f"| devkit                | {t_devkit:7.2f} |")
    print(f"| fast                  | {t_fast:7.2f} |")
    print(f"speed-up {t_devkit / t_fast:.1f}x; max abs difference {diff:.3g}; NaN mismatches {nan_mismatch}")
    print("amota nuscenes / all:", fast["nuscenes"]["amota"], fast["all"]["amota"])
    assert np.isfinite(diff)


if __name__ == "__main__":
    main()
