"""Detection evaluation speed: BeyondSight's four subsets vs nuscenes-devkit's one evaluation.

Input: N samples (default 6,000) with 40 GT boxes and 100 predictions each over the 10 classes
(70% of the predictions are noisy copies of a GT box, the rest clutter; a quarter of the GT boxes
unobservable with a random occlusion duration). Timed side by side in one run:

* ours: `evaluate_subsets` for nuscenes, obs, unobs and all together, from the loaded arrays
  (loading and validating the dicts is timed separately);
* devkit: `DetectionEval.evaluate` (accumulate + calc_ap + calc_tp for all classes and thresholds)
  on already filtered `EvalBoxes`, on the first ``--devkit-samples`` samples (default: all),
  scaled linearly to N when that is fewer (the devkit's matching is per sample, its cost linear in
  the number of samples; the table says when it is scaled).

The same devkit run checks that subset `nuscenes` equals it (largest difference printed).
Usage: ``python benchmarks/bench_detection.py [--samples 6000] [--devkit-samples 6000]``; prints a
table (about two minutes on a laptop, most of it the devkit).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from typing import Any

import numpy as np

from beyondsight.core.classes import ATTRIBUTE_NAMES, DETECTION_NAMES
from beyondsight.eval.detection import evaluate_subsets, subset_specs
from beyondsight.eval.inputs import load_gt, load_results


def make_case(n_samples: int, n_gt: int = 40, n_pred: int = 100, seed: int = 0) -> tuple[dict, dict]:
    rng = np.random.default_rng(seed)
    samples: dict[str, Any] = {}
    results: dict[str, Any] = {}
    attrs = list(ATTRIBUTE_NAMES)
    for s in range(n_samples):
        tok = f"sample-{s:06d}"
        ego = rng.uniform(-500, 500, 3)
        gxy = ego[:2] + rng.uniform(-45, 45, (n_gt, 2))
        gcls = rng.integers(0, 10, n_gt)
        gyaw = rng.uniform(-np.pi, np.pi, n_gt)
        gsize = rng.uniform(0.5, 5, (n_gt, 3))
        gvel = rng.normal(0, 3, (n_gt, 2))
        obs = rng.random(n_gt) < 0.75
        boxes = [
            {
                "instance_token": f"{tok}-{i}",
                "translation": [float(gxy[i, 0]), float(gxy[i, 1]), 1.0],
                "size": gsize[i].tolist(),
                "rotation": [float(np.cos(gyaw[i] / 2)), 0.0, 0.0, float(np.sin(gyaw[i] / 2))],
                "velocity": gvel[i].tolist(),
                "detection_name": DETECTION_NAMES[gcls[i]],
                "attribute_name": attrs[int(rng.integers(0, 8))],
                "num_pts": int(rng.integers(1, 50)) if obs[i] else 0,
                "observable": bool(obs[i]),
                "unobs_duration": 0.0 if obs[i] else float(rng.uniform(0.5, 4)),
                "last_obs_speed": float(rng.uniform(0, 10)),
                "last_obs_accel": float(rng.normal(0, 1)),
            }
            for i in range(n_gt)
        ]
        samples[tok] = {"scene": "scene", "timestamp": s, "ego_translation": ego.tolist(), "boxes": boxes}
        near = rng.random(n_pred) < 0.7
        j = rng.integers(0, n_gt, n_pred)
        pxy = np.where(
            near[:, None],
            gxy[j] + rng.normal(0, 0.8, (n_pred, 2)),
            ego[:2] + rng.uniform(-45, 45, (n_pred, 2)),
        )
        pcls = np.where(near, gcls[j], rng.integers(0, 10, n_pred))
        pyaw = np.where(near, gyaw[j] + rng.normal(0, 0.3, n_pred), rng.uniform(-np.pi, np.pi, n_pred))
        score = np.where(near, rng.uniform(0.2, 1, n_pred), rng.uniform(0, 0.6, n_pred))
        results[tok] = [
            {
                "sample_token": tok,
                "translation": [float(pxy[i, 0]), float(pxy[i, 1]), 1.0],
                "size": (gsize[j[i]] * rng.uniform(0.8, 1.2, 3)).tolist(),
                "rotation": [float(np.cos(pyaw[i] / 2)), 0.0, 0.0, float(np.sin(pyaw[i] / 2))],
                "velocity": (gvel[j[i]] + rng.normal(0, 1, 2)).tolist(),
                "detection_name": DETECTION_NAMES[pcls[i]],
                "detection_score": float(score[i]),
                "attribute_name": attrs[int(rng.integers(0, 8))],
            }
            for i in range(n_pred)
        ]
    return {"meta": {}, "samples": samples}, {"meta": {}, "results": results}


def devkit_eval_time(gt: dict, results: dict, n: int) -> tuple[float, dict[str, Any]]:
    """Seconds of `DetectionEval.evaluate` on the first n samples (boxes prefiltered), its metrics."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval

    cfg = config_factory("detection_cvpr_2019")
    toks = list(gt["samples"])[:n]
    gtb, pred = EvalBoxes(), EvalBoxes()
    for tok in toks:
        rec = gt["samples"][tok]
        ego = rec["ego_translation"]
        for target, boxes, is_gt in ((gtb, rec["boxes"], True), (pred, results["results"][tok], False)):
            out = []
            for b in boxes:
                if is_gt and b["num_pts"] == 0:
                    continue
                et = tuple(b["translation"][k] - ego[k] for k in range(3))
                box = DetectionBox(
                    sample_token=tok,
                    translation=tuple(b["translation"]),
                    size=tuple(b["size"]),
                    rotation=tuple(b["rotation"]),
                    velocity=tuple(b["velocity"]),
                    ego_translation=et,
                    num_pts=b["num_pts"] if is_gt else -1,
                    detection_name=b["detection_name"],
                    detection_score=-1.0 if is_gt else float(b["detection_score"]),
                    attribute_name=b["attribute_name"],
                )
                if box.ego_dist < cfg.class_range[box.detection_name]:
                    out.append(box)
            target.add_boxes(tok, out)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gtb, pred, False
    t0 = time.perf_counter()
    metrics, _ = ev.evaluate()
    return time.perf_counter() - t0, metrics.serialize()


def max_difference(ours: dict[str, Any], ref: dict[str, Any]) -> float:
    """Largest |ours - devkit| over every label AP, label TP error, mean TP error, mAP and NDS."""
    pairs = [(ours["mAP"], ref["mean_ap"]), (ours["NDS"], ref["nd_score"])]
    pairs += [(ours["tp_errors"][m], ref["tp_errors"][m]) for m in ref["tp_errors"]]
    for c in DETECTION_NAMES:
        pairs += [(ours["label_aps"][c][str(th)], ap) for th, ap in ref["label_aps"][c].items()]
        pairs += [(ours["label_tp_errors"][c][m], e) for m, e in ref["label_tp_errors"][c].items()]
    return max(0.0 if (np.isnan(a) and np.isnan(b)) else abs(a - b) for a, b in pairs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--devkit-samples", type=int, default=6000, help="fewer: measure and scale")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs of ours")
    args = ap.parse_args(argv)
    n, nd = args.samples, min(args.devkit_samples, args.samples)

    t0 = time.perf_counter()
    gt, res = make_case(n)
    t_make = time.perf_counter() - t0

    t0 = time.perf_counter()
    g = load_gt(gt)
    p = load_results(res, g)
    t_load = time.perf_counter() - t0
    specs = subset_specs(g)
    ours = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        m = evaluate_subsets(g, p, specs)
        ours.append(time.perf_counter() - t0)
    t_ours = min(ours)

    # ours on the devkit's subset, for the same-input mAP check
    sub_tok = list(gt["samples"])[:nd]
    gt_sub = {"samples": {t: gt["samples"][t] for t in sub_tok}}
    res_sub = {"results": {t: res["results"][t] for t in sub_tok}}
    g_sub = load_gt(gt_sub)
    m_sub = evaluate_subsets(g_sub, load_results(res_sub, g_sub), subset_specs(g_sub, subsets=("nuscenes",)))
    t_dev, ref = devkit_eval_time(gt, res, nd)
    t_dev_n = t_dev * n / nd

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {sys.version.split()[0]}"
    )
    print(f"input: {n} samples x (40 GT, 100 predictions), 10 classes (generated in {t_make:.1f} s)")
    print()
    print(f"| {'what':<62} | {'seconds':>9} |")
    print(f"|{'-' * 64}|{'-' * 11}|")
    print(f"| {'ours: load + validate gt/results dicts':<62} | {t_load:9.2f} |")
    print(
        f"| {'ours: 4 subsets (nuscenes, obs, unobs, all), best of ' + str(args.repeat):<62} | {t_ours:9.2f} |"
    )
    label = f"devkit: 1 evaluation on {nd} samples (measured)"
    print(f"| {label:<62} | {t_dev:9.2f} |")
    if nd < n:
        label = f"devkit: 1 evaluation on {n} samples (scaled x{n / nd:g} linearly)"
        print(f"| {label:<62} | {t_dev_n:9.2f} |")
    print()
    print(f"ratio ours(4 subsets) / devkit(1 evaluation): {t_ours / t_dev_n:.4f}  (target <= 0.1)")
    diff = max_difference(m_sub["nuscenes"], ref)
    print(
        f"same {nd}-sample input: devkit mAP {ref['mean_ap']:.12f} NDS {ref['nd_score']:.12f}; max |ours nuscenes"
        f" - devkit| over all label APs, TP errors, mAP, NDS = {diff:.3g}"
    )
    print(f"ours on {n} samples: " + ", ".join(f"{s} mAP {m[s]['mAP']:.4f} NDS {m[s]['NDS']:.4f}" for s in m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
