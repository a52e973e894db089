"""Model size and speed: BeyondSight vs its SparseDrive baseline, side by side in one run.

For each preset the two models are built from the same seed; the table gives parameters (total and
what BeyondSight adds) and CPU inference latency of one sample at steady state (the second frame of
a stream, so that the Temporal Prior and Posterior Fusion decoders run): ``sim-small`` on one
LiDAR sweep (30k points), ``nuscenes-r50`` on one 6-camera sample at 704 x 256 with the real
(hand-written, randomly initialised) ResNet-50. Baseline and BeyondSight are timed interleaved,
``--repeats`` times each, and the medians of wall-clock and of process CPU time are reported, so
background load hits both alike (CPU time is the steadier figure on a shared machine); the order
alternates (ABBA). The last column is the wall time spent inside the two added decoders (forward
hooks) as a share of BeyondSight's forward: the added latency without the noise of two runs.
With ``--train`` it also times a ``sim-small`` stage-2 training step (forward, loss, backward, AdamW)
at batch 1 and 4.

Usage: ``python benchmarks/bench_model.py [--presets sim-small nuscenes-r50] [--repeats 5] [--train]
[--threads N]``; prints the machine and a table. Paper target (supplementary "Latency Analysis"):
under 5 % more parameters and latency than the baseline.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model import Batch, BeyondSightModel, build_model
from beyondsight.model.instance_bank import TemporalState


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"Python {platform.python_version()}, {platform.system()} {platform.machine()}"
    )


def lidar2img(image_size: tuple[int, int]) -> torch.Tensor:
    """(1, 6, 4, 4): six pinhole cameras 60 degrees apart at the ego origin."""
    h, w = image_size
    mats = []
    for i in range(6):
        yaw = torch.tensor(i * torch.pi / 3)
        c, s = torch.cos(yaw), torch.sin(yaw)
        ego_to_cam = torch.tensor([[s, -c, 0, 0], [0, 0, -1, 0], [c, s, 0, 0], [0, 0, 0, 1.0]])
        k = torch.tensor([[w / 2, 0, w / 2, 0], [0, w / 2, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        mats.append(k @ ego_to_cam)
    return torch.stack(mats)[None]


def sample(model: BeyondSightModel, batch_size: int, g: torch.Generator, targets: bool = False) -> Batch:
    cfg = model.cfg
    b = batch_size
    kwargs: dict[str, object] = {}
    if cfg.input == "lidar":
        pts = []
        for _ in range(b):
            xy = torch.randn(30_000, 2, generator=g) * 20
            rest = torch.rand(30_000, 3, generator=g) * torch.tensor([4.0, 255.0, 32.0]) - torch.tensor(
                [2.0, 0, 0]
            )
            pts.append(torch.cat([xy, rest], 1))
        kwargs["points"] = pts
    else:
        assert cfg.camera is not None
        kwargs["images"] = torch.randn(b, 6, 3, *cfg.camera.image_size, generator=g)
        kwargs["lidar2img"] = lidar2img(cfg.camera.image_size).expand(b, -1, -1, -1).clone()
    if targets:
        m = 20
        boxes = []
        for _ in range(b):
            bx = torch.zeros(m, 9)
            bx[:, :2] = torch.rand(m, 2, generator=g) * 80 - 40
            bx[:, 3:6] = torch.tensor([1.9, 4.5, 1.6])
            boxes.append(bx)
        kwargs.update(
            gt_boxes=boxes,
            gt_labels=[torch.randint(0, len(DETECTION_NAMES), (m,), generator=g) for _ in range(b)],
            gt_observable=[torch.rand(m, generator=g) < 0.8 for _ in range(b)],
            gt_future=[x[:, None, :2] + torch.randn(m, 12, 2, generator=g).cumsum(1) for x in boxes],
            gt_future_mask=[torch.ones(m, 12, dtype=torch.bool) for _ in range(b)],
            ego_future=torch.randn(b, 6, 2, generator=g).cumsum(1),
            ego_future_mask=torch.ones(b, 6, dtype=torch.bool),
        )
    return Batch(
        prev_to_cur=torch.eye(4).expand(b, 4, 4).clone(),
        dt=torch.full((b,), 0.5),
        scene_start=torch.zeros(b, dtype=torch.bool),
        ego_status=torch.zeros(b, 6),
        command=torch.full((b,), 2),
        **kwargs,
    )


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def bench_preset(name: str, repeats: int) -> dict[str, float]:
    models: dict[str, BeyondSightModel] = {}
    for kind, switches in (("baseline", {"baseline": True}), ("beyondsight", {})):
        torch.manual_seed(0)
        models[kind] = build_model(name, **switches).eval()
    g = torch.Generator().manual_seed(0)
    batch = sample(models["baseline"], 1, g)
    states: dict[str, TemporalState] = {}
    # wall time inside the decoders BeyondSight adds (prior, fusion), per forward
    spent: list[float] = []
    starts: dict[int, float] = {}
    for module in (models["beyondsight"].prior, models["beyondsight"].fusion):
        assert module is not None
        module.register_forward_pre_hook(lambda m, _: starts.__setitem__(id(m), time.perf_counter()))
        module.register_forward_hook(lambda m, _i, _o: spent.append(time.perf_counter() - starts[id(m)]))
    times: dict[str, list[float]] = {k: [] for k in models}
    cpu: dict[str, list[float]] = {k: [] for k in models}
    with torch.no_grad():
        for kind, model in models.items():
            _, states[kind] = model(batch, None)  # first frame: builds the history (and warms up)
            model(batch, states[kind])
        added: list[float] = []
        for r in range(repeats):
            order = list(models) if r % 2 == 0 else list(models)[::-1]  # ABBA: no order effect
            for kind in order:
                model = models[kind]
                spent.clear()
                t0, c0 = time.perf_counter(), time.process_time()
                model(batch, states[kind])
                times[kind].append(time.perf_counter() - t0)
                cpu[kind].append(time.process_time() - c0)
                if kind == "beyondsight":
                    added.append(sum(spent) / times[kind][-1])
    base, full = models["baseline"], models["beyondsight"]
    return {
        "params_base": n_params(base),
        "params_full": n_params(full),
        "lat_base": statistics.median(times["baseline"]),
        "lat_full": statistics.median(times["beyondsight"]),
        "cpu_base": statistics.median(cpu["baseline"]),
        "cpu_full": statistics.median(cpu["beyondsight"]),
        "share": statistics.median(added),
    }


def bench_train(batch_size: int, repeats: int) -> float:
    torch.manual_seed(0)
    model = build_model("sim-small").train()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-4, weight_decay=1e-3)
    g = torch.Generator().manual_seed(0)
    batch = sample(model, batch_size, g, targets=True)
    state = None
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        out, state = model(batch, state)
        loss = model.loss(out, batch, stage=2)["total"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 25.0)
        opt.step()
        if i:  # the first step warms up
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["sim-small", "nuscenes-r50"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--train", action="store_true", help="also time sim-small training steps")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {machine()}")
    print(
        f"latency: batch 1, steady-state frame, median of {args.repeats}, interleaved; wall and process CPU time\n"
    )
    print(
        "| preset | params baseline | params BeyondSight | added "
        "| wall baseline (ms) | wall BeyondSight (ms) | added | CPU baseline (ms) | CPU BeyondSight (ms) | added "
        "| prior + fusion share of the forward |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in args.presets:
        r = bench_preset(name, args.repeats)
        dp = r["params_full"] / r["params_base"] - 1
        dl = r["lat_full"] / r["lat_base"] - 1
        dc = r["cpu_full"] / r["cpu_base"] - 1
        print(
            f"| {name} | {r['params_base'] / 1e6:.2f} M | {r['params_full'] / 1e6:.2f} M | {dp:+.1%} "
            f"| {r['lat_base'] * 1e3:.0f} | {r['lat_full'] * 1e3:.0f} | {dl:+.1%} "
            f"| {r['cpu_base'] * 1e3:.0f} | {r['cpu_full'] * 1e3:.0f} | {dc:+.1%} | {r['share']:.1%} |",
            flush=True,
        )
    if args.train:
        print("\n| sim-small training step (stage 2, BeyondSight) | batch | s / step |")
        print("|---|---:|---:|")
        for b in (1, 4):
            print(
                f"| forward + loss + backward + AdamW | {b} | {bench_train(b, args.repeats):.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
