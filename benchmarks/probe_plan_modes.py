"""Can the plan mode be learnt from the plan head's own queries? An offline check of the mode classifier.

Streams train and val scenes through a checkpoint as `predict` does and keeps, for the frames with a
complete 3 s ego future, the command's 6 plan-mode queries (the input of ``plan_cls``), the mode whose
trajectory is nearest the true future (the winner-takes-all target of training) and each mode's L2
(mean over the 6 steps). Then it fits a fresh copy of the classifier (same layers, default init) on
the frozen train queries with a softmax cross-entropy (Adam, batch 64) and reports, on train and
val: how often the chosen mode is the best one, and the L2 of the chosen mode, for the trained
classifier and the offline fit. Beside them, the mode of the train frame nearest in ego speed.

A fit far better than the trained classifier says the queries hold what the choice needs and the
training gave the classifier too little: docs/experiments.md "Generation 6".

    .venv/bin/python benchmarks/probe_plan_modes.py --checkpoint checkpoints/baseline-permanence/model.pt \\
        --train-scenes 12 --scenes 10
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F

from beyondsight.train.loop import dataset_for, load_model
from probe_common import probe_parser, stream


@torch.no_grad()
def collect(model, dataroot: str, version: str, split: str, scenes: int) -> dict[str, torch.Tensor]:
    """Per frame: the command's mode queries (6, D), the best mode, every mode's L2, the chosen mode."""
    captured: dict[str, torch.Tensor] = {}
    hook = model.motion.plan_cls.register_forward_hook(lambda m, i, o: captured.__setitem__("q", i[0]))
    ds = dataset_for(model.cfg, dataroot, version, split, observability_aware=True)
    rows: dict[str, list] = {"query": [], "best": [], "l2": [], "chosen": [], "speed": []}
    try:
        for f, _, out, _ in stream(model, ds, scenes):
            if not f.ego_future_mask.all():
                continue
            cmd = int(out.command[0])
            future = torch.as_tensor(f.ego_future, dtype=torch.float32)
            l2 = torch.linalg.vector_norm(out.plan_reg[0, cmd] - future, dim=-1).mean(-1)
            rows["query"].append(captured["q"].view(model.cfg.num_commands, model.cfg.ego_fut_mode, -1)[cmd])
            rows["best"].append(int(l2.argmin()))
            rows["l2"].append(l2)
            rows["chosen"].append(int(out.plan_cls[0, cmd].argmax()))
            rows["speed"].append(float(f.ego_status[0]))
    finally:
        hook.remove()
    return {k: torch.stack(v) if k in ("query", "l2") else torch.tensor(v) for k, v in rows.items()}


def _scores(chosen: torch.Tensor, d: dict[str, torch.Tensor]) -> str:
    top1 = float((chosen == d["best"]).float().mean())
    l2 = float(d["l2"][torch.arange(len(chosen)), chosen].mean())
    return f"chosen = best mode {top1:.2f}, L2 chosen {l2:.2f} m"


def main() -> None:
    ap = probe_parser(__doc__, split=None)
    ap.add_argument("--train-scenes", type=int, default=12)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=1e-3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model, _ = load_model(a.checkpoint)
    train = collect(model, a.dataroot, a.version, "train", a.train_scenes)
    val = collect(model, a.dataroot, a.version, "val", a.scenes)
    print(f"frames: train {len(train['best'])}, val {len(val['best'])}")
    for name, d in (("train", train), ("val", val)):
        print(
            f"trained classifier, {name}: {_scores(d['chosen'], d)}; best mode L2 {float(d['l2'].min(1).values.mean()):.2f} m"
        )
    clf = copy.deepcopy(model.motion.plan_cls)
    for m in clf.modules():
        if isinstance(m, (torch.nn.Linear, torch.nn.LayerNorm)):
            m.reset_parameters()
    opt = torch.optim.Adam(clf.parameters(), lr=a.lr)
    for _ in range(a.steps):
        idx = torch.randint(len(train["best"]), (64,))
        loss = F.cross_entropy(clf(train["query"][idx]).squeeze(-1), train["best"][idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        for name, d in (("train", train), ("val", val)):
            print(
                f"offline fit ({a.steps} steps, lr {a.lr}), {name}: {_scores(clf(d['query']).squeeze(-1).argmax(1), d)}"
            )
    nearest = np.abs(val["speed"].numpy()[:, None] - train["speed"].numpy()[None]).argmin(axis=1)
    print(
        f"mode of the nearest-speed train frame, val: {_scores(train['best'][torch.as_tensor(nearest)], val)}"
    )


if __name__ == "__main__":
    main()
