"""Sensor encoders: LiDAR points -> multi-scale BEV maps; 6 cameras -> ResNet-50 + FPN maps.

BEV (the simulator has no cameras): points in the ego frame are binned into pillars of the
``point_cloud_range`` raster; each cell gets occupancy, log point count, max / mean / min height
(normalised to the z range) and mean / max intensity; with ``BEVConfig.visibility`` also free and
unknown space from the rays (`visibility_raster`). A small CNN (stride-2 stages) with an FPN-style
top-down path gives one ``embed_dims`` map per stage. Rows run along y and columns along x, the
convention of `sampling.bev_grid`.

Camera (SparseDrive): ResNet-50 + FPN, strides 4/8/16/32, 256 channels. torchvision's ResNet-50 is
used when torchvision is importable; it is not installable next to this project's torch build, so
a hand-written ResNet-50 of the same architecture (torchvision's v1.5 bottleneck: stride on the 3x3
conv; [3, 4, 6, 3] blocks; random init, as pretrained weights cannot be downloaded here) stands in.
Any backbone module returning a list of maps and exposing ``out_channels`` can be passed instead.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from beyondsight.model.config import BEVConfig, CameraConfig

NUM_RASTER_FEATURES: Final[int] = 7
NUM_VISIBILITY_FEATURES: Final[int] = 2
#: with ``BEVConfig.sweep_features``: the cell's mean time lag (s, over `SWEEP_LAG_SCALE`) and the
#: share of its points from the keyframe sweep.
NUM_SWEEP_FEATURES: Final[int] = 2
#: a time lag of this many seconds (one keyframe interval) maps to 1.
SWEEP_LAG_SCALE: Final[float] = 0.5
#: with ``BEVConfig.subcell``: the mean x and y offset of the cell's points from its centre, in
#: half cells (-1 .. 1): where in a 0.8 m cell the returns lie.
NUM_SUBCELL_FEATURES: Final[int] = 2
#: the column of a point that holds its time lag (s) when sweeps are aggregated (`train.dataset`).
TIME_LAG_COLUMN: Final[int] = 5
_LOG_COUNT_SCALE: Final[float] = 1.0 / 4.0  # log1p(count) of ~50 points -> about 1
#: azimuth bins of the visibility raster: 0.5 degrees, about the azimuth step of nuScenes' LIDAR_TOP
#: at 20 Hz (0.33 degrees) and of the simulator's LiDAR, so that a bin holds a ray of every beam.
VISIBILITY_AZIMUTH_BINS: Final[int] = 720
#: range step (m) of the polar grid in which the rays are traced.
VISIBILITY_RANGE_STEP: Final[float] = 0.4
#: a ray is evidence of free space where it runs below this height (ego frame, metres; the ground
#: is at about 0): there it passes through the column that a car, a cyclist or a pedestrian fills.
#: A ray that runs over a car's roof and lands behind it says nothing about the car.
VISIBILITY_MAX_Z: Final[float] = 1.0


def num_raster_features(cfg: BEVConfig) -> int:
    """Input channels of the BEV raster of ``cfg``: the base statistics, then (when switched on)
    visibility, sweep and sub-cell channels, in that order."""
    return (
        NUM_RASTER_FEATURES
        + (NUM_VISIBILITY_FEATURES if cfg.visibility else 0)
        + (NUM_SWEEP_FEATURES if cfg.sweep_features else 0)
        + (NUM_SUBCELL_FEATURES if cfg.subcell else 0)
    )


def visibility_channels(cfg: BEVConfig) -> slice:
    """Where the free / unknown channels sit in the raster of ``cfg`` (empty when switched off)."""
    return slice(
        NUM_RASTER_FEATURES, NUM_RASTER_FEATURES + (NUM_VISIBILITY_FEATURES if cfg.visibility else 0)
    )


def visibility_raster(points: Tensor, origin: Tensor, cfg: BEVConfig, occupied: Tensor) -> Tensor:
    """``(2, H, W)`` free and unknown space of one sweep seen from the sensor at ``origin`` (3,).

    "What You See Is What You Get" (Hu et al., CVPR 2020) in a polar grid around the sensor, in a
    constant number of passes (no per-ray loop): every return is a straight ray from the sensor;
    the part of it that runs below `VISIBILITY_MAX_Z` is marked in its azimuth bin, over that range
    interval (a difference array and a cumulative sum along the range). A cell whose centre falls in
    a marked polar cell, and that holds no return itself, is free; a cell neither free nor occupied
    (``occupied (H, W)``: it holds a return) is unknown: in a shadow, above the rays' reach or beyond
    every return. It runs unchanged on real nuScenes sweeps (the origin is the LIDAR_TOP's position
    in the ego frame)."""
    x0, y0, _, x1, y1, _ = cfg.point_cloud_range
    rows, cols = cfg.grid
    bins, step = VISIBILITY_AZIMUTH_BINS, VISIBILITY_RANGE_STEP
    max_range = float(np.hypot(max(abs(x0), abs(x1)) + 2.0, max(abs(y0), abs(y1)) + 2.0))
    n_range = int(np.ceil(max_range / step)) + 1
    dx, dy = points[:, 0] - origin[0], points[:, 1] - origin[1]
    r_hit = torch.hypot(dx, dy).clamp_min(1e-3)
    z0, z_hit = origin[2], points[:, 2]
    # the range interval where the ray z(r) = z0 + (z_hit - z0) r / r_hit runs below the limit
    slope = (z_hit - z0) / r_hit
    cross = (VISIBILITY_MAX_Z - z0) / torch.where(slope == 0, torch.full_like(slope, 1e-9), slope)
    if float(z0) <= VISIBILITY_MAX_Z:  # starts low: low until it climbs over the limit
        lo, hi = torch.zeros_like(r_hit), torch.where(slope > 0, torch.minimum(cross, r_hit), r_hit)
    else:  # starts high: low only once it has come down under the limit
        lo, hi = torch.where(slope < 0, cross, r_hit), r_hit
    useful = hi > lo
    az = ((torch.atan2(dy, dx) + torch.pi) / (2 * torch.pi) * bins).long().clamp_(0, bins - 1)[useful]
    lo_i = (lo[useful] / step).ceil().long().clamp_(0, n_range - 1)
    hi_i = (hi[useful] / step).floor().long().clamp_(0, n_range - 1) + 1
    marks = points.new_zeros(bins * (n_range + 1))
    marks.index_add_(0, az * (n_range + 1) + lo_i, torch.ones_like(lo_i, dtype=points.dtype))
    marks.index_add_(0, az * (n_range + 1) + hi_i, -torch.ones_like(hi_i, dtype=points.dtype))
    seen = marks.view(bins, n_range + 1).cumsum(1)[:, :n_range] > 0.5
    xs = x0 + (torch.arange(cols, dtype=points.dtype, device=points.device) + 0.5) * (x1 - x0) / cols
    ys = y0 + (torch.arange(rows, dtype=points.dtype, device=points.device) + 0.5) * (y1 - y0) / rows
    cx, cy = xs[None, :] - origin[0], ys[:, None] - origin[1]
    cb = ((torch.atan2(cy, cx) + torch.pi) / (2 * torch.pi) * bins).long().clamp_(0, bins - 1)
    cr = (torch.hypot(cx, cy) / step).round().long().clamp_(0, n_range - 1)
    free = seen[cb, cr] & ~occupied
    unknown = ~free & ~occupied
    return torch.stack([free.float(), unknown.float()])


def rasterize_points(points: list[Tensor], cfg: BEVConfig, origins: Tensor | None = None) -> Tensor:
    """Pillar statistics ``(B, C, H, W)`` of B point clouds ``(P_i, >=4)`` (x, y, z, intensity,
    ring[, time lag]), C = `num_raster_features`: the 7 base channels; with ``cfg.visibility`` free /
    unknown space from the rays of the keyframe sweep (time lag 0) cast from ``origins (B, 3)`` (the
    sensor in the ego frame; the ego origin when None); with ``cfg.sweep_features`` the time-lag
    channels; with ``cfg.subcell`` the points' mean offsets within their cells."""
    x0, y0, z0, x1, y1, z1 = cfg.point_cloud_range
    rows, cols = cfg.grid
    out = []
    for b, pts in enumerate(points):
        pts = pts.to(torch.float32)
        has_lag = pts.shape[1] > TIME_LAG_COLUMN
        every = pts[pts[:, TIME_LAG_COLUMN] == 0] if has_lag else pts
        fx = (pts[:, 0] - x0) / (x1 - x0) * cols
        fy = (pts[:, 1] - y0) / (y1 - y0) * rows
        ix, iy = fx.floor().long(), fy.floor().long()
        keep = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows) & (pts[:, 2] >= z0) & (pts[:, 2] < z1)
        pts, cell = pts[keep], (iy * cols + ix)[keep]
        zn = (pts[:, 2] - z0) / (z1 - z0)
        inten = pts[:, 3] / cfg.intensity_scale
        n = rows * cols
        count = pts.new_zeros(n).index_add_(0, cell, torch.ones_like(zn))
        occupied = count > 0
        denom = count.clamp_min(1)
        zmax = pts.new_zeros(n).scatter_reduce_(0, cell, zn, "amax", include_self=False)
        zmin = pts.new_ones(n).scatter_reduce_(0, cell, zn, "amin", include_self=False)
        zmean = pts.new_zeros(n).index_add_(0, cell, zn) / denom
        imean = pts.new_zeros(n).index_add_(0, cell, inten) / denom
        imax = pts.new_zeros(n).scatter_reduce_(0, cell, inten, "amax", include_self=False)
        zmin = torch.where(occupied, zmin, torch.zeros_like(zmin))
        feats = torch.stack(
            [occupied.float(), count.log1p() * _LOG_COUNT_SCALE, zmax, zmean, zmin, imean, imax], dim=0
        )
        parts = [feats.view(NUM_RASTER_FEATURES, rows, cols)]
        lag = pts[:, TIME_LAG_COLUMN] if has_lag else torch.zeros_like(zn)
        # the keyframe sweep's points per cell (all of them without a lag column)
        count_now = pts.new_zeros(n).index_add_(0, cell, (lag == 0).float()) if has_lag else count
        if cfg.visibility:
            origin = origins[b].to(pts) if origins is not None else pts.new_zeros(3)
            parts.append(visibility_raster(every, origin, cfg, (count_now > 0).view(rows, cols)))
        if cfg.sweep_features:
            lag_mean = pts.new_zeros(n).index_add_(0, cell, lag / SWEEP_LAG_SCALE) / denom
            parts.append(torch.stack([lag_mean, count_now / denom]).view(NUM_SWEEP_FEATURES, rows, cols))
        if cfg.subcell:
            off_x = pts.new_zeros(n).index_add_(0, cell, 2 * (fx[keep] - ix[keep] - 0.5)) / denom
            off_y = pts.new_zeros(n).index_add_(0, cell, 2 * (fy[keep] - iy[keep] - 0.5)) / denom
            parts.append(torch.stack([off_x, off_y]).view(NUM_SUBCELL_FEATURES, rows, cols))
        out.append(torch.cat(parts) if len(parts) > 1 else parts[0])
    return torch.stack(out)


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class BEVEncoder(nn.Module):
    """Points -> raster -> CNN stages (strides 1, 2, 4, ...) -> ``embed_dims`` maps (top-down fused)."""

    def __init__(self, cfg: BEVConfig, embed_dims: int) -> None:
        super().__init__()
        self.cfg = cfg
        stages: list[nn.Module] = []
        cin = num_raster_features(cfg)
        for i, c in enumerate(cfg.channels):
            blocks = [_conv_bn_relu(cin, c, stride=1 if i == 0 else 2)]
            blocks += [_conv_bn_relu(c, c) for _ in range(cfg.blocks - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = c
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList(nn.Conv2d(c, embed_dims, 1) for c in cfg.channels)

    @property
    def num_levels(self) -> int:
        return len(self.cfg.channels)

    def rasterize(self, points: list[Tensor], origins: Tensor | None = None) -> Tensor:
        """The input raster ``(B, C, H, W)`` of the CNN (`rasterize_points`)."""
        device = self.lateral[0].weight.device
        return rasterize_points([p.to(device) for p in points], self.cfg, origins)

    def forward(self, points: list[Tensor], origins: Tensor | None = None) -> list[Tensor]:
        return self.from_raster(self.rasterize(points, origins))

    def from_raster(self, x: Tensor) -> list[Tensor]:
        """The multi-scale maps of a raster from `rasterize`."""
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        # pixels x channels (B, H, W, C) from here on: see `pointwise_channels_last`
        outs = [pointwise_channels_last(lat, f) for lat, f in zip(self.lateral, feats, strict=True)]
        for i in range(len(outs) - 2, -1, -1):
            outs[i] = outs[i] + upsample_nearest_channels_last(outs[i + 1], outs[i].shape[1:3])
        return [o.permute(0, 3, 1, 2) for o in outs]  # (B, C, H, W) in torch.channels_last format


def pointwise_channels_last(conv: nn.Conv2d, x: Tensor) -> Tensor:
    """``conv(x).permute(0, 2, 3, 1)`` for a 1x1 ``conv``: a matmul over the pixels, ``(B, H, W, C)``.

    On a CPU a 1x1 ``Conv2d`` takes PyTorch's slow im2col path, and the deformable sampling
    (`sampling.FeatureSet.flat`) wants channels-last rows anyway: this is the same linear map
    without either copy, and its backward reduces contiguous rows.
    """
    return F.linear(x.permute(0, 2, 3, 1), conv.weight.flatten(1), conv.bias)


def upsample_nearest_channels_last(x: Tensor, size: tuple[int, int] | torch.Size) -> Tensor:
    """``F.interpolate(mode="nearest")`` of a ``(B, h, w, C)`` tensor to ``size`` (H, W), same values.

    For the FPN's exact 2x step it is a broadcast copy (each pixel repeated 2 x 2) with a backward of
    two strided adds (`_Repeat2x`); ``F.interpolate``'s backward on channels-last strides is a slow
    transposing copy on a CPU. Other ratios go through ``F.interpolate``.
    """
    h, w = x.shape[1:3]
    if tuple(size) == (2 * h, 2 * w):
        return _Repeat2x.apply(x)
    up = F.interpolate(x.permute(0, 3, 1, 2), size=tuple(size), mode="nearest")
    return up.permute(0, 2, 3, 1)


class _Repeat2x(torch.autograd.Function):
    """Each pixel of ``(B, h, w, C)`` repeated 2 x 2 -> ``(B, 2h, 2w, C)``.

    Hand-written for its backward: autograd's for the broadcast (``expand`` + ``reshape``) is one
    ``sum`` over two strided dimensions, which took 38 ms for a ``(2, 128, 128, 128)`` gradient on
    a CPU core; the two adds of halves here take about 1 ms (benchmarks/README.md).
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        b, h, w, c = x.shape
        return x[:, :, None, :, None].expand(b, h, 2, w, 2, c).reshape(b, 2 * h, 2 * w, c)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        b, h2, w2, c = grad.shape
        g = grad.reshape(b, h2 // 2, 2, w2 // 2, 2, c)
        rows = g[:, :, 0] + g[:, :, 1]  # (B, h, w, 2, C)
        return rows[:, :, :, 0] + rows[:, :, :, 1]


class Bottleneck(nn.Module):
    """torchvision's ResNet v1.5 bottleneck (1x1, 3x3 with the stride, 1x1 x4)."""

    expansion: Final[int] = 4

    def __init__(self, cin: int, width: int, stride: int = 1) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
            if stride != 1 or cin != cout
            else None
        )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet50(nn.Module):
    """ResNet-50 (torchvision's architecture, random init) returning C2..C5 (strides 4, 8, 16, 32)."""

    out_channels: tuple[int, ...] = (256, 512, 1024, 2048)

    def __init__(self, layers: tuple[int, ...] = (3, 4, 6, 3)) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin, stages = 64, []
        for i, (blocks, width) in enumerate(zip(layers, (64, 128, 256, 512), strict=True)):
            stage = [Bottleneck(cin, width, stride=1 if i == 0 else 2)]
            cin = width * Bottleneck.expansion
            stage += [Bottleneck(cin, width) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*stage))
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, Bottleneck):
                nn.init.zeros_(m.bn3.weight)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        c2 = self.layer1(x)
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        return [c2, c3, c4, self.layer4(c4)]


class _TorchvisionResNet50(nn.Module):
    """torchvision's ResNet-50 (no weights) as a C2..C5 feature extractor."""

    out_channels: tuple[int, ...] = (256, 512, 1024, 2048)

    def __init__(self) -> None:
        super().__init__()
        from torchvision.models import resnet50

        self.net = resnet50(weights=None)
        del self.net.fc

    def forward(self, x: Tensor) -> list[Tensor]:
        n = self.net
        x = n.maxpool(n.relu(n.bn1(n.conv1(x))))
        c2 = n.layer1(x)
        c3 = n.layer2(c2)
        c4 = n.layer3(c3)
        return [c2, c3, c4, n.layer4(c4)]


def resnet50_backbone(layers: tuple[int, ...] = (3, 4, 6, 3)) -> nn.Module:
    """torchvision's ResNet-50 when torchvision imports, else the hand-written one (same keys as
    torchvision's, without ``fc``). A torchvision built for another torch (e.g. its CUDA wheel next
    to the CPU torch) fails on import with a RuntimeError; that falls back too."""
    if tuple(layers) != (3, 4, 6, 3):
        return ResNet50(tuple(layers))
    try:
        import torchvision  # noqa: F401
        from torchvision.models import resnet50  # noqa: F401
    except (ImportError, RuntimeError, OSError):
        return ResNet50()
    return _TorchvisionResNet50()


class FPN(nn.Module):
    """Feature pyramid: 1x1 laterals, nearest top-down sum, 3x3 output convs (mmdet FPN, no extra levels)."""

    def __init__(self, in_channels: tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels)
        self.output = nn.ModuleList(nn.Conv2d(out_channels, out_channels, 3, padding=1) for _ in in_channels)

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        lat = [m(f) for m, f in zip(self.lateral, feats, strict=True)]
        for i in range(len(lat) - 2, -1, -1):
            lat[i] = lat[i] + F.interpolate(lat[i + 1], size=lat[i].shape[-2:], mode="nearest")
        return [m(x) for m, x in zip(self.output, lat, strict=True)]


class CameraEncoder(nn.Module):
    """``images (B, V, 3, H, W)`` -> per level ``(B, V, C, H / s, W / s)`` (backbone + FPN)."""

    def __init__(self, cfg: CameraConfig, backbone: nn.Module | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = resnet50_backbone(cfg.layers) if backbone is None else backbone
        channels = tuple(self.backbone.out_channels)
        if len(channels) != len(cfg.strides):
            raise ValueError(f"backbone gives {len(channels)} levels, config expects {len(cfg.strides)}")
        self.neck = FPN(channels, cfg.fpn_channels)

    @property
    def num_levels(self) -> int:
        return len(self.cfg.strides)

    def forward(self, images: Tensor) -> list[Tensor]:
        b, v = images.shape[:2]
        feats = self.neck(self.backbone(images.flatten(0, 1)))
        return [f.view(b, v, *f.shape[1:]) for f in feats]
