"""ImageNet (or SparseDrive) weights for the camera model's ResNet-50, loaded by key mapping.

Every camera detector of the field starts from an ImageNet ResNet-50 (SparseDrive, and the paper,
too). Two sources are understood:

* a torchvision-format state dict (``torchvision.models.resnet50(weights="IMAGENET1K_V1")
  .state_dict()``, or the file ``resnet50-0676ba61.pth`` that torchvision downloads): keys
  ``conv1.weight``, ``bn1.*``, ``layer1.0.conv1.weight``, ... (``fc.*`` is dropped);
* a SparseDrive / mmdet checkpoint (``{"state_dict": {"img_backbone.conv1.weight": ...}}``): the
  ``img_backbone.`` entries, whose names below the prefix are torchvision's.

Files are loaded as plain tensors (``weights_only``), so a file cannot run code. A file whose keys or
shapes do not fit is a one-line error naming it and the first keys at fault.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from beyondsight.core.errors import BeyondSightError

#: the prefixes under which checkpoints keep a camera backbone (SparseDrive / mmdet, ours, DDP).
BACKBONE_PREFIXES: tuple[str, ...] = ("img_backbone.", "encoder.backbone.", "backbone.")


def _state_dict(payload: object) -> dict[str, torch.Tensor]:
    for key in ("state_dict", "model"):
        if isinstance(payload, dict) and isinstance(payload.get(key), dict):
            payload = payload[key]
            break
    if not isinstance(payload, dict) or not all(isinstance(v, torch.Tensor) for v in payload.values()):
        raise ValueError("not a state dict of tensors")
    return {k.removeprefix("module."): v for k, v in payload.items()}


def backbone_weights(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The ResNet weights of ``path`` under torchvision's key names (no ``fc``)."""
    path = Path(path)
    if not path.is_file():
        raise BeyondSightError(f"--pretrained {path}: no such file")
    try:
        state = _state_dict(torch.load(path, map_location="cpu", weights_only=True))
    except Exception as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise BeyondSightError(
            f"--pretrained {path}: not a state dict that loads as plain weights ({first})"
        ) from None
    for prefix in BACKBONE_PREFIXES:
        if any(k.startswith(prefix) for k in state):
            state = {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}
            break
    return {k.removeprefix("net."): v for k, v in state.items() if not k.startswith("fc.")}


def load_pretrained_backbone(model: nn.Module, path: str | os.PathLike[str]) -> int:
    """Copy the weights of ``path`` into ``model.encoder.backbone``; returns how many tensors."""
    encoder = getattr(model, "encoder", None)
    backbone = getattr(encoder, "backbone", None)
    if backbone is None or not hasattr(encoder, "neck"):
        raise BeyondSightError(
            f"--pretrained {path}: this model has no camera backbone (use a camera preset)"
        )
    source = backbone_weights(path)
    target = backbone.state_dict()
    names = {k.removeprefix("net."): k for k in target}
    missing = [k for k in names if k not in source and not k.endswith("num_batches_tracked")]
    wrong = [k for k in names if k in source and source[k].shape != target[names[k]].shape]
    if missing or wrong:
        what = (f"missing {', '.join(missing[:3])}" if missing else "") + (
            f"{'; ' if missing else ''}shape of {wrong[0]}: {tuple(source[wrong[0]].shape)} vs "
            f"{tuple(target[names[wrong[0]]].shape)}"
            if wrong
            else ""
        )
        raise BeyondSightError(
            f"--pretrained {path}: does not fit the model's ResNet ({len(missing)} keys missing, "
            f"{len(wrong)} of another shape: {what})"
        )
    mapped = {names[k]: source[k].to(target[names[k]].dtype) for k in names if k in source}
    backbone.load_state_dict(mapped, strict=False)
    return len(mapped)
