"""Physical plausibility filters for generated trajectories, and the drivable area they use.

The paper: "Generated trajectories are filtered for physical consistency. In particular, we reject
or clip trajectories that exhibit implausible velocity spikes, abrupt heading changes, or large
off-drivable-area deviations for vehicle classes." Here, for a generated sequence that starts at an
annotated state (and, for interpolation, ends at one):

* speed spike: the speed implied by consecutive positions exceeds the class limit (`SPEED_LIMIT`);
* abrupt heading change: the implied yaw rate exceeds the class limit (`YAW_RATE_LIMIT`);
* off-road: for vehicle classes whose anchor state is on the drivable area, a state more than
  `OFF_ROAD_M` outside it (when the dataset has a map: the simulator's vector map, or the nuScenes
  map expansion when it is installed under ``DATAROOT/maps/expansion``).

`plausible_prefix` gives, per trajectory, how many generated states pass before the first failure:
extrapolations are clipped there; an interpolation must pass whole (then it is used) or falls
back, and is dropped if the fallback fails too.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely

from ..core.geometry import NDArrayFloat, wrap_angle
from .map_context import map_source

#: m/s per detection class: well above anything legal in a city, far below a label glitch.
SPEED_LIMIT: dict[str, float] = {
    "car": 30.0,
    "truck": 25.0,
    "bus": 20.0,
    "trailer": 20.0,
    "construction_vehicle": 12.0,
    "motorcycle": 30.0,
    "bicycle": 12.0,
    "pedestrian": 4.0,
    "traffic_cone": 0.5,
    "barrier": 0.5,
}
#: rad/s per detection class; pedestrians turn on the spot, static objects do not move at all.
YAW_RATE_LIMIT: dict[str, float] = {
    "car": 1.2,
    "truck": 1.0,
    "bus": 0.8,
    "trailer": 0.8,
    "construction_vehicle": 1.0,
    "motorcycle": 1.5,
    "bicycle": 2.0,
    "pedestrian": np.inf,
    "traffic_cone": np.inf,
    "barrier": np.inf,
}
VEHICLE_CLASSES = frozenset({"car", "truck", "bus", "trailer", "construction_vehicle"})
OFF_ROAD_M = 2.0

DrivableFn = Callable[[NDArrayFloat, float], np.ndarray]


def plausible_prefix(
    detection_names: list[str],
    t: NDArrayFloat,
    x: NDArrayFloat,
    y: NDArrayFloat,
    yaw: NDArrayFloat,
    drivable: DrivableFn | None = None,
) -> np.ndarray:
    """(G,) number of leading generated states that pass, for sequences (G, Q + 1) whose column 0 is
    the annotated anchor state (and columns 1.. the generated ones; for an interpolation, append the
    annotated end state as a last column and require ``prefix == Q``)."""
    g, q1 = x.shape
    if g == 0:
        return np.zeros(0, dtype=int)
    dt = np.diff(t, axis=1)
    dt = np.where(dt > 0, dt, np.inf)
    speed = np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)) / dt
    yaw_rate = np.abs(wrap_angle(np.diff(yaw, axis=1))) / dt
    vmax = np.array([SPEED_LIMIT.get(n, 30.0) for n in detection_names])[:, None]
    wmax = np.array([YAW_RATE_LIMIT.get(n, np.inf) for n in detection_names])[:, None]
    ok = (speed <= vmax) & (yaw_rate <= wmax)
    if drivable is not None:
        is_vehicle = np.array([n in VEHICLE_CLASSES for n in detection_names])
        pts = np.stack([x, y], -1).reshape(-1, 2)
        on = drivable(pts, OFF_ROAD_M).reshape(g, q1)
        anchor_on = drivable(np.stack([x[:, 0], y[:, 0]], -1), 0.5)
        ok &= ~(is_vehicle & anchor_on)[:, None] | on[:, 1:]
    bad = ~ok
    return np.where(bad.any(axis=1), bad.argmax(axis=1), q1 - 1)


def _rectangles_fn(rects: NDArrayFloat) -> DrivableFn:
    def contains(xy: NDArrayFloat, margin: float) -> np.ndarray:
        xy = np.atleast_2d(xy)
        inside = np.zeros(len(xy), dtype=bool)
        for x0, y0, x1, y1 in rects:  # a handful of road rectangles per town
            inside |= (
                (xy[:, 0] >= x0 - margin)
                & (xy[:, 0] <= x1 + margin)
                & (xy[:, 1] >= y0 - margin)
                & (xy[:, 1] <= y1 + margin)
            )
        return inside

    return contains


def _polygon_fn(geom) -> DrivableFn:
    cache: dict[float, object] = {}

    def contains(xy: NDArrayFloat, margin: float) -> np.ndarray:
        if margin not in cache:
            g = geom.buffer(margin) if margin > 0 else geom
            shapely.prepare(g)
            cache[margin] = g
        xy = np.atleast_2d(xy)
        return shapely.contains_xy(cache[margin], xy[:, 0], xy[:, 1])

    return contains


def drivable_area(dataroot: str | Path, map_record: dict, location: str) -> DrivableFn | None:
    """The drivable-area test of a log's map (`map_context.map_source`), or None without a map.

    Simulator: the drivable rectangles of ``maps/<token>.json``. Real nuScenes: the drivable-area
    polygons of the map expansion via the devkit's `NuScenesMap`.
    """
    source = map_source(dataroot, map_record, location)
    if source is None:
        return None
    kind, data = source
    if kind == "sim":
        return _rectangles_fn(data)
    polys = []
    for rec in data.drivable_area:
        polys += [data.extract_polygon(t) for t in rec["polygon_tokens"]]
    return _polygon_fn(shapely.union_all(polys)) if polys else None
