"""Sensor encoders: the pillar raster, the BEV CNN, the hand-written ResNet-50 and the FPN."""

from __future__ import annotations

import torch
from tiny_parts import TinyBackbone

from beyondsight.model.config import BEVConfig, CameraConfig
from beyondsight.model.encoders import (
    FPN,
    NUM_RASTER_FEATURES,
    BEVEncoder,
    CameraEncoder,
    ResNet50,
    rasterize_points,
)

CFG = BEVConfig(point_cloud_range=(-8.0, -8.0, -3.0, 8.0, 8.0, 5.0), grid=(16, 16), channels=(8, 16, 16))


def test_raster_cell_holds_the_statistics_of_its_points() -> None:
    pts = torch.tensor(
        [
            [0.5, 2.5, 1.0, 100.0, 0.0],  # cell (row 10, col 8)
            [0.9, 2.1, -1.0, 200.0, 1.0],  # same cell
            [-7.5, -7.5, 0.0, 50.0, 0.0],  # cell (0, 0)
            [20.0, 0.0, 0.0, 10.0, 0.0],  # outside x
            [0.0, 0.0, 9.0, 10.0, 0.0],  # outside z
        ]
    )
    r = rasterize_points([pts], CFG)[0]
    assert r.shape == (NUM_RASTER_FEATURES, 16, 16)
    occupancy, _, zmax, zmean, zmin, imean, imax = r[:, 10, 8]
    assert occupancy == 1
    torch.testing.assert_close(zmax, torch.tensor(4.0 / 8.0))
    torch.testing.assert_close(zmin, torch.tensor(2.0 / 8.0))
    torch.testing.assert_close(zmean, torch.tensor(3.0 / 8.0))
    torch.testing.assert_close(imean, torch.tensor(150.0 / 255.0))
    torch.testing.assert_close(imax, torch.tensor(200.0 / 255.0))
    assert r[0].sum() == 2  # two occupied cells; the out-of-range points are dropped
    assert r[0, 0, 0] == 1


def test_bev_encoder_gives_one_map_per_stage_at_embed_dims() -> None:
    torch.manual_seed(0)
    enc = BEVEncoder(CFG, 32)
    pts = [torch.randn(100, 5) * 4, torch.randn(10, 5)]
    maps = enc(pts)
    assert [tuple(m.shape) for m in maps] == [(2, 32, 16, 16), (2, 32, 8, 8), (2, 32, 4, 4)]


def test_handwritten_resnet50_has_torchvision_parameter_count_and_strides() -> None:
    torch.manual_seed(0)
    net = ResNet50().eval()
    # torchvision resnet50: 25,557,032 parameters, of which fc holds 2048 * 1000 + 1000
    assert sum(p.numel() for p in net.parameters()) == 25_557_032 - 2_049_000
    with torch.no_grad():
        feats = net(torch.randn(1, 3, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats] == [(256, 16, 24), (512, 8, 12), (1024, 4, 6), (2048, 2, 3)]


def test_fpn_fuses_levels_into_equal_channels() -> None:
    fpn = FPN((4, 8), 16)
    out = fpn([torch.randn(1, 4, 8, 8), torch.randn(1, 8, 4, 4)])
    assert [tuple(o.shape) for o in out] == [(1, 16, 8, 8), (1, 16, 4, 4)]


def test_camera_encoder_accepts_any_backbone_and_keeps_views_apart() -> None:
    torch.manual_seed(0)
    enc = CameraEncoder(CameraConfig(num_cams=6, image_size=(32, 64), fpn_channels=16), TinyBackbone())
    maps = enc(torch.randn(2, 6, 3, 32, 64))
    assert [tuple(m.shape) for m in maps] == [
        (2, 6, 16, 8, 16),
        (2, 6, 16, 4, 8),
        (2, 6, 16, 2, 4),
        (2, 6, 16, 1, 2),
    ]
