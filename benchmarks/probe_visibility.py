"""What the visibility raster (`encoders.visibility_raster`) says where the actors are: for the
boxes of a permanence version's split, the share whose centre cell is free, occupied or unknown,
for observable and unobservable boxes apart, and the share of free cells within 50 m.

A diagnostic, no target: an input that tells "occluded" from "seen empty" should put hidden
actors in unknown cells and almost never in free ones.

With ``--results`` (a `predict` output on the same split), also the predictions the model calls
hidden (``observability_score`` < 0.5, score >= 0.1): the share whose centre cell is free among
those within 2 m of a hidden GT box and among those within 2 m of no GT box (false positives) —
what a rule on this evidence alone could remove.

Usage: ``python benchmarks/probe_visibility.py --dataroot D [--version V] [--split val] [--frames N]
[--results R]``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from beyondsight.model.config import preset
from beyondsight.model.encoders import NUM_RASTER_FEATURES, rasterize_points
from beyondsight.train.dataset import SceneDataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--version", default="v1.0-sim-permanence")
    ap.add_argument("--split", default="val")
    ap.add_argument("--frames", type=int, default=None, help="at most this many keyframes (default: all)")
    ap.add_argument("--results", default=None, help="predict's results.json on the same split")
    args = ap.parse_args()
    results = json.loads(Path(args.results).read_text())["results"] if args.results else None
    claimed = {"hidden TP": [0, 0], "FP": [0, 0]}  # [free, all]
    bev = replace(preset("sim-small").bev, visibility=True)
    ds = SceneDataset(args.dataroot, args.version, args.split, bev.point_cloud_range)
    x0, y0, _, x1, y1, _ = bev.point_cloud_range
    rows, cols = bev.grid
    counts = {True: np.zeros(3), False: np.zeros(3)}  # observable -> (free, occupied, unknown)
    free_share = []
    done = 0
    for si, n in enumerate(ds.scene_lengths()):
        for k in range(n):
            if args.frames is not None and done >= args.frames:
                break
            f = ds.frame(si, k)
            r = rasterize_points([torch.as_tensor(f.points)], bev, torch.as_tensor(f.sensor_origin)[None])[0]
            occupied, free = r[0].numpy() > 0, r[NUM_RASTER_FEATURES].numpy() > 0
            unknown = r[NUM_RASTER_FEATURES + 1].numpy() > 0
            ys = y0 + (np.arange(rows) + 0.5) * (y1 - y0) / rows
            xs = x0 + (np.arange(cols) + 0.5) * (x1 - x0) / cols
            near = np.hypot(xs[None, :], ys[:, None]) <= 50.0
            free_share.append(free[near].mean())
            b = f.boxes
            inside = (np.abs(b[:, 0]) < x1) & (np.abs(b[:, 1]) < y1) & (np.hypot(b[:, 0], b[:, 1]) <= 50.0)
            ix = ((b[inside, 0] - x0) / (x1 - x0) * cols).astype(int)
            iy = ((b[inside, 1] - y0) / (y1 - y0) * rows).astype(int)
            for obs in (True, False):
                m = f.observable[inside] == obs
                counts[obs] += [
                    free[iy[m], ix[m]].sum(),
                    occupied[iy[m], ix[m]].sum(),
                    unknown[iy[m], ix[m]].sum(),
                ]
            if results is not None:
                _claims(results.get(f.sample_token, []), f, free, bev, claimed)
            done += 1
    print(
        f"{done} keyframes of {args.version} {args.split}; BEV {rows} x {cols}, 0.8 m cells, boxes within 50 m"
    )
    print(f"free cells within 50 m: {np.mean(free_share):.1%} of the cells")
    print("| boxes | n | centre cell free | occupied | unknown |\n|---|---:|---:|---:|---:|")
    for obs, name in ((True, "observable"), (False, "unobservable")):
        c = counts[obs]
        print(
            f"| {name} | {int(c.sum())} | {c[0] / c.sum():.1%} | {c[1] / c.sum():.1%} | {c[2] / c.sum():.1%} |"
        )
    if results is not None:
        print("predictions called hidden (observability < 0.5, score >= 0.1), centre cell free:")
        for name, (nf, n) in claimed.items():
            print(f"  {name}: {nf} of {n} ({nf / max(n, 1):.1%})")


def _claims(preds: list[dict], f, free: np.ndarray, bev, claimed: dict) -> None:
    """Count the frame's predictions called hidden by whether their centre cell is free."""
    x0, y0, _, x1, y1, _ = bev.point_cloud_range
    rows, cols = bev.grid
    keep = [p for p in preds if p["detection_score"] >= 0.1 and p.get("observability_score", 1.0) < 0.5]
    if not keep:
        return
    yaw = 2.0 * np.arctan2(f.ego_rotation[3], f.ego_rotation[0])
    c, s = np.cos(yaw), np.sin(yaw)
    g = np.array([p["translation"][:2] for p in keep]) - f.ego_translation[:2]
    xy = np.stack([c * g[:, 0] + s * g[:, 1], -s * g[:, 0] + c * g[:, 1]], 1)
    xy = xy[(xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)]
    ix = ((xy[:, 0] - x0) / (x1 - x0) * cols).astype(int)
    iy = ((xy[:, 1] - y0) / (y1 - y0) * rows).astype(int)
    d = np.hypot(xy[:, None, 0] - f.boxes[None, :, 0], xy[:, None, 1] - f.boxes[None, :, 1])
    hidden = ~f.observable
    near_hidden = (d[:, hidden] < 2.0).any(1) if hidden.any() else np.zeros(len(xy), bool)
    near_any = (d < 2.0).any(1) if len(f.boxes) else np.zeros(len(xy), bool)
    on_free = free[iy, ix]
    for name, m in (("hidden TP", near_hidden), ("FP", ~near_any)):
        claimed[name][0] += int(on_free[m].sum())
        claimed[name][1] += int(m.sum())


if __name__ == "__main__":
    main()
