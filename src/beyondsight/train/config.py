"""What `train` does, as one record: every field is stored in the checkpoint and ``train_config.json``.

A module of its own, free of torch, so that the command line can show the defaults in ``--help``
without loading the model code.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class TrainConfig:
    """What `train` does; every field is recorded in the checkpoint and ``train_config.json``."""

    preset: str = "sim-small"
    ablation: str = "beyondsight"
    split: str = "train"
    batch_size: int = 2
    stage1_epochs: float = 6.0
    stage2_epochs: float = 2.0
    max_steps: int | None = None  # caps each stage (for smoke runs and tests)
    lr_stage1: float = 4e-4
    lr_stage2: float = 3e-4
    backbone_mult_stage1: float = 0.5
    backbone_mult_stage2: float = 0.1
    weight_decay: float = 1e-3
    warmup_iters: int = 500
    grad_clip: float = 25.0
    seed: int = 0
    checkpoint_every: int = 200
    device: str = "auto"
    amp: bool = True
    threads: int | None = None
    model_overrides: dict = field(default_factory=dict)
    #: scene-consistent 3D augmentation of stage 1 (`augment`: yaw, mirror, scale; LiDAR input)
    augment: bool = False
    #: ImageNet / SparseDrive weights for a camera model's ResNet (`model.pretrained`); not read on resume.
    pretrained: str | None = None
