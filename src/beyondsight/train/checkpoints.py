"""Checkpoints: written atomically, read back as plain data (``weights_only``, so a file cannot run
code), a model rebuilt from one, and the compact fp16 copy that is committed."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from ..core.ablations import ABLATIONS
from ..core.errors import BeyondSightError
from ..core.io import write_json_atomic
from ..model.beyondsight import build_model


def model_overrides(overrides: dict, preset: str | None = None) -> dict:
    """Overrides as stored in JSON (nested ``bev`` / ``loss`` / ``camera`` as dicts, lists for
    tuples) -> `ModelConfig` fields. A nested dict overrides only the fields it names: the others
    keep ``preset``'s values (e.g. sim-small's softmax plan-mode loss), or the dataclass defaults
    without a preset."""
    from ..model.config import PRESETS, BEVConfig, CameraConfig, LossConfig

    def tuples(d: dict) -> dict:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

    base = PRESETS[preset]() if preset in PRESETS else {}
    out = tuples(dict(overrides))
    for key, kind in (("bev", BEVConfig), ("loss", LossConfig), ("camera", CameraConfig)):
        if isinstance(out.get(key), dict):
            known = {f.name for f in dataclasses.fields(kind)}
            unknown = sorted(set(out[key]) - known)
            if unknown:
                raise BeyondSightError(
                    f"model override {key}: unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
                )
            start = base.get(key)
            start = start if isinstance(start, kind) else kind()
            out[key] = dataclasses.replace(start, **tuples(out[key]))
    return out


def save_atomic(path: Path, payload: dict) -> None:
    """``torch.save`` through a temp file and a rename: a crash never leaves half a checkpoint."""
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_payload(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> dict:
    """A checkpoint file's contents, loaded as plain data (``weights_only=True``): tensors, dicts,
    lists, numbers and strings only, so a file cannot run code when it is loaded. Anything else, or
    a file that is no checkpoint, is a one-line `BeyondSightError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise BeyondSightError(f"{path}: no checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise BeyondSightError(
            f"{path}: not a checkpoint that loads as plain weights (refused: {first[:160]})"
        ) from None
    if not isinstance(payload, dict) or not isinstance(payload.get("model"), dict):
        raise BeyondSightError(f"{path}: field 'model': missing; not a BeyondSight checkpoint")
    if not isinstance(payload.get("config"), dict):
        raise BeyondSightError(f"{path}: field 'config': missing; not a BeyondSight checkpoint")
    return payload


def half_precision(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state dict with its floating-point tensors in fp16 (half the bytes; `load_state_dict`
    copies them back into the fp32 model)."""
    return {k: (v.half() if v.is_floating_point() else v) for k, v in state.items()}


def save_stage1_snapshot(path: Path, state: dict[str, torch.Tensor], meta: dict) -> None:
    """The model as stage 1 leaves it: fp16 weights, ``stage`` 2 at ``step`` 0, no optimizer or loss
    history, so that another stage-2 schedule can start from it (copy it to ``W/checkpoint.pt`` and
    ``train --resume``) without repeating stage 1; ``meta`` holds the config and the run's shape."""
    save_atomic(path, {"model": half_precision(state), "stage": 2, "step": 0} | meta)


def weights_digest(state: dict[str, torch.Tensor]) -> str:
    """SHA-1 of a state dict (every parameter and buffer, in name order): equal digests, equal models."""
    import hashlib

    h = hashlib.sha1()
    for name, t in sorted(state.items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def model_config_dict(model: nn.Module) -> dict:
    return json.loads(json.dumps(asdict(model.cfg), default=list))


def load_model(checkpoint: str | os.PathLike[str], device: str = "cpu") -> tuple[nn.Module, dict]:
    """A trained model from ``model.pt`` (or ``checkpoint.pt``) and its training config."""
    payload = load_payload(checkpoint, map_location=device)
    cfg = payload["config"]
    if cfg.get("ablation") not in ABLATIONS:
        raise BeyondSightError(
            f"{checkpoint}: field 'config.ablation': unknown ablation {cfg.get('ablation')!r}"
        )
    try:
        model = build_model(
            str(cfg.get("preset")),
            **(
                ABLATIONS[cfg["ablation"]]
                | model_overrides(cfg.get("model_overrides", {}), str(cfg.get("preset")))
            ),
        )
        model.load_state_dict(payload["model"])
    except (BeyondSightError, TypeError, ValueError) as e:
        raise BeyondSightError(f"{checkpoint}: field 'config': {e}") from None
    except RuntimeError as e:  # weights of another shape or with missing keys
        first = str(e).strip().splitlines()[0][:200]
        raise BeyondSightError(
            f"{checkpoint}: field 'model': the weights do not fit the model ({first})"
        ) from None
    model.to(device).eval()
    return model, cfg


def export_checkpoint(src: str | os.PathLike[str], dst: str | os.PathLike[str], meta: dict) -> Path:
    """A compact copy of ``model.pt`` for committing: fp16 weights, the configs, no loss history.

    ``meta`` (what data it was trained on, the command) is written beside it as ``meta.json``;
    `load_model` reads the fp16 weights back into the fp32 model.
    """
    payload = load_payload(src)
    slim = {
        "model": half_precision(payload["model"]),
        "config": payload["config"],
        "model_config": payload.get("model_config"),
        "seconds": payload.get("seconds"),
        "steps_per_epoch": payload.get("steps_per_epoch"),
        "final_losses": payload.get("history", [])[-1:] if payload.get("history") else [],
    }
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    save_atomic(dst, slim)
    write_json_atomic(dst.with_name("meta.json"), meta, indent=1)
    return dst
