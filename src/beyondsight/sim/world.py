"""The procedural town of the simulator: road grid, lanes, crosswalks, sidewalks, buildings, parking.

A town is a grid of two-way roads (two 3.5 m lanes per direction, right-hand traffic) crossing at
signalised intersections. Between the outer lane and the curb runs a 2.5 m parking strip; then a
3 m sidewalk; buildings 6-30 m tall stand a few metres behind it, with alleys between them. Parked
cars, trucks and trailers line the parking strips and are the occluders of the sidewalk. Everything
is axis-aligned, which keeps map queries exact and cheap, yet the mix of street canyons, parked
rows and intersections gives the occlusion patterns of an urban nuScenes scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.geometry import NDArrayFloat

LANE_WIDTH = 3.5
LANES_PER_DIRECTION = 2
ROAD_HALF_WIDTH = LANE_WIDTH * LANES_PER_DIRECTION  # centre line to the edge of the outer lane
PARKING_WIDTH = 2.5
CURB_OFFSET = ROAD_HALF_WIDTH + PARKING_WIDTH  # centre line to curb
SIDEWALK_WIDTH = 3.0
SIDEWALK_CENTER = CURB_OFFSET + SIDEWALK_WIDTH / 2
CROSSWALK_WIDTH = 3.0
#: distance from an intersection centre to the middle of its crosswalks, and to the stop line.
CROSSWALK_OFFSET = CURB_OFFSET + CROSSWALK_WIDTH / 2
STOP_LINE_OFFSET = CURB_OFFSET + CROSSWALK_WIDTH + 0.5
#: lateral offsets of the lane centres from the road centre line, inner lane first.
LANE_OFFSETS = tuple(LANE_WIDTH * (k + 0.5) for k in range(LANES_PER_DIRECTION))


@dataclass
class TrafficLights:
    """Fixed-time signals: at node k the x-axis roads have green while ``phase(t)`` is in [0, green)."""

    cycle: float
    green: float
    offsets: NDArrayFloat  # (n_nodes,) seconds

    def is_green(self, node: np.ndarray, axis: np.ndarray, t: float) -> np.ndarray:
        """Whether traffic moving along ``axis`` (0: x, 1: y) may enter ``node`` at time t."""
        phase = (t + self.offsets[node]) % self.cycle
        half = self.cycle / 2
        x_green = phase < self.green
        y_green = (phase >= half) & (phase < half + self.green)
        return np.where(axis == 0, x_green, y_green)


@dataclass
class Town:
    """A road grid. Road ``i`` along y sits at ``x = xs[i]``; road ``j`` along x at ``y = ys[j]``."""

    xs: NDArrayFloat
    ys: NDArrayFloat
    buildings: NDArrayFloat  # (M, 7) boxes standing on the ground
    lights: TrafficLights
    name: str = "town"
    furniture: NDArrayFloat = field(default_factory=lambda: np.zeros((0, 7)))  # trees, shelters, fences
    lots: NDArrayFloat = field(
        default_factory=lambda: np.zeros((0, 4))
    )  # open parking lots (xmin, ymin, xmax, ymax)

    def static_boxes(self) -> NDArrayFloat:
        """(M, 7) every opaque thing that is not an actor: buildings and street furniture."""
        return np.concatenate([self.buildings, self.furniture])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the road grid, curbs included."""
        m = CURB_OFFSET + SIDEWALK_WIDTH
        return (self.xs[0] - m, self.ys[0] - m, self.xs[-1] + m, self.ys[-1] + m)

    def node_index(self, i: int, j: int) -> int:
        """Index of the intersection of road i (along y) and road j (along x)."""
        return i * len(self.ys) + j

    def road_rectangles(self) -> NDArrayFloat:
        """(R, 4) drivable rectangles (xmin, ymin, xmax, ymax): carriageways incl. parking strips."""
        x0, y0, x1, y1 = self.extent
        rects = [(x - CURB_OFFSET, y0, x + CURB_OFFSET, y1) for x in self.xs]
        rects += [(x0, y - CURB_OFFSET, x1, y + CURB_OFFSET) for y in self.ys]
        return np.array(rects, dtype=np.float64)

    def on_drivable(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask (N,): points on the carriageway (curbs grown by ``margin``)."""
        xy = np.atleast_2d(xy)
        r = self.road_rectangles()
        inside = (
            (xy[:, None, 0] >= r[None, :, 0] - margin)
            & (xy[:, None, 0] <= r[None, :, 2] + margin)
            & (xy[:, None, 1] >= r[None, :, 1] - margin)
            & (xy[:, None, 1] <= r[None, :, 3] + margin)
        )
        return inside.any(axis=1)

    def crosswalks(self) -> NDArrayFloat:
        """(C, 4) crosswalk rectangles, one on each arm of each intersection."""
        out = []
        for x in self.xs:
            for y in self.ys:
                for sign in (-1.0, 1.0):
                    cy = y + sign * CROSSWALK_OFFSET
                    out.append(
                        (x - CURB_OFFSET, cy - CROSSWALK_WIDTH / 2, x + CURB_OFFSET, cy + CROSSWALK_WIDTH / 2)
                    )
                    cx = x + sign * CROSSWALK_OFFSET
                    out.append(
                        (cx - CROSSWALK_WIDTH / 2, y - CURB_OFFSET, cx + CROSSWALK_WIDTH / 2, y + CURB_OFFSET)
                    )
        return np.array(out, dtype=np.float64)

    def to_json(self) -> dict:
        """The vector map, as written to ``maps/<log>.json`` (read by plausibility filters and plots)."""
        return {
            "name": self.name,
            "xs": self.xs.tolist(),
            "ys": self.ys.tolist(),
            "lane_width": LANE_WIDTH,
            "lanes_per_direction": LANES_PER_DIRECTION,
            "curb_offset": CURB_OFFSET,
            "sidewalk_width": SIDEWALK_WIDTH,
            "drivable": self.road_rectangles().round(3).tolist(),
            "crosswalks": self.crosswalks().round(3).tolist(),
            "buildings": self.buildings.round(3).tolist(),
            "furniture": self.furniture.round(3).tolist(),
            "lots": self.lots.round(3).tolist(),
        }

    def drivable_mask(self, resolution: float = 0.5) -> tuple[np.ndarray, tuple[float, float]]:
        """A uint8 raster (255 = drivable) of the town and its (xmin, ymin) origin, row 0 at ymin."""
        x0, y0, x1, y1 = self.extent
        w = int(np.ceil((x1 - x0) / resolution))
        h = int(np.ceil((y1 - y0) / resolution))
        mask = np.zeros((h, w), dtype=np.uint8)
        for rx0, ry0, rx1, ry1 in self.road_rectangles():
            c0, c1 = int((rx0 - x0) / resolution), int(np.ceil((rx1 - x0) / resolution))
            r0, r1 = int((ry0 - y0) / resolution), int(np.ceil((ry1 - y0) / resolution))
            mask[max(r0, 0) : r1, max(c0, 0) : c1] = 255
        return mask, (x0, y0)


def _block_buildings(
    x0: float, y0: float, x1: float, y1: float, rng: np.random.Generator, lots: list[list[float]]
) -> list[list[float]]:
    """Buildings of one block: a ring of lots along its four street fronts, alleys between lots.

    About one block in five is an open parking lot instead (appended to ``lots``).
    """
    out: list[list[float]] = []
    setback = rng.uniform(0.5, 4.0)
    bx0, by0, bx1, by1 = x0 + setback, y0 + setback, x1 - setback, y1 - setback
    if bx1 - bx0 < 12 or by1 - by0 < 12:
        return out
    if rng.random() < 0.15:  # an open parking lot: long sight lines, and rows of parked cars
        lots.append([bx0, by0, bx1, by1])
        return out
    depth = min(rng.uniform(10, 22), (bx1 - bx0) / 2 - 1, (by1 - by0) / 2 - 1)

    def row(a0: float, a1: float, fixed0: float, fixed1: float, along_x: bool) -> None:
        a = a0
        while a < a1 - 6:
            length = min(rng.uniform(12, 35), a1 - a)
            if length < 6:
                break
            if rng.random() < 0.9:
                h = rng.uniform(6, 30)
                c_along, c_fixed = a + length / 2, (fixed0 + fixed1) / 2
                wx, wy = (length, fixed1 - fixed0) if along_x else (fixed1 - fixed0, length)
                cx, cy = (c_along, c_fixed) if along_x else (c_fixed, c_along)
                # box convention: width along box y, length along box x (yaw 0)
                out.append([cx, cy, h / 2, wy, wx, h, 0.0])
            a += length + rng.uniform(3, 9)  # alley

    row(bx0, bx1, by0, by0 + depth, True)
    row(bx0, bx1, by1 - depth, by1, True)
    row(by0 + depth + 3, by1 - depth - 3, bx0, bx0 + depth, False)
    row(by0 + depth + 3, by1 - depth - 3, bx1 - depth, bx1, False)
    return out


def make_town(rng: np.random.Generator, n_roads: int = 5, name: str = "town") -> Town:
    """A random town: ``n_roads`` roads per axis, 70-120 m apart, with buildings and signals."""
    origin = rng.uniform(300.0, 1500.0, size=2)
    xs = origin[0] + np.concatenate([[0.0], np.cumsum(rng.uniform(70, 120, n_roads - 1))])
    ys = origin[1] + np.concatenate([[0.0], np.cumsum(rng.uniform(70, 120, n_roads - 1))])
    m = CURB_OFFSET + SIDEWALK_WIDTH
    # building blocks between the roads, and a ring of blocks outside the outermost roads
    bx = np.concatenate([[xs[0] - 70.0], xs, [xs[-1] + 70.0]])
    by = np.concatenate([[ys[0] - 70.0], ys, [ys[-1] + 70.0]])
    buildings: list[list[float]] = []
    lots: list[list[float]] = []
    for i in range(len(bx) - 1):
        lo_x = m if i > 0 else 0.0
        hi_x = m if i < len(bx) - 2 else 0.0
        for j in range(len(by) - 1):
            lo_y = m if j > 0 else 0.0
            hi_y = m if j < len(by) - 2 else 0.0
            buildings += _block_buildings(
                bx[i] + lo_x, by[j] + lo_y, bx[i + 1] - hi_x, by[j + 1] - hi_y, rng, lots
            )
    cycle = rng.uniform(30, 44)
    lights = TrafficLights(
        cycle=cycle, green=cycle / 2 - 3.0, offsets=rng.uniform(0, cycle, n_roads * n_roads)
    )
    town = Town(
        xs=xs, ys=ys, buildings=np.array(buildings, dtype=np.float64).reshape(-1, 7), lights=lights, name=name
    )
    town.lots = np.array(lots, dtype=np.float64).reshape(-1, 4)
    town.furniture = _furniture(town, rng)
    return town


def curb_sides(town: Town, ext: float = 60.0, corner_gap: float = 20.0):
    """Every block face along the roads: (axis, road coordinate, side, a0, a1).

    ``axis`` 0 is a road along x at ``y = road``; ``side`` is -1 / +1 of its centre line; the face
    runs from ``a0`` to ``a1`` along the road, ``corner_gap`` clear of each intersection.
    """
    for axis, roads, cross in ((0, town.ys, town.xs), (1, town.xs, town.ys)):
        bounds = np.concatenate([[cross[0] - ext], cross, [cross[-1] + ext]])
        for r in roads:
            for k in range(len(bounds) - 1):
                a0 = bounds[k] + (corner_gap if k > 0 else 0.0)
                a1 = bounds[k + 1] - (corner_gap if k < len(bounds) - 2 else 0.0)
                for side in (-1.0, 1.0):
                    yield axis, float(r), side, float(a0), float(a1)


def _furniture(town: Town, rng: np.random.Generator) -> NDArrayFloat:
    """Street trees at the curb, shelters and kiosks on sidewalks, fences around parking lots."""
    out: list[list[float]] = []

    def box(
        axis: int, r: float, side: float, a: float, off: float, w: float, length: float, h: float
    ) -> None:
        # w across the road, length along it; box yaw follows the road axis
        cx, cy = (a, r + side * off) if axis == 0 else (r + side * off, a)
        yaw = 0.0 if axis == 0 else np.pi / 2
        out.append([cx, cy, h / 2, w, length, h, yaw])

    for axis, r, side, a0, a1 in curb_sides(town, corner_gap=14.0):
        if rng.random() < 0.55:  # a row of street trees (trunks) at the curb
            a = a0 + rng.uniform(0, 8)
            step = rng.uniform(9, 18)
            while a < a1:
                box(axis, r, side, a, CURB_OFFSET + 0.7, 0.5, 0.5, rng.uniform(4, 8))
                a += step
        if rng.random() < 0.35:  # a bus shelter or kiosk at the back of the sidewalk
            length = rng.uniform(3, 6)
            box(axis, r, side, rng.uniform(a0, max(a0, a1 - length)), CURB_OFFSET + SIDEWALK_WIDTH - 0.6,
                1.2, length, rng.uniform(2.3, 2.8))  # fmt: skip
    for x0, y0, x1, y1 in town.lots:  # fences with a gate on each side
        h = rng.uniform(1.4, 2.2)
        for ax0, ay0, ax1, ay1 in ((x0, y0, x1, y0), (x0, y1, x1, y1), (x0, y0, x0, y1), (x1, y0, x1, y1)):
            length = float(np.hypot(ax1 - ax0, ay1 - ay0))
            gate = rng.uniform(0.3, 0.7) * length
            for lo, hi in ((0.0, gate - 4.0), (gate + 4.0, length)):
                if hi - lo < 1.0:
                    continue
                t = (lo + hi) / 2 / length
                cx, cy = ax0 + t * (ax1 - ax0), ay0 + t * (ay1 - ay0)
                yaw = 0.0 if ay0 == ay1 else np.pi / 2
                out.append([cx, cy, h / 2, 0.3, hi - lo, h, yaw])
    return np.array(out, dtype=np.float64).reshape(-1, 7)
