"""Data-parallel training that a cluster can trust: the device from ``--device``, whole scenes per
rank balanced by frames, the same number of steps on every rank, and the ranks' weights checked equal."""

from __future__ import annotations

import os

import torch
from torch import nn

from ..core.errors import BeyondSightError
from .checkpoints import weights_digest


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``--device`` as a torch device: ``auto`` is CUDA where there is one; under ``torchrun`` a CUDA
    device is ``cuda:LOCAL_RANK``. A CUDA device without CUDA, or a name torch does not know, is a
    one-line `BeyondSightError` before any work."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise BeyondSightError(f"--device {name!r}: not a device (use auto, cpu or cuda[:N])") from None
    if device.type not in ("cpu", "cuda"):
        raise BeyondSightError(f"--device {name!r}: only cpu and cuda are supported")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is a CPU build" if torch.version.cuda is None else "no CUDA device is visible"
            raise BeyondSightError(f"--device {name!r}: {why}; use --device cpu")
        index = local_rank if device.index is None else device.index
        if index >= torch.cuda.device_count():
            raise BeyondSightError(f"--device {name!r}: only {torch.cuda.device_count()} CUDA device(s)")
        device = torch.device("cuda", index)
    return device


def split_scenes(lengths: list[int], world: int) -> list[list[int]]:
    """Whole scenes per rank, balanced by frame count (longest first to the lightest rank), each
    rank's list in scene order; deterministic, so every rank computes the same split."""
    ranks: list[list[int]] = [[] for _ in range(world)]
    load = [0] * world
    for i in sorted(range(len(lengths)), key=lambda i: (-lengths[i], i)):
        r = min(range(world), key=lambda r: (load[r], r))
        ranks[r].append(i)
        load[r] += lengths[i]
    return [sorted(r) for r in ranks]


def world_size() -> int:
    d = torch.distributed
    return d.get_world_size() if d.is_available() and d.is_initialized() else 1


def resume_step(payload: dict, steps_per_epoch: int, say) -> int:
    """The step to continue from, at the same fraction of the epoch when the checkpoint was written
    with another number of ranks (its steps were per rank, so their length differs)."""
    step = int(payload["step"])
    old = payload.get("steps_per_epoch")
    if old and old != steps_per_epoch and step:
        new = round(step * steps_per_epoch / old)
        say(f"resume: {payload.get('world_size', 1)} -> {world_size()} ranks, step {step} of {old}/epoch "
            f"-> {new} of {steps_per_epoch}/epoch")  # fmt: skip
        return new
    return step


def agree_max(value: int, dist: bool) -> int:
    """The largest of every rank's ``value`` (the value itself in one process)."""
    if not dist:
        return value
    t = torch.tensor([value], dtype=torch.long)
    if torch.distributed.get_backend() == "nccl":
        t = t.cuda()
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return int(t.item())


def check_in_step(model: nn.Module) -> list[str]:
    """Every rank's weights digest (recorded in ``model.pt``), after averaging the floating-point
    buffers (BatchNorm running statistics: DDP hands rank 0's to every rank at the start of a
    forward, so after the last one they differ). DDP keeps the parameters equal; a rank whose
    parameters drifted (a bug, not bad luck) is an error."""
    world = torch.distributed.get_world_size()
    with torch.no_grad():
        for buf in model.buffers():
            if buf.is_floating_point():
                torch.distributed.all_reduce(buf)
                buf /= world
    digests: list[str | None] = [None] * torch.distributed.get_world_size()
    torch.distributed.all_gather_object(digests, weights_digest(model.state_dict()))
    if len(set(digests)) != 1:
        raise RuntimeError(f"distributed training: the ranks' weights differ ({digests})")
    return [str(d) for d in digests]


def init_distributed(device: torch.device) -> bool:
    """Join the process group ``torchrun`` set up (NCCL for CUDA, gloo for the CPU); False alone."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return True
