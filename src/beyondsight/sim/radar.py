"""The five coarse radars: occlusion-aware return counts per actor, like nuScenes' ``num_radar_pts``.

Five radars mounted like nuScenes' ``RADAR_FRONT``, ``FRONT_LEFT``, ``FRONT_RIGHT``, ``BACK_LEFT`` and
``BACK_RIGHT`` (ego frame ``(x, y, z, yaw)``), each casting a coarse fan: ``fov_deg`` wide in azimuth
at ``azimuth_step_deg``, at ``elevations_deg``, out to ``max_range``. Occlusion is honoured exactly
as for the LiDAR (first hit only, `raycast`). Every ray whose first hit is an actor returns with
probability ``detection_prob[0] + (detection_prob[1] - detection_prob[0]) * reflectivity`` (the
caller passes reflectivity in [0, 1]: vehicles high, pedestrians low). The result is the number of
returns per actor, summed over the radars. Only counts are simulated, no radar points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt

from ..core.geometry import NDArrayFloat
from ..core.types import NDArrayInt
from .raycast import RayGrid, as_boxes, cast_rays, ray_grid

#: nuScenes-like radar mounts on the ego, (x, y, z, yaw) in metres / radians (calibration of the
#: nuScenes vehicle, rounded): FRONT, FRONT_LEFT, FRONT_RIGHT, BACK_LEFT, BACK_RIGHT.
RADAR_MOUNTS: Final[tuple[tuple[float, float, float, float], ...]] = (
    (3.412, 0.0, 0.5, 0.0),
    (2.422, 0.8, 0.78, math.radians(90.0)),
    (2.422, -0.8, 0.77, math.radians(-90.0)),
    (-0.562, 0.628, 0.53, math.radians(175.0)),
    (-0.562, -0.618, 0.53, math.radians(-175.0)),
)
#: the nuScenes channel names of the mounts, in the same order.
RADAR_CHANNELS: Final[tuple[str, ...]] = (
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
)
#: float slack in the number of azimuth steps of a fan (a fov that is a whole number of steps).
_FAN_EPS: Final[float] = 1e-9


@dataclass(frozen=True)
class RadarSpec:
    """Five coarse radars; ``detection_prob`` is the per-hit return probability at reflectivity 0 and 1."""

    mounts: tuple[tuple[float, float, float, float], ...] = RADAR_MOUNTS
    fov_deg: float = 120.0
    azimuth_step_deg: float = 1.0
    elevations_deg: tuple[float, ...] = (-1.5, 0.0, 1.5)
    max_range: float = 250.0
    detection_prob: tuple[float, float] = (0.05, 0.9)


@lru_cache(maxsize=8)
def radar_grid(spec: RadarSpec) -> RayGrid:
    """Ray fan of one radar of a spec, centred on the radar's x axis (cached)."""
    step = math.radians(spec.azimuth_step_deg)
    n_az = math.floor(spec.fov_deg / spec.azimuth_step_deg + _FAN_EPS) + 1
    az0 = -0.5 * step * (n_az - 1)
    return ray_grid(np.sort(np.asarray(spec.elevations_deg, dtype=np.float64)), az0, step, n_az)


def _mount_matrix(x: float, y: float, z: float, yaw: float) -> NDArrayFloat:
    m = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = (x, y, z)
    return m


def cast_radar(
    ego_to_global: np.ndarray,
    actor_boxes: npt.ArrayLike,
    static_boxes: npt.ArrayLike,
    reflectivity: npt.ArrayLike,
    rng: np.random.Generator,
    spec: RadarSpec = RadarSpec(),
) -> NDArrayInt:
    """Radar returns per actor ``(N,)`` int64, summed over the radars of ``spec`` (first hit only)."""
    pose = np.asarray(ego_to_global, dtype=np.float64)
    actors = as_boxes(actor_boxes)
    n_actor = actors.shape[0]
    refl = np.clip(np.asarray(reflectivity, dtype=np.float64).reshape(n_actor), 0.0, 1.0)
    p_lo, p_hi = spec.detection_prob
    p_detect = p_lo + (p_hi - p_lo) * refl
    boxes = np.vstack([actors, as_boxes(static_boxes)])
    grid = radar_grid(spec)
    counts = np.zeros(n_actor, dtype=np.int64)
    for mount in spec.mounts:
        m = pose @ _mount_matrix(*mount)
        cast = cast_rays(m[:3, 3], m[:3, :3], grid, boxes, n_actor, spec.max_range, spec.max_range, False)
        hit_actor = cast.kind[(cast.kind >= 0) & (cast.kind < n_actor)]
        returned = rng.random(hit_actor.size) < p_detect[hit_actor]
        counts += np.bincount(hit_actor[returned], minlength=n_actor)
    return counts
