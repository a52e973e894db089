"""The procedural town: lanes on the carriageway, buildings off it, signals that alternate."""

from __future__ import annotations

import numpy as np

from beyondsight.core.geometry import box_corners_bev
from beyondsight.sim import world as W
from beyondsight.sim.agents import pedestrian_path, vehicle_path


def _town(seed: int = 0) -> W.Town:
    return W.make_town(np.random.default_rng(seed))


def test_buildings_and_furniture_never_stand_on_the_carriageway() -> None:
    town = _town()
    corners = box_corners_bev(town.static_boxes()).reshape(-1, 2)
    assert not town.on_drivable(corners, margin=-0.01).any()


def test_building_heights_are_in_range() -> None:
    h = _town(1).buildings[:, 5]
    assert h.min() >= 6.0 and h.max() <= 30.0


def test_vehicle_routes_stay_on_the_carriageway() -> None:
    town = _town(2)
    rng = np.random.default_rng(0)
    for k in range(20):
        path = vehicle_path(town, rng, 1 + k % 3, 1 + (k // 3) % 3, k % 4, k % 2, 0.5, 300.0)
        x0, y0, x1, y1 = town.extent
        inside = (path.xy[:, 0] > x0) & (path.xy[:, 0] < x1) & (path.xy[:, 1] > y0) & (path.xy[:, 1] < y1)
        assert town.on_drivable(path.xy[inside]).all()
        # on a lane, never in the parking strip: within 7 m of some road's centre line
        p = path.xy[inside]
        dx = np.abs(p[:, None, 0] - town.xs[None]).min(axis=1)
        dy = np.abs(p[:, None, 1] - town.ys[None]).min(axis=1)
        in_lane = np.minimum(dx, dy) <= W.ROAD_HALF_WIDTH + 1e-6
        in_junction = (dx <= W.CURB_OFFSET) & (dy <= W.CURB_OFFSET)  # turning arcs cut the corner
        assert (in_lane | in_junction).all()


def test_routes_are_smooth() -> None:
    town = _town(3)
    rng = np.random.default_rng(1)
    for k in range(20):
        path = vehicle_path(town, rng, 2, 2, k % 4, k % 2, 0.3, 300.0)
        step = np.hypot(*np.diff(path.xy, axis=0).T)
        assert step.max() < 1.6  # dense polyline
        heading = np.unwrap(np.arctan2(*np.diff(path.xy, axis=0).T[::-1]))
        assert np.abs(np.diff(heading)).max() < 0.2  # no kinks


def test_pedestrian_paths_stay_off_the_lanes_except_when_crossing() -> None:
    town = _town(4)
    rng = np.random.default_rng(2)
    for _ in range(30):
        path = pedestrian_path(town, rng, 40.0)
        assert path.s[-1] >= 40.0
        assert town.on_drivable(path.xy).mean() < 0.5  # mostly on sidewalks


def test_signals_alternate_between_the_axes() -> None:
    town = _town(5)
    node = np.zeros(200, dtype=int)
    t = np.linspace(0, town.lights.cycle, 200)
    gx = np.array([town.lights.is_green(node[:1], np.array([0]), tt)[0] for tt in t])
    gy = np.array([town.lights.is_green(node[:1], np.array([1]), tt)[0] for tt in t])
    assert not (gx & gy).any()  # never both green
    assert gx.any() and gy.any()


def test_different_seeds_give_different_towns() -> None:
    assert not np.allclose(_town(7).xs, _town(8).xs)


def test_drivable_mask_marks_road_centres() -> None:
    town = _town(9)
    mask, (x0, y0) = town.drivable_mask(resolution=1.0)
    r = int(town.ys[1] - y0)
    c = int(town.xs[1] - x0)
    assert mask[r, c] == 255
    assert mask.mean() < 255 * 0.8
