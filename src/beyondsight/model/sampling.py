"""Deformable feature aggregation from box keypoints, in plain PyTorch (`F.grid_sample`).

SparseDrive's ``DeformableFeatureAggregation`` (a CUDA op, with a pure-PyTorch fallback) as we need it:

1. Keypoints: 7 fixed ones (the centre and +-0.45 of the box extent along each box axis) and
   ``num_learned`` from ``(sigmoid(Linear(feature)) - 0.5) * size``, all in the box frame, then
   rotated by the yaw and translated to the centre (SparseBox3DKeyPointsGenerator).
2. Projection: onto a BEV map (x, y -> normalised raster coordinates; rows along y, columns along x)
   or into each camera with its ``lidar2img`` (divide by depth; normalise by the image size).
3. Weights: ``Linear(feature + anchor_embed [+ camera_embed])`` -> groups x views x levels x points,
   softmaxed jointly over views x levels x points per group. Points behind a camera or outside the
   image / raster get weight 0 after the softmax (they contribute nothing; not renormalised).
4. Bilinear sampling with ``align_corners=False`` (pixel centres at (i + 0.5) / size), zero padding;
   weighted sum per group, output projection, and the residual "cat" with the input feature (2D out).

Sampling loops over levels only and never materialises a views x levels x points x channels tensor
per query beyond one level, so the 6-camera, 900-query case fits a CPU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from beyondsight.model.anchors import COS_YAW, SIN_YAW, H, W, X, Z, linear_relu_ln

#: fixed keypoint scales (fractions of the box extent, box frame: length, width, height).
FIXED_KEYPOINTS: Final[tuple[tuple[float, float, float], ...]] = (
    (0.0, 0.0, 0.0),
    (0.45, 0.0, 0.0),
    (-0.45, 0.0, 0.0),
    (0.0, 0.45, 0.0),
    (0.0, -0.45, 0.0),
    (0.0, 0.0, 0.45),
    (0.0, 0.0, -0.45),
)
_EPS_DEPTH: Final[float] = 1e-5


@dataclass
class FeatureSet:
    """Multi-scale features of one time step and how to project onto them.

    ``kind == "bev"``: ``maps`` are ``(B, C, H_l, W_l)`` over ``point_cloud_range``.
    ``kind == "camera"``: ``maps`` are ``(B, V, C, H_l, W_l)``; ``lidar2img (B, V, 4, 4)``;
    ``image_size`` is the network input (H, W) in pixels.
    """

    kind: Literal["bev", "camera"]
    maps: list[Tensor]
    point_cloud_range: tuple[float, ...] | None = None
    lidar2img: Tensor | None = None
    image_size: tuple[int, int] | None = None
    #: ``(B, 2, H, W)`` free and unknown space over ``point_cloud_range`` (`encoders.visibility_raster`)
    visibility: Tensor | None = None

    @property
    def num_views(self) -> int:
        return 1 if self.kind == "bev" else int(self.maps[0].shape[1])


def box_keypoints(anchor: Tensor, learned_scale: Tensor | None = None) -> Tensor:
    """Keypoints ``(B, N, P, 3)`` of anchors ``(B, N, 11)`` in the ego frame.

    ``learned_scale (B, N, P_l, 3)`` are offsets in units of the box extent (in [-0.5, 0.5]).
    """
    fixed = anchor.new_tensor(FIXED_KEYPOINTS)[None, None].expand(*anchor.shape[:2], -1, -1)
    scale = fixed if learned_scale is None else torch.cat([fixed, learned_scale], dim=2)
    size = anchor[..., W : H + 1].exp()  # (w, l, h)
    extent = torch.stack([size[..., 1], size[..., 0], size[..., 2]], dim=-1)  # box axes: l, w, h
    local = scale * extent[:, :, None]
    s, c = anchor[..., SIN_YAW, None], anchor[..., COS_YAW, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return torch.stack([x, y, local[..., 2]], dim=-1) + anchor[:, :, None, X : Z + 1]


def bev_grid(points: Tensor, point_cloud_range: tuple[float, ...]) -> tuple[Tensor, Tensor]:
    """Normalised grid ``(..., 2)`` in [-1, 1] (x -> columns, y -> rows) and an in-range mask."""
    x0, y0, _, x1, y1, _ = point_cloud_range
    u = (points[..., 0] - x0) / (x1 - x0)
    v = (points[..., 1] - y0) / (y1 - y0)
    valid = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    return torch.stack([u, v], dim=-1) * 2.0 - 1.0, valid


def camera_grid(points: Tensor, lidar2img: Tensor, image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Project ``points (B, N, P, 3)`` into ``V`` cameras: grid ``(B, V, N, P, 2)`` and mask ``(B, V, N, P)``.

    The mask is False behind the camera and outside the image.
    """
    homo = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
    proj = torch.einsum("bvij,bnpj->bvnpi", lidar2img, homo)
    depth = proj[..., 2]
    uv = proj[..., :2] / depth.clamp_min(_EPS_DEPTH)[..., None]
    h, w = image_size
    norm = torch.stack([uv[..., 0] / w, uv[..., 1] / h], dim=-1)
    valid = (depth > _EPS_DEPTH) & (norm > 0).all(-1) & (norm < 1).all(-1)
    grid = (norm * 2.0 - 1.0).clamp(-2.0, 2.0)  # far-outside points: finite, masked anyway
    return grid, valid


def sample_level(feature: Tensor, grid: Tensor) -> Tensor:
    """Bilinear samples ``(B', C, N, P)`` of ``feature (B', C, h, w)`` at ``grid (B', N, P, 2)``."""
    return F.grid_sample(feature, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class DeformableAggregation(nn.Module):
    """Keypoint sampling and weighted aggregation over views x levels x points (see module doc)."""

    def __init__(
        self,
        embed_dims: int,
        num_groups: int,
        num_levels: int,
        num_learned: int,
        num_views: int = 1,
        use_camera_embed: bool = False,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.embed_dims, self.num_groups, self.num_levels = embed_dims, num_groups, num_levels
        self.num_learned, self.num_views = num_learned, num_views
        self.num_points = len(FIXED_KEYPOINTS) + num_learned
        self.learned_fc = nn.Linear(embed_dims, num_learned * 3) if num_learned else None
        self.camera_encoder = (
            nn.Sequential(*linear_relu_ln(embed_dims, 1, 2, 12)) if use_camera_embed else None
        )
        self.weights_fc = nn.Linear(embed_dims, num_groups * num_levels * self.num_points)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.drop = nn.Dropout(dropout)
        nn.init.zeros_(self.weights_fc.weight)
        nn.init.zeros_(self.weights_fc.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def keypoints(self, feature: Tensor, anchor: Tensor) -> Tensor:
        learned = None
        if self.learned_fc is not None:
            b, n = feature.shape[:2]
            learned = self.learned_fc(feature).view(b, n, self.num_learned, 3).sigmoid() - 0.5
        return box_keypoints(anchor, learned)

    def _weights(self, feature: Tensor, anchor_embed: Tensor, feats: FeatureSet) -> Tensor:
        """Softmaxed weights ``(B, N, G, V, L, P)``."""
        b, n, _ = feature.shape
        v = feats.num_views
        # Linear(x + camera_embed) = Linear(x) + W camera_embed: the same logits without a (B, N, V, D) input
        logits = self.weights_fc(feature + anchor_embed)[:, :, None]
        if self.camera_encoder is not None and feats.lidar2img is not None:
            cam = self.camera_encoder(feats.lidar2img[:, :, :3].flatten(2))
            logits = logits + F.linear(cam, self.weights_fc.weight)[:, None]
        logits = logits.expand(b, n, v, -1).reshape(
            b, n, v, self.num_groups, self.num_levels * self.num_points
        )
        logits = logits.permute(0, 1, 3, 2, 4).reshape(b, n, self.num_groups, -1)
        w = logits.softmax(dim=-1)
        return w.view(b, n, self.num_groups, v, self.num_levels, self.num_points)

    def aggregate(self, feats: FeatureSet, keypoints: Tensor, weights: Tensor) -> Tensor:
        """Weighted sum ``(B, N, D)`` of the features sampled at ``keypoints (B, N, P, 3)``."""
        b, n, p, _ = keypoints.shape
        g = self.num_groups
        if feats.kind == "bev":
            assert feats.point_cloud_range is not None
            grid, valid = bev_grid(keypoints, feats.point_cloud_range)
            grid, valid = grid[:, None], valid[:, None]  # one view
        else:
            assert feats.lidar2img is not None and feats.image_size is not None
            grid, valid = camera_grid(keypoints, feats.lidar2img, feats.image_size)
        v = grid.shape[1]
        # out-of-view points contribute nothing: zero their (already softmaxed) weights
        w = weights * valid.permute(0, 2, 1, 3)[:, :, None, :, None, :].to(weights.dtype)
        out = keypoints.new_zeros(b, g, self.embed_dims // g, n)
        flat_grid = grid.reshape(b * v, n, p, 2)
        w = w.permute(0, 3, 4, 2, 1, 5)[:, :, :, :, None]  # (B, V, L, G, 1, N, P)
        for level, fmap in enumerate(feats.maps):
            fm = fmap if feats.kind == "camera" else fmap[:, None]
            c, hh, ww = fm.shape[-3:]
            sampled = sample_level(fm.reshape(b * v, c, hh, ww), flat_grid).view(b, v, g, c // g, n, p)
            out = out + (sampled * w[:, :, level]).sum(dim=(1, 5))  # no permuted copy of the samples
        return out.permute(0, 3, 1, 2).reshape(b, n, self.embed_dims)

    def forward(self, feature: Tensor, anchor: Tensor, anchor_embed: Tensor, feats: FeatureSet) -> Tensor:
        """``(B, N, 2D)``: cat(aggregated, input feature), SparseDrive's residual mode "cat"."""
        kps = self.keypoints(feature, anchor)
        weights = self._weights(feature, anchor_embed, feats)
        out = self.drop(self.output_proj(self.aggregate(feats, kps, weights)))
        return torch.cat([out, feature], dim=-1)
