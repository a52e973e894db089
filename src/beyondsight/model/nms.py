"""Class-aware circle NMS on decoded detections (CenterPoint's circle NMS, YOLACT's "Fast NMS" order).

SparseDrive decodes without NMS: one-to-one matching teaches every actor a single query. A sparse
detector trained for a few epochs has not learned that yet: many of its confident false positives
lie within 2 m of an actor another prediction already matched (measured in docs/model.md,
"Departure 5"). Those duplicates are false positives in every subset. The rule
is physical, not tuned: two vehicle centres are never within 2 m (the devkit's TP threshold), and
two people, bicycles or cones never within 0.5 m. Written here because torchvision's box NMS is
IoU-based, and torchvision does not install beside this project's CPU torch.

Fast NMS: a box is dropped when a higher-scoring box of its class lies within that box's radius,
whether or not the higher one was itself dropped. That is one vectorized pass and no per-box loop.
It can drop a little more than greedy NMS, which changes mAP by well under 0.001 on the committed
checkpoints' val outputs.
"""

from __future__ import annotations

import torch
from torch import Tensor

from beyondsight.core.classes import DETECTION_NAMES

VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")

#: radius (m) per class in `DETECTION_NAMES` order: 2 m for vehicles, 0.5 m for everything else.
PHYSICAL_RADII: tuple[float, ...] = tuple(2.0 if n in VEHICLES else 0.5 for n in DETECTION_NAMES)


def circle_nms(
    xy: Tensor, score: Tensor, label: Tensor, radius: Tensor, track_ids: Tensor | None = None
) -> tuple[Tensor, Tensor | None]:
    """``(keep (N,) bool, track ids (N,) | None)`` of the ``N`` detections.

    ``xy (N, 2)`` BEV centres, ``score (N,)``, ``label (N,)`` class indices, ``radius (C,)`` metres
    per class. Ties in score keep the earlier detection. With ``track_ids (N,)``, a surviving box
    takes the oldest (smallest) id among itself and the boxes it is the first surviving suppressor
    of; -1 stays "no id". Why: a fresh query that re-detects a tracked actor outscores the propagated
    slot holding the actor's id, and NMS drops that slot; without this the actor's output id
    changes every frame. Each dropped box gives its id to one survivor, so ids stay unique.
    """
    n = xy.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.bool, device=xy.device), (
            None if track_ids is None else track_ids.clone()
        )
    order = torch.sort(score, descending=True, stable=True).indices
    p, lab = xy[order], label[order]
    close = torch.cdist(p, p) < radius[lab][:, None]
    sup = torch.triu(close & (lab[:, None] == lab[None, :]), diagonal=1)  # row i drops column j
    alive = ~sup.any(dim=0)
    keep = torch.empty(n, dtype=torch.bool, device=xy.device)
    keep[order] = alive
    if track_ids is None:
        return keep, None
    by_alive = sup & alive[:, None]
    donor = by_alive.any(dim=0) & ~alive
    first = by_alive.to(torch.int8).argmax(dim=0)
    ids = track_ids[order]
    none = torch.iinfo(ids.dtype).max
    own = torch.where(ids >= 0, ids, torch.full_like(ids, none))
    gift = torch.where(donor & (ids >= 0), ids, torch.full_like(ids, none))
    best = own.scatter_reduce(0, first[donor], gift[donor], reduce="amin")
    new = torch.where(best == none, torch.full_like(ids, -1), best)
    out = torch.empty_like(track_ids)
    out[order] = torch.where(alive, new, ids)
    return keep, out
