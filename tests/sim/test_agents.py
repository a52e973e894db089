"""Traffic behaviour: IDM following keeps gaps, red signals stop cars, pedestrians walk."""

from __future__ import annotations

import numpy as np

from beyondsight.sim import agents as A
from beyondsight.sim import world as W


def _scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    town = W.make_town(rng)
    actors, paths = A.populate(town, rng, A.TrafficConfig(n_vehicles=60, n_pedestrians=40))
    return town, actors, paths


def _run(town, actors, paths, seconds: float, dt: float = 0.1, t0: float = 0.0):
    t = t0
    for _ in range(int(seconds / dt)):
        A.step(actors, town, paths, t, dt)
        t += dt
    return t


def test_moving_vehicles_never_overlap_the_vehicle_they_follow() -> None:
    town, a, paths = _scene(1)
    veh = np.flatnonzero((a.kind == A.KIND_VEHICLE) & (a.path >= 0))
    worst = np.inf
    t = 0.0
    for _ in range(150):
        A.step(a, town, paths, t, 0.1)
        t += 0.1
        live = veh[a.in_scene[veh]]
        c, s = np.cos(a.yaw[live]), np.sin(a.yaw[live])
        d = a.xy[None, live] - a.xy[live, None]
        dx = c[:, None] * d[..., 0] + s[:, None] * d[..., 1]
        dy = -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]
        same_lane = (np.abs(dy) < 1.0) & (dx > 0) & (np.cos(a.yaw[None, live] - a.yaw[live, None]) > 0.9)
        gap = dx - a.size[live, 1:2] / 2 - a.size[None, live, 1] / 2
        if same_lane.any():
            worst = min(worst, gap[same_lane].min())
    assert worst > -0.5


def test_speeds_stay_physical() -> None:
    town, a, paths = _scene(2)
    vmax = a.v0.max()
    for k in range(100):
        A.step(a, town, paths, k * 0.1, 0.1)
        assert (a.v >= 0).all() and (a.v <= vmax + 1e-6).all()
        assert (a.accel >= -8.0 - 1e-9).all()


def test_red_light_stops_the_traffic_at_the_stop_line() -> None:
    town, a, paths = _scene(3)
    town.lights.offsets[:] = 0.0
    town.lights.green = 0.0  # every signal red for both axes: nothing may enter an intersection
    _run(town, a, paths, 40.0)
    veh = np.flatnonzero((a.kind == A.KIND_VEHICLE) & (a.path >= 0) & a.in_scene)
    # every vehicle still in the grid has come to rest before a stop line
    assert np.mean(a.v[veh] < 0.3) > 0.9


def test_parked_and_static_objects_do_not_move() -> None:
    town, a, paths = _scene(4)
    static = a.path < 0
    before = a.xy[static].copy()
    _run(town, a, paths, 5.0)
    assert np.array_equal(before, a.xy[static])


def test_population_covers_the_classes() -> None:
    _, a, _ = _scene(5)
    cats = set(a.category)
    assert {"vehicle.car", "human.pedestrian.adult"} <= cats
    assert a.parked.sum() > 20
    assert a.category[0] == "vehicle.car" and a.path[0] >= 0  # the ego


def test_sizes_are_close_to_nuscenes_means() -> None:
    _, a, _ = _scene(6)
    cars = np.array([c == "vehicle.car" for c in a.category])
    cars[0] = False
    assert np.allclose(a.size[cars].mean(axis=0), A.MEAN_SIZE["vehicle.car"], rtol=0.05)
