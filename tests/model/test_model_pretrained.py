"""ImageNet / SparseDrive backbone weights reach the camera model's ResNet by key mapping; files that
do not fit are one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from beyondsight.core.errors import BeyondSightError
from beyondsight.model.beyondsight import build_model
from beyondsight.model.encoders import ResNet50
from beyondsight.model.pretrained import load_pretrained_backbone
from beyondsight.train.loop import model_overrides

LAYERS = (1, 1, 1, 1)


def _model():
    over = model_overrides({"embed_dims": 32, "num_heads": 2, "num_groups": 2, "num_anchors": 16, "num_temp_instances": 8,
                            "camera": {"image_size": [32, 64], "layers": list(LAYERS), "fpn_channels": 32}})  # fmt: skip
    return build_model("nuscenes-r50", **over)


def _imagenet_like(seed: int = 0) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    state = ResNet50(LAYERS).state_dict()
    return state | {"fc.weight": torch.randn(1000, 2048), "fc.bias": torch.randn(1000)}


def test_a_torchvision_state_dict_loads_into_the_backbone(tmp_path: Path) -> None:
    source = _imagenet_like()
    torch.save(source, tmp_path / "resnet50.pth")
    model = _model()
    n = load_pretrained_backbone(model, tmp_path / "resnet50.pth")
    got = model.encoder.backbone.state_dict()
    assert n == len(got)
    assert all(torch.equal(got[k], source[k]) for k in got)


def test_a_sparsedrive_checkpoint_loads_its_img_backbone(tmp_path: Path) -> None:
    source = _imagenet_like(1)
    ckpt = {"meta": {}, "state_dict": {f"img_backbone.{k}": v for k, v in source.items() if not k.startswith("fc")}
            | {"img_neck.lateral_convs.0.conv.weight": torch.zeros(1)}}  # fmt: skip
    torch.save(ckpt, tmp_path / "sparsedrive.pth")
    model = _model()
    load_pretrained_backbone(model, tmp_path / "sparsedrive.pth")
    assert torch.equal(
        model.encoder.backbone.state_dict()["layer4.0.conv3.weight"], source["layer4.0.conv3.weight"]
    )


def test_files_that_do_not_fit_are_refused(tmp_path: Path) -> None:
    source = _imagenet_like()
    wrong = source | {"conv1.weight": torch.zeros(32, 3, 7, 7)}
    torch.save(wrong, tmp_path / "wrong.pth")
    with pytest.raises(BeyondSightError, match=r"wrong\.pth.*shape of conv1\.weight"):
        load_pretrained_backbone(_model(), tmp_path / "wrong.pth")
    torch.save({k: v for k, v in source.items() if not k.startswith("layer4")}, tmp_path / "short.pth")
    with pytest.raises(BeyondSightError, match=r"short\.pth.*keys missing.*layer4"):
        load_pretrained_backbone(_model(), tmp_path / "short.pth")
    (tmp_path / "junk.pth").write_bytes(b"junk")
    with pytest.raises(BeyondSightError, match=r"junk\.pth: not a state dict"):
        load_pretrained_backbone(_model(), tmp_path / "junk.pth")
    with pytest.raises(BeyondSightError, match="no camera backbone"):
        load_pretrained_backbone(build_model("sim-small"), tmp_path / "wrong.pth")


def test_a_torchvision_that_does_not_import_falls_back_to_the_hand_written_resnet(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import builtins

    from beyondsight.model.encoders import resnet50_backbone

    real_import = builtins.__import__

    def broken(name, *args, **kwargs):
        if name.startswith("torchvision"):  # what its CUDA wheel does next to the CPU torch
            raise RuntimeError("operator torchvision::nms does not exist")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", broken)
    backbone = resnet50_backbone()
    assert isinstance(backbone, ResNet50) and "layer4.2.conv3.weight" in backbone.state_dict()
