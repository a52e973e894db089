"""Tiny model configuration and backbone shared by the model tests (not a test module)."""

from __future__ import annotations

import torch
from torch import nn

from beyondsight.model.config import BEVConfig

#: a model small enough for shape and behaviour tests on a CPU
TINY = dict(
    embed_dims=32,
    num_heads=2,
    num_groups=2,
    num_anchors=24,
    num_temp_instances=12,
    num_decoder_layers=2,
    bev=BEVConfig(point_cloud_range=(-25.6, -25.6, -3.0, 25.6, 25.6, 5.0), grid=(32, 32), channels=(8, 16)),
    prior_ffn_dims=32,
    fusion_ffn_dims=32,
    num_motion_blocks=1,
    num_det_keys=8,
    num_decode=10,
)

#: a model large enough to learn in the overfit / permanence tests, still fast on a CPU
SMALL = dict(
    embed_dims=64,
    num_heads=2,
    num_groups=2,
    num_anchors=64,
    num_temp_instances=16,
    num_decoder_layers=2,
    bev=BEVConfig(point_cloud_range=(-25.6, -25.6, -3.0, 25.6, 25.6, 5.0), grid=(64, 64), channels=(16, 32)),
    num_motion_blocks=1,
    num_decode=10,
)


class TinyBackbone(nn.Module):
    out_channels = (8, 8, 8, 8)

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Conv2d(3, 8, 4, 4)
        self.down = nn.ModuleList(nn.Conv2d(8, 8, 2, 2) for _ in range(3))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = [self.stem(x)]
        for d in self.down:
            out.append(d(out[-1]))
        return out
