"""Deformable aggregation: keypoints, BEV / camera projection and bilinear sampling."""

from __future__ import annotations

import math

import torch

from beyondsight.model.anchors import encode_boxes
from beyondsight.model.sampling import (
    DeformableAggregation,
    FeatureSet,
    bev_grid,
    box_keypoints,
    camera_grid,
    sample_level,
)

RANGE = (-10.0, -10.0, -3.0, 10.0, 10.0, 5.0)


def _ramp(c: int, h: int, w: int) -> torch.Tensor:
    return torch.arange(c * h * w, dtype=torch.float64).view(1, c, h, w)


def test_keypoint_at_a_bev_cell_centre_samples_that_cell() -> None:
    feat = _ramp(3, 10, 20)  # rows along y (10 x 2 m), columns along x (20 x 1 m)
    col, row = 13, 4
    x, y = RANGE[0] + (col + 0.5) * 1.0, RANGE[1] + (row + 0.5) * 2.0
    grid, valid = bev_grid(torch.tensor([[[[x, y, 0.0]]]], dtype=torch.float64), RANGE)
    out = sample_level(feat, grid[:, :, :, :])[0, :, 0, 0]
    torch.testing.assert_close(out, feat[0, :, row, col])
    assert bool(valid.all())


def test_bev_sampling_is_bilinear_between_cell_centres() -> None:
    feat = _ramp(1, 10, 20)
    x, y = (
        RANGE[0] + 5.0,
        RANGE[1] + 4.0,
    )  # halfway between columns 4 and 5, rows 1 and 2 (align_corners=False)
    grid, _ = bev_grid(torch.tensor([[[[x, y, 0.0]]]], dtype=torch.float64), RANGE)
    expected = feat[0, 0, 1:3, 4:6].mean()
    torch.testing.assert_close(sample_level(feat, grid)[0, 0, 0, 0], expected)


def _camera(fx: float, cx: float, cy: float) -> torch.Tensor:
    """lidar2img of a camera at the ego origin looking along +x (z down in the image: y_img = -z)."""
    k = torch.tensor([[fx, 0, cx, 0], [0, fx, cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    ego_to_cam = torch.tensor(
        [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=torch.float64
    )  # x_cam = -y, y_cam = -z, z_cam = x
    return k @ ego_to_cam


def test_keypoint_projected_into_a_camera_samples_the_feature_at_its_pixel() -> None:
    image_size = (32, 64)
    lidar2img = _camera(20.0, 32.0, 16.0)[None, None]
    feat = _ramp(2, 8, 16)  # stride-4 map
    col, row = 11, 2
    u, v = (col + 0.5) * 4, (row + 0.5) * 4
    depth = 10.0
    point = torch.tensor([depth, -(u - 32.0) * depth / 20.0, -(v - 16.0) * depth / 20.0], dtype=torch.float64)
    grid, valid = camera_grid(point.view(1, 1, 1, 3), lidar2img, image_size)
    assert bool(valid.all())
    out = sample_level(feat, grid[:, 0])[0, :, 0, 0]
    torch.testing.assert_close(out, feat[0, :, row, col])
    behind = camera_grid(-point.view(1, 1, 1, 3), lidar2img, image_size)[1]
    assert not bool(behind.any())


def test_fixed_keypoints_follow_the_box_axes() -> None:
    box = torch.tensor([[[3.0, -2.0, 1.0, 2.0, 4.0, 1.5, math.pi / 2, 0.0, 0.0]]])
    kps = box_keypoints(encode_boxes(box))[0, 0]
    assert kps.shape == (7, 3)
    torch.testing.assert_close(kps[0], torch.tensor([3.0, -2.0, 1.0]))
    torch.testing.assert_close(
        kps[1], torch.tensor([3.0, -2.0 + 0.45 * 4.0, 1.0]), atol=1e-6, rtol=0
    )  # heading +y
    torch.testing.assert_close(kps[3], torch.tensor([3.0 - 0.45 * 2.0, -2.0, 1.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(kps[5], torch.tensor([3.0, -2.0, 1.0 + 0.45 * 1.5]))


def test_aggregation_of_a_constant_map_returns_the_constant_and_out_of_range_gives_zero() -> None:
    torch.manual_seed(0)
    agg = DeformableAggregation(8, 2, num_levels=2, num_learned=3).double()
    maps = [
        torch.full((1, 8, 10, 10), 3.0, dtype=torch.float64),
        torch.full((1, 8, 5, 5), 3.0, dtype=torch.float64),
    ]
    feats = FeatureSet("bev", maps, point_cloud_range=RANGE)
    boxes = torch.tensor(
        [[[0.0, 0.0, 0.0, 1.0, 2.0, 1.0, 0.3, 0, 0], [40.0, 40.0, 0.0, 1.0, 2.0, 1.0, 0.0, 0, 0]]]
    )
    anchor = encode_boxes(boxes.double())
    feature = torch.randn(1, 2, 8, dtype=torch.float64)
    kps = agg.keypoints(feature, anchor)
    w = agg._weights(feature, torch.zeros_like(feature), feats)
    out = agg.aggregate(feats, kps, w)
    torch.testing.assert_close(out[0, 0], torch.full((8,), 3.0, dtype=torch.float64))
    torch.testing.assert_close(out[0, 1], torch.zeros(8, dtype=torch.float64))
    assert agg(feature.float().double(), anchor, torch.zeros_like(feature), feats).shape == (1, 2, 16)


def test_out_of_view_points_contribute_nothing_and_weights_softmax_over_views() -> None:
    torch.manual_seed(0)
    image_size = (32, 64)
    front = _camera(20.0, 32.0, 16.0)
    back = _camera(20.0, 32.0, 16.0) @ torch.diag(torch.tensor([-1.0, -1.0, 1.0, 1.0], dtype=torch.float64))
    lidar2img = torch.stack([front, back])[None]
    agg = DeformableAggregation(4, 1, num_levels=1, num_learned=0, num_views=2).double()
    maps = [torch.stack([torch.full((4, 8, 16), 2.0), torch.full((4, 8, 16), 1000.0)]).double()[None]]
    feats = FeatureSet("camera", maps, lidar2img=lidar2img, image_size=image_size)
    anchor = encode_boxes(torch.tensor([[[10.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.0, 0, 0]]], dtype=torch.float64))
    feature = torch.zeros(1, 1, 4, dtype=torch.float64)
    out = agg.aggregate(feats, agg.keypoints(feature, anchor), agg._weights(feature, feature, feats))
    # uniform weights over 2 views x 7 points; only the front view sees the box: 2.0 * 1/2
    torch.testing.assert_close(out[0, 0], torch.full((4,), 1.0, dtype=torch.float64))
