"""Speed of the full evaluation (`beyondsight.eval.evaluate`) per part, on a synthetic split.

Input: S scenes (default 50; nuScenes val has 150) of 40 keyframes (2,000 samples; the 6-mode
trajectories as JSON lists take ~2 GB at 150 scenes); per scene 40 actors
moving at constant velocity (a quarter unobservable, with an occlusion duration), each with its
12-step future; predictions are noisy copies (85 %) with track ids and 6-mode trajectories, plus
clutter, and one plan per sample. Timed: loading and validation (`inputs.load_inputs`, every
optional field), then each part as `evaluate` runs it. Tracking is timed twice: the fast engine
(`clear_mot`, the default) on all S scenes, and the devkit engine (`TrackingEvaluation`,
py-motmetrics underneath) on the first ``--tracking-scenes`` scenes only (default 10), scaled
linearly to S in the table.

Usage: ``python benchmarks/bench_eval.py [--scenes 50] [--tracking-scenes 10]``.

Last run (2026-12-13, x86_64, 2 cores, Python 3.11.7, ``--scenes 50 --tracking-scenes 1``; 2,000
samples, 80,000 GT boxes, 107,983 predictions): load + validate 2.1 s, detection 0.20 s, occlusion
0.28 s, motion 2.6 s, planning 1.3 s, tracking (devkit) ~144 s scaled from one scene (before the
typed loader and the fast tracking engine; `benchmarks/README.md` has the fast engine's measured
speed on the demo's outputs).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from typing import Any

import numpy as np

from beyondsight.eval.detection import evaluate_subsets, subset_specs
from beyondsight.eval.inputs import load_inputs
from beyondsight.eval.motion import MOTION_SUBSETS, evaluate_motion
from beyondsight.eval.occlusion import evaluate_occlusion
from beyondsight.eval.planning import evaluate_planning
from beyondsight.eval.tolerance_apply import gt_tolerance
from beyondsight.eval.tracking import evaluate_tracking

CLASSES = ("car", "car", "car", "truck", "pedestrian", "pedestrian", "bicycle", "barrier")


def make_case(n_scenes: int, n_frames: int = 40, n_actors: int = 40, seed: int = 0) -> tuple[dict, dict]:
    rng = np.random.default_rng(seed)
    samples: dict[str, Any] = {}
    results: dict[str, Any] = {}
    plans: dict[str, Any] = {}
    steps = np.arange(1, 13)[:, None] * 0.5
    for sc in range(n_scenes):
        start = rng.uniform(-45, 45, (n_actors, 2))
        vel = rng.normal(0, 3, (n_actors, 2))
        cls = rng.choice(CLASSES, n_actors)
        hidden = rng.random((n_frames, n_actors)) < 0.25
        for f in range(n_frames):
            tok = f"s{sc}-{f}"
            ego = np.array([4.0 * f, 0.0])
            boxes, preds = [], []
            for i in range(n_actors):
                xy = ego + start[i] + vel[i] * 0.5 * f
                fut = xy + vel[i] * steps
                mask = [f + k < n_frames for k in range(1, 13)]
                obs = not hidden[f, i]
                b = {
                    "instance_token": f"i{sc}-{i}",
                    "translation": [float(xy[0]), float(xy[1]), 1.0],
                    "size": [1.8, 4.0, 1.5],
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "velocity": vel[i].tolist(),
                    "detection_name": str(cls[i]),
                    "attribute_name": "",
                    "num_pts": 10 if obs else 0,
                    "observable": obs,
                    "unobs_duration": 0.0 if obs else float(rng.choice([0.5, 1.5, 3.0, 5.0])),
                    "last_obs_speed": float(np.hypot(*vel[i])),
                    "last_obs_accel": 0.0,
                    "future": fut.tolist(),
                    "future_mask": mask,
                }
                boxes.append(b)
                if rng.random() < 0.85:
                    noisy = fut + rng.normal(0, 0.5, (6, 12, 2))
                    preds.append(
                        {
                            **{k: b[k] for k in ("size", "rotation", "velocity", "detection_name")},
                            "translation": [
                                float(xy[0] + rng.normal(0, 0.3)),
                                float(xy[1] + rng.normal(0, 0.3)),
                                1.0,
                            ],
                            "attribute_name": "",
                            "detection_score": float(rng.uniform(0.1, 1.0)),
                            "tracking_id": f"t{sc}-{i}",
                            "trajs": noisy.tolist(),
                            "traj_scores": [1 / 6] * 6,
                        }
                    )
            for _ in range(20):
                xy = ego + rng.uniform(-50, 50, 2)
                preds.append(
                    {
                        "translation": [float(xy[0]), float(xy[1]), 1.0],
                        "size": [1.8, 4.0, 1.5],
                        "rotation": [1.0, 0.0, 0.0, 0.0],
                        "velocity": [0.0, 0.0],
                        "detection_name": "car",
                        "attribute_name": "",
                        "detection_score": float(rng.uniform(0.0, 0.4)),
                    }
                )
            samples[tok] = {
                "scene": f"scene-{sc:04d}",
                "timestamp": 500_000 * f,
                "ego_translation": [float(ego[0]), 0.0, 0.0],
                "ego_rotation": [1.0, 0.0, 0.0, 0.0],
                "ego_future": [[4.0 * k, 0.0] for k in range(1, 7)],
                "ego_future_mask": [f + k < n_frames for k in range(1, 7)],
                "command": 2,
                "boxes": boxes,
            }
            results[tok] = preds
            plans[tok] = [[4.0 * k + rng.normal(0, 0.3), rng.normal(0, 0.3)] for k in range(1, 7)]
    return {"meta": {}, "samples": samples}, {"meta": {}, "results": results, "plans": plans}


def _timed(fn: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--tracking-scenes", type=int, default=10)
    args = ap.parse_args()
    gt_raw, res_raw = make_case(args.scenes)
    rows: list[tuple[str, float, str]] = []
    inputs, t = _timed(lambda: load_inputs(gt_raw, res_raw, "high-occlusion"))
    g, p = inputs.gt, inputs.preds
    rows.append(("load + validate", t, "every field, optional ones included"))
    box_tol = gt_tolerance(g.boxes)
    specs, t = _timed(lambda: subset_specs(g, box_tol))
    _, t2 = _timed(lambda: evaluate_subsets(g, p, specs))
    rows.append(("detection (4 subsets)", t + t2, ""))
    _, t = _timed(lambda: evaluate_occlusion(g, p, box_tol))
    rows.append(("occlusion (3 buckets)", t, ""))
    _, t = _timed(lambda: evaluate_motion(g, p, specs={s: specs[s] for s in MOTION_SUBSETS}))
    rows.append(("motion (3 subsets)", t, ""))
    assert inputs.plans is not None
    _, t = _timed(lambda: evaluate_planning(g, inputs.plans, ("all", "high-occlusion")))
    rows.append(("planning (all + high-occlusion)", t, ""))
    _, t = _timed(lambda: evaluate_tracking(g, p))
    rows.append(("tracking (fast engine, 2 subsets)", t, ""))
    k = min(args.tracking_scenes, args.scenes)
    small = load_inputs(*make_case(k))
    _, t = _timed(lambda: evaluate_tracking(small.gt, small.preds, engine="devkit"))
    rows.append(("tracking (devkit engine, 2 subsets)", t * args.scenes / k, f"scaled from {k} scenes"))

    n_s, n_g, n_p = len(g.sample_tokens), len(g.boxes), len(p)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.system()}"
    )
    print(f"python {platform.python_version()}; {n_s} samples, {n_g} GT boxes, {n_p} predictions")
    print(f"| {'part':<32} | {'seconds':>8} | note |")
    print(f"|{'-' * 34}|{'-' * 10}|------|")
    for name, t, note in rows:
        print(f"| {name:<32} | {t:8.2f} | {note} |")


if __name__ == "__main__":
    main()
