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


def _grid_sample_aggregate(
    maps: list[torch.Tensor], grid: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """The reference: ``F.grid_sample`` per view and level, then the per-group weighted sum."""
    b, v, n, p, _ = grid.shape
    g = weights.shape[2]
    out = 0.0
    for level, fmap in enumerate(maps):
        fm = fmap if fmap.dim() == 5 else fmap[:, None]
        c = fm.shape[2]
        s = sample_level(fm.flatten(0, 1), grid.flatten(0, 1)).view(b, v, g, c // g, n, p)
        w = weights[:, :, :, :, level].permute(0, 3, 2, 1, 4)[:, :, :, None]  # (B, V, G, 1, N, P)
        out = out + (s * w).sum(dim=(1, 5))
    return out.permute(0, 3, 1, 2)  # (B, N, G, C / G)


def _random_case(views: int | None) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(3)
    b, c, n, p, g = 2, 8, 5, 6, 2
    shapes = [(9, 13), (5, 7), (3, 4)]
    lead = (b,) if views is None else (b, views)
    maps = [torch.randn(*lead, c, h, w, generator=gen, dtype=torch.float64) for h, w in shapes]
    v = views or 1
    # points inside, on the border and well outside every level
    grid = torch.rand(b, v, n, p, 2, generator=gen, dtype=torch.float64) * 2.6 - 1.3
    weights = torch.rand(b, n, g, v, len(shapes), p, generator=gen, dtype=torch.float64)
    return [m.requires_grad_() for m in maps], grid.requires_grad_(), weights.requires_grad_()


def test_bilinear_aggregate_equals_grid_sample_values_and_gradients() -> None:
    from beyondsight.model.sampling import bilinear_aggregate, flatten_maps

    for views in (None, 3):
        maps, grid, weights = _random_case(views)
        expected = _grid_sample_aggregate(maps, grid, weights)
        got = bilinear_aggregate(flatten_maps(maps, views), grid, weights)
        torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
        upstream = torch.randn_like(expected)
        inputs = [*maps, grid, weights]
        want = torch.autograd.grad(expected, inputs, upstream)
        have = torch.autograd.grad(got, inputs, upstream)
        for a, e in zip(have, want, strict=True):
            torch.testing.assert_close(a, e, rtol=1e-10, atol=1e-10)


def test_feature_set_flattens_its_maps_once() -> None:
    maps, _, _ = _random_case(None)
    feats = FeatureSet("bev", [m.detach() for m in maps], point_cloud_range=RANGE)
    first = feats.flat()
    assert feats.flat() is first
    h, w = maps[1].shape[-2:]
    row = first.starts[1] + 1 * h * w + 2 * w + 3  # sample 1, level 1, pixel (x=3, y=2)
    torch.testing.assert_close(first.rows[row], maps[1][1, :, 2, 3].detach())
    assert len(first.rows) == sum(m.shape[0] * m.shape[-1] * m.shape[-2] for m in maps)
