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


VIS = BEVConfig(
    point_cloud_range=(-20.0, -20.0, -3.0, 20.0, 20.0, 5.0),
    grid=(40, 40),
    channels=(8, 16, 16),
    visibility=True,
)


def _ring(radius: float, z: float = 0.5, n: int = 3600) -> torch.Tensor:
    a = torch.linspace(-torch.pi, torch.pi, n + 1)[:-1]
    return torch.stack([radius * a.cos(), radius * a.sin(), torch.full_like(a, z), torch.zeros_like(a),
                        torch.zeros_like(a)], 1)  # fmt: skip


def _cell(x: float, y: float) -> tuple[int, int]:
    return int(y + 20.0), int(x + 20.0)  # 1 m cells: (row, col)


def test_rays_make_free_space_up_to_their_returns_and_a_shadow_behind_an_object() -> None:
    wall = _ring(15.0)
    # a car at 8 m straight ahead: its returns replace the wall's in that sector
    sector = wall[:, 0] > 0
    sector &= (wall[:, 1] / wall[:, 0]).abs() < 0.1
    car = wall[sector] * (8.0 / 15.0)
    pts = torch.cat([wall[~sector], car])
    raster = rasterize_points([pts], VIS, torch.zeros(1, 3))[0]
    assert raster.shape == (NUM_RASTER_FEATURES + 2, 40, 40)
    occupied, free, unknown = raster[0], raster[NUM_RASTER_FEATURES], raster[NUM_RASTER_FEATURES + 1]
    assert ((occupied + free + unknown) == 1).all()  # every cell one of the three
    assert free[_cell(-10.0, 0.0)] == 1 and free[_cell(0.0, 10.0)] == 1  # open space before the wall
    assert unknown[_cell(-18.0, 0.0)] == 1  # beyond every return
    assert free[_cell(5.0, 0.0)] == 1 and occupied[_cell(8.0, 0.3)] == 1
    assert unknown[_cell(11.0, 0.0)] == 1  # the car's shadow, although the wall is at 15 m elsewhere
    assert free[_cell(0.0, -11.0)] == 1  # beside the shadow the rays went on


def test_high_returns_and_the_sensor_origin_are_taken_into_account() -> None:
    facade = _ring(15.0, z=4.0)  # rays climbing from a sensor at 1.8 m: no evidence near the ground
    raster = rasterize_points([facade], VIS, torch.tensor([[0.0, 0.0, 1.8]]))[0]
    assert raster[NUM_RASTER_FEATURES].sum() == 0
    # a ring on the ground around a sensor 10 m to the left, 1.8 m up: the rays come down under 1 m
    # after 0.45 of their range, so the cells between 2.3 and 5 m from it are free, the rest not
    ring = _ring(5.0, z=0.0) + torch.tensor([0.0, 10.0, 0.0, 0.0, 0.0])
    shifted = rasterize_points([ring], VIS, torch.tensor([[0.0, 10.0, 1.8]]))[0]
    free, unknown = shifted[NUM_RASTER_FEATURES], shifted[NUM_RASTER_FEATURES + 1]
    assert free[_cell(3.5, 10.0)] == 1 and free[_cell(0.0, 13.5)] == 1
    assert unknown[_cell(0.5, 10.5)] == 1 and unknown[_cell(0.0, 0.0)] == 1


def test_the_visibility_channels_feed_the_encoder_and_leave_the_default_raster_alone() -> None:
    pts = _ring(6.0)
    plain = BEVConfig(point_cloud_range=VIS.point_cloud_range, grid=VIS.grid, channels=VIS.channels)
    torch.testing.assert_close(
        rasterize_points([pts], plain)[0], rasterize_points([pts], VIS)[0][:NUM_RASTER_FEATURES]
    )
    enc = BEVEncoder(VIS, 16)
    maps = enc([pts, pts[:10]], torch.zeros(2, 3))
    assert [m.shape[1] for m in maps] == [16, 16, 16] and enc.stages[0][0][
        0
    ].in_channels == NUM_RASTER_FEATURES + 2


SWEEPS = BEVConfig(
    point_cloud_range=CFG.point_cloud_range,
    grid=CFG.grid,
    channels=CFG.channels,
    sweep_features=True,
    subcell=True,
)


def test_sweep_and_subcell_channels_hold_the_time_lags_and_offsets_of_a_cells_points() -> None:
    # cell (row 10, col 8) spans x 0..1, y 2..3: a keyframe point and a sweep point 0.2 s old
    pts = torch.tensor(
        [
            [0.25, 2.25, 0.0, 100.0, 0.0, 0.0],
            [0.75, 2.25, 0.0, 100.0, 0.0, 0.2],
            [-7.5, -7.5, 0.0, 50.0, 0.0, 0.4],  # cell (0, 0): an old point only
        ]
    )
    r = rasterize_points([pts], SWEEPS)[0]
    assert r.shape == (NUM_RASTER_FEATURES + 4, 16, 16)
    lag, current, off_x, off_y = r[NUM_RASTER_FEATURES:, 10, 8]
    torch.testing.assert_close(lag, torch.tensor(0.1 / 0.5))  # mean lag 0.1 s over 0.5 s
    torch.testing.assert_close(current, torch.tensor(0.5))  # one of its two points is the keyframe's
    torch.testing.assert_close(off_x, torch.tensor(0.0))  # x at 0.25 and 0.75: centred
    torch.testing.assert_close(off_y, torch.tensor(-0.5))  # y at 2.25: a quarter cell below the centre
    assert r[NUM_RASTER_FEATURES + 1, 0, 0] == 0 and r[0, 0, 0] == 1  # occupied by an old point only
    # the base channels do not change, and points without a lag column are the keyframe's own
    torch.testing.assert_close(r[:NUM_RASTER_FEATURES], rasterize_points([pts[:, :5]], CFG)[0])
    no_lag = rasterize_points([pts[:, :5]], SWEEPS)[0]
    assert no_lag[NUM_RASTER_FEATURES].sum() == 0 and no_lag[NUM_RASTER_FEATURES + 1, 0, 0] == 1
    enc = BEVEncoder(SWEEPS, 16)
    assert enc.stages[0][0][0].in_channels == NUM_RASTER_FEATURES + 4
    assert [m.shape[1] for m in enc([pts, pts[:1]])] == [16, 16, 16]


def test_visibility_uses_the_keyframe_rays_only() -> None:
    ring = _ring(6.0)
    key = torch.cat([ring, torch.zeros(len(ring), 1)], 1)
    # an old sweep's return inside the free space: it neither occupies the cell for the rays nor adds rays
    old = torch.tensor([[3.0, 0.2, 0.5, 10.0, 0.0, 0.3], [-18.0, 0.0, 0.5, 10.0, 0.0, 0.3]])
    vis = BEVConfig(
        point_cloud_range=VIS.point_cloud_range, grid=VIS.grid, channels=VIS.channels, visibility=True
    )
    a = rasterize_points([key], vis, torch.zeros(1, 3))[0]
    b = rasterize_points([torch.cat([key, old])], vis, torch.zeros(1, 3))[0]
    sl = slice(NUM_RASTER_FEATURES, NUM_RASTER_FEATURES + 2)
    torch.testing.assert_close(a[sl], b[sl])
    assert b[0][_cell(3.0, 0.2)] == 1 and b[NUM_RASTER_FEATURES][_cell(3.0, 0.2)] == 1


def test_the_lateral_matmul_equals_the_1x1_convolution_with_its_gradients() -> None:
    from beyondsight.model.encoders import pointwise_channels_last

    torch.manual_seed(0)
    conv = torch.nn.Conv2d(5, 7, 1).double()
    x = torch.randn(2, 5, 6, 9, dtype=torch.float64, requires_grad=True)
    got, want = pointwise_channels_last(conv, x).permute(0, 3, 1, 2), conv(x)
    torch.testing.assert_close(got, want)
    assert got.is_contiguous(memory_format=torch.channels_last)
    up = torch.randn_like(want)
    inputs = (x, conv.weight, conv.bias)
    for a, e in zip(torch.autograd.grad(got, inputs, up), torch.autograd.grad(want, inputs, up), strict=True):
        torch.testing.assert_close(a, e)


def test_the_channels_last_upsampling_is_nearest_interpolation_with_its_gradient() -> None:
    import torch.nn.functional as F

    from beyondsight.model.encoders import upsample_nearest_channels_last

    torch.manual_seed(0)
    for size in ((8, 10), (7, 9)):  # the exact 2x of (4, 5) and a ratio that is not
        x = torch.randn(2, 4, 5, 3, dtype=torch.float64, requires_grad=True)
        got = upsample_nearest_channels_last(x, size)
        want = F.interpolate(x.permute(0, 3, 1, 2), size=size, mode="nearest").permute(0, 2, 3, 1)
        torch.testing.assert_close(got, want, rtol=0, atol=0)
        up = torch.randn_like(want)
        (g_got,) = torch.autograd.grad(got, x, up)
        (g_want,) = torch.autograd.grad(want, x, up)
        torch.testing.assert_close(g_got, g_want)


def test_the_bev_encoder_is_the_conv_fpn_it_always_was() -> None:
    """The matmul laterals and the channels-last top-down path give the maps of 1x1 convolutions
    and ``F.interpolate``, as the committed checkpoints were trained with."""
    import torch.nn.functional as F

    torch.manual_seed(0)
    enc = BEVEncoder(CFG, 32).double().eval()
    raster = torch.randn(2, NUM_RASTER_FEATURES, 16, 16, dtype=torch.float64)
    x, feats = raster, []
    for stage in enc.stages:
        x = stage(x)
        feats.append(x)
    want = [lat(f) for lat, f in zip(enc.lateral, feats, strict=True)]
    for i in range(len(want) - 2, -1, -1):
        want[i] = want[i] + F.interpolate(want[i + 1], size=want[i].shape[-2:], mode="nearest")
    for got, ref in zip(enc.from_raster(raster), want, strict=True):
        torch.testing.assert_close(got, ref)
