"""How are hidden actors supervised, and what does the fusion keep? A training-time probe.

Streams training scenes through a checkpoint exactly as training does (the loss's assignment and the
temporal state's GT track ids included, no gradient) and reports, for the Posterior Fusion Decoder:

1. the unobservable targets by how they were assigned: to the propagated slot that carried them
   ("carried"), or by Hungarian to another propagated slot or to a fresh query; with the posterior
   confidence of the slot they got;
2. for carried targets, by how many frames they have been hidden: the confidence cached at the
   previous frame, the prior's, the own observation slot's, the posterior's and its centerness;
3. the prior-kept slots above 0.3 prior confidence by what they are: matched to a target, the copy
   of an observable actor another query was matched to (centre within 2 m), or nothing within 2 m.

This is the measurement behind docs/experiments.md's departures 2-4:

    .venv/bin/python benchmarks/probe_assignment.py --checkpoint work/ckpt6/e4/model.pt \
        --dataroot work/data --scenes 4
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from beyondsight.model.fusion import select_proposals
from beyondsight.model.instance_bank import with_assignment
from beyondsight.model.losses import match, select_targets
from beyondsight.train.loop import collate, dataset_for, load_model
from probe_common import probe_parser

NEAR_M = 2.0
MAX_HIDDEN_FRAMES = 4


def _conf(cls: torch.Tensor) -> torch.Tensor:
    return cls.sigmoid().max(dim=-1).values


@torch.no_grad()
def probe(checkpoint: str, dataroot: str, version: str, split: str, scenes: int) -> dict[str, list]:
    torch.set_num_threads(1)
    model, _ = load_model(checkpoint, "cpu")
    if model.fusion is None:
        raise SystemExit(f"{checkpoint}: this probe needs a model with the Posterior Fusion Decoder")
    cfg = model.cfg
    k_slots = cfg.num_temp_instances
    ds = dataset_for(cfg, dataroot, version, split, observability_aware=True)
    out: dict[str, list] = defaultdict(list)
    for si in range(min(scenes, len(ds.scenes))):
        state, hidden_for = None, {}
        for k in range(ds.scene_lengths()[si]):
            f = ds.frame(si, k)
            f.scene_start = state is None
            batch = collate([f])
            before = state
            outputs, state = model(batch, state, stage=2)
            model.loss(outputs, batch, 2)  # sets outputs.posterior_gt_ids, as in training
            state = with_assignment(state, outputs.posterior_gt_ids)
            prev = outputs.prev_gt_ids
            if prev is None or before is None or not bool(before.valid[0]):
                continue
            (t,) = select_targets(
                batch.gt_boxes, batch.gt_labels, batch.gt_observable, False, batch.gt_track_ids
            )
            ((qi, ti),) = match(outputs.fusion, [t], cfg.loss, prev)
            post = _conf(outputs.fusion.cls[0])
            for q, j in zip(qi.tolist(), ti.tolist(), strict=True):
                tid = int(t.track_ids[j])
                if bool(t.observable[j]):
                    hidden_for[tid] = 0
                    out["observable"].append(float(post[q]))
                    continue
                hidden_for[tid] = hidden_for.get(tid, 0) + 1
                carried = q < k_slots and int(prev[0, q]) == tid
                kind = (
                    "carried" if carried else ("hungarian, propagated" if q < k_slots else "hungarian, fresh")
                )
                out[f"hidden / {kind}"].append(float(post[q]))
                if carried:
                    h = min(hidden_for[tid], MAX_HIDDEN_FRAMES)
                    out[f"chain {h}"].append((
                        float(_conf(before.cls[0, q])), float(_conf(outputs.prior.cls[0, q])),
                        float(_conf(outputs.obs_layers[-1].cls[0, q])), float(post[q]),
                        float(outputs.fusion.quality[0, q, 0].sigmoid()),
                    ))  # fmt: skip
            take = select_proposals(
                outputs.prior, outputs.obs_layers[-1], before.valid, cfg.fusion_observed_threshold
            )[3]
            pc = _conf(outputs.prior.cls[0])
            kept = (take[0] & (pc > 0.3)).nonzero().squeeze(-1)
            matched = set(qi.tolist())
            d = torch.cdist(outputs.prior.anchor[0, kept, :2], t.boxes[:, :2]) if len(t.boxes) else None
            for n, i in enumerate(kept.tolist()):
                near = d is not None and bool((d[n] < NEAR_M).any())
                near_obs = near and bool(((d[n] < NEAR_M) & t.observable).any())
                what = "target" if i in matched else ("copy of an observable actor" if near_obs else
                                                      "hidden actor's neighbourhood" if near else "nothing near")  # fmt: skip
                out[f"kept / {what}"].append(float(post[i]))
    return out


def main() -> None:
    ap = probe_parser(__doc__, split="train")
    a = ap.parse_args()
    out = probe(a.checkpoint, a.dataroot, a.version, a.split, a.scenes)
    hidden = sum(len(v) for key, v in out.items() if key.startswith("hidden"))
    print(f"{'fusion targets':34s} {'n':>6s} {'share':>6s} {'conf':>6s} {'>0.3':>6s}")
    for key in sorted(k for k in out if k.startswith(("hidden", "observable"))):
        v = np.asarray(out[key])
        share = len(v) / hidden if key.startswith("hidden") else 1.0
        print(f"{key:34s} {len(v):6d} {share:6.2f} {v.mean():6.3f} {np.mean(v > 0.3):6.2f}")
    print(
        f"\n{'carried, frames hidden':24s} {'n':>5s} {'cached':>7s} {'prior':>7s} {'obs':>7s} {'post':>7s} {'centerness':>10s}"
    )
    for key in sorted(k for k in out if k.startswith("chain")):
        m = np.asarray(out[key]).mean(axis=0)
        print(f"{key[6:]:24s} {len(out[key]):5d} " + " ".join(f"{x:7.3f}" for x in m[:4]) + f" {m[4]:10.3f}")
    print(f"\n{'prior-kept slots, prior conf > 0.3':40s} {'n':>6s} {'post conf':>9s}")
    for key in sorted(k for k in out if k.startswith("kept")):
        print(f"{key[7:]:40s} {len(out[key]):6d} {np.mean(out[key]):9.3f}")


if __name__ == "__main__":
    main()
