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

The sampling is ``F.grid_sample``'s bilinear rule written as one ``F.embedding_bag`` over all views
and levels (`bilinear_aggregate`): the maps are flattened once per time step into channels-last
rows (`FeatureSet.flat`, shared by every decoder layer), each keypoint becomes a bag of its four
corner rows weighted by the bilinear weights, and the per-group weighted sum over views x levels x
points is one batched matmul. On a CPU ``grid_sample``'s backward scatters single channels with a
stride of a whole map; the bag's backward adds whole rows, which made a decoder layer's sampling
about 3x faster (benchmarks/README.md). Same values and gradients to float rounding (tested
against ``grid_sample``). Memory: the samples of all views, levels and points are one
``(B N V L P, C)`` tensor, as large as what autograd kept of the per-level samples before; without
gradients (prediction) the peak is that tensor, L times the one level a per-level loop would hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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
    _flat: FlatMaps | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def num_views(self) -> int:
        return 1 if self.kind == "bev" else int(self.maps[0].shape[1])

    def flat(self) -> FlatMaps:
        """The maps as channels-last rows (`flatten_maps`), computed once and shared by every layer."""
        if self._flat is None:
            self._flat = flatten_maps(self.maps, self.num_views if self.kind == "camera" else None)
        return self._flat


@dataclass(frozen=True)
class FlatMaps:
    """Every level of every view as one table of rows ``(L * B * V * (h_l w_l), C)``, level-major.

    Row ``starts[l] + (b * V + v) * h_l * w_l + y * w_l + x`` holds the feature of pixel (x, y) of
    level ``l`` of view ``v`` of sample ``b``; ``sizes (L, 2)`` are the levels' (w, h). Level-major,
    so that the gradient of each level's map is one contiguous block of the table's gradient: a
    reduction over a strided block (the lateral's bias gradient) is about 15x slower on a CPU.
    """

    rows: Tensor
    sizes: Tensor
    starts: Tensor


def flatten_maps(maps: list[Tensor], views: int | None) -> FlatMaps:
    """`FlatMaps` of ``(B, C, h, w)`` maps (``views`` None) or ``(B, V, C, h, w)`` camera maps."""
    b, c = maps[0].shape[0], maps[0].shape[-3]
    v = views or 1
    parts = [m.reshape(b * v, c, -1).transpose(1, 2).reshape(-1, c) for m in maps]  # (B V h w, C)
    shapes = [(int(m.shape[-1]), int(m.shape[-2])) for m in maps]
    blocks = torch.tensor([len(p) for p in parts])
    return FlatMaps(
        rows=torch.cat(parts),
        sizes=maps[0].new_tensor(shapes),
        starts=(torch.cumsum(blocks, 0) - blocks).to(maps[0].device),
    )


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


def bilinear_corners(flat: FlatMaps, grid: Tensor) -> tuple[Tensor, Tensor]:
    """Row indices and weights ``(B, V, N, P, L, 4)`` of the four corners of every sample.

    ``grid (B, V, N, P, 2)`` is normalised as for ``F.grid_sample`` (``align_corners=False``); a
    corner outside its level gets weight 0 (zero padding) and row 0.
    """
    pix = ((grid[..., None, :] + 1.0) * flat.sizes - 1.0) * 0.5  # (B, V, N, P, L, 2) pixel coordinates
    base = pix.floor()
    frac = pix - base
    x0, y0 = base[..., 0].long(), base[..., 1].long()
    fx, fy = frac[..., 0], frac[..., 1]
    xs = torch.stack([x0, x0 + 1, x0, x0 + 1], dim=-1)
    ys = torch.stack([y0, y0, y0 + 1, y0 + 1], dim=-1)
    weights = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], dim=-1)
    w_l, h_l = flat.sizes[:, 0, None].long(), flat.sizes[:, 1, None].long()
    inside = (xs >= 0) & (xs < w_l) & (ys >= 0) & (ys < h_l)
    b, v = grid.shape[:2]
    view = torch.arange(b * v, device=grid.device).view(b, v, 1, 1, 1, 1)
    rows = flat.starts[:, None] + view * (w_l * h_l) + ys * w_l + xs
    return torch.where(inside, rows, 0), weights * inside.to(weights.dtype)


def bilinear_aggregate(flat: FlatMaps, grid: Tensor, weights: Tensor) -> Tensor:
    """``(B, N, G, C / G)``: per group, the ``weights (B, N, G, V, L, P)``-weighted sum of the
    bilinear samples of every level of every view at ``grid (B, V, N, P, 2)``.

    Hand-written because no library op does it on a CPU: it is ``grid_sample`` per level followed by a
    weighted sum, computed as one ``embedding_bag`` (a bag of 4 corner rows per sample) and one matmul.
    """
    b, v, n, p, _ = grid.shape
    g, levels = weights.shape[2], weights.shape[4]
    c = flat.rows.shape[1]
    rows, corner_w = bilinear_corners(flat, grid)
    order = (0, 2, 1, 4, 3, 5)  # bags ordered (b, n, v, l, p), as the weights
    rows = rows.permute(order).reshape(-1, 4)
    corner_w = corner_w.permute(order).reshape(-1, 4)
    samples = F.embedding_bag(rows, flat.rows, per_sample_weights=corner_w, mode="sum")
    # every group's weights on every channel, then each group's own channels (the diagonal blocks):
    # G x the FLOPs of the per-group sum, which are few, but no transposing copy of the samples
    # in the forward or the backward (benchmarks/README.md)
    full = torch.bmm(weights.reshape(b * n, g, v * levels * p), samples.view(b * n, v * levels * p, c))
    out = torch.diagonal(full.view(b * n, g, g, c // g), dim1=1, dim2=2)  # (B N, C / G, G)
    return out.transpose(1, 2).reshape(b, n, g, c // g)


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
        b, n = keypoints.shape[:2]
        if feats.kind == "bev":
            assert feats.point_cloud_range is not None
            grid, valid = bev_grid(keypoints, feats.point_cloud_range)
            grid, valid = grid[:, None], valid[:, None]  # one view
        else:
            assert feats.lidar2img is not None and feats.image_size is not None
            grid, valid = camera_grid(keypoints, feats.lidar2img, feats.image_size)
        # out-of-view points contribute nothing: zero their (already softmaxed) weights
        w = weights * valid.permute(0, 2, 1, 3)[:, :, None, :, None, :].to(weights.dtype)
        return bilinear_aggregate(feats.flat(), grid, w).reshape(b, n, self.embed_dims)

    def forward(self, feature: Tensor, anchor: Tensor, anchor_embed: Tensor, feats: FeatureSet) -> Tensor:
        """``(B, N, 2D)``: cat(aggregated, input feature), SparseDrive's residual mode "cat"."""
        kps = self.keypoints(feature, anchor)
        weights = self._weights(feature, anchor_embed, feats)
        out = self.drop(self.output_proj(self.aggregate(feats, kps, weights)))
        return torch.cat([out, feature], dim=-1)
