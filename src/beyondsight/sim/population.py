"""Spawning a town's actors: the ego, moving traffic and pedestrians, parked and static objects.

The class mix and the parked rows make the occlusion patterns of an urban scene: parked cars along
the curbs hide the sidewalk, work zones put cones and barriers on the lane edge, parking lots fill
with perpendicular rows. The random draws happen in a fixed order, so a seed gives the same town.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat
from . import world as W
from .actors import KIND_PEDESTRIAN, KIND_STATIC, KIND_VEHICLE, MEAN_SIZE, Actors
from .paths import Path, PathSet, pedestrian_path, vehicle_path

#: class mix of the moving vehicles (weights, normalised when drawn).
MOVING_MIX: Final[dict[str, float]] = {
    "vehicle.car": 0.76,
    "vehicle.truck": 0.08,
    "vehicle.bus.rigid": 0.04,
    "vehicle.construction": 0.01,
    "vehicle.motorcycle": 0.04,
    "vehicle.bicycle": 0.07,
}
#: work zones: how many curb sides get one ([lo, hi) draw), start (m) and length (m) of the zone.
WORK_ZONES: Final[tuple[int, int]] = (1, 4)


@dataclass(frozen=True)
class TrafficConfig:
    """How busy a town is. Counts are for the whole town; about a third is within sensor range.

    The defaults make the demo's data; `NUSCENES_MIX` is the class mix closer to nuScenes'.
    """

    n_vehicles: int = 140
    n_pedestrians: int = 220
    standing_fraction: float = 0.25
    parking_occupancy: tuple[float, float] = (0.25, 0.7)
    work_zone_prob: float = 0.6
    n_parked_bicycles: int = 12
    #: (category, weight) of the moving vehicles
    moving_mix: tuple[tuple[str, float], ...] = tuple(MOVING_MIX.items())
    work_zones: tuple[int, int] = WORK_ZONES


#: a class mix closer to nuScenes' (`simulate --traffic nuscenes`): instances per car within a
#: factor 1.3 of nuScenes v1.0-mini's for every class it shares with it, measured on 16 scenes
#: (docs/simulator.md "Class mix"). More pedestrians, buses and motorcycles than the default, and work zones on a tenth of the
#: curb sides of every town, for cones and barriers, which nuScenes has about one per four cars of.
NUSCENES_MIX: Final[TrafficConfig] = TrafficConfig(
    n_pedestrians=290,
    work_zone_prob=1.0,
    work_zones=(10, 16),
    moving_mix=(
        ("vehicle.car", 0.55),
        ("vehicle.truck", 0.05),
        ("vehicle.bus.rigid", 0.14),
        ("vehicle.construction", 0.01),
        ("vehicle.motorcycle", 0.20),
        ("vehicle.bicycle", 0.05),
    ),
)
#: the traffic presets by name (`simulate --traffic`)
TRAFFIC_PRESETS: Final[dict[str, TrafficConfig]] = {"default": TrafficConfig(), "nuscenes": NUSCENES_MIX}
#: range (m/s) of the IDM desired speed per moving class.
DESIRED_SPEED: Final[dict[str, tuple[float, float]]] = {
    "vehicle.car": (8.0, 14.0),
    "vehicle.truck": (7.0, 11.0),
    "vehicle.bus.rigid": (6.0, 10.0),
    "vehicle.construction": (3.0, 6.0),
    "vehicle.motorcycle": (9.0, 15.0),
    "vehicle.bicycle": (3.5, 6.0),
}
#: class mix of the vehicles parked along the curbs (weights).
PARKED_MIX: Final[dict[str, float]] = {
    "vehicle.car": 0.9,
    "vehicle.truck": 0.06,
    "vehicle.trailer": 0.025,
    "vehicle.construction": 0.015,
}

#: relative size jitter of every actor box: gaussian standard deviation, and its clip.
SIZE_JITTER_STD: Final[float] = 0.05
SIZE_JITTER_CLIP: Final[tuple[float, float]] = (0.85, 1.15)
#: IDM parameters: ranges drawn per vehicle, fixed values for pedestrians.
VEHICLE_A_MAX: Final[tuple[float, float]] = (1.0, 2.0)  # m/s^2
VEHICLE_B: Final[tuple[float, float]] = (1.5, 2.5)  # comfortable deceleration, m/s^2
VEHICLE_HEADWAY: Final[tuple[float, float]] = (1.0, 1.8)  # s
VEHICLE_S0: Final[tuple[float, float]] = (1.5, 3.0)  # jam distance, m
PEDESTRIAN_A_MAX: Final[float] = 1.0
PEDESTRIAN_B: Final[float] = 1.5
PEDESTRIAN_HEADWAY: Final[float] = 0.5
PEDESTRIAN_S0: Final[float] = 0.3

#: the ego: box size (w, l, h, m), where its route starts along its first segment, least route
#: length (m), desired speed range (m/s) and initial speed as a fraction of it.
EGO_SIZE: Final[tuple[float, float, float]] = (1.85, 4.084, 1.56)
EGO_START_FRAC: Final[float] = 0.35
EGO_ROUTE_M: Final[float] = 340.0
EGO_SPEED: Final[tuple[float, float]] = (8.0, 11.0)
EGO_START_SPEED_FRAC: Final[float] = 0.8
#: moving vehicles: spawn attempts per requested vehicle, start fraction along the first segment,
#: least route length (m), least distance (m) between two starts, initial speed fraction of v0.
SPAWN_TRIES_PER_VEHICLE: Final[int] = 20
VEHICLE_START_FRAC: Final[tuple[float, float]] = (0.05, 0.9)
VEHICLE_ROUTE_M: Final[float] = 320.0
MIN_START_SEPARATION_M: Final[float] = 10.0
START_SPEED_FRAC: Final[tuple[float, float]] = (0.4, 1.0)
#: pedestrians: least route length (m) and walking speed range (m/s).
PEDESTRIAN_ROUTE_M: Final[float] = 40.0
WALK_SPEED: Final[tuple[float, float]] = (1.0, 1.6)

#: work zones: start (m) and length (m) of the zone.
ZONE_START_M: Final[tuple[float, float]] = (0.0, 10.0)
ZONE_LENGTH_M: Final[tuple[float, float]] = (20.0, 40.0)
#: cones: spacing (m), offset (m) outside the lane edge, heading noise (rad).
CONE_SPACING_M: Final[tuple[float, float]] = (2.5, 4.0)
CONE_EDGE_OFFSET_M: Final[float] = 0.4
CONE_YAW_STD: Final[float] = 0.3
#: barriers: start (m), inset (m) from the curb, spacing (m), heading noise (rad).
BARRIER_START_M: Final[tuple[float, float]] = (2.0, 8.0)
BARRIER_CURB_INSET_M: Final[float] = 0.5
BARRIER_SPACING_M: Final[tuple[float, float]] = (2.5, 3.5)
BARRIER_YAW_STD: Final[float] = 0.05
#: probability of a construction vehicle parked after a work zone, and its gap (m) to the zone.
ZONE_MACHINE_PROB: Final[float] = 0.5
ZONE_MACHINE_GAP_M: Final[float] = 1.0
#: curb parking: first slot offset (m), room (m) left at the block end, gap between cars (m), and
#: lateral (m) and heading (rad) noise.
CURB_PARKING_START_M: Final[tuple[float, float]] = (0.0, 3.0)
CURB_PARKING_END_M: Final[float] = 5.0
CURB_PARKING_GAP_M: Final[tuple[float, float]] = (0.8, 2.5)
CURB_PARKED_LATERAL_STD: Final[float] = 0.12
CURB_PARKED_YAW_STD: Final[float] = 0.02
#: parking lots: occupancy range, first row (m) from the lot edge, margins (m), the most rows,
#: share of cars (else trucks), stall width (m), position (m) and heading (rad) noise, and the two
#: row pitches (m), the first where the row's offset in units of `LOT_ROW_PITCH_M` is even.
LOT_OCCUPANCY: Final[tuple[float, float]] = (0.4, 0.9)
LOT_FIRST_ROW_M: Final[float] = 3.5
LOT_END_MARGIN_M: Final[float] = 3.0
LOT_SIDE_MARGIN_M: Final[float] = 2.0
LOT_MAX_ROWS: Final[int] = 3
LOT_CAR_SHARE: Final[float] = 0.93
LOT_STALL_WIDTH_M: Final[tuple[float, float]] = (2.5, 2.9)
LOT_POSITION_STD: Final[float] = 0.1
LOT_YAW_STD: Final[float] = 0.04
LOT_ROW_PITCH_M: Final[float] = 6.0
LOT_AISLE_PITCH_M: Final[float] = 7.0
#: parked bicycles: inset (m) from the outer edge of the sidewalk, heading noise (rad).
BICYCLE_WALL_INSET_M: Final[float] = 0.6
BICYCLE_YAW_STD: Final[float] = 0.1


def _size(category: str, rng: np.random.Generator) -> list[float]:
    mean = MEAN_SIZE[category]
    f = rng.normal(1.0, SIZE_JITTER_STD, 3).clip(*SIZE_JITTER_CLIP)
    return [mean[0] * f[0], mean[1] * f[1], mean[2] * f[2]]


class _Builder:
    """Collects actor rows and paths, then freezes them into `Actors` and a `PathSet`."""

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.paths: list[Path] = []

    def add_moving(
        self, category: str, size: list[float], path: Path, kind: int, v0: float, v: float
    ) -> None:
        self.paths.append(path)
        self.rows.append(
            dict(category=category, size=size, kind=kind, parked=False, path=len(self.paths) - 1, v0=v0, v=v)
        )

    def add_static(
        self, category: str, size: list[float], xy: tuple[float, float], yaw: float, parked: bool
    ) -> None:
        self.rows.append(
            dict(
                category=category,
                size=size,
                kind=KIND_STATIC,
                parked=parked,
                path=-1,
                v0=0.0,
                v=0.0,
                xy=xy,
                yaw=yaw,
            )
        )

    def freeze(self, rng: np.random.Generator) -> tuple[Actors, PathSet]:
        n = len(self.rows)
        kind = np.array([r["kind"] for r in self.rows])
        veh = kind == KIND_VEHICLE
        a = Actors(
            category=[r["category"] for r in self.rows],
            size=np.array([r["size"] for r in self.rows], dtype=np.float64),
            kind=kind,
            parked=np.array([r["parked"] for r in self.rows]),
            path=np.array([r["path"] for r in self.rows]),
            s=np.zeros(n),
            v=np.array([r["v"] for r in self.rows], dtype=np.float64),
            v0=np.array([r["v0"] for r in self.rows], dtype=np.float64),
            a_max=np.where(veh, rng.uniform(*VEHICLE_A_MAX, n), PEDESTRIAN_A_MAX),
            b=np.where(veh, rng.uniform(*VEHICLE_B, n), PEDESTRIAN_B),
            headway=np.where(veh, rng.uniform(*VEHICLE_HEADWAY, n), PEDESTRIAN_HEADWAY),
            s0=np.where(veh, rng.uniform(*VEHICLE_S0, n), PEDESTRIAN_S0),
            xy=np.array([r.get("xy", (0.0, 0.0)) for r in self.rows], dtype=np.float64),
            yaw=np.array([r.get("yaw", 0.0) for r in self.rows], dtype=np.float64),
            accel=np.zeros(n),
            in_scene=np.ones(n, dtype=bool),
        )
        paths = PathSet.build(self.paths)
        idx = np.flatnonzero(a.path >= 0)
        a.xy[idx], a.yaw[idx] = paths.pose(a.path[idx], a.s[idx])
        return a, paths


def _draw(mix: dict[str, float], rng: np.random.Generator) -> str:
    """A category drawn from the weights of ``mix``."""
    cats = list(mix)
    probs = np.array(list(mix.values()))
    return cats[rng.choice(len(cats), p=probs / probs.sum())]


def populate(
    town: W.Town, rng: np.random.Generator, cfg: TrafficConfig = TrafficConfig()
) -> tuple[Actors, PathSet]:
    """The ego (row 0) and the town's traffic, pedestrians, parked and static objects."""
    b = _Builder()
    n_x, n_y = len(town.xs), len(town.ys)
    starts: list[NDArrayFloat] = []

    # the ego: a long route starting near the centre of the town
    ego_path = vehicle_path(
        town, rng, n_x // 2 - 1 + int(rng.integers(0, 2)), n_y // 2 - 1 + int(rng.integers(0, 2)),
        int(rng.integers(0, 4)), int(rng.integers(0, 2)), EGO_START_FRAC, EGO_ROUTE_M, stay_inside=True,
    )  # fmt: skip
    v0 = rng.uniform(*EGO_SPEED)
    b.add_moving("vehicle.car", list(EGO_SIZE), ego_path, KIND_VEHICLE, v0, EGO_START_SPEED_FRAC * v0)
    starts.append(ego_path.xy[0])

    tries = 0
    while len(b.rows) < 1 + cfg.n_vehicles and tries < SPAWN_TRIES_PER_VEHICLE * cfg.n_vehicles:
        tries += 1
        cat = _draw(dict(cfg.moving_mix), rng)
        lane = 1 if cat == "vehicle.bicycle" else int(rng.integers(0, 2))
        i, j, d = int(rng.integers(0, n_x)), int(rng.integers(0, n_y)), int(rng.integers(0, 4))
        path = vehicle_path(town, rng, i, j, d, lane, rng.uniform(*VEHICLE_START_FRAC), VEHICLE_ROUTE_M)
        p0 = path.xy[0]
        if min(np.hypot(*(p0 - q)) for q in starts) < MIN_START_SEPARATION_M:
            continue
        starts.append(p0)
        v0 = rng.uniform(*DESIRED_SPEED[cat])
        b.add_moving(cat, _size(cat, rng), path, KIND_VEHICLE, v0, v0 * rng.uniform(*START_SPEED_FRAC))

    for _ in range(cfg.n_pedestrians):
        path = pedestrian_path(town, rng, PEDESTRIAN_ROUTE_M)
        standing = rng.random() < cfg.standing_fraction
        v0 = 0.0 if standing else rng.uniform(*WALK_SPEED)
        b.add_moving(
            "human.pedestrian.adult", _size("human.pedestrian.adult", rng), path, KIND_PEDESTRIAN, v0, v0
        )

    _place_parked(town, rng, cfg, b)
    return b.freeze(rng)


def _place_parked(town: W.Town, rng: np.random.Generator, cfg: TrafficConfig, b: _Builder) -> None:
    """Parked vehicles along the curbs, work zones of cones and barriers, parked bicycles."""
    lat = W.ROAD_HALF_WIDTH + W.PARKING_WIDTH / 2
    sides = list(W.curb_sides(town))
    zones = set()
    if rng.random() < cfg.work_zone_prob:
        zones = set(
            rng.choice(
                len(sides), size=min(int(rng.integers(*cfg.work_zones)), len(sides)), replace=False
            ).tolist()
        )
    for k, (axis, r, side, a0, a1) in enumerate(sides):
        # traffic on this side drives in the direction whose right-hand side it is
        heading = (0.0 if side < 0 else np.pi) if axis == 0 else (np.pi / 2 if side > 0 else -np.pi / 2)

        def at(
            a: float, offset: float, axis: int = axis, r: float = r, side: float = side
        ) -> tuple[float, float]:
            return (a, r + side * offset) if axis == 0 else (r + side * offset, a)

        if k in zones:
            a = a0 + rng.uniform(*ZONE_START_M)
            end = min(a + rng.uniform(*ZONE_LENGTH_M), a1)
            while a < end:  # cones along the lane edge of the parking strip
                b.add_static("movable_object.trafficcone", _size("movable_object.trafficcone", rng),
                             at(a, W.ROAD_HALF_WIDTH + CONE_EDGE_OFFSET_M), heading + rng.normal(0, CONE_YAW_STD),
                             False)  # fmt: skip
                a += rng.uniform(*CONE_SPACING_M)
            a = a0 + rng.uniform(*BARRIER_START_M)
            while a < end:  # barriers on the outer edge of the strip
                b.add_static("movable_object.barrier", _size("movable_object.barrier", rng),
                             at(a, W.CURB_OFFSET - BARRIER_CURB_INSET_M),
                             heading + np.pi / 2 + rng.normal(0, BARRIER_YAW_STD), False)  # fmt: skip
                a += rng.uniform(*BARRIER_SPACING_M)
            if rng.random() < ZONE_MACHINE_PROB:
                size = _size("vehicle.construction", rng)
                b.add_static("vehicle.construction", size, at(end + size[1] / 2 + ZONE_MACHINE_GAP_M, lat),
                             heading, True)  # fmt: skip
            continue
        occ = rng.uniform(*cfg.parking_occupancy)
        a = a0 + rng.uniform(*CURB_PARKING_START_M)
        while a < a1 - CURB_PARKING_END_M:
            cat = _draw(PARKED_MIX, rng)
            size = _size(cat, rng)
            if a + size[1] > a1:
                break
            if rng.random() < occ:
                c = a + size[1] / 2
                b.add_static(cat, size, at(c, lat + rng.normal(0, CURB_PARKED_LATERAL_STD)),
                             heading + rng.normal(0, CURB_PARKED_YAW_STD), True)  # fmt: skip
            a += size[1] + rng.uniform(*CURB_PARKING_GAP_M)
    for x0, y0, x1, y1 in town.lots:  # rows of perpendicular parking, aisles between them
        occ = rng.uniform(*LOT_OCCUPANCY)
        y = y0 + LOT_FIRST_ROW_M
        n_rows = 0
        while y < y1 - LOT_END_MARGIN_M and n_rows < LOT_MAX_ROWS:
            n_rows += 1
            x = x0 + LOT_SIDE_MARGIN_M
            while x < x1 - LOT_SIDE_MARGIN_M:
                if rng.random() < occ:
                    cat = "vehicle.car" if rng.random() < LOT_CAR_SHARE else "vehicle.truck"
                    size = _size(cat, rng)
                    heading = (np.pi / 2 if rng.random() < 0.5 else -np.pi / 2) + rng.normal(0, LOT_YAW_STD)
                    b.add_static(cat, size, (x + rng.normal(0, LOT_POSITION_STD), y), heading, True)
                x += rng.uniform(*LOT_STALL_WIDTH_M)
            y += LOT_ROW_PITCH_M if (round((y - y0) / LOT_ROW_PITCH_M) % 2 == 0) else LOT_AISLE_PITCH_M
    for _ in range(cfg.n_parked_bicycles):
        axis, r, side, a0, a1 = sides[int(rng.integers(0, len(sides)))]
        a = rng.uniform(a0, a1)
        off = W.CURB_OFFSET + W.SIDEWALK_WIDTH - BICYCLE_WALL_INSET_M
        xy = (a, r + side * off) if axis == 0 else (r + side * off, a)
        yaw = (np.pi / 2 if axis == 0 else 0.0) + rng.normal(0, BICYCLE_YAW_STD)
        b.add_static("vehicle.bicycle", _size("vehicle.bicycle", rng), xy, yaw, True)
