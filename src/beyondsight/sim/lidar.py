"""The spinning roof LiDAR: rays, range noise, dropout and weak returns, point placement, intensity.

A ``LIDAR_TOP``-like sensor at the origin of ``sensor_to_global`` (about 1.84 m above the ground)
casts ``n_beams`` beams uniformly spaced in elevation from ``elevation_min_deg`` to
``elevation_max_deg`` (ring = beam index, 0 lowest) at each of ``n_azimuth`` azimuths
``-pi + (j + 1/2) 2 pi / n_azimuth`` in the sensor frame. A ray returns a point when its first hit
(ground, static box or actor box, `raycast`) lies within ``max_range``; otherwise it returns
nothing. The measured range gets gaussian noise (``range_noise_std``, along the ray, clipped at
+-0.5 m) and a return is lost with probability ``dropout``; both come from the caller's ``rng``, so
a seed gives identical points. Points are ``(x, y, z, intensity, ring)`` float32 rows in the sensor
frame, as in a nuScenes ``.pcd.bin``.

Why actor points go 2 cm inside. A point placed on the box surface would fall on either side of the
face after noise and the float32 round trip, and ``num_points`` (`counts`) must agree with any
reader's inclusion test. So a point that hits an actor is placed 2 cm past the entry point along
the ray (noise is added to that depth and the result clipped to at least 1 cm past the entry and
1 cm before the exit; chords shorter than 2 cm get their midpoint).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt

from ..core.geometry import NDArrayFloat
from ..core.types import NDArrayInt
from .counts import count_points, visible_fraction
from .raycast import CULL_GROWTH, GROUND, NO_HIT, RayGrid, as_boxes, cast_rays, ray_grid

#: depth (m) past the entry point, along the ray, at which an actor return is placed.
ACTOR_POINT_INSET: Final[float] = 0.02
#: least depth (m) past the entry (and before the exit) an actor return keeps after noise.
ACTOR_POINT_MIN_INSET: Final[float] = 0.01
#: the range noise is clipped to +- this (m), which bounds how far a point can move along its ray.
_NOISE_CLIP: Final[float] = 0.5
#: least range (m) of a point after noise.
_MIN_POINT_RANGE: Final[float] = 1e-3
#: weak returns: reflectivity floor, and the power of the range falloff of the return probability.
_MIN_REFLECTIVITY: Final[float] = 1e-3
_RETURN_FALLOFF_POWER: Final[int] = 4

#: LiDAR intensity model: base reflectance (0-255 scale) per material.
_INTENSITY_GROUND: Final[float] = 8.0
_INTENSITY_STATIC: Final[float] = 45.0
_INTENSITY_ACTOR_MIN: Final[float] = 20.0
_INTENSITY_ACTOR_SPAN: Final[float] = 140.0
#: intensity = base x (ambient + lambert x cos incidence) x (1 - falloff x range / max range).
_INTENSITY_AMBIENT: Final[float] = 0.3
_INTENSITY_LAMBERT: Final[float] = 0.7
_INTENSITY_RANGE_FALLOFF: Final[float] = 0.5
#: default actor reflectivity when the caller gives none: small footprints (pedestrians) are dim.
_PEDESTRIAN_FOOTPRINT_M2: Final[float] = 1.0
_REFLECTIVITY_SMALL: Final[float] = 0.15
_REFLECTIVITY_LARGE: Final[float] = 0.8


@dataclass(frozen=True)
class LidarSpec:
    """A nuScenes-like 32-beam roof LiDAR (HDL-32E geometry, coarser azimuth)."""

    n_beams: int = 32
    elevation_min_deg: float = -30.67
    elevation_max_deg: float = 10.67
    n_azimuth: int = 1000
    max_range: float = 70.0
    range_noise_std: float = 0.01
    dropout: float = 0.02
    #: range (m) at which half the returns of a fully reflective actor are lost; it scales with
    #: sqrt(reflectivity), so dark cars and dark clothes vanish from the point cloud much sooner
    half_return_range: float = 60.0


@dataclass
class LidarSweep:
    """One LiDAR sweep: the point rows and the per-actor counts that annotations need."""

    points: np.ndarray  # (P, 5) float32: x, y, z, intensity, ring in the sensor frame
    num_points: np.ndarray  # (N,) int64: points inside each actor box (inclusive test, after float32)
    visible_fraction: np.ndarray  # (N,) float64: first-hit rays / intersecting rays
    actor_returns: np.ndarray  # (N,) int64: points of ``points`` whose ray hit this actor first


@lru_cache(maxsize=8)
def lidar_grid(spec: LidarSpec) -> RayGrid:
    """Ray grid of a LiDAR spec (cached: specs are frozen, the grid is read-only)."""
    step = 2.0 * np.pi / spec.n_azimuth
    elevations = np.linspace(spec.elevation_min_deg, spec.elevation_max_deg, spec.n_beams)
    return ray_grid(elevations, -np.pi + 0.5 * step, step, spec.n_azimuth)


def _default_reflectivity(actors: NDArrayFloat) -> NDArrayFloat:
    """Reflectivity guess from the footprint: pedestrian-sized boxes are dim, the rest bright."""
    small = actors[:, 3] * actors[:, 4] < _PEDESTRIAN_FOOTPRINT_M2
    return np.where(small, _REFLECTIVITY_SMALL, _REFLECTIVITY_LARGE)


def _intensity(
    kind: NDArrayInt,
    n_actor: int,
    reflectivity: NDArrayFloat,
    cos_inc: NDArrayFloat,
    rng_m: NDArrayFloat,
    max_range: float,
) -> NDArrayFloat:
    """Intensity in [0, 255]: material reflectance x (0.3 + 0.7 cos incidence) x a gentle range falloff."""
    base = np.where(kind == GROUND, _INTENSITY_GROUND, _INTENSITY_STATIC)
    is_actor = (kind >= 0) & (kind < n_actor)
    base[is_actor] = _INTENSITY_ACTOR_MIN + _INTENSITY_ACTOR_SPAN * reflectivity[kind[is_actor]]
    falloff = 1.0 - _INTENSITY_RANGE_FALLOFF * np.clip(rng_m / max_range, 0.0, 1.0)
    return np.clip(np.round(base * (_INTENSITY_AMBIENT + _INTENSITY_LAMBERT * cos_inc) * falloff), 0.0, 255.0)


def cast_lidar(
    sensor_to_global: np.ndarray,
    actor_boxes: npt.ArrayLike,
    static_boxes: npt.ArrayLike,
    rng: np.random.Generator,
    spec: LidarSpec = LidarSpec(),
    *,
    actor_reflectivity: npt.ArrayLike | None = None,
) -> LidarSweep:
    """One LiDAR sweep from the pose ``sensor_to_global`` (4x4) against ground, statics and actors.

    ``actor_reflectivity`` (optional, (N,) in [0, 1]) only shapes the intensity; when omitted it is
    guessed from the footprint (pedestrian-sized boxes dim). See the module doc for the model, and
    `counts` for the counting contract of ``num_points``.
    """
    pose = np.asarray(sensor_to_global, dtype=np.float64)
    actors = as_boxes(actor_boxes)
    statics = as_boxes(static_boxes)
    n_actor = actors.shape[0]
    refl = (
        _default_reflectivity(actors)
        if actor_reflectivity is None
        else np.clip(np.asarray(actor_reflectivity, dtype=np.float64).reshape(n_actor), 0.0, 1.0)
    )
    grid = lidar_grid(spec)
    cull_range = spec.max_range + ACTOR_POINT_INSET + _NOISE_CLIP + 2.0 * CULL_GROWTH
    cast = cast_rays(
        pose[:3, 3],
        pose[:3, :3],
        grid,
        np.vstack([actors, statics]),
        n_actor,
        spec.max_range,
        cull_range,
        True,
    )

    rays = np.flatnonzero(cast.kind != NO_HIT)
    n_hit = rays.size
    noise = np.clip(rng.normal(0.0, spec.range_noise_std, n_hit), -_NOISE_CLIP, _NOISE_CLIP)
    kept = rng.random(n_hit) >= spec.dropout
    # weak returns: a dark surface far away falls under the detection threshold
    p_return = np.ones(n_hit)
    hit_actor = (cast.kind[rays] >= 0) & (cast.kind[rays] < n_actor)
    r50 = spec.half_return_range * np.sqrt(np.maximum(refl[cast.kind[rays][hit_actor]], _MIN_REFLECTIVITY))
    p_return[hit_actor] = 1.0 / (1.0 + (cast.t[rays][hit_actor] / r50) ** _RETURN_FALLOFF_POWER)
    kept &= rng.random(n_hit) < p_return

    t = cast.t[rays]
    kind = cast.kind[rays]
    is_actor = (kind >= 0) & (kind < n_actor)
    t_pt = np.maximum(t + noise, _MIN_POINT_RANGE)
    ta, te = t[is_actor], cast.t_exit[rays[is_actor]]
    inset = np.clip(
        ta + ACTOR_POINT_INSET + noise[is_actor], ta + ACTOR_POINT_MIN_INSET, te - ACTOR_POINT_MIN_INSET
    )
    t_pt[is_actor] = np.where(te - ta < 2.0 * ACTOR_POINT_MIN_INSET, 0.5 * (ta + te), inset)

    rays, kind, t_pt = rays[kept], kind[kept], t_pt[kept]
    is_actor_kept = (kind >= 0) & (kind < n_actor)
    xyz32 = (t_pt[:, None] * grid.dirs[rays]).astype(np.float32)

    # count (and police) points inside actor boxes, after the float32 round trip
    inside_count, good = count_points(pose, actors, grid, cast, rays, t_pt, xyz32, is_actor_kept)
    rays, kind, t_pt, xyz32 = rays[good], kind[good], t_pt[good], xyz32[good]
    intensity = _intensity(kind, n_actor, refl, cast.cos_incidence[rays], t_pt, spec.max_range)
    points = np.empty((rays.size, 5), dtype=np.float32)
    points[:, :3] = xyz32
    points[:, 3] = intensity
    points[:, 4] = rays // grid.n_az
    returns = np.bincount(kind[(kind >= 0) & (kind < n_actor)], minlength=n_actor).astype(np.int64)
    return LidarSweep(
        points=points,
        num_points=inside_count,
        visible_fraction=visible_fraction(cast, n_actor),
        actor_returns=returns,
    )
