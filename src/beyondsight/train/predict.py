"""Streaming inference: a trained model over a split -> ``results.json`` (docs/design.md §3.4).

Each scene is walked in time order with the model's temporal state carried along (several scenes
at once, one per stream). Boxes, velocities and forecast trajectories are converted from the ego
frame to the global frame with the keyframe's ego pose; plans stay in the ego frame. Every sample
of the split gets an entry (the devkit requires it), tracks are ``<scene>-<id>``, and attribute
names follow the predicted speed as the nuScenes baselines do.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import torch

from ..core.classes import DETECTION_NAMES, TRACKING_NAMES
from ..core.constants import HIDDEN_SCORES, MAX_BOXES_PER_SAMPLE
from ..core.errors import BeyondSightError
from ..core.geometry import yaw_to_quaternion
from ..core.io import write_text_atomic
from .dataset import Frame, SceneDataset
from .loop import ABLATIONS, camera_input_size, collate, lidar_sweeps, load_model, resolve_device


def _attribute(name: str, speed: float) -> str:
    if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
        return "vehicle.moving" if speed > 0.5 else "vehicle.parked"
    if name == "pedestrian":
        return "pedestrian.moving" if speed > 0.3 else "pedestrian.standing"
    if name in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if speed > 0.5 else "cycle.without_rider"
    return ""


def _to_global(frame: Frame, det: dict, with_observability: bool = True) -> list[dict]:
    ego_t = frame.ego_translation
    eyaw = 2.0 * np.arctan2(frame.ego_rotation[3], frame.ego_rotation[0])
    c, s = np.cos(eyaw), np.sin(eyaw)
    boxes = det["boxes"].numpy().astype(np.float64)
    scores = det["scores"].numpy()
    labels = det["labels"].numpy()
    tracks = det["track_ids"].numpy()
    obs = det["observability"].numpy()
    trajs = det["trajs"].numpy().astype(np.float64) if "trajs" in det else None
    traj_scores = det["traj_scores"].numpy() if "traj_scores" in det else None
    out = []
    for i in range(len(boxes)):
        x, y, z, w, length, h, yaw, vx, vy = boxes[i]
        gx, gy = ego_t[0] + c * x - s * y, ego_t[1] + s * x + c * y
        gvx, gvy = c * vx - s * vy, s * vx + c * vy
        name = DETECTION_NAMES[int(labels[i])]
        rec = {
            "sample_token": frame.sample_token,
            "translation": [float(gx), float(gy), float(ego_t[2] + z)],
            "size": [float(max(w, 1e-3)), float(max(length, 1e-3)), float(max(h, 1e-3))],
            "rotation": yaw_to_quaternion(yaw + eyaw).tolist(),
            "velocity": [float(gvx), float(gvy)],
            "detection_name": name,
            "detection_score": float(scores[i]),
            "attribute_name": _attribute(name, float(np.hypot(vx, vy))),
        }
        if with_observability:  # only a model with an observability head has a claim to report
            rec["observability_score"] = float(obs[i])
        if tracks[i] >= 0:
            rec["tracking_id"] = f"{frame.scene}-{int(tracks[i])}"
            if name in TRACKING_NAMES:
                rec["tracking_name"] = name
        if trajs is not None:
            tx = ego_t[0] + c * trajs[i, ..., 0] - s * trajs[i, ..., 1]
            ty = ego_t[1] + s * trajs[i, ..., 0] + c * trajs[i, ..., 1]
            rec["trajs"] = np.stack([tx, ty], -1).round(4).tolist()
            rec["traj_scores"] = [float(v) for v in traj_scores[i]]
        out.append(rec)
    return out


@torch.no_grad()
def predict(
    checkpoint: str | os.PathLike[str],
    dataroot: str | os.PathLike[str],
    version: str,
    split: str = "val",
    batch_size: int = 4,
    device: str = "cpu",
    progress: bool = False,
    hidden_score: str = "as-trained",
    per_class_decode: bool = False,
    num_decode: int | None = None,
) -> dict:
    """Results of a checkpoint on a split, as the nuScenes submission dict (plus trajs and plans).

    ``hidden_score``: "as-trained" decodes as the checkpoint's config says; "class" scores a box the
    observability head calls hidden by its class confidence alone (`ModelConfig.
    hidden_score_without_centerness`), a decode rule that needs no retraining. ``per_class_decode``:
    a box per (slot, class) pair (`ModelConfig.decode_per_class`), another such rule; ``num_decode``:
    boxes per sample instead of the checkpoint's (at most `MAX_BOXES_PER_SAMPLE`, the devkit's cap).
    """
    from ..core.allocator import keep_freed_memory
    from ..core.progress import progress_bar

    if batch_size < 1:
        raise BeyondSightError(f"--batch-size must be at least 1, got {batch_size}")
    if num_decode is not None and not 1 <= num_decode <= MAX_BOXES_PER_SAMPLE:
        raise BeyondSightError(f"--num-decode must be in [1, {MAX_BOXES_PER_SAMPLE}], got {num_decode}")
    device = resolve_device(device)
    if device.type == "cpu":
        torch.set_num_threads(1)  # see `loop.train`: small ops, thread hand-offs dominate
    keep_freed_memory()
    if hidden_score not in HIDDEN_SCORES:
        raise BeyondSightError(
            f"--hidden-score must be one of {', '.join(HIDDEN_SCORES)}, got {hidden_score!r}"
        )
    model, cfg = load_model(checkpoint, device)
    if hidden_score == "class":
        if not model.cfg.observability_head:
            raise BeyondSightError(
                f"{checkpoint}: --hidden-score class needs a model with the observability head "
                f"(this is {cfg['ablation']!r})"
            )
    decode = {"hidden_score_without_centerness": True} if hidden_score == "class" else {}
    decode |= {"decode_per_class": True} if per_class_decode else {}
    decode |= {"num_decode": num_decode} if num_decode is not None else {}
    model.cfg = dataclasses.replace(model.cfg, **decode)  # decode rules: no weights change
    aware = ABLATIONS[cfg["ablation"]]["temporal_prior"]
    ds = SceneDataset(dataroot, version, split, model.cfg.point_cloud_range, observability_aware=aware,
                      image_size=camera_input_size(model.cfg), lidar_sweeps=lidar_sweeps(model.cfg))  # fmt: skip
    results: dict[str, list[dict]] = {}
    plans: dict[str, list[list[float]]] = {}
    order = list(range(len(ds.scenes)))
    bar = progress_bar(len(ds), "predict", "frame", progress)
    for start in range(0, len(order), batch_size):
        group = order[start : start + batch_size]
        state = None
        n = max(ds.scene_lengths()[g] for g in group)
        lengths = [ds.scene_lengths()[g] for g in group]
        for k in range(n):
            # a stream whose scene has ended repeats its last frame (outputs ignored) to keep B fixed
            frames = [ds.frame(g, min(k, m - 1)) for g, m in zip(group, lengths, strict=True)]
            if state is None:
                for f in frames:
                    f.scene_start = True
            batch = collate(frames, device)
            outputs, state = model(batch, state, stage=2)
            for f, det, m in zip(frames, model.decode(outputs), lengths, strict=True):
                if k >= m:
                    continue
                results[f.sample_token] = _to_global(f, det, model.cfg.observability_head)
                if "plan" in det:
                    plans[f.sample_token] = det["plan"].numpy().astype(np.float64).round(4).tolist()
                bar.update()
    bar.close()
    return {
        "meta": {"use_lidar": camera_input_size(model.cfg) is None, "use_camera": camera_input_size(model.cfg) is not None, "use_radar": False, "use_map": False,
                 "use_external": False, "checkpoint": str(checkpoint), "ablation": cfg["ablation"],
                 "hidden_score": hidden_score, "per_class_decode": per_class_decode,
                 "num_decode": model.cfg.num_decode},
        "results": results,
        "plans": plans,
    }  # fmt: skip


def tracking_results(results: dict) -> dict:
    """The devkit's tracking submission from `predict`'s results: the boxes the model tracks (a
    ``tracking_id``) of the seven tracking classes, each with ``tracking_name`` and
    ``tracking_score`` (= detection score); every sample present, possibly empty. The devkit's
    `TrackingEval` reads it as it is (it refuses boxes of other classes or without an id)."""
    keep = ("sample_token", "translation", "size", "rotation", "velocity", "tracking_id")
    out = {
        tok: [{k: b[k] for k in keep} | {"tracking_name": b["detection_name"], "tracking_score": b["detection_score"]}
              for b in boxes if "tracking_id" in b and b["detection_name"] in TRACKING_NAMES]
        for tok, boxes in results["results"].items()
    }  # fmt: skip
    return {"meta": results["meta"], "results": out}


def write_results(results: dict, out: str | os.PathLike[str]) -> Path:
    """Write results.json atomically, as strict JSON: a model that output NaN or infinity (e.g.
    diverged weights) is a one-line error naming the file, not a file of ``NaN`` literals that
    other tools cannot read."""
    try:
        text = json.dumps(results, allow_nan=False)
    except ValueError:
        raise BeyondSightError(
            f"{out}: the model output NaN or infinite values (diverged or broken weights?); nothing written"
        ) from None
    return write_text_atomic(out, text)
