"""Tests of the ray-cast LiDAR / radar models (beyondsight.sim.sensors and the modules behind it)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from nuscenes.utils.data_classes import Box, LidarPointCloud
from nuscenes.utils.geometry_utils import points_in_box
from pyquaternion import Quaternion

from beyondsight.core.constants import LIDAR_MOUNT
from beyondsight.core.geometry import points_in_boxes, transform_points
from beyondsight.sim import sensors
from beyondsight.sim.lidar import lidar_grid
from beyondsight.sim.radar import radar_grid
from beyondsight.sim.raycast import cast_rays
from beyondsight.sim.sensors import (
    LidarSpec,
    RadarSpec,
    cast_lidar,
    cast_radar,
    write_pcd_bin,
)

NO_STATICS = np.zeros((0, 7))


def pose(x: float = 0.0, y: float = 0.0, z: float = LIDAR_MOUNT[2], yaw: float = 0.0) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = (x, y, z)
    return m


def car(
    x: float, y: float, yaw: float = 0.0, w: float = 1.9, length: float = 4.6, h: float = 1.6
) -> list[float]:
    return [x, y, h / 2, w, length, h, yaw]


def random_scene(rng: np.random.Generator, n: int = 50, m: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """Random actors (some close, some touching the ground under others) and buildings."""
    near = rng.random(n) < 0.4
    xy = np.where(near[:, None], rng.uniform(-12, 12, (n, 2)), rng.uniform(-60, 60, (n, 2)))
    w, length, h = rng.uniform(0.5, 2.5, n), rng.uniform(0.5, 6.0, n), rng.uniform(1.0, 3.5, n)
    actors = np.column_stack([xy, h / 2, w, length, h, rng.uniform(-np.pi, np.pi, n)])
    xy = rng.uniform(-70, 70, (m, 2))
    w, length, h = rng.uniform(5, 20, m), rng.uniform(5, 30, m), rng.uniform(5, 30, m)
    statics = np.column_stack([xy, h / 2, w, length, h, rng.uniform(-np.pi, np.pi, m)])
    far = np.hypot(statics[:, 0], statics[:, 1]) > 15.0  # keep the sensor outside buildings
    return actors, statics[far]


def brute_force_first_hit(
    origin: np.ndarray, rotation: np.ndarray, dirs: np.ndarray, boxes: np.ndarray, max_range: float
) -> np.ndarray:
    """Reference: every ray against every box (no culling); returns the hit code per ray."""
    d = dirs @ rotation.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_best = np.where(d[:, 2] < 0, -origin[2] / d[:, 2], np.inf)
    t_best[t_best > max_range] = np.inf
    kind = np.where(np.isfinite(t_best), -1, -2)
    for k, b in enumerate(boxes):
        c, s = math.cos(b[6]), math.sin(b[6])
        o = origin - b[:3]
        o_local = np.array([c * o[0] + s * o[1], -s * o[0] + c * o[1], o[2]])
        d_local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
        half = np.array([b[4], b[3], b[5]]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o_local) / d_local, (half - o_local) / d_local
        t_near = np.max(np.minimum(t1, t2), axis=1)
        t_far = np.min(np.maximum(t1, t2), axis=1)
        hit = (t_near > 0) & (t_near <= t_far) & (t_near <= max_range) & (t_near <= t_best)
        t_best[hit], kind[hit] = t_near[hit], k
    return kind


def devkit_counts(path: Path, sensor_to_global: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``num_lidar_pts`` as the nuscenes-devkit computes it from a written point file."""
    cloud = LidarPointCloud.from_file(str(path))
    points_global = transform_points(sensor_to_global, cloud.points[:3].T.astype(np.float64))
    counts = []
    for b in boxes:
        box = Box(b[:3], [b[3], b[4], b[5]], Quaternion(axis=[0, 0, 1], angle=b[6]))
        counts.append(int(points_in_box(box, points_global.T).sum()))
    return np.array(counts)


def test_box_in_front_gets_points_and_radar_returns() -> None:
    actors = np.array([car(12.0, 0.0)])
    sweep = cast_lidar(pose(), actors, NO_STATICS, np.random.default_rng(0))
    assert sweep.num_points[0] > 50
    assert sweep.visible_fraction[0] == pytest.approx(1.0)
    radar = cast_radar(np.eye(4), actors, NO_STATICS, np.array([1.0]), np.random.default_rng(0))
    assert radar.dtype == np.int64 and radar[0] > 0


def test_box_hidden_behind_bigger_box_gets_nothing() -> None:
    hidden = car(20.0, 0.0)
    wall = [10.0, 0.0, 5.0, 12.0, 2.0, 10.0, 0.0]  # 12 m wide, 10 m tall, between sensor and car
    for actors, statics in ((np.array([hidden]), np.array([wall])), (np.array([hidden, wall]), NO_STATICS)):
        sweep = cast_lidar(pose(), actors, statics, np.random.default_rng(0))
        assert sweep.num_points[0] == 0
        assert sweep.visible_fraction[0] == 0.0
        radar = cast_radar(np.eye(4), actors, statics, np.ones(len(actors)), np.random.default_rng(0))
        assert radar[0] == 0


def test_box_beyond_max_range_gets_no_points() -> None:
    actors = np.array([car(75.0, 0.0, w=3.0, length=3.0, h=4.0), car(40.0, 10.0)])
    sweep = cast_lidar(pose(), actors, NO_STATICS, np.random.default_rng(0))
    assert sweep.num_points[0] == 0
    assert sweep.visible_fraction[0] == 0.0
    assert sweep.num_points[1] > 0
    assert np.all(np.linalg.norm(sweep.points[:, :3], axis=1) <= LidarSpec().max_range + 0.1)


def test_ground_points_at_zero_height_ring_and_elevations() -> None:
    spec = LidarSpec()
    yaw = 0.7
    sensor = pose(3.0, -2.0, yaw=yaw)
    sweep = cast_lidar(sensor, np.zeros((0, 7)), NO_STATICS, np.random.default_rng(0), spec)
    pts = sweep.points
    assert pts.dtype == np.float32 and pts.shape[1] == 5
    # only the downward beams hit anything in an empty world: every point is ground
    glob = transform_points(sensor, pts[:, :3].astype(np.float64))
    assert np.all(np.abs(glob[:, 2]) < 0.03)
    ring = pts[:, 4]
    assert np.array_equal(ring, np.round(ring))
    assert ring.min() >= 0 and ring.max() <= spec.n_beams - 1
    elevation = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    assert elevation.min() >= spec.elevation_min_deg - 1e-3
    assert elevation.max() <= 0.0
    beam_el = np.linspace(spec.elevation_min_deg, spec.elevation_max_deg, spec.n_beams)
    np.testing.assert_allclose(elevation, beam_el[ring.astype(int)], atol=1e-3)
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 255))
    # with tall buildings around, upward beams return too, and all rings are used
    statics = np.array(
        [[0.0, 30.0, 50.0, 10.0, 200.0, 100.0, 0.0], [0.0, -30.0, 50.0, 10.0, 200.0, 100.0, 0.0]]
    )
    sweep = cast_lidar(pose(), np.zeros((0, 7)), statics, np.random.default_rng(0), spec)
    assert set(np.unique(sweep.points[:, 4]).astype(int)) == set(range(spec.n_beams))
    elevation = np.degrees(np.arctan2(sweep.points[:, 2], np.hypot(sweep.points[:, 0], sweep.points[:, 1])))
    assert elevation.min() >= spec.elevation_min_deg - 1e-3
    assert elevation.max() <= spec.elevation_max_deg + 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_num_points_equals_devkit_count(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    actors, statics = random_scene(rng)
    # a rotated, slightly tilted sensor pose far from the origin, like a nuScenes global pose
    tilt = Quaternion(axis=[1.0, 0.3, 0.0], angle=0.01).rotation_matrix
    sensor = pose(0.0, 0.0, yaw=rng.uniform(-np.pi, np.pi))
    sensor[:3, :3] = tilt @ sensor[:3, :3]
    offset = np.array([1234.5, 876.25, 0.0])
    sensor[:3, 3] += offset
    actors[:, :3] += offset
    statics[:, :3] += offset
    sweep = cast_lidar(sensor, actors, statics, rng)
    path = tmp_path / f"sweep{seed}.pcd.bin"
    write_pcd_bin(path, sweep.points)
    expected = devkit_counts(path, sensor, actors)
    assert np.array_equal(sweep.num_points, expected)
    assert sweep.num_points.dtype == np.int64
    assert (expected > 0).sum() >= 10  # the scene really has visible actors
    # and the package's own inclusive test agrees
    glob = transform_points(sensor, sweep.points[:, :3].astype(np.float64))
    assert np.array_equal(points_in_boxes(glob, actors).sum(axis=1), sweep.num_points)
    # no point is within the face clearance of any actor box
    near = points_in_boxes(glob, actors, margin=sensors.FACE_CLEARANCE * 0.99)
    far_inside = points_in_boxes(glob, actors, margin=-sensors.FACE_CLEARANCE * 0.99)
    assert not np.any(near & ~far_inside)


def test_culled_cast_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    actors, statics = random_scene(rng, n=40, m=10)
    boxes = np.vstack([actors, statics])
    spec = LidarSpec(n_beams=16, n_azimuth=360)
    grid = lidar_grid(spec)
    for tilt_angle in (0.0, 0.05):
        rotation = Quaternion(axis=[0.2, 1.0, 0.0], angle=tilt_angle).rotation_matrix @ pose(yaw=0.4)[:3, :3]
        origin = np.array([1.0, -2.0, 1.84])
        cast = cast_rays(origin, rotation, grid, boxes, len(actors), 70.0, 71.0, True)
        expected = brute_force_first_hit(origin, rotation, grid.dirs, boxes, 70.0)
        assert np.array_equal(cast.kind, expected)
    fan = radar_grid(RadarSpec())
    origin = np.array([3.4, 0.0, 0.5])
    cast = cast_rays(origin, np.eye(3), fan, boxes, len(actors), 250.0, 250.0, False)
    assert np.array_equal(cast.kind, brute_force_first_hit(origin, np.eye(3), fan.dirs, boxes, 250.0))


def test_visible_fraction_half_hidden() -> None:
    target = car(20.0, 0.0, yaw=np.pi / 2)  # broadside: 4.6 m across the line of sight
    blocker = [10.0, -1.5, 1.5, 1.0, 3.0, 3.0, np.pi / 2]  # covers the right half of the target
    sweep = cast_lidar(pose(), np.array([target, blocker]), NO_STATICS, np.random.default_rng(0))
    assert 0.2 < sweep.visible_fraction[0] < 0.8
    assert sweep.visible_fraction[1] == pytest.approx(1.0)
    alone = cast_lidar(pose(), np.array([target]), NO_STATICS, np.random.default_rng(0))
    assert alone.visible_fraction[0] == pytest.approx(1.0)
    assert sweep.num_points[0] < alone.num_points[0]


def test_same_seed_same_points() -> None:
    rng = np.random.default_rng(3)
    actors, statics = random_scene(rng)
    a = cast_lidar(pose(), actors, statics, np.random.default_rng(42))
    b = cast_lidar(pose(), actors, statics, np.random.default_rng(42))
    c = cast_lidar(pose(), actors, statics, np.random.default_rng(43))
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.num_points, b.num_points)
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)
    refl = np.full(len(actors), 0.5)
    ra = cast_radar(np.eye(4), actors, statics, refl, np.random.default_rng(5))
    rb = cast_radar(np.eye(4), actors, statics, refl, np.random.default_rng(5))
    assert np.array_equal(ra, rb)


def test_dropout_and_noise() -> None:
    actors = np.array([car(10.0, 0.0)])
    clean = cast_lidar(pose(), actors, NO_STATICS, np.random.default_rng(0), LidarSpec(dropout=0.0))
    lossy = cast_lidar(pose(), actors, NO_STATICS, np.random.default_rng(0), LidarSpec(dropout=0.5))
    assert 0.4 < len(lossy.points) / len(clean.points) < 0.6
    # actor points lie inside the car even with noise ten times the default
    noisy = cast_lidar(pose(), actors, NO_STATICS, np.random.default_rng(0), LidarSpec(range_noise_std=0.1))
    assert noisy.num_points[0] > 0.9 * clean.num_points[0]
    glob = transform_points(pose(), noisy.points[:, :3].astype(np.float64))
    assert points_in_boxes(glob, actors).sum() == noisy.num_points[0]


def test_radar_reflectivity_and_fov() -> None:
    rng = np.random.default_rng(0)
    actors = np.array([car(30.0, 0.0), car(-30.0, 0.0), car(0.0, 30.0), car(0.0, -30.0)])
    bright = cast_radar(np.eye(4), actors, NO_STATICS, np.ones(4), rng)
    dim = cast_radar(np.eye(4), actors, NO_STATICS, np.zeros(4), np.random.default_rng(0))
    assert np.all(bright > 0)
    assert dim.sum() < bright.sum()
    # a car behind the ego, beyond range, gets nothing
    far = cast_radar(np.eye(4), np.array([car(300.0, 0.0)]), NO_STATICS, np.ones(1), rng)
    assert far[0] == 0


def test_empty_scene_and_intensity_by_material() -> None:
    sweep = cast_lidar(pose(), np.zeros((0, 7)), NO_STATICS, np.random.default_rng(0))
    assert sweep.num_points.shape == (0,) and sweep.visible_fraction.shape == (0,)
    actors = np.array([car(8.0, 0.0), [8.0, 4.0, 0.875, 0.6, 0.6, 1.75, 0.0]])  # car, pedestrian
    statics = np.array([[0.0, -15.0, 10.0, 10.0, 60.0, 20.0, 0.0]])
    sweep = cast_lidar(pose(), actors, statics, np.random.default_rng(0))
    glob = transform_points(pose(), sweep.points[:, :3].astype(np.float64))
    in_box = points_in_boxes(glob, np.vstack([actors, statics]))
    ground = np.abs(glob[:, 2]) < 0.03
    car_i = sweep.points[in_box[0], 3].mean()
    ped_i = sweep.points[in_box[1], 3].mean()
    building_i = sweep.points[in_box[2], 3].mean()
    ground_i = sweep.points[ground & ~in_box.any(axis=0), 3].mean()
    assert car_i > ped_i and car_i > building_i > ground_i


def test_write_pcd_bin_round_trip(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(100, 5)).astype(np.float32)
    path = tmp_path / "x.pcd.bin"
    write_pcd_bin(path, pts)
    assert np.array_equal(np.fromfile(path, dtype=np.float32).reshape(-1, 5), pts)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.pcd.bin"]  # no temp file left
    write_pcd_bin(str(path), pts[:10])
    assert LidarPointCloud.from_file(str(path)).points.shape == (4, 10)
    with pytest.raises(ValueError):
        write_pcd_bin(path, pts[:, :4])
