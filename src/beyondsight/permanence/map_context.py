"""Map context of an extrapolation anchor: what the road ahead looks like, for the learned prior.

Why: the paper's forecasting prior sees lanes and crosswalks; a prior that sees only the actor's
own history cannot know that a car 15 m before an intersection may stop at its signal or turn, or
that a car half-way through a turn will straighten out along the crossing road. Those are the
forecasts that err by metres at 4-6 s. So `forecast.features` gets, per anchor (x, y and direction
of motion in the global frame), a few map features (`CONTEXT_NAMES`):

* ``dist``: the distance d along the direction of motion to the next intersection (capped at
  60 m, the cap meaning none ahead; 0 inside one); `forecast.features` uses it smoothly,
  as `nearness` (exp(-d / 20 m), shifted to 0 at the cap), and as how far constant velocity would
  carry the actor past it;
* ``inside``: 1 when the anchor lies inside an intersection;
* ``sin_rel``: sin of the angle from the nearby reference line's direction to the motion, with
  the line taken as undirected (angle in [-90, 90] degrees); 0 with no line within 15 m;
* ``lat``: the signed lateral offset (left of the motion positive, clipped to +-10 m) of that
  reference line from the anchor.

Sources: the simulator's map json (``maps/<token>.json``: the ``drivable`` rectangles are the
roads of a grid; intersections are where a vertical and a horizontal road rectangle overlap, the
reference lines are the road centre lines, so ``lat`` tells the lane: inner lanes turn left,
outer ones right); real nuScenes with the map expansion (``road_segment`` records with
``is_intersection``; reference lines the ``lane`` centre lines). Without a map the features are
neutral (d = cap, flags and offsets 0): every map feature of the prior is then 0, a constant
that standardises away (and is left out of the confidence), so the prior is exactly the map-free
one, by the same code path.

Everything is vectorized over anchors: a ray per anchor clipped by the intersections (shapely 2),
and a k-d tree over points sampled every metre along the reference lines.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree

from ..core.geometry import NDArrayFloat

DIST_CAP_M = 60.0
DIST_SCALE_M = 20.0
REF_RADIUS_M = 15.0
REF_K = 16
LAT_CAP_M = 10.0
#: metres of lateral distance a perpendicular reference line costs when choosing the nearby line
ALIGN_PENALTY_M = 10.0
REF_STEP_M = 1.0
CONTEXT_NAMES = ("dist", "inside", "sin_rel", "lat")


@dataclass
class MapContext:
    """Intersections (one shapely geometry or None) and reference lines sampled as points."""

    intersections: object | None
    ref_xy: NDArrayFloat  # (P, 2)
    ref_dir: NDArrayFloat  # (P,) direction of the line at each point (rad)

    def __post_init__(self) -> None:
        if self.intersections is not None:
            shapely.prepare(self.intersections)
        self._tree = cKDTree(self.ref_xy) if len(self.ref_xy) else None

    @classmethod
    def from_geometry(
        cls, intersections: list, lines: list[NDArrayFloat], step: float = REF_STEP_M
    ) -> MapContext:
        """From intersection polygons and reference polylines ((K, 2) each)."""
        inter = shapely.union_all(intersections) if intersections else None
        if inter is not None and inter.is_empty:
            inter = None
        pts, dirs = [], []
        for line in lines:
            line = np.asarray(line, dtype=np.float64)
            if len(line) < 2:
                continue
            seg = np.diff(line, axis=0)
            seg_len = np.hypot(seg[:, 0], seg[:, 1])
            s = np.concatenate([[0.0], np.cumsum(seg_len)])
            if s[-1] <= 0:
                continue
            q = np.arange(0.0, s[-1] + 1e-9, step)
            k = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(seg) - 1)
            pts.append(np.column_stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])]))
            dirs.append(np.arctan2(seg[k, 1], seg[k, 0]))
        ref_xy = np.concatenate(pts) if pts else np.zeros((0, 2))
        ref_dir = np.concatenate(dirs) if dirs else np.zeros(0)
        return cls(inter, ref_xy, ref_dir)

    @classmethod
    def from_rectangles(cls, rects: NDArrayFloat) -> MapContext:
        """The simulator's grid: road rectangles (x0, y0, x1, y1), vertical and horizontal ones."""
        rects = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
        w, h = rects[:, 2] - rects[:, 0], rects[:, 3] - rects[:, 1]
        vert, horz = rects[h >= w], rects[h < w]
        boxes = []
        for vx0, vy0, vx1, vy1 in vert:
            x0, x1 = np.maximum(vx0, horz[:, 0]), np.minimum(vx1, horz[:, 2])
            y0, y1 = np.maximum(vy0, horz[:, 1]), np.minimum(vy1, horz[:, 3])
            ok = (x1 > x0) & (y1 > y0)
            boxes += list(shapely.box(x0[ok], y0[ok], x1[ok], y1[ok]))
        lines = [np.array([[(r[0] + r[2]) / 2, r[1]], [(r[0] + r[2]) / 2, r[3]]]) for r in vert]
        lines += [np.array([[r[0], (r[1] + r[3]) / 2], [r[2], (r[1] + r[3]) / 2]]) for r in horz]
        return cls.from_geometry(boxes, lines)

    @classmethod
    def from_nuscenes_map(cls, nmap) -> MapContext:
        """Real nuScenes: intersection road segments and lane centre lines of a `NuScenesMap`."""
        inter = [
            nmap.extract_polygon(r["polygon_token"]) for r in nmap.road_segment if r.get("is_intersection")
        ]
        lanes = nmap.discretize_lanes([r["token"] for r in nmap.lane], REF_STEP_M)
        lines = [np.asarray(p, dtype=np.float64)[:, :2] for p in lanes.values() if len(p) >= 2]
        return cls.from_geometry(inter, lines)

    def features(self, x: NDArrayFloat, y: NDArrayFloat, heading: NDArrayFloat) -> NDArrayFloat:
        """(N, len(CONTEXT_NAMES)) features of anchors at (x, y) moving along ``heading``."""
        x, y, heading = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x, y, heading))
        out = neutral(len(x))
        if not len(x):
            return out
        if self.intersections is not None:
            out[:, 0] = self.distance_ahead(x, y, heading)
            out[:, 1] = shapely.contains_xy(self.intersections, x, y)
        if self._tree is not None:
            out[:, 2], out[:, 3] = self._reference(x, y, heading)
        return out

    def distance_ahead(self, x: NDArrayFloat, y: NDArrayFloat, heading: NDArrayFloat) -> NDArrayFloat:
        """Distance along ``heading`` to the first intersection (0 inside one, capped at DIST_CAP_M)."""
        if self.intersections is None:
            return np.full(len(x), DIST_CAP_M)
        ends = np.stack([x + DIST_CAP_M * np.cos(heading), y + DIST_CAP_M * np.sin(heading)], -1)
        rays = shapely.linestrings(np.stack([np.stack([x, y], -1), ends], 1))
        hit = shapely.intersection(rays, self.intersections)
        d = shapely.distance(shapely.points(x, y), hit)  # NaN where the ray misses
        return np.where(np.isfinite(d), np.minimum(d, DIST_CAP_M), DIST_CAP_M)

    def _reference(
        self, x: NDArrayFloat, y: NDArrayFloat, heading: NDArrayFloat
    ) -> tuple[NDArrayFloat, NDArrayFloat]:
        """sin of the angle to, and signed lateral offset of, the best nearby reference line."""
        k = min(REF_K, len(self.ref_xy))
        dist, idx = self._tree.query(np.stack([x, y], -1), k=k, distance_upper_bound=REF_RADIUS_M)
        dist, idx = dist.reshape(len(x), k), idx.reshape(len(x), k)
        found = np.isfinite(dist)
        idx = np.where(found, idx, 0)
        rel = heading[:, None] - self.ref_dir[idx]
        cos_rel = np.cos(rel)
        # perpendicular offset of the line through each candidate point, to the left of the line
        rx, ry = self.ref_xy[idx, 0] - x[:, None], self.ref_xy[idx, 1] - y[:, None]
        d = self.ref_dir[idx]
        off = -np.sin(d) * rx + np.cos(d) * ry
        cost = np.where(found, np.abs(off) + ALIGN_PENALTY_M * (1.0 - np.abs(cos_rel)), np.inf)
        best = np.argmin(cost, axis=1)[:, None]
        any_found = found.any(axis=1)
        sign = np.where(np.take_along_axis(cos_rel, best, 1)[:, 0] >= 0, 1.0, -1.0)
        # the line is undirected: measure the angle and the offset relative to the motion
        sin_rel = sign * np.sin(np.take_along_axis(rel, best, 1)[:, 0])
        lat = np.clip(sign * np.take_along_axis(off, best, 1)[:, 0], -LAT_CAP_M, LAT_CAP_M)
        return np.where(any_found, sin_rel, 0.0), np.where(any_found, lat, 0.0)


def nearness(dist: NDArrayFloat) -> NDArrayFloat:
    """exp(-d / DIST_SCALE_M), shifted and scaled to 1 at d = 0 and 0 at the cap (nothing ahead)."""
    floor = np.exp(-DIST_CAP_M / DIST_SCALE_M)
    return np.maximum(np.exp(-np.asarray(dist) / DIST_SCALE_M) - floor, 0.0) / (1.0 - floor)


def neutral(n: int) -> NDArrayFloat:
    """The features of anchors without a map: nothing ahead, inside nothing, no reference line."""
    out = np.zeros((n, len(CONTEXT_NAMES)))
    out[:, 0] = DIST_CAP_M
    return out


def context_features(
    context: MapContext | None, x: NDArrayFloat, y: NDArrayFloat, heading: NDArrayFloat
) -> NDArrayFloat:
    """`MapContext.features`, or the neutral features when there is no map."""
    if context is None:
        return neutral(len(np.atleast_1d(x)))
    return context.features(x, y, heading)


@lru_cache(maxsize=4)
def nuscenes_map(dataroot: str, location: str):
    """The devkit's `NuScenesMap` of a location, loaded once (it takes seconds)."""
    from nuscenes.map_expansion.map_api import NuScenesMap

    return NuScenesMap(dataroot=dataroot, map_name=location)


def map_source(dataroot: str | Path, map_record: dict, location: str) -> tuple[str, object] | None:
    """Where a log's map comes from: ``("sim", drivable rectangles (R, 4))`` from the simulator's
    ``maps/<token>.json`` beside the raster, ``("nuscenes", NuScenesMap)`` from the map expansion
    ``maps/expansion/<location>.json``, or None when the dataset has no usable map."""
    kind, path = map_file(dataroot, map_record, location)
    if kind == "sim":
        town = json.loads(path.read_text())
        return "sim", np.asarray(town["drivable"], dtype=np.float64).reshape(-1, 4)
    if kind == "nuscenes":
        return "nuscenes", nuscenes_map(str(dataroot), location)
    return None


def map_file(dataroot: str | Path, map_record: dict, location: str) -> tuple[str | None, Path]:
    """Which map file a log would use, without reading it: ``("sim", maps/<token>.json)``,
    ``("nuscenes", maps/expansion/<location>.json)``, or ``(None, the expansion path)``."""
    root = Path(dataroot)
    sim_json = (root / map_record["filename"]).with_suffix(".json")
    if sim_json.exists():
        return "sim", sim_json
    expansion = root / "maps" / "expansion" / f"{location}.json"
    return ("nuscenes" if expansion.exists() else None), expansion


def map_context(dataroot: str | Path, map_record: dict, location: str) -> MapContext | None:
    """The map context of a log's map (`map_source`), or None when the dataset has no usable map."""
    source = map_source(dataroot, map_record, location)
    if source is None:
        return None
    kind, data = source
    return MapContext.from_rectangles(data) if kind == "sim" else MapContext.from_nuscenes_map(data)
