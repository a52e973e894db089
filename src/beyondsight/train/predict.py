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
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from ..core.classes import DETECTION_NAMES, TRACKING_NAMES
from ..core.constants import HIDDEN_SCORES, MAX_BOXES_PER_SAMPLE
from ..core.errors import BeyondSightError
from ..core.gc_pause import freezing
from ..core.geometry import yaw_to_quaternion
from ..core.io import write_text_atomic
from .dataset import Frame, SceneDataset
from .loop import (
    ABLATIONS,
    camera_input_size,
    collate,
    dataset_for,
    load_model,
    observability_aware_targets,
    resolve_device,
)

_VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
#: per class: (speed above which it moves, attribute when moving, attribute otherwise); the
#: nuScenes baselines' rule. Traffic cone and barrier have no attribute ("").
_ATTRIBUTE_RULE: dict[str, tuple[float, str, str]] = (
    {c: (0.5, "vehicle.moving", "vehicle.parked") for c in _VEHICLES}
    | {"pedestrian": (0.3, "pedestrian.moving", "pedestrian.standing")}
    | {c: (0.5, "cycle.with_rider", "cycle.without_rider") for c in ("bicycle", "motorcycle")}
)


_NO_ATTRIBUTE = (np.inf, "", "")  # traffic cone, barrier
#: per class index: the speed threshold, and the attribute at or below it / above it
_ATTRIBUTE_THRESHOLD = np.array([_ATTRIBUTE_RULE.get(c, _NO_ATTRIBUTE)[0] for c in DETECTION_NAMES])
_ATTRIBUTE_NAMES = np.array(
    [[_ATTRIBUTE_RULE.get(c, _NO_ATTRIBUTE)[k] for k in (2, 1)] for c in DETECTION_NAMES]
)


def _attributes(labels: np.ndarray, speed: np.ndarray) -> list[str]:
    """The attribute name of each box from its class index and predicted speed (m/s)."""
    moving = (speed > _ATTRIBUTE_THRESHOLD[labels]).astype(np.int64)
    return _ATTRIBUTE_NAMES[labels, moving].tolist()


def _to_global(frame: Frame, det: dict, with_observability: bool = True) -> list[dict]:
    """One sample's decoded boxes as results.json records in the global frame. The arithmetic is
    done on whole arrays and converted with one ``tolist`` per field: a sample has up to
    `MAX_BOXES_PER_SAMPLE` boxes, each with a (K, 12, 2) forecast."""
    ego_t = np.asarray(frame.ego_translation, dtype=np.float64)
    eyaw = 2.0 * np.arctan2(frame.ego_rotation[3], frame.ego_rotation[0])
    c, s = np.cos(eyaw), np.sin(eyaw)
    boxes = det["boxes"].numpy().astype(np.float64)
    labels = det["labels"].numpy().astype(np.int64)
    tracks = det["track_ids"].numpy().tolist()
    x, y, z, vx, vy = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 7], boxes[:, 8]
    translation = np.stack([ego_t[0] + c * x - s * y, ego_t[1] + s * x + c * y, ego_t[2] + z], -1).tolist()
    size = np.maximum(boxes[:, 3:6], 1e-3).tolist()
    rotation = yaw_to_quaternion(boxes[:, 6] + eyaw).tolist()
    velocity = np.stack([c * vx - s * vy, s * vx + c * vy], -1).tolist()
    names = [DETECTION_NAMES[k] for k in labels.tolist()]
    attributes = _attributes(labels, np.hypot(vx, vy))
    scores = det["scores"].numpy().tolist()
    obs = det["observability"].numpy().tolist()
    trajs = traj_scores = None
    if "trajs" in det:
        t = det["trajs"].numpy().astype(np.float64)
        tx = ego_t[0] + c * t[..., 0] - s * t[..., 1]
        ty = ego_t[1] + s * t[..., 0] + c * t[..., 1]
        trajs = np.stack([tx, ty], -1).round(4).tolist()
        traj_scores = det["traj_scores"].numpy().tolist()
    out = []
    for i, name in enumerate(names):
        rec = {
            "sample_token": frame.sample_token,
            "translation": translation[i],
            "size": size[i],
            "rotation": rotation[i],
            "velocity": velocity[i],
            "detection_name": name,
            "detection_score": scores[i],
            "attribute_name": attributes[i],
        }
        if with_observability:  # only a model with an observability head has a claim to report
            rec["observability_score"] = obs[i]
        if tracks[i] >= 0:
            rec["tracking_id"] = f"{frame.scene}-{tracks[i]}"
            if name in TRACKING_NAMES:
                rec["tracking_name"] = name
        if trajs is not None:
            rec["trajs"] = trajs[i]
            rec["traj_scores"] = traj_scores[i]
        out.append(rec)
    return out


def _stream_scenes(model, ds: SceneDataset, batch_size: int, device: torch.device) -> Iterator[list]:
    """Walk the scenes of ``ds`` in time order, ``batch_size`` at a time with their temporal state;
    per step, yield ``(frame, decoded boxes)`` of every stream whose scene has not ended."""
    order = list(range(len(ds.scenes)))
    for start in range(0, len(order), batch_size):
        group = order[start : start + batch_size]
        state = None
        lengths = [ds.scene_lengths()[g] for g in group]
        for k in range(max(lengths)):
            # a stream whose scene has ended repeats its last frame (outputs ignored) to keep B fixed
            frames = [ds.frame(g, min(k, m - 1)) for g, m in zip(group, lengths, strict=True)]
            if state is None:
                for f in frames:
                    f.scene_start = True
            outputs, state = model(collate(frames, device), state, stage=2)
            dets = model.decode(outputs)
            yield [(f, det) for f, det, m in zip(frames, dets, lengths, strict=True) if k < m]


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
    plan_mode_average: bool = False,
) -> dict:
    """Results of a checkpoint on a split, as the nuScenes submission dict (plus trajs and plans).

    ``hidden_score``: "as-trained" decodes as the checkpoint's config says; "class" scores a box the
    observability head calls hidden by its class confidence alone (`ModelConfig.
    hidden_score_without_centerness`), a decode rule that needs no retraining. ``per_class_decode``:
    a box per (slot, class) pair (`ModelConfig.decode_per_class`), another such rule; ``num_decode``:
    boxes per sample instead of the checkpoint's (at most `MAX_BOXES_PER_SAMPLE`, the devkit's cap);
    ``plan_mode_average``: the plan is the score-weighted mean of the command's modes
    (`ModelConfig.plan_mode_average`), a rule of the planner's decode.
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
    decode |= {"plan_mode_average": True} if plan_mode_average else {}
    model.cfg = dataclasses.replace(model.cfg, **decode)  # decode rules: no weights change
    ds = dataset_for(
        model.cfg, dataroot, version, split, observability_aware_targets(ABLATIONS[cfg["ablation"]])
    )
    results: dict[str, list[dict]] = {}
    plans: dict[str, list[list[float]]] = {}
    bar = progress_bar(len(ds), "predict", "frame", progress)
    with freezing() as freeze:
        for step in _stream_scenes(model, ds, batch_size, device):
            for f, det in step:
                results[f.sample_token] = _to_global(f, det, model.cfg.observability_head)
                if "plan" in det:
                    plans[f.sample_token] = det["plan"].numpy().astype(np.float64).round(4).tolist()
                bar.update()
            freeze()  # the records so far are not scanned again (`core.gc_pause`)
    bar.close()
    return {
        "meta": {"use_lidar": camera_input_size(model.cfg) is None, "use_camera": camera_input_size(model.cfg) is not None, "use_radar": False, "use_map": False,
                 "use_external": False, "checkpoint": str(checkpoint), "ablation": cfg["ablation"],
                 "hidden_score": hidden_score, "per_class_decode": per_class_decode,
                 "num_decode": model.cfg.num_decode, "plan_mode_average": plan_mode_average},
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
