"""Upper bound on mAP_unobs from a perfect temporal path on top of each model's own detections.

For every results file it prints how many unobservable GT boxes there are and how many of them
belong to an actor the detector found (same class, within 2 m) at its last observable keyframe.
It then gives mAP_unobs three ways: as submitted, and with one box added at the true pose of every
such hidden box (`beyondsight.eval.persistence_bound`). The added box is scored either as at the
last sight or at 1.0. The second bound is the most a temporal path could reach with this detector
when it carries what the detector found at an actor's last sight and leaves the false positives
alone; a target above it needs a stronger detector first.

    .venv/bin/python benchmarks/bound_persistence.py --work-dir work \
        --models baseline-standard beyondsight
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from beyondsight.eval.export_gt import export_gt
from beyondsight.eval.persistence_bound import persistence_bounds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work-dir", default="work", help="a demo work directory (W/<model>/results.json)")
    ap.add_argument(
        "--models", nargs="+", default=["baseline-standard", "baseline-permanence", "beyondsight"]
    )
    ap.add_argument("--dataroot", default=None, help="default: W/data")
    ap.add_argument("--version", default="v1.0-sim-permanence")
    ap.add_argument("--split", default="val")
    ap.add_argument("--tolerance", default=None, help="default: W/tolerance.json (the paper's if absent)")
    args = ap.parse_args()
    w = Path(args.work_dir)
    tol = args.tolerance or (str(w / "tolerance.json") if (w / "tolerance.json").exists() else None)
    t0 = time.perf_counter()
    gt = export_gt(args.dataroot or w / "data", args.version, args.split)
    print("| model | hidden GT | seen at last sight | mAP_unobs | bound, last-sight score | "
          "bound, score 1 | car / ped. AP at score 1 |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in args.models:
        with open(w / name / "results.json", encoding="utf-8") as f:
            res = json.load(f)
        b = persistence_bounds(gt, res, tol)
        aps = b["bound_one_class_aps"]
        print(f"| {name} | {b['hidden']} | {b['seen']} ({b['seen'] / max(b['hidden'], 1):.0%}) | "
              f"{b['mAP_unobs']:.4f} | {b['bound_last_sight']:.4f} | {b['bound_one']:.4f} | "
              f"{aps['car']:.3f} / {aps['pedestrian']:.3f} |", flush=True)  # fmt: skip
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
