"""The actor state of a scene, kept as arrays so that every actor is stepped and sensed at once.

Also the per-category constants the rest of the simulator reads: nuScenes mean box sizes and
radar reflectivity.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat

#: mean (w, l, h) per nuScenes category, from the nuScenes statistics.
MEAN_SIZE: Final[dict[str, tuple[float, float, float]]] = {
    "vehicle.car": (1.95, 4.61, 1.70),
    "vehicle.truck": (2.32, 6.23, 2.40),
    "vehicle.bus.rigid": (2.98, 11.1, 3.75),
    "vehicle.trailer": (2.90, 12.3, 3.90),
    "vehicle.construction": (2.80, 6.40, 3.20),
    "vehicle.motorcycle": (0.75, 2.04, 1.50),
    "vehicle.bicycle": (0.59, 1.78, 1.30),
    "human.pedestrian.adult": (0.67, 0.73, 1.77),
    "movable_object.trafficcone": (0.46, 0.45, 0.80),
    "movable_object.barrier": (2.22, 0.62, 1.08),
}

#: how strongly a category returns radar energy (probability scale of a radar hit).
REFLECTIVITY: Final[dict[str, float]] = {
    "vehicle.car": 0.7,
    "vehicle.truck": 0.9,
    "vehicle.bus.rigid": 0.9,
    "vehicle.trailer": 0.9,
    "vehicle.construction": 0.9,
    "vehicle.motorcycle": 0.4,
    "vehicle.bicycle": 0.2,
    "human.pedestrian.adult": 0.1,
    "movable_object.trafficcone": 0.1,
    "movable_object.barrier": 0.3,
}

#: `Actors.kind` values: never moves; follows a lane path; follows a sidewalk path.
KIND_STATIC: Final[int] = 0
KIND_VEHICLE: Final[int] = 1
KIND_PEDESTRIAN: Final[int] = 2


@dataclass
class Actors:
    """Struct-of-arrays state of all actors of a scene. Row 0 is the ego (never annotated)."""

    category: list[str]
    size: NDArrayFloat  # (N, 3) w, l, h
    kind: np.ndarray  # (N,) KIND_*
    parked: np.ndarray  # (N,) bool: a vehicle that never moves (attribute vehicle.parked)
    path: np.ndarray  # (N,) path index, -1 for static actors
    s: NDArrayFloat
    v: NDArrayFloat
    v0: NDArrayFloat  # desired speed
    a_max: NDArrayFloat
    b: NDArrayFloat
    headway: NDArrayFloat
    s0: NDArrayFloat
    xy: NDArrayFloat  # (N, 2) current position
    yaw: NDArrayFloat  # (N,)
    accel: NDArrayFloat  # (N,)
    in_scene: np.ndarray  # (N,) bool

    @property
    def n(self) -> int:
        return len(self.category)

    @property
    def velocity(self) -> NDArrayFloat:
        return self.v[:, None] * np.stack([np.cos(self.yaw), np.sin(self.yaw)], -1)

    def boxes(self) -> NDArrayFloat:
        """(N, 7) boxes standing on the ground."""
        return np.column_stack([self.xy, self.size[:, 2] / 2, self.size, self.yaw])
