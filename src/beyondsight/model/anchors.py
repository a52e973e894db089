"""Box state encoding, anchors and their embedding (Sparse4D / SparseDrive conventions).

An encoded box ("anchor") is the 11-vector SparseDrive uses: ``X, Y, Z, log W, log L, log H,
sin yaw, cos yaw, VX, VY, VZ``; the first 10 are supervised (nuScenes has no vertical velocity).
Decoded boxes are ``(x, y, z, w, l, h, yaw, vx, vy)`` in the ego frame, the layout of `decode` and of
the batch targets (w across, l along the heading, as nuScenes).

Anchors are initialised by k-means on training GT centres (SparseDrive's ``kmeans_det``); without
data a regular grid over the range stands in. Temporal propagation (SparseDrive's
``InstanceBank.anchor_projection``): move by velocity x dt in the old frame, then apply the
ego-motion transform to the centre and rotate the yaw vector and the velocity.
"""

from __future__ import annotations

import math
from typing import Final

import torch
from torch import Tensor, nn

X, Y, Z, W, L, H, SIN_YAW, COS_YAW, VX, VY, VZ = range(11)
STATE_DIMS: Final[int] = 11
SUPERVISED_DIMS: Final[int] = 10
BOX_DIMS: Final[int] = 9
#: smallest size accepted by the log encoding (metres).
_MIN_SIZE: Final[float] = 1e-3


def encode_boxes(boxes: Tensor) -> Tensor:
    """``(..., 9)`` boxes -> ``(..., 11)`` encoded states (VZ = 0)."""
    size = boxes[..., 3:6].clamp_min(_MIN_SIZE).log()
    yaw = boxes[..., 6:7]
    vz = torch.zeros_like(yaw)
    return torch.cat([boxes[..., 0:3], size, yaw.sin(), yaw.cos(), boxes[..., 7:9], vz], dim=-1)


def decode_boxes(state: Tensor) -> Tensor:
    """``(..., 11)`` encoded states -> ``(..., 9)`` boxes (sizes exponentiated, yaw from sin/cos)."""
    yaw = torch.atan2(state[..., SIN_YAW], state[..., COS_YAW])[..., None]
    return torch.cat([state[..., 0:3], state[..., W : H + 1].exp(), yaw, state[..., VX : VY + 1]], dim=-1)


def _lloyd(x: Tensor, k: int, iters: int, generator: torch.Generator) -> Tensor:
    """Cluster labels of ``x (N, d)`` into k clusters (k-means++-free Lloyd from a random subset)."""
    centers = x[torch.randperm(len(x), generator=generator)[:k]].clone()
    labels = torch.zeros(len(x), dtype=torch.long)
    for _ in range(iters):
        labels = torch.cdist(x, centers).argmin(dim=1)
        new = torch.zeros_like(centers).index_add_(0, labels, x)
        count = torch.bincount(labels, minlength=k).to(x.dtype)
        empty = count == 0
        new = new / count.clamp_min(1)[:, None]
        new[empty] = centers[empty]
        if torch.allclose(new, centers):
            break
        centers = new
    return labels


def grid_anchors(num: int, point_cloud_range: tuple[float, ...], size: tuple[float, float, float]) -> Tensor:
    """``(num, 11)`` anchors on a regular BEV grid over the range (no training data at hand)."""
    side = math.ceil(math.sqrt(num))
    x0, y0, _, x1, y1, _ = point_cloud_range
    xs = x0 + (torch.arange(side, dtype=torch.float32) + 0.5) * (x1 - x0) / side
    ys = y0 + (torch.arange(side, dtype=torch.float32) + 0.5) * (y1 - y0) / side
    gx, gy = torch.meshgrid(xs, ys, indexing="xy")
    centers = torch.stack([gx.flatten(), gy.flatten()], dim=-1)[:num]
    boxes = torch.zeros(num, BOX_DIMS)
    boxes[:, :2] = centers
    boxes[:, 3:6] = torch.tensor(size)
    return encode_boxes(boxes)


def kmeans_anchors(gt_boxes: Tensor, num: int, iters: int = 100, seed: int = 0) -> Tensor:
    """``(num, 11)`` anchors: k-means on GT centres (x, y, z), each with its cluster's mean log size.

    Yaw 0 and zero velocity, as SparseDrive's anchors. With fewer GT boxes than ``num`` the surplus
    anchors are GT centres jittered by up to 1 m (deterministic given ``seed``).
    """
    if len(gt_boxes) == 0:
        raise ValueError("kmeans_anchors needs at least one GT box")
    g = torch.Generator().manual_seed(seed)
    boxes = gt_boxes.detach().to(torch.float32, copy=True)
    if len(boxes) < num:
        idx = torch.randint(len(boxes), (num - len(boxes),), generator=g)
        extra = boxes[idx].clone()
        extra[:, :2] += torch.rand(len(idx), 2, generator=g) * 2.0 - 1.0
        boxes = torch.cat([boxes, extra])
    enc = encode_boxes(boxes)
    labels = _lloyd(enc[:, :3], num, iters, g)
    count = torch.bincount(labels, minlength=num).clamp_min(1).to(enc.dtype)[:, None]
    mean = torch.zeros(num, STATE_DIMS).index_add_(0, labels, enc) / count
    out = torch.zeros(num, STATE_DIMS)
    out[:, X : H + 1] = mean[:, X : H + 1]
    out[:, COS_YAW] = 1.0
    return out


def kmeans_trajectories(trajs: Tensor, num: int, iters: int = 100, seed: int = 0) -> Tensor:
    """``(num, T, 2)`` mode anchors: k-means over whole trajectories ``(N, T, 2)`` (SparseDrive's
    ``kmeans_motion`` / ``kmeans_plan``); cluster means, padded by repetition when N < num."""
    if len(trajs) == 0:
        raise ValueError("kmeans_trajectories needs at least one trajectory")
    g = torch.Generator().manual_seed(seed)
    t = trajs.detach().to(torch.float32)
    if len(t) < num:
        t = torch.cat([t, t[torch.randint(len(t), (num - len(t),), generator=g)]])
    flat = t.flatten(1)
    labels = _lloyd(flat, num, iters, g)
    count = torch.bincount(labels, minlength=num).clamp_min(1).to(flat.dtype)[:, None]
    return (torch.zeros(num, flat.shape[1]).index_add_(0, labels, flat) / count).view(num, *t.shape[1:])


def to_agent_frame(boxes: Tensor, future: Tensor) -> Tensor:
    """Ego-frame future positions ``(M, T, 2)`` of boxes ``(M, 9)`` in each box's own frame (origin at
    its centre, x along its heading): the frame of the motion mode anchors (`kmeans_trajectories`)."""
    rel = future - boxes[:, None, :2]
    c, s = boxes[:, 6].cos()[:, None], boxes[:, 6].sin()[:, None]
    return torch.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], dim=-1)


def propagate_anchors(
    anchor: Tensor, prev_to_cur: Tensor, dt: Tensor, center: Tensor | None = None
) -> Tensor:
    """Anchors ``(B, N, 11)`` of the previous frame expressed in the current one.

    The centre moves to ``center (B, N, 3)`` when given (the motion head's forecast), else by
    constant velocity ``c + v dt``, in the previous ego frame; then ``prev_to_cur (B, 4, 4)`` maps it
    into the current frame; yaw vector and velocity are rotated; sizes are unchanged.
    """
    if center is None:
        center = anchor[..., X : Z + 1] + anchor[..., VX : VZ + 1] * dt[:, None, None]
    rot = prev_to_cur[:, :3, :3]
    trans = prev_to_cur[:, :3, 3]
    new_center = torch.einsum("bij,bnj->bni", rot, center) + trans[:, None]
    yaw_vec = torch.stack([anchor[..., COS_YAW], anchor[..., SIN_YAW]], dim=-1)
    yaw_vec = torch.einsum("bij,bnj->bni", rot[:, :2, :2], yaw_vec)
    vel = torch.einsum("bij,bnj->bni", rot, anchor[..., VX : VZ + 1])
    return torch.cat([new_center, anchor[..., W : H + 1], yaw_vec[..., 1:2], yaw_vec[..., 0:1], vel], dim=-1)


def linear_relu_ln(
    dims: int, in_loops: int, out_loops: int, input_dims: int | None = None
) -> list[nn.Module]:
    """SparseDrive's ``linear_relu_ln`` block: out_loops x (in_loops x (Linear, ReLU), LayerNorm)."""
    input_dims = dims if input_dims is None else input_dims
    layers: list[nn.Module] = []
    for _ in range(out_loops):
        for _ in range(in_loops):
            layers += [nn.Linear(input_dims, dims), nn.ReLU(inplace=True)]
            input_dims = dims
        layers.append(nn.LayerNorm(dims))
    return layers


class AnchorEncoder(nn.Module):
    """SparseBox3DEncoder in "cat" mode: position, size, yaw and velocity MLPs, concatenated to D."""

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        d_pos, d_size, d_yaw = embed_dims // 2, embed_dims // 8, embed_dims // 8
        d_vel = embed_dims - d_pos - d_size - d_yaw
        self.pos = nn.Sequential(*linear_relu_ln(d_pos, 1, 2, 3))
        self.size = nn.Sequential(*linear_relu_ln(d_size, 1, 2, 3))
        self.yaw = nn.Sequential(*linear_relu_ln(d_yaw, 1, 2, 2))
        self.vel = nn.Sequential(*linear_relu_ln(d_vel, 1, 2, 3))

    def forward(self, anchor: Tensor) -> Tensor:
        return torch.cat(
            [
                self.pos(anchor[..., X : Z + 1]),
                self.size(anchor[..., W : H + 1]),
                self.yaw(anchor[..., SIN_YAW : COS_YAW + 1]),
                self.vel(anchor[..., VX : VZ + 1]),
            ],
            dim=-1,
        )
