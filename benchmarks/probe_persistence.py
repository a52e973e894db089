"""Where does a hidden actor's confidence go? A probe of a trained checkpoint, frame by frame.

Streams the first scenes of a split through the model (as `predict` does) and, for every ground-truth
car or pedestrian within 40 m, takes the highest class confidence among the queries within 2 m of it
in three places: the Temporal Prior Decoder's output, the last Observation Decoder layer and the
posterior. Observable and unobservable actors are reported apart. A model that keeps occluded actors
shows posterior confidences for unobservable actors close to those of observable ones; one that
loses them shows the observation's low confidences.

    .venv/bin/python benchmarks/probe_persistence.py --checkpoint work/beyondsight/model.pt \
        --dataroot work/data --version v1.0-sim-permanence --scenes 4
"""

from __future__ import annotations

import numpy as np
import torch

from beyondsight.model.anchors import decode_boxes
from beyondsight.train.loop import collate, dataset_for, load_model
from probe_common import probe_parser

RADIUS_M = 2.0
RANGE_M = 40.0
CLASSES = (0, 5)  # car, pedestrian


def _best(boxes: np.ndarray, conf: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(M,) highest confidence among queries within `RADIUS_M` of each GT centre (0 if none)."""
    d = np.hypot(boxes[None, :, 0] - gt[:, None, 0], boxes[None, :, 1] - gt[:, None, 1])
    return np.where(d < RADIUS_M, conf[None, :], 0.0).max(axis=1)


@torch.no_grad()
def probe(checkpoint: str, dataroot: str, version: str, split: str, scenes: int) -> dict[str, np.ndarray]:
    torch.set_num_threads(1)
    model, _ = load_model(checkpoint, "cpu")
    ds = dataset_for(model.cfg, dataroot, version, split, observability_aware=True)
    out: dict[str, list[np.ndarray]] = {}
    for si in range(min(scenes, len(ds.scenes))):
        state = None
        for k in range(ds.scene_lengths()[si]):
            f = ds.frame(si, k)
            f.scene_start = state is None
            outputs, state = model(collate([f]), state, stage=2)
            keep = (np.hypot(f.boxes[:, 0], f.boxes[:, 1]) < RANGE_M) & np.isin(f.labels, CLASSES)
            gt, observable = f.boxes[keep], f.observable[keep]
            places = {"posterior": outputs.posterior, "observation": outputs.obs_layers[-1]}
            if outputs.prior is not None and k > 0:
                places["prior"] = outputs.prior
            for place, det in places.items():
                conf = det.cls[0].sigmoid().max(dim=-1).values.numpy()
                best = _best(decode_boxes(det.anchor[0]).numpy(), conf, gt)
                for tag, m in (("observable", observable), ("unobservable", ~observable)):
                    out.setdefault(f"{place} / {tag}", []).append(best[m])
    return {k: np.concatenate(v) for k, v in out.items()}


def main() -> None:
    ap = probe_parser(__doc__, split="val")
    args = ap.parse_args()
    stats = probe(args.checkpoint, args.dataroot, args.version, args.split, args.scenes)
    print(f"| place / GT | boxes | mean | median | P75 | share > 0.3 |  ({args.checkpoint})")
    print("|---|---:|---:|---:|---:|---:|")
    for k, v in sorted(stats.items()):
        print(f"| {k} | {len(v)} | {v.mean():.3f} | {np.median(v):.3f} | {np.percentile(v, 75):.3f} | "
              f"{np.mean(v > 0.3):.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
