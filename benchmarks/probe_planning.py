"""Does the planner know how fast the ego drives? An inference-time probe of the plan head.

Streams scenes of a split through a checkpoint as `predict` does and reports, over the frames with a
complete 3 s ego future:

1. the predicted ego status against the true one (from the ego poses): correlation and mean
   absolute error of the forward speed, beside the true speed's spread. A head that cannot see the
   speed predicts about the training mean everywhere (correlation near 0);
2. the plan's mean L2 over the 6 steps: the chosen mode (the submitted plan), the mean of the
   command's modes weighted by their rescored scores' softmax (`ModelConfig.plan_mode_average`), the
   best of the command's 6 modes (an oracle choice: what the mode regression alone allows), and a
   constant-velocity plan from the last frame's ego displacement.

This is the measurement behind docs/experiments.md "Why L2 is 5 m":

    .venv/bin/python benchmarks/probe_planning.py --checkpoint checkpoints/beyondsight/model.pt \
        --dataroot work/data --scenes 4
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from beyondsight.train.loop import dataset_for, load_model
from probe_common import probe_parser, stream


@torch.no_grad()
def probe(checkpoint: str, dataroot: str, version: str, split: str, scenes: int) -> dict[str, float]:
    torch.set_num_threads(1)
    model, _ = load_model(checkpoint)
    ds = dataset_for(model.cfg, dataroot, version, split, observability_aware=True)
    chosen, averaged = model.cfg, replace(model.cfg, plan_mode_average=True)
    speed_pred, speed_true = [], []
    l2: dict[str, list[float]] = {"chosen": [], "mode average": [], "best mode": [], "constant velocity": []}
    for f, _, out, _ in stream(model, ds, scenes):
        speed_pred.append(float(out.ego_status[0, 0]))
        speed_true.append(float(f.ego_status[0]))
        if not f.ego_future_mask.all():
            continue
        future = torch.as_tensor(f.ego_future, dtype=torch.float32)
        plans = out.plan_reg[0, int(out.command[0])]

        def err(plan: torch.Tensor, future: torch.Tensor = future) -> float:
            return float(torch.linalg.vector_norm(plan - future, dim=-1).mean())

        for key, decode_cfg in (("chosen", chosen), ("mode average", averaged)):
            model.cfg = decode_cfg
            l2[key].append(err(model.decode(out)[0]["plan"]))
        model.cfg = chosen
        l2["best mode"].append(min(err(p) for p in plans))
        v = torch.as_tensor(f.ego_status[:2], dtype=torch.float32) * 0.5  # m per 0.5 s step
        l2["constant velocity"].append(err(v * torch.arange(1, 7)[:, None]))
    p, t = np.array(speed_pred), np.array(speed_true)
    out = {
        "frames": float(len(p)),
        "speed corr": float(np.corrcoef(p, t)[0, 1]) if p.std() > 0 and t.std() > 0 else float("nan"),
        "speed MAE (m/s)": float(np.abs(p - t).mean()),
        "true speed std (m/s)": float(t.std()),
    }
    out.update({f"L2 {k} (m)": float(np.mean(v)) for k, v in l2.items()})
    return out


def main() -> None:
    ap = probe_parser(__doc__)
    a = ap.parse_args()
    for k, v in probe(a.checkpoint, a.dataroot, a.version, a.split, a.scenes).items():
        print(f"{k:>28s}: {v:.3f}")


if __name__ == "__main__":
    main()
