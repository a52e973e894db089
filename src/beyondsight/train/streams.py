"""The streaming sampler (B scene streams walked in time order, SparseDrive's sequential sampler)
and the collation of B frames into the model's `Batch`."""

from __future__ import annotations

import random

import numpy as np
import torch

from ..model.batch import Batch
from .dataset import Frame


def collate(frames: list[Frame], device: torch.device | str = "cpu") -> Batch:
    """Frames of B streams -> a `Batch` (tensors on ``device``)."""

    def t(x, dtype=torch.float32):
        return torch.as_tensor(np.asarray(x), dtype=dtype)

    return Batch(
        prev_to_cur=t(np.stack([f.prev_to_cur for f in frames])),
        dt=t([f.dt for f in frames]),
        scene_start=t([f.scene_start for f in frames], torch.bool),
        ego_status=t(np.stack([f.ego_status for f in frames])),
        command=t([f.command for f in frames], torch.long),
        points=[t(f.points) for f in frames],
        sensor_origin=None
        if frames[0].sensor_origin is None
        else t(np.stack([f.sensor_origin for f in frames])),
        gt_boxes=[t(f.boxes) for f in frames],
        gt_labels=[t(f.labels, torch.long) for f in frames],
        gt_observable=[t(f.observable, torch.bool) for f in frames],
        gt_track_ids=[t(f.track_ids, torch.long) for f in frames],
        gt_unobs_state=None
        if frames[0].unobs_state is None
        else [t(np.asarray(f.unobs_state).reshape(-1, 3)) for f in frames],
        gt_future=[t(f.future) for f in frames],
        gt_future_mask=[t(f.future_mask, torch.bool) for f in frames],
        ego_future=t(np.stack([f.ego_future for f in frames])),
        ego_future_mask=t(np.stack([f.ego_future_mask for f in frames]), torch.bool),
        images=None if frames[0].images is None else t(np.stack([f.images for f in frames])),
        lidar2img=None if frames[0].lidar2img is None else t(np.stack([f.lidar2img for f in frames])),
    ).to(device)


def stream_schedule(
    lengths: list[int], batch_size: int, seed: int, epoch: int, min_steps: int = 0
) -> list[list[tuple[int, int]]]:
    """One epoch of steps; each step lists the (scene, keyframe) of every one of B streams.

    Scenes are shuffled per epoch (seeded) and dealt to the stream with the fewest frames so far,
    each walked from its first keyframe to its last; a stream that ends early is topped up with
    the start of a random scene of the epoch, so every step has B frames. ``min_steps`` pads the
    epoch the same way to at least that many steps, so that every rank of a distributed run takes
    the same number of steps (an all-reduce waits for all of them).
    """
    order = list(range(len(lengths)))
    random.Random(seed * 1_000_003 + epoch).shuffle(order)
    b = max(1, min(batch_size, len(order)))
    streams: list[list[tuple[int, int]]] = [[] for _ in range(b)]
    for sc in order:
        shortest = min(range(b), key=lambda i: len(streams[i]))
        streams[shortest] += [(sc, k) for k in range(lengths[sc])]
    total = max(max(len(st) for st in streams) if streams else 0, min_steps if order else 0)
    fill = random.Random(seed + 7919 * epoch)
    for st in streams:
        while len(st) < total:
            sc = fill.choice(order)
            st += [(sc, k) for k in range(min(lengths[sc], total - len(st)))]
    return [[st[t] for st in streams] for t in range(total)]
