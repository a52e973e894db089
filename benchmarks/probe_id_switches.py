"""Where do a model's ID switches come from? An inference-time probe on observed cars.

Streams val scenes through a checkpoint as `predict` does. For every observable GT car, each frame,
the decoded car prediction within 2 m with the highest score gives the actor's output id. When that
id differs from the actor's id in the previous frame, the switch is sorted by where the old id is
now: on a propagated slot (near or far, with its label and confidence) or no longer cached.

This is the measurement behind docs/experiments.md "Departure 6: track id handover":

    .venv/bin/python benchmarks/probe_id_switches.py --checkpoint checkpoints/beyondsight/model.pt \
        --dataroot work/data --scenes 4 --handover off
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import torch

from beyondsight.train.loop import dataset_for, load_model
from probe_common import probe_parser, stream

NEAR_M = 2.0
CAR = 0


def _where_is(old: int, ids: torch.Tensor, prev_ids: torch.Tensor | None, post, score, xy, thr: float) -> str:
    slots = torch.nonzero(ids == old).flatten()
    if len(slots) == 0:
        cached = prev_ids is not None and bool((prev_ids == old).any())
        return "was cached, no slot has it now" if cached else "no longer cached"
    s = int(slots[0])
    dist = float(torch.hypot(*(post.anchor[0, s, :2] - xy)))
    label = "car" if int(post.cls[0, s].argmax()) == CAR else "another class"
    conf = "below" if float(score[s]) < thr else "at least"
    return f"on a slot {'within' if dist < NEAR_M else 'beyond'} {NEAR_M:g} m, {label}, {conf} {thr:g}"


@torch.no_grad()
def probe(checkpoint: str, dataroot: str, version: str, scenes: int, handover: bool | None) -> Counter:
    torch.set_num_threads(1)
    model, _ = load_model(checkpoint)
    if handover is not None:
        model.cfg = dataclasses.replace(model.cfg, track_handover=handover)
    thr = model.cfg.tracking_threshold
    ds = dataset_for(model.cfg, dataroot, version, "val", observability_aware=True)
    why: Counter = Counter()
    last: dict[int, int] = {}
    for f, before, out, _ in stream(model, ds, scenes):
        if before is None:  # a new scene
            last = {}
        prev_ids = None if before is None else before.track_ids[0]
        det = model.decode(out)[0]
        score = out.posterior.cls[0].sigmoid().max(dim=-1).values
        cur = {}
        for j in range(len(f.boxes)):
            if f.labels[j] != CAR or not f.observable[j]:
                continue
            xy = torch.as_tensor(f.boxes[j, :2], dtype=torch.float32)
            d = torch.hypot(det["boxes"][:, 0] - xy[0], det["boxes"][:, 1] - xy[1])
            near = (d < NEAR_M) & (det["labels"] == CAR) & (det["track_ids"] >= 0)
            if not near.any():
                continue
            tid = int(det["track_ids"][torch.where(near, det["scores"], -1.0).argmax()])
            actor = int(f.track_ids[j])
            cur[actor] = tid
            old = last.get(actor)
            if old is None:
                continue
            if old == tid:
                why["same id"] += 1
            else:
                why[_where_is(old, out.track_ids[0], prev_ids, out.posterior, score, xy, thr)] += 1
        last = cur
    return why


def main() -> None:
    ap = probe_parser(__doc__, split=None)
    ap.add_argument("--handover", choices=("on", "off", "preset"), default="preset")
    a = ap.parse_args()
    handover = None if a.handover == "preset" else a.handover == "on"
    why = probe(a.checkpoint, a.dataroot, a.version, a.scenes, handover)
    switches = sum(v for k, v in why.items() if k != "same id")
    print(
        f"consecutive frames of observed cars: {sum(why.values())}, id kept {why['same id']}, switches {switches}"
    )
    for k, v in why.most_common():
        if k != "same id":
            print(f"  {v:6d}  old id {k}")


if __name__ == "__main__":
    main()
