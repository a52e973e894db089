"""Where a sim-small training step spends its time: the profile that throughput work starts from.

For each (ablation, stage, batch size) it runs ``--warmup`` steps and then times ``--steps``
steady-state steps of the real training step (`train.loop`'s: frames from `SceneDataset`, `collate`,
forward, `model.loss`, backward, gradient clipping, AdamW), one intra-op thread, on simulated data
(a small data root simulated and extended into a temp folder, or ``--dataroot`` with a permanence
version; a batch of B needs B training scenes, one stream each). Reported per configuration:

- wall per step (the median and the fastest of the timed steps) and samples per second (per core:
  one thread), with glibc's malloc tuned as `train` tunes it (`core.allocator`) unless
  ``--default-allocator``;
- the split into data (frames + collate), forward (per top-level module, by forward hooks), loss
  (of which Hungarian matching: the `losses.match` calls), backward and optimizer;
- the model's FLOPs per sample (forward + backward, `torch.utils.flop_counter.FlopCounterMode` on a
  steady-state step) and the achieved fraction of this CPU's fp32 peak (one core: frequency from
  ``/proc/cpuinfo`` x 32 FLOP/cycle for two 256-bit FMA units; pass ``--peak-gflops`` to override);
- with ``--profile``, the top operators of one step by self CPU time (`torch.profiler`).

Usage: ``python benchmarks/bench_train.py [--dataroot D] [--ablations baseline beyondsight]
[--batch 2 8] [--steps 8] [--warmup 3] [--profile] [--default-allocator]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch import nn

import beyondsight.model.beyondsight as bs_module
from beyondsight.demo import DEMO_OVERRIDES
from beyondsight.model import build_model
from beyondsight.train.dataset import SceneDataset
from beyondsight.train.loop import (
    ABLATIONS,
    collate,
    model_overrides,
    param_groups,
    stream_schedule,
    with_assignment,
)

try:
    from beyondsight.train.loop import adamw
except ImportError:  # commits before the fused optimizer: the "before" side of a before / after run

    def adamw(model: nn.Module, lr: float, mult: float, wd: float) -> torch.optim.AdamW:
        return torch.optim.AdamW(param_groups(model, lr, mult, wd), lr=lr, weight_decay=wd)


try:
    from beyondsight.core.allocator import keep_freed_memory
except ImportError:  # commits before the allocator tuning: glibc's defaults, as they trained

    def keep_freed_memory() -> bool:
        return False


VERSION = "v1.0-sim-permanence"


def cpu_name_and_mhz() -> tuple[str, float]:
    name, mhz = platform.processor() or platform.machine(), 0.0
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
            elif line.startswith("cpu MHz") and not mhz:
                mhz = float(line.split(":", 1)[1])
    return name, mhz


def make_data(root: Path) -> Path:
    from beyondsight.permanence.extend import extend
    from beyondsight.sim.simulate import SimConfig, simulate

    # 11 scenes: 8 training scenes, one stream each for batches up to 8
    simulate(root, scenes=11, seed=0, config=SimConfig(n_keyframes=12), workers=1)
    extend(root, "v1.0-sim", workers=1)
    return root


class Timers:
    """Wall seconds per named part, accumulated over the timed steps."""

    def __init__(self) -> None:
        self.t: dict[str, float] = defaultdict(float)
        self.on = False

    @contextlib.contextmanager
    def part(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            if self.on:
                self.t[name] += time.perf_counter() - t0


def hook_modules(model: nn.Module, timers: Timers) -> None:
    """Forward wall time of every top-level module, by hooks."""
    for name, mod in model.named_children():
        start: dict[str, float] = {}

        def pre(_m, _a, name=name, start=start):
            start[name] = time.perf_counter()

        def post(_m, _a, _o, name=name, start=start):
            if timers.on:
                timers.t[f"forward: {name}"] += time.perf_counter() - start[name]

        mod.register_forward_pre_hook(pre)
        mod.register_forward_hook(post)


def run(
    ds: SceneDataset, ablation: str, stage: int, batch: int, steps: int, warmup: int, profile: bool
) -> dict:
    torch.manual_seed(0)
    model = build_model("sim-small", **(ABLATIONS[ablation] | model_overrides(DEMO_OVERRIDES)))
    model.train()
    opt = adamw(model, 4e-4, 0.5, 1e-3)
    timers = Timers()
    hook_modules(model, timers)
    original_match = bs_module.match

    def timed_match(*a, **k):
        with timers.part("loss: matching"):
            return original_match(*a, **k)

    bs_module.match = timed_match
    if batch > len(ds.scene_lengths()):
        raise SystemExit(
            f"batch {batch} needs at least {batch} training scenes (one stream each), the data root "
            f"has {len(ds.scene_lengths())}: pass a larger --dataroot"
        )
    schedule = stream_schedule(ds.scene_lengths(), batch, 0, 0)
    temporal = None
    flops = None
    top = ""
    step_times: list[float] = []
    try:
        for i in range(warmup + steps + (1 if profile else 0)):
            timers.on = warmup <= i < warmup + steps  # the profiled step (last) is not timed
            t0 = time.perf_counter()
            with timers.part("data"):
                frames = [ds.frame(si, k) for si, k in schedule[i % len(schedule)]]
                if temporal is None:
                    for f in frames:
                        f.scene_start = True
                b = collate(frames, torch.device("cpu"))
            counter = None
            if i == warmup - 1:
                from torch.utils.flop_counter import FlopCounterMode

                counter = FlopCounterMode(display=False)
            prof = None
            if profile and i == warmup + steps:
                prof = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU])
            with counter or contextlib.nullcontext(), prof or contextlib.nullcontext():
                with timers.part("forward"):
                    outputs, temporal = model(b, temporal, stage=stage)
                with timers.part("loss"):
                    losses = model.loss(outputs, b, stage)
                temporal = with_assignment(temporal, outputs.posterior_gt_ids)
                opt.zero_grad(set_to_none=True)
                with timers.part("backward"):
                    losses["total"].backward()
                with timers.part("optimizer"):
                    nn.utils.clip_grad_norm_(model.parameters(), 25.0)
                    opt.step()
            if counter is not None:
                flops = counter.get_total_flops()
            if prof is not None:
                top = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
            if timers.on:
                step_times.append(time.perf_counter() - t0)
                timers.t["step"] += step_times[-1]
    finally:
        bs_module.match = original_match
    median = sorted(step_times)[len(step_times) // 2]
    return {"timers": dict(timers.t), "flops": flops, "top": top, "steps": steps, "median": median,
            "min": min(step_times)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--dataroot", default=None, help=f"a data root with {VERSION} (default: simulate a small one)"
    )
    ap.add_argument("--ablations", nargs="+", default=["baseline", "beyondsight"])
    ap.add_argument("--stages", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--batch", nargs="+", type=int, default=[2, 8])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="print the top operators of one step")
    ap.add_argument(
        "--default-allocator",
        action="store_true",
        help="leave glibc's malloc as it is (training tunes it: core.allocator)",
    )
    ap.add_argument(
        "--peak-gflops", type=float, default=None, help="one core's fp32 peak (default: MHz x 32)"
    )
    args = ap.parse_args()
    if args.warmup < 1:
        ap.error("--warmup must be at least 1 (the FLOPs are counted on the last warm-up step)")
    torch.set_num_threads(1)
    tuned = False if args.default_allocator else keep_freed_memory()
    cpu, mhz = cpu_name_and_mhz()
    peak = args.peak_gflops or (mhz * 32 / 1000 if mhz else None)
    peak_text = f"{peak:.0f} GFLOP/s" if peak else "unknown"
    print(f"machine: {cpu}, {os.cpu_count()} cores, one thread, torch {torch.__version__}; "
          f"fp32 peak per core {peak_text} ({mhz:.0f} MHz x 32 FLOP/cycle); malloc "
          f"{'tuned (core.allocator)' if tuned else 'as glibc ships it'}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.dataroot) if args.dataroot else make_data(Path(tmp) / "data")
        for ablation in args.ablations:
            aware = ABLATIONS[ablation]["temporal_prior"] or ABLATIONS[ablation]["posterior_fusion"]
            model_cfg = build_model(
                "sim-small", **(ABLATIONS[ablation] | model_overrides(DEMO_OVERRIDES))
            ).cfg
            ds = SceneDataset(root, VERSION, "train", model_cfg.point_cloud_range, observability_aware=aware)
            for stage in args.stages:
                for batch in args.batch:
                    r = run(ds, ablation, stage, batch, args.steps, args.warmup, args.profile)
                    t, n = r["timers"], r["steps"]
                    step = r["median"]  # robust to a stray slow step
                    per_sample = r["flops"] / batch if r["flops"] else None
                    achieved = (r["flops"] / step / 1e9) if r["flops"] else None
                    print(f"\n## {ablation}, stage {stage}, batch {batch}: {step:.3f} s/step (median; "
                          f"mean {t['step'] / n:.3f}, min {r['min']:.3f}), {batch / step:.2f} samples/s per core")  # fmt: skip
                    if per_sample:
                        frac = f", {achieved / peak:.1%} of peak" if peak else ""
                        print(f"model FLOPs {per_sample / 1e9:.2f} GFLOP/sample (forward + backward); achieved "
                              f"{achieved:.1f} GFLOP/s{frac}")  # fmt: skip
                    print("| part | s/step | share |\n|---|---:|---:|")
                    for name in sorted(t, key=lambda k: -t[k]):
                        if name != "step":
                            print(f"| {name} | {t[name] / n:.4f} | {t[name] / t['step']:.1%} |")
                    if r["top"]:
                        print(r["top"])


if __name__ == "__main__":
    main()
