"""Two-stage training of BeyondSight / SparseDrive on a version, streamed in time order.

Protocol (paper, "Implementation Details" and supplementary "Training"; SparseDrive): stage 1 trains
perception (detection decoders; motion/planning head skipped), stage 2 all heads. AdamW, weight
decay 1e-3, learning rates 4e-4 / 3e-4, encoder ("backbone") multipliers 0.5 / 0.1, cosine schedule
after a linear warm-up of 500 iterations (scaled down to 10 % of a stage for short runs), gradient
clipping at norm 25, mixed precision on a GPU. Samples are streamed: B streams each walk one scene
in time order (the temporal state of the model is carried from frame to frame, reset at a new
scene), as SparseDrive's sequential sampler does.

Checkpoints are written atomically (temp file + rename) every ``checkpoint_every`` steps and at
the end of each stage; ``resume=True`` continues from the last one at the same step count. The
end of stage 1 is also kept as ``stage1.pt`` (fp16, no optimizer): copied to ``checkpoint.pt`` it
lets another stage-2 schedule start without repeating stage 1.
Multi-GPU / multi-node: run under ``torchrun``; scenes are split whole across ranks and the model
is wrapped in DistributedDataParallel.
"""

from __future__ import annotations

import math
import os
import random
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..core.ablations import ABLATIONS
from ..core.errors import BeyondSightError
from ..core.io import write_json_atomic, write_text_atomic
from ..model.anchors import kmeans_anchors, kmeans_trajectories
from ..model.beyondsight import build_model
from ..model.instance_bank import with_assignment
from .augment import SceneAug, augment_frame, draw_scene_aug
from .checkpoints import (
    export_checkpoint,
    load_model,
    load_payload,
    model_config_dict,
    model_overrides,
    save_atomic,
    save_stage1_snapshot,
    weights_digest,
)
from .config import TrainConfig
from .dataset import SceneDataset
from .distributed import (
    agree_max,
    check_in_step,
    init_distributed,
    resolve_device,
    resume_step,
    split_scenes,
)
from .streams import collate, stream_schedule

#: re-exported: the training API in one place
__all__ = [
    "ABLATIONS",
    "TrainConfig",
    "collate",
    "export_checkpoint",
    "load_model",
    "load_payload",
    "model_overrides",
    "resolve_device",
    "split_scenes",
    "stream_schedule",
    "train",
    "weights_digest",
]


def _anchors(ds: SceneDataset, model: nn.Module, seed: int) -> None:
    """k-means anchors from the training GT: boxes, per-class motion modes, per-command plans."""
    cfg = model.cfg
    boxes, trajs, plans = [], {c: [] for c in range(cfg.num_classes)}, {c: [] for c in range(3)}
    for si, n in enumerate(ds.scene_lengths()):
        for k in range(0, n, 2):
            f = ds.frame(si, k, sensors=False)
            boxes.append(f.boxes)
            full = f.future_mask.all(axis=1)
            c, s = np.cos(f.boxes[:, 6]), np.sin(f.boxes[:, 6])
            rel = f.future - f.boxes[:, None, :2]
            agent = np.stack([c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1],
                              -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], -1)  # fmt: skip
            for j in np.flatnonzero(full):
                trajs[int(f.labels[j])].append(agent[j])
            if f.ego_future_mask.all():
                plans[f.command].append(f.ego_future)
    all_boxes = torch.as_tensor(np.concatenate(boxes)) if boxes else torch.zeros(0, 9)
    det = kmeans_anchors(all_boxes, cfg.num_anchors, seed=seed) if len(all_boxes) else None
    zero_m = torch.zeros(cfg.fut_mode, cfg.fut_ts, 2)
    motion = torch.stack([
        kmeans_trajectories(torch.as_tensor(np.array(trajs[c])), cfg.fut_mode, seed=seed) if trajs[c] else zero_m
        for c in range(cfg.num_classes)
    ])  # fmt: skip
    straight = torch.zeros(cfg.ego_fut_mode, cfg.ego_fut_ts, 2)
    straight[..., 0] = (
        torch.linspace(1, 6, cfg.ego_fut_ts)[None] * torch.linspace(0.5, 2.0, cfg.ego_fut_mode)[:, None]
    )
    plan = torch.stack([
        kmeans_trajectories(torch.as_tensor(np.array(plans[c])), cfg.ego_fut_mode, seed=seed) if plans[c] else straight
        for c in range(3)
    ])  # fmt: skip
    model.set_anchors(det, motion, plan)


def camera_input_size(model_cfg) -> tuple[int, int] | None:
    """(H, W) of the camera images a model reads, or None for a LiDAR model."""
    return tuple(model_cfg.camera.image_size) if model_cfg.input == "camera" else None


def lidar_sweeps(model_cfg) -> int:
    """LiDAR sweeps per keyframe a model reads (1 for a camera model)."""
    return model_cfg.bev.lidar_sweeps if model_cfg.input == "lidar" and model_cfg.bev is not None else 1


def observability_aware_targets(switches: dict) -> bool:
    """Whether an ablation's targets tell observable from unobservable boxes (`SceneDataset`): the
    rows with a temporal prior or a posterior fusion, whose losses read that flag."""
    return bool(switches["temporal_prior"] or switches["posterior_fusion"])


def dataset_for(
    model_cfg, dataroot: str | os.PathLike[str], version: str, split: str, observability_aware: bool
) -> SceneDataset:
    """The split with a model's inputs, the same for `train`, `predict` and the probes: its
    point-cloud range, camera size and LiDAR sweeps; ``observability_aware`` targets (`SceneDataset`)."""
    return SceneDataset(dataroot, version, split, model_cfg.point_cloud_range, observability_aware=observability_aware,
                        image_size=camera_input_size(model_cfg), lidar_sweeps=lidar_sweeps(model_cfg))  # fmt: skip


def _image_aug(ds: SceneDataset, seed: int, epoch: int, scene: int):
    """The camera augmentation of one scene in one epoch: one draw for the whole stream, so the
    frames of a sequence agree (SparseDrive); None for LiDAR input."""
    if ds.image_size is None:
        return None
    from .cameras import draw_image_aug

    return draw_image_aug(np.random.default_rng([seed, epoch, scene]))


def _scene_aug(seed: int, epoch: int, scene: int) -> SceneAug:
    """The 3D augmentation of one scene in one epoch: one draw for the whole stream."""
    return draw_scene_aug(np.random.default_rng([seed, epoch, scene, 1]))


def param_groups(model: nn.Module, lr: float, mult: float, wd: float) -> list[dict]:
    enc, rest = [], []
    for name, p in model.named_parameters():
        (enc if name.startswith("encoder.") else rest).append(p)
    return [{"params": enc, "lr": lr * mult, "base_lr": lr * mult}, {"params": rest, "lr": lr, "base_lr": lr}]


def adamw(model: nn.Module, lr: float, mult: float, wd: float) -> torch.optim.AdamW:
    """AdamW over `param_groups`, fused: one kernel for all parameters instead of a Python loop over
    them (on 2 CPU cores 17 vs 65 ms a step for sim-small's 4.2 M parameters; the same update to
    float rounding, tests/train)."""
    return torch.optim.AdamW(param_groups(model, lr, mult, wd), lr=lr, weight_decay=wd, fused=True)


def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def _check_schedule(cfg: TrainConfig) -> None:
    """A non-positive epoch count or step cap would otherwise train one step without saying so."""
    for name in ("stage1_epochs", "stage2_epochs", "lr_stage1", "lr_stage2"):
        if not getattr(cfg, name) > 0:
            raise BeyondSightError(f"train config: {name} must be positive, got {getattr(cfg, name)}")
    if not cfg.grad_clip > 0 or not cfg.weight_decay >= 0 or cfg.warmup_iters < 0:
        raise BeyondSightError(
            f"train config: grad_clip must be positive, weight_decay and warmup_iters not negative "
            f"(got {cfg.grad_clip}, {cfg.weight_decay}, {cfg.warmup_iters})"
        )
    for name in ("backbone_mult_stage1", "backbone_mult_stage2"):
        if not getattr(cfg, name) >= 0:
            raise BeyondSightError(f"train config: {name} must not be negative, got {getattr(cfg, name)}")
    for name in ("batch_size", "max_steps", "checkpoint_every", "threads"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise BeyondSightError(f"train config: {name} must be at least 1, got {value}")


#: model fields that only stage 2 reads (the planner's inputs): a checkpoint at the start of stage 2,
#: such as a stage-1 snapshot, can go on with other values of these, since stage 1 never used them
STAGE2_ONLY_OVERRIDES = frozenset({"ego_odometry", "plan_from_odometry"})


def _check_resume(payload: dict, cfg: TrainConfig, path: Path) -> None:
    """A checkpoint of another model cannot continue this run; say so before loading weights."""
    old = payload["config"]
    for key in ("preset", "ablation", "model_overrides"):
        before, now = old.get(key), getattr(cfg, key)
        if before == now or (key == "model_overrides" and _another_stage2(payload, before, now)):
            continue
        raise BeyondSightError(
            f"{path}: field 'config.{key}': {before!r} does not match this run's "
            f"{now!r}; use another --work-dir or the same settings to resume"
        )


def _stage_steps(epochs: float, max_steps: int | None, steps_per_epoch: int) -> int:
    """The steps of one stage: its epochs on this run's epoch length, capped by ``max_steps``."""
    total = max(1, round(epochs * steps_per_epoch))
    return total if max_steps is None else min(total, max_steps)


def _longer_stage1(payload: dict, cfg: TrainConfig, steps_per_epoch: int) -> int | None:
    """The step at which stage 1 goes on when a checkpoint written at its end (stage 2, step 0; a
    stage-1 snapshot) resumes with more stage-1 epochs than it was trained for; None otherwise.

    Stage 1 then follows the longer schedule's cosine from where the shorter one ended, so its
    learning rate rises again to the longer schedule's value at that step; the optimizer's moments
    start afresh, as the end-of-stage checkpoint keeps none."""
    old = payload.get("config", {})
    at_end = (payload.get("stage"), payload.get("step")) == (2, 0)
    if not at_end or not cfg.stage1_epochs > old.get("stage1_epochs", 0):
        return None
    old_epoch = payload.get("steps_per_epoch") or steps_per_epoch
    trained = _stage_steps(old["stage1_epochs"], old.get("max_steps"), old_epoch)
    done = round(trained * steps_per_epoch / old_epoch)
    return done if done < _stage_steps(cfg.stage1_epochs, cfg.max_steps, steps_per_epoch) else None


def _another_stage2(payload: dict, before: object, now: dict) -> bool:
    """Whether a checkpoint at step 0 of stage 2 differs from this run's overrides only in
    `STAGE2_ONLY_OVERRIDES`: the same stage-1 weights, another stage 2."""
    if (payload.get("stage"), payload.get("step")) != (2, 0) or not isinstance(before, dict):
        return False
    differ = {k for k in before.keys() | now.keys() if before.get(k) != now.get(k)}
    return differ <= STAGE2_ONLY_OVERRIDES


LOG_FIELDS = ("stage", "step", "lr", "loss", "grad_norm")


def write_train_log(history: list[dict], path: Path) -> Path:
    """The loss history as CSV, one row per step (atomic: temp file + rename); the columns are the
    fixed ones and then every loss term in order of first appearance."""
    import csv
    import io

    extra: dict[str, None] = {}
    for rec in history:
        extra.update(dict.fromkeys(k for k in rec if k not in LOG_FIELDS))
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=[*LOG_FIELDS, *extra], restval="")
    w.writeheader()
    w.writerows(history)
    return write_text_atomic(path, text.getvalue())


def _tensorboard(work: Path):
    """A TensorBoard writer when the ``tensorboard`` package is installed, else None."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except (ImportError, RuntimeError):
        return None
    return SummaryWriter(str(work / "tensorboard"))


def train(
    dataroot: str | os.PathLike[str],
    version: str,
    work_dir: str | os.PathLike[str],
    cfg: TrainConfig | None = None,
    resume: bool = False,
    progress: bool = False,
    log=None,
) -> Path:
    """Train a model; returns the path of the final checkpoint ``WORK_DIR/model.pt``.

    Under ``torchrun`` (``WORLD_SIZE`` > 1) it trains data-parallel: NCCL on CUDA, gloo on the CPU;
    whole scenes per rank, the same number of steps on every rank, only rank 0 writes.
    """
    from ..core.allocator import keep_freed_memory
    from ..core.progress import progress_bar
    from ..model.config import preset as model_config

    cfg = cfg or TrainConfig()
    if cfg.ablation not in ABLATIONS:
        raise BeyondSightError(f"unknown ablation {cfg.ablation!r} (choose from {', '.join(ABLATIONS)})")
    _check_schedule(cfg)
    switches = ABLATIONS[cfg.ablation]
    model_kwargs = switches | model_overrides(cfg.model_overrides, cfg.preset)
    model_config(cfg.preset, **model_kwargs)  # bad names and types fail here, before any work
    if cfg.pretrained and not Path(cfg.pretrained).is_file():
        raise BeyondSightError(f"--pretrained {cfg.pretrained}: no such file")
    local_rank = int(os.environ.get("LOCAL_RANK", 0))
    device = resolve_device(cfg.device, local_rank)
    work = Path(work_dir)
    dist = init_distributed(device)
    rank, world = (torch.distributed.get_rank(), torch.distributed.get_world_size()) if dist else (0, 1)
    say = (log or (lambda *_: None)) if rank == 0 else (lambda *_: None)
    if rank == 0:
        work.mkdir(parents=True, exist_ok=True)
    # one intra-op thread on CPU unless told otherwise: this model's many small ops spend more time
    # in OpenMP hand-offs than in arithmetic with more threads (benchmarks/README.md); use more cores
    # with more processes (torchrun) or trainings side by side
    torch.set_num_threads(cfg.threads or (torch.get_num_threads() if device.type == "cuda" else 1))
    keep_freed_memory()  # no page faults on every step's large tensors (core.allocator)
    torch.manual_seed(cfg.seed)  # the same initial weights and anchors on every rank
    random.seed(cfg.seed)

    model = build_model(cfg.preset, **model_kwargs)
    ds = dataset_for(model.cfg, dataroot, version, cfg.split, observability_aware_targets(switches))
    if not ds.scenes:
        raise BeyondSightError(f"{version} split {cfg.split!r} has no scenes")
    lengths = ds.scene_lengths()
    if len(lengths) < world:
        raise BeyondSightError(f"{version} split {cfg.split!r}: {len(lengths)} scenes for {world} ranks")
    ckpt_path = work / "checkpoint.pt"
    state_payload = load_payload(ckpt_path) if resume and ckpt_path.exists() else None
    if state_payload is not None:
        _check_resume(state_payload, cfg, ckpt_path)
    else:
        _anchors(ds, model, cfg.seed)
        if cfg.pretrained:
            from ..model.pretrained import load_pretrained_backbone

            say(
                f"loaded {load_pretrained_backbone(model, cfg.pretrained)} backbone tensors from {cfg.pretrained}"
            )
    model.to(device)
    # stage 1 leaves the motion head unused, so DDP must tolerate unused parameters
    ddp = (
        nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True
        )
        if dist
        else None
    )
    torch.manual_seed(cfg.seed + 1_000 * rank)  # per-rank randomness from here on
    if rank == 0:
        write_json_atomic(work / "train_config.json",
                          asdict(cfg) | {"dataroot": str(dataroot), "version": version, "world_size": world},
                          indent=1)  # fmt: skip

    mine = split_scenes(lengths, world)[rank]
    local_lengths = [lengths[i] for i in mine]
    steps_per_epoch = agree_max(len(stream_schedule(local_lengths, cfg.batch_size, cfg.seed, 0)), dist)
    use_amp = cfg.amp and device.type == "cuda"
    history: list[dict] = []
    start_stage, start_step = 1, 0
    if state_payload is not None:
        model.load_state_dict(state_payload["model"])
        start_stage = state_payload["stage"]
        start_step = resume_step(state_payload, steps_per_epoch, say)
        longer = _longer_stage1(state_payload, cfg, steps_per_epoch)
        if longer is not None:
            start_stage, start_step = 1, longer
            say(f"stage 1 of {cfg.stage1_epochs:g} epochs goes on from the end of the checkpoint's "
                f"{state_payload['config']['stage1_epochs']:g}")  # fmt: skip
        history = state_payload.get("history", [])
        say(f"resuming stage {start_stage} at step {start_step}")
    board = _tensorboard(work) if rank == 0 else None

    # what every checkpoint records of the run besides weights and position
    run_record = {"config": asdict(cfg), "world_size": world, "steps_per_epoch": steps_per_epoch}

    def save(payload: dict) -> None:
        save_atomic(ckpt_path, payload | run_record | {"history": history})
        write_train_log(history, work / "train_log.csv")

    t_start = time.perf_counter()
    for stage in (1, 2):
        if stage < start_stage:
            continue
        epochs = cfg.stage1_epochs if stage == 1 else cfg.stage2_epochs
        total = _stage_steps(epochs, cfg.max_steps, steps_per_epoch)
        lr = cfg.lr_stage1 if stage == 1 else cfg.lr_stage2
        mult = cfg.backbone_mult_stage1 if stage == 1 else cfg.backbone_mult_stage2
        opt = adamw(model, lr, mult, cfg.weight_decay)
        scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
        warmup = min(cfg.warmup_iters, max(1, total // 10))
        step = start_step if stage == start_stage else 0
        if state_payload is not None and stage == start_stage and "optimizer" in state_payload:
            opt.load_state_dict(state_payload["optimizer"])
        bar = progress_bar(
            total, f"train {cfg.ablation} stage {stage}", "step", progress and not rank, initial=step
        )
        temporal = None
        epoch = step // steps_per_epoch
        schedule = stream_schedule(local_lengths, cfg.batch_size, cfg.seed, epoch, steps_per_epoch)
        pos = step % steps_per_epoch
        t_stage = time.perf_counter()
        while step < total:
            if pos >= len(schedule):
                epoch += 1
                schedule = stream_schedule(local_lengths, cfg.batch_size, cfg.seed, epoch, steps_per_epoch)
                pos = 0
            frames = [
                ds.frame(mine[si], k, _image_aug(ds, cfg.seed, epoch, mine[si])) for si, k in schedule[pos]
            ]
            if cfg.augment and stage == 1 and ds.image_size is None:
                frames = [augment_frame(f, _scene_aug(cfg.seed, epoch, mine[si]))
                          for f, (si, _) in zip(frames, schedule[pos], strict=True)]  # fmt: skip
            if temporal is None:  # (re)start: every stream begins a fresh temporal state
                for f in frames:
                    f.scene_start = True
            batch = collate(frames, device)
            factor = _lr_factor(step, total, warmup)
            for g in opt.param_groups:
                g["lr"] = g["base_lr"] * factor
            with torch.autocast(device.type, enabled=use_amp):
                outputs, temporal = (ddp or model)(batch, temporal, stage=stage)
                losses = model.loss(outputs, batch, stage)
            temporal = with_assignment(temporal, outputs.posterior_gt_ids)
            opt.zero_grad(set_to_none=True)
            scaler.scale(losses["total"]).backward()
            scaler.unscale_(opt)
            grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
            scaler.step(opt)
            scaler.update()
            step += 1
            pos += 1
            rec = {"stage": stage, "step": step, "lr": lr * factor, "loss": float(losses["total"].detach()),
                   "grad_norm": grad_norm}  # fmt: skip
            rec.update({k: float(v.detach()) for k, v in losses.items() if k != "total"})
            history.append(rec)
            if board is not None:
                for key, value in rec.items():
                    if key not in ("stage", "step"):
                        board.add_scalar(f"stage{stage}/{key}", value, step)
            bar.set_postfix(loss=f"{rec['loss']:.3f}")
            bar.update()
            if rank == 0 and (step % cfg.checkpoint_every == 0 or step == total):
                save(
                    {"model": model.state_dict(), "optimizer": opt.state_dict(), "stage": stage, "step": step}
                )
        bar.close()
        dt = time.perf_counter() - t_stage
        done = step - (start_step if stage == start_stage else 0)
        say(f"stage {stage}: {done} steps in {dt:.1f} s ({dt / max(done, 1):.3f} s/step, "
            f"{steps_per_epoch} steps/epoch on {world} rank(s))")  # fmt: skip
        if rank == 0:
            state = model.state_dict()
            save({"model": state, "stage": stage + 1, "step": 0})
            if stage == 1:
                save_stage1_snapshot(work / "stage1.pt", state, run_record)
        state_payload = None
        start_step = 0
    if board is not None:
        board.close()
    final = work / "model.pt"
    digests = check_in_step(model) if dist else [weights_digest(model.state_dict())]
    if rank == 0:
        save_atomic(final, {"model": model.state_dict(), "config": asdict(cfg), "model_config": model_config_dict(model),
                      "history": history, "seconds": time.perf_counter() - t_start,
                      "steps_per_epoch": steps_per_epoch, "world_size": world,
                      "rank_digests": digests})  # fmt: skip
    if dist:
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
    return final
