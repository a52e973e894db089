"""Map context of the prior: distance ahead to an intersection, inside it, the lane, no map."""

from __future__ import annotations

import json

import numpy as np

from beyondsight.permanence import forecast as F
from beyondsight.permanence import map_context as MC
from beyondsight.permanence.gaps import backward_states

# a T of two roads 19 m wide: a horizontal one along y = 0 and a vertical one along x = 109.5
ROADS = np.array([[0.0, -9.5, 200.0, 9.5], [100.0, -9.5, 119.0, 100.0]])


def _ctx() -> MC.MapContext:
    return MC.MapContext.from_rectangles(ROADS)


def test_the_intersection_is_where_the_roads_overlap() -> None:
    ctx = _ctx()
    assert ctx.intersections.bounds == (100.0, -9.5, 119.0, 9.5)


def test_distance_ahead_to_the_intersection_along_the_motion() -> None:
    ctx = _ctx()
    x = np.array([70.0, 70.0, 150.0, 30.0, 110.0])
    y = np.array([-1.75, -1.75, 1.75, -1.75, 0.0])
    heading = np.array([0.0, np.pi, np.pi, 0.0, 0.0])
    d = ctx.distance_ahead(x, y, heading)
    # 30 m ahead; driving away: none; 31 m ahead westbound; 70 m ahead: beyond the cap; inside: 0
    assert np.allclose(d, [30.0, MC.DIST_CAP_M, 31.0, MC.DIST_CAP_M, 0.0])
    f = ctx.features(x, y, heading)
    assert f[:, MC.CONTEXT_NAMES.index("inside")].tolist() == [0, 0, 0, 0, 1]
    assert np.allclose(f[:, MC.CONTEXT_NAMES.index("dist")], d)


def test_lane_offset_and_angle_to_the_road() -> None:
    ctx = _ctx()
    # eastbound in the inner lane (centre line 1.75 m to its left), outer lane, and a car turning
    # north in the vertical road, 0.3 rad off its axis, 3 m right of the centre line
    x = np.array([50.0, 50.0, 106.5])
    y = np.array([-1.75, -5.25, 40.0])
    heading = np.array([0.0, 0.0, np.pi / 2 + 0.3])
    f = ctx.features(x, y, heading)
    lat = f[:, MC.CONTEXT_NAMES.index("lat")]
    sin_rel = f[:, MC.CONTEXT_NAMES.index("sin_rel")]
    assert np.allclose(lat, [1.75, 5.25, -3.0], atol=1e-6)
    assert np.allclose(sin_rel, [0.0, 0.0, np.sin(0.3)], atol=1e-6)
    # the line is undirected: driving west in the other carriageway, the centre line is to the left
    back = ctx.features(np.array([50.0]), np.array([1.75]), np.array([np.pi]))
    assert np.isclose(back[0, MC.CONTEXT_NAMES.index("lat")], 1.75)


def test_no_map_gives_neutral_features_and_zero_prior_columns() -> None:
    n = MC.context_features(None, np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.array_equal(n, MC.neutral(3))
    assert np.all(n[:, 0] == MC.DIST_CAP_M) and np.all(n[:, 1:] == 0)
    t = np.arange(6) * 0.5
    xy = np.stack([8.0 * t, np.zeros(6)], 1)
    st = backward_states(t, xy, np.zeros(6), False)
    x, _, _ = F.training_windows(np.arange(6), t, xy, st, None)
    assert x.shape[1] == len(F.FEATURE_NAMES)
    map_cols = F.FEATURE_NAMES.index("near")
    assert np.all(x[:, map_cols:] == 0)
    # a map with nothing near: the same features as no map at all
    far = MC.MapContext.from_rectangles(np.array([[1000.0, 1000.0, 1019.0, 1200.0]]))
    assert np.array_equal(MC.context_features(far, np.zeros(2), np.zeros(2), np.zeros(2)), MC.neutral(2))


def test_map_context_from_the_simulator_json_or_none(tmp_path) -> None:
    rec = {"filename": "maps/m.png"}
    assert MC.map_context(tmp_path, rec, "town") is None
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "m.json").write_text(json.dumps({"drivable": ROADS.tolist()}))
    ctx = MC.map_context(tmp_path, rec, "town")
    assert ctx is not None and np.isclose(
        ctx.distance_ahead(np.array([70.0]), np.array([-1.75]), np.zeros(1))[0], 30
    )


def _stopping_tracks(rng: np.random.Generator, n: int):
    """Cars at constant speed that brake hard to a stop 3 m before the intersection: the history
    cannot see the stop coming, the map can."""
    out = []
    for _ in range(n):
        v = rng.uniform(7.0, 12.0)
        t = np.arange(24) * 0.5
        x0 = rng.uniform(-40.0, 20.0)
        stop = 97.0
        brake_d = v * v / (2 * 6.0)
        t_b = (stop - brake_d - x0) / v
        tb = np.clip(t - t_b, 0.0, v / 6.0)
        x = np.where(t < t_b, x0 + v * t, stop - brake_d + v * tb - 3.0 * tb**2)
        xy = np.stack([x, np.full_like(x, -1.75)], 1) + rng.normal(0, 0.02, (24, 2))
        out.append((np.arange(24), t, xy, backward_states(t, xy, np.zeros(24), False)))
    return out


def test_the_map_lets_the_prior_see_a_stop_ahead() -> None:
    rng = np.random.default_rng(0)
    ctx = _ctx()
    train, test = _stopping_tracks(rng, 60), _stopping_tracks(rng, 20)

    def data(tracks, context):
        parts = [F.training_windows(*tr, context) for tr in tracks]
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))

    errs = {}
    for label, context in (("map", ctx), ("none", None)):
        prior = F.ForecastPrior.fit({"vehicle": data(train, context)})
        x, y, m = data(test, context)
        res, _ = prior.predict("vehicle", x)
        errs[label] = np.hypot(*(y - res).transpose(2, 0, 1))[:, 8:][m[:, 8:]].mean()
    assert errs["map"] < 0.7 * errs["none"]


def _expansion_json() -> dict:
    """A minimal nuScenes map expansion (v1.3) of the same T: the devkit's `NuScenesMap` loads it.
    The intersection is a road segment with ``is_intersection``; one eastbound lane along
    y = -1.75 is a straight arcline path (shape LSR with only its straight part)."""
    corners = [(100.0, -9.5), (119.0, -9.5), (119.0, 9.5), (100.0, 9.5)]
    lane_corners = [(0.0, -3.5), (100.0, -3.5), (100.0, 0.0), (0.0, 0.0)]
    nodes = [{"token": f"n{i}", "x": x, "y": y} for i, (x, y) in enumerate(corners + lane_corners)]
    empty = ("drivable_area", "road_block", "ped_crossing", "walkway", "stop_line", "carpark_area",
             "road_divider", "lane_divider", "traffic_light", "line", "lane_connector")  # fmt: skip
    return {
        "version": "1.3",
        "canvas_edge": [300.0, 300.0],
        "node": nodes,
        "polygon": [
            {"token": "p0", "exterior_node_tokens": ["n0", "n1", "n2", "n3"], "holes": []},
            {"token": "p1", "exterior_node_tokens": ["n4", "n5", "n6", "n7"], "holes": []},
        ],
        "road_segment": [
            {"token": "rs0", "polygon_token": "p0", "is_intersection": True, "drivable_area_token": ""}
        ],
        "lane": [
            {
                "token": "l0",
                "polygon_token": "p1",
                "lane_type": "CAR",
                "from_edge_line_token": "",
                "to_edge_line_token": "",
                "left_lane_divider_segments": [],
                "right_lane_divider_segments": [],
            }
        ],
        "arcline_path_3": {
            "l0": [
                {
                    "start_pose": [0.0, -1.75, 0.0],
                    "end_pose": [100.0, -1.75, 0.0],
                    "shape": "LSR",
                    "radius": 999.0,
                    "segment_length": [0.0, 100.0, 0.0],
                }
            ]
        },
        "connectivity": {"l0": {"incoming": [], "outgoing": []}},
        **{name: [] for name in empty},
    }


def test_map_context_from_a_nuscenes_map_expansion(tmp_path) -> None:
    # real nuScenes: no simulator json beside the raster, the devkit's map expansion instead
    (tmp_path / "maps" / "expansion").mkdir(parents=True)
    (tmp_path / "maps" / "expansion" / "boston-seaport.json").write_text(json.dumps(_expansion_json()))
    MC.nuscenes_map.cache_clear()
    ctx = MC.map_context(tmp_path, {"filename": "maps/raster.png"}, "boston-seaport")
    assert ctx is not None
    assert ctx.intersections.bounds == (100.0, -9.5, 119.0, 9.5)
    x = np.array([70.0, 110.0, 50.0])
    y = np.array([-1.75, 0.0, -5.25])
    f = ctx.features(x, y, np.zeros(3))
    assert np.allclose(f[:, MC.CONTEXT_NAMES.index("dist")], [30.0, 0.0, 50.0])
    assert f[:, MC.CONTEXT_NAMES.index("inside")].tolist() == [0, 1, 0]
    # the lane centre line is 3.5 m to the left of a car in the next lane, and parallel to it
    assert np.isclose(f[2, MC.CONTEXT_NAMES.index("lat")], 3.5, atol=1e-6)
    assert np.isclose(f[2, MC.CONTEXT_NAMES.index("sin_rel")], 0.0, atol=1e-6)
