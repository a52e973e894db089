"""Ray-cast LiDAR and radar models for the occlusion-aware simulator (nuScenes-shaped outputs).

Scene. The world is the global frame (metres): the ground is the plane ``z = 0``; static boxes
(buildings) and actor boxes are oriented 3D boxes ``(x, y, z, w, l, h, yaw)`` in the nuScenes
convention (``z`` is the box centre, length ``l`` along the heading, width ``w`` across). Everything
is opaque, and the first surface along a ray wins.

LiDAR (`cast_lidar`). A spinning ``LIDAR_TOP``-like sensor at the origin of ``sensor_to_global``
(about 1.84 m above the ground). It casts ``n_beams`` beams uniformly spaced in elevation from
``elevation_min_deg`` to ``elevation_max_deg`` (ring = beam index, 0 lowest) at each of
``n_azimuth`` azimuths ``-pi + (j + 1/2) 2 pi / n_azimuth`` in the sensor frame: 32 000 rays by
default. A ray returns a point when its first hit (ground, static box or actor box) lies within
``max_range``; otherwise it returns nothing. The measured range gets gaussian noise
(``range_noise_std``, along the ray, clipped at +-0.5 m) and a return is lost with probability
``dropout``; both come from the caller's ``rng``, so a seed gives identical points. Points are
``(x, y, z, intensity, ring)`` float32 rows in the sensor frame, as in a nuScenes ``.pcd.bin``.

Why actor points go 2 cm inside. Downstream, nuScenes' ``num_lidar_pts`` of a box is the
devkit's ``points_in_box`` count over the float32 point file, and the simulator's annotations must
match it exactly. A point placed on the box surface would fall on either side of the face after
noise and the float32 round trip, so a point that hits an actor is placed 2 cm past the entry
point along the ray (noise is added to that depth and the result clipped to at least 1 cm past the
entry and 1 cm before the exit; chords shorter than 2 cm get their midpoint). ``num_points`` is
then *counted*, not assumed: the float32 sensor-frame points are mapped back to the global frame in
float64 and tested against every actor box with the inclusive test of
`beyondsight.core.geometry.points_in_boxes`, so any point inside a box (whatever it hit) counts, as
the devkit counts it.

Why no point lies near an actor face. Ground points are at ``z = 0`` up to the range noise, and a
ground point can only be under a box if the ray went through the box first, so it is outside every
box; building points and noisy points lie on the free part of their ray or inside the building.
But grazing rays, a point noise pushed past a nearby face, boxes that touch, or a box bottom at
``z = 0`` under a ground point near its footprint edge can still put a point within float error of
an actor face, where two correct inclusion tests may disagree. So every point is checked, after the
float32 round trip, against every actor box whose culling window holds its ray: when its face
distance ``max(|lx| - l/2, |ly| - w/2, |lz| - h/2)`` to some box is below `FACE_CLEARANCE`
(1e-4 m) in magnitude, an actor return is moved to the midpoint of its chord through the box (the
deepest place on its ray: a grazing entry through the top face is only ``2 cm x sin(grazing)``
deep) and checked again, and any point still ambiguous is dropped (about 2e-4 of all returns in
random cluttered scenes, mostly grazing hits). The remaining points are at least 0.1 mm from every
actor face, beyond float32 error (ulp/2 < 1e-5 m in the sensor frame within 70 m, < 7e-5 m for
global coordinates below 2 km even when a reader transforms in float32 as the devkit's
``LidarPointCloud.rotate/translate`` do), so any inclusive test agrees with ``num_points``.

``visible_fraction`` of an actor is (rays whose first hit is this actor) / (rays that intersect the
actor box at all, with every occluder ignored), both counted over rays whose entry into the box is
within ``max_range``, before noise and dropout; 0 when no ray intersects the box.

A box that contains the sensor (for example the ego's own box) is treated as transparent: a sensor
inside an opaque box would see nothing.

Radar (`cast_radar`). Five radars mounted like nuScenes' ``RADAR_FRONT``, ``FRONT_LEFT``,
``FRONT_RIGHT``, ``BACK_LEFT`` and ``BACK_RIGHT`` (ego frame ``(x, y, z, yaw)``), each casting a
coarse fan: ``fov_deg`` wide in azimuth at ``azimuth_step_deg``, at ``elevations_deg``, out to
``max_range``. Occlusion is honoured exactly as for the LiDAR (first hit only). Every ray whose
first hit is an actor returns with probability ``detection_prob[0] + (detection_prob[1] -
detection_prob[0]) * reflectivity`` (the caller passes reflectivity in [0, 1]: vehicles high,
pedestrians low). The result is the number of returns per actor, summed over the radars, like
nuScenes' ``num_radar_pts``.

Speed. For each box the azimuth interval and the elevation interval its (slightly grown) volume
subtends from the sensor are bounded in closed form (the elevation bound uses the nearest
horizontal distance to the footprint, since the top edge of a box bulges above its corners'
elevations); only the rays of that window become (ray, box) candidate pairs, built with
``np.repeat``/``arange`` index arithmetic, and a vectorized slab test in each box's frame finds the
entry and exit. The first hit per ray is a ``np.minimum.at`` reduction. A tilted sensor (its z
axis off the global vertical) is handled by padding the windows by the tilt.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from ..core.geometry import NDArrayFloat, transform_points
from ..core.types import NDArrayInt

#: depth (m) past the entry point, along the ray, at which an actor return is placed.
ACTOR_POINT_INSET: float = 0.02
#: least depth (m) past the entry (and before the exit) an actor return keeps after noise.
ACTOR_POINT_MIN_INSET: float = 0.01
#: points closer than this (m) to an actor face, in face distance, are dropped (see module doc).
FACE_CLEARANCE: float = 1e-4
#: the range noise is clipped to +- this (m), which bounds how far a point can move along its ray.
_NOISE_CLIP: float = 0.5
#: boxes are grown by this (m) on each side for the angular culling, so candidate windows also
#: cover the points within `FACE_CLEARANCE` of a box and every float error.
_CULL_GROWTH: float = 0.01
#: angular slack (rad) added to every culling window.
_ANGLE_SLACK: float = 1e-7
#: stand-in for a zero direction component in the slab test (avoids 0 * inf).
_TINY: float = 1e-15

#: hit codes of `_Cast.kind` (box hits are indices >= 0 into actors then statics).
_NO_HIT: int = -2
_GROUND: int = -1

#: LiDAR intensity model: base reflectance (0-255 scale) per material.
_INTENSITY_GROUND: float = 8.0
_INTENSITY_STATIC: float = 45.0
_INTENSITY_ACTOR_MIN: float = 20.0
_INTENSITY_ACTOR_SPAN: float = 140.0
#: default actor reflectivity when the caller gives none: small footprints (pedestrians) are dim.
_PEDESTRIAN_FOOTPRINT_M2: float = 1.0
_REFLECTIVITY_SMALL: float = 0.15
_REFLECTIVITY_LARGE: float = 0.8

#: nuScenes-like radar mounts on the ego, (x, y, z, yaw) in metres / radians (calibration of the
#: nuScenes vehicle, rounded): FRONT, FRONT_LEFT, FRONT_RIGHT, BACK_LEFT, BACK_RIGHT.
RADAR_MOUNTS: tuple[tuple[float, float, float, float], ...] = (
    (3.412, 0.0, 0.5, 0.0),
    (2.422, 0.8, 0.78, math.radians(90.0)),
    (2.422, -0.8, 0.77, math.radians(-90.0)),
    (-0.562, 0.628, 0.53, math.radians(175.0)),
    (-0.562, -0.618, 0.53, math.radians(-175.0)),
)
RADAR_CHANNELS: tuple[str, ...] = (
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
)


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


@dataclass(frozen=True)
class RadarSpec:
    """Five coarse radars; ``detection_prob`` is the per-hit return probability at reflectivity 0 and 1."""

    mounts: tuple[tuple[float, float, float, float], ...] = RADAR_MOUNTS
    fov_deg: float = 120.0
    azimuth_step_deg: float = 1.0
    elevations_deg: tuple[float, ...] = (-1.5, 0.0, 1.5)
    max_range: float = 250.0
    detection_prob: tuple[float, float] = (0.05, 0.9)


@dataclass
class LidarSweep:
    """One LiDAR sweep: the point rows and the per-actor counts that annotations need."""

    points: np.ndarray  # (P, 5) float32: x, y, z, intensity, ring in the sensor frame
    num_points: np.ndarray  # (N,) int64: points inside each actor box (inclusive test, after float32)
    visible_fraction: np.ndarray  # (N,) float64: first-hit rays / intersecting rays


@dataclass(frozen=True)
class _RayGrid:
    """Rays ``beam * n_az + col`` at elevation ``elevations[beam]`` and azimuth ``az0 + col * step``."""

    elevations: NDArrayFloat  # (nb,) ascending, radians
    az0: float
    step: float
    n_az: int
    dirs: NDArrayFloat  # (nb * n_az, 3) unit directions in the sensor frame


@dataclass
class _Cast:
    """First hits of every ray of a grid, and the actor candidate pairs for point counting."""

    t: NDArrayFloat  # (R,) range of the first hit, inf when none
    kind: NDArrayInt  # (R,) _NO_HIT, _GROUND or the box index
    t_exit: NDArrayFloat  # (R,) exit range of the first-hit box (inf otherwise)
    cos_incidence: NDArrayFloat  # (R,) |cos| between the ray and the hit surface normal
    pair_ray: NDArrayInt  # (Q,) candidate pairs (ray, actor box) whose window may hold the ray
    pair_box: NDArrayInt
    n_intersecting: NDArrayInt  # (N,) rays intersecting each actor box within range


def _grid(elevations_deg: np.ndarray, az0: float, step: float, n_az: int) -> _RayGrid:
    el = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    az = az0 + step * np.arange(n_az)
    ce = np.cos(el)[:, None]
    shape = (el.size, az.size)
    dirs = np.stack(
        [ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], np.broadcast_to(np.sin(el)[:, None], shape)],
        axis=-1,
    ).reshape(-1, 3)
    dirs.setflags(write=False)
    el.setflags(write=False)
    return _RayGrid(elevations=el, az0=az0, step=step, n_az=n_az, dirs=dirs)


@lru_cache(maxsize=8)
def _lidar_grid(spec: LidarSpec) -> _RayGrid:
    """Ray grid of a LiDAR spec (cached: specs are frozen, the grid is read-only)."""
    step = 2.0 * np.pi / spec.n_azimuth
    elevations = np.linspace(spec.elevation_min_deg, spec.elevation_max_deg, spec.n_beams)
    return _grid(elevations, -np.pi + 0.5 * step, step, spec.n_azimuth)


@lru_cache(maxsize=8)
def _radar_grid(spec: RadarSpec) -> _RayGrid:
    """Ray fan of one radar of a spec, centred on the radar's x axis (cached)."""
    step = math.radians(spec.azimuth_step_deg)
    n_az = math.floor(spec.fov_deg / spec.azimuth_step_deg + 1e-9) + 1
    az0 = -0.5 * step * (n_az - 1)
    return _grid(np.sort(np.asarray(spec.elevations_deg, dtype=np.float64)), az0, step, n_az)


def _as_boxes(boxes: npt.ArrayLike) -> NDArrayFloat:
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 7))
    b = np.atleast_2d(b)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"boxes must be (N, 7) (x, y, z, w, l, h, yaw), got shape {b.shape}")
    return b


def _column_windows(
    a0: NDArrayFloat, width: NDArrayFloat, full: np.ndarray, grid: _RayGrid
) -> tuple[NDArrayInt, NDArrayInt, NDArrayInt, NDArrayInt]:
    """Azimuth column windows ``[j0, j0 + k)`` of intervals ``[a0, a0 + width]`` (two per box, for wrap).

    Returns (first window start, first length, second start, second length).
    """
    two_pi = 2.0 * np.pi
    s = np.mod(a0 - grid.az0, two_pi)
    last = grid.n_az - 1
    lo1 = np.clip(np.ceil(s / grid.step), 0, last + 1)
    hi1 = np.clip(np.floor((s + width) / grid.step), -1, last)
    lo2 = np.clip(np.ceil((s - two_pi) / grid.step), 0, last + 1)
    hi2 = np.clip(np.floor((s - two_pi + width) / grid.step), -1, last)
    lo1 = np.where(full, 0, lo1)
    hi1 = np.where(full, last, hi1)
    hi2 = np.where(full, -1, hi2)
    k1 = np.maximum(hi1 - lo1 + 1, 0)
    k2 = np.maximum(hi2 - lo2 + 1, 0)
    return lo1.astype(np.int64), k1.astype(np.int64), lo2.astype(np.int64), k2.astype(np.int64)


def _cast(
    origin: NDArrayFloat,
    rotation: NDArrayFloat,
    grid: _RayGrid,
    boxes: NDArrayFloat,
    n_actor: int,
    max_range: float,
    cull_range: float,
    want_pairs: bool,
) -> _Cast:
    """First hit of every ray of ``grid`` from ``origin`` (rays rotated to global by ``rotation``).

    ``boxes`` holds the actors first (``n_actor`` of them) then the static boxes. Rays are culled per
    box by the angular window the box subtends (see the module doc), so the cost scales with the
    number of (ray, box) pairs that can actually meet, not rays x boxes.
    """
    n_rays = grid.dirs.shape[0]
    d_global = grid.dirs @ rotation.T  # (R, 3)
    dz = d_global[:, 2]

    # ground plane z = 0
    oz = float(origin[2])
    t_ground = np.full(n_rays, np.inf)
    if oz > 0.0:
        down = dz < 0.0
        t_ground[down] = -oz / dz[down]
        t_ground[t_ground > max_range] = np.inf

    best = np.full(n_rays, np.inf)
    kind = np.full(n_rays, _NO_HIT, dtype=np.int64)
    t_exit = np.full(n_rays, np.inf)
    cos_inc = np.abs(dz)  # ground normal is +z
    empty_i = np.zeros(0, dtype=np.int64)
    n_intersecting = np.zeros(n_actor, dtype=np.int64)

    k_boxes = boxes.shape[0]
    if k_boxes == 0:
        ground = np.isfinite(t_ground)
        kind[ground] = _GROUND
        return _Cast(t_ground, kind, t_exit, cos_inc, empty_i, empty_i, n_intersecting)

    # --- angular windows, in the level frame (origin at the sensor, z up, x = sensor x projected) ---
    psi = math.atan2(rotation[1, 0], rotation[0, 0])
    tilt = math.acos(min(1.0, max(-1.0, float(rotation[2, 2]))))
    el_extreme = min(float(np.max(np.abs(grid.elevations))) + tilt, math.radians(89.0))
    pad_el = tilt + _ANGLE_SLACK
    pad_az = math.asin(min(1.0, math.sin(tilt) / math.cos(el_extreme))) + _ANGLE_SLACK if tilt > 0 else 0.0
    pad_az += _ANGLE_SLACK

    rel = boxes[:, :3] - origin  # box centres relative to the sensor
    yaw = boxes[:, 6]
    cb, sb = np.cos(yaw), np.sin(yaw)
    # the sensor in each box's frame
    ox = -(cb * rel[:, 0] + sb * rel[:, 1])
    oy = -(-sb * rel[:, 0] + cb * rel[:, 1])
    ozb = -rel[:, 2]
    hx, hy, hz = 0.5 * boxes[:, 4], 0.5 * boxes[:, 3], 0.5 * boxes[:, 5]
    ghx, ghy = hx + _CULL_GROWTH, hy + _CULL_GROWTH
    rmin = np.hypot(np.maximum(np.abs(ox) - ghx, 0.0), np.maximum(np.abs(oy) - ghy, 0.0))

    # footprint corners relative to the sensor, rotated into the level frame
    cp, sp = math.cos(psi), math.sin(psi)
    cx = cp * rel[:, 0] + sp * rel[:, 1]
    cy = -sp * rel[:, 0] + cp * rel[:, 1]
    cyl, syl = np.cos(yaw - psi), np.sin(yaw - psi)
    sx = np.array([1.0, 1.0, -1.0, -1.0])
    sy = np.array([1.0, -1.0, -1.0, 1.0])
    lx = sx[None, :] * ghx[:, None]
    ly = sy[None, :] * ghy[:, None]
    px = cx[:, None] + cyl[:, None] * lx - syl[:, None] * ly
    py = cy[:, None] + syl[:, None] * lx + cyl[:, None] * ly
    rmax = np.sqrt(np.max(px * px + py * py, axis=1))
    az_c = np.arctan2(cy, cx)
    rel_az = np.mod(np.arctan2(py, px) - az_c[:, None] + np.pi, 2.0 * np.pi) - np.pi
    a0 = az_c + rel_az.min(axis=1) - pad_az
    width = rel_az.max(axis=1) - rel_az.min(axis=1) + 2.0 * pad_az
    full = (rmin <= 0.0) | (width >= 2.0 * np.pi)

    z_top = rel[:, 2] + hz + _CULL_GROWTH
    z_bot = rel[:, 2] - hz - _CULL_GROWTH
    el_hi = np.arctan2(z_top, np.where(z_top > 0.0, rmin, rmax)) + pad_el
    el_lo = np.arctan2(z_bot, np.where(z_bot < 0.0, rmin, rmax)) - pad_el
    i0 = np.searchsorted(grid.elevations, el_lo, side="left")
    i1 = np.searchsorted(grid.elevations, el_hi, side="right")
    n_b = np.where(rmin <= cull_range, i1 - i0, 0)

    j1, k1, j2, k2 = _column_windows(a0, width, full, grid)
    seg_box = np.concatenate([np.arange(k_boxes), np.arange(k_boxes)])
    seg_j0 = np.concatenate([j1, j2])
    seg_k = np.concatenate([k1, k2])
    seg_i0 = np.concatenate([i0, i0])
    counts = seg_k * np.concatenate([n_b, n_b])
    keep = counts > 0
    seg_box, seg_j0, seg_k, seg_i0, counts = (
        seg_box[keep],
        seg_j0[keep],
        seg_k[keep],
        seg_i0[keep],
        counts[keep],
    )
    total = int(counts.sum())

    if total == 0:
        ground = np.isfinite(t_ground)
        kind[ground] = _GROUND
        return _Cast(t_ground, kind, t_exit, cos_inc, empty_i, empty_i, n_intersecting)

    # --- (ray, box) candidate pairs ---
    starts = np.cumsum(counts) - counts
    local = np.arange(total, dtype=np.int64) - np.repeat(starts, counts)
    seg_params = np.repeat(np.stack([seg_k, seg_i0, seg_j0, seg_box]), counts, axis=1)
    beam, col = np.divmod(local, seg_params[0])
    ray = (beam + seg_params[1]) * grid.n_az + col + seg_params[2]
    box = seg_params[3]

    # --- slab test in each box's frame ---
    per_box = np.stack([cb, sb, ox, oy, ozb, hx, hy, hz])
    pb = np.repeat(per_box[:, seg_box], counts, axis=1)
    inv_z_ray = 1.0 / np.where(np.abs(dz) < _TINY, _TINY, dz)
    dr = np.stack([d_global[:, 0], d_global[:, 1], inv_z_ray])[:, ray]
    dlx = pb[0] * dr[0] + pb[1] * dr[1]
    dly = pb[0] * dr[1] - pb[1] * dr[0]
    dlx[np.abs(dlx) < _TINY] = _TINY
    dly[np.abs(dly) < _TINY] = _TINY
    inv_x = 1.0 / dlx
    inv_y = 1.0 / dly
    inv_z = dr[2]
    mid_x, half_x = -pb[2] * inv_x, pb[5] * np.abs(inv_x)
    mid_y, half_y = -pb[3] * inv_y, pb[6] * np.abs(inv_y)
    mid_z, half_z = -pb[4] * inv_z, pb[7] * np.abs(inv_z)
    tn_x, tn_y, tn_z = mid_x - half_x, mid_y - half_y, mid_z - half_z
    t_near = np.maximum(np.maximum(tn_x, tn_y), tn_z)
    t_far = np.minimum(np.minimum(mid_x + half_x, mid_y + half_y), mid_z + half_z)
    hit = (t_near > 0.0) & (t_near <= t_far) & (t_near <= max_range)

    hit_idx = np.flatnonzero(hit)
    h_ray, h_t = ray[hit_idx], t_near[hit_idx]
    np.minimum.at(best, h_ray, h_t)
    first = np.minimum(best, t_ground)
    win = hit_idx[h_t <= first[h_ray]]
    winner = np.full(n_rays, -1, dtype=np.int64)
    winner[ray[win]] = win
    box_rays = np.flatnonzero(winner >= 0)
    w = winner[box_rays]
    kind[box_rays] = box[w]
    t_exit[box_rays] = t_far[w]
    wt = t_near[w]
    cos_inc[box_rays] = np.where(
        tn_x[w] == wt, np.abs(dlx[w]), np.where(tn_y[w] == wt, np.abs(dly[w]), np.abs(dz[ray[w]]))
    )
    ground_rays = (kind == _NO_HIT) & np.isfinite(t_ground)
    kind[ground_rays] = _GROUND

    h_box = box[hit_idx]
    n_intersecting = np.bincount(h_box[h_box < n_actor], minlength=n_actor).astype(np.int64)
    if want_pairs:
        actor_pairs = box < n_actor
        pair_ray, pair_box = ray[actor_pairs], box[actor_pairs]
    else:
        pair_ray = pair_box = empty_i
    return _Cast(first, kind, t_exit, np.clip(cos_inc, 0.0, 1.0), pair_ray, pair_box, n_intersecting)


def _face_distance(pose: NDArrayFloat, xyz32: np.ndarray, boxes: NDArrayFloat) -> NDArrayFloat:
    """Face distance ``max(|lx| - l/2, |ly| - w/2, |lz| - h/2)`` of float32 sensor-frame points to boxes.

    Row-wise (point i against box i). Non-positive means inside with the inclusive test of
    `beyondsight.core.geometry.points_in_boxes` (same arithmetic), evaluated on the float32 point
    mapped to the global frame in float64, exactly as a reader of the point file sees it.
    """
    p_global = transform_points(pose, xyz32.astype(np.float64))
    d = p_global - boxes[:, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    ex = np.abs(c * d[:, 0] + s * d[:, 1]) - 0.5 * boxes[:, 4]
    ey = np.abs(-s * d[:, 0] + c * d[:, 1]) - 0.5 * boxes[:, 3]
    ez = np.abs(d[:, 2]) - 0.5 * boxes[:, 5]
    return np.maximum(np.maximum(ex, ey), ez)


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
    base = np.where(kind == _GROUND, _INTENSITY_GROUND, _INTENSITY_STATIC)
    is_actor = (kind >= 0) & (kind < n_actor)
    base[is_actor] = _INTENSITY_ACTOR_MIN + _INTENSITY_ACTOR_SPAN * reflectivity[kind[is_actor]]
    falloff = 1.0 - 0.5 * np.clip(rng_m / max_range, 0.0, 1.0)
    return np.clip(np.round(base * (0.3 + 0.7 * cos_inc) * falloff), 0.0, 255.0)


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
    guessed from the footprint (pedestrian-sized boxes dim). See the module doc for the model and the
    counting contract of ``num_points``.
    """
    pose = np.asarray(sensor_to_global, dtype=np.float64)
    actors = _as_boxes(actor_boxes)
    statics = _as_boxes(static_boxes)
    n_actor = actors.shape[0]
    refl = (
        _default_reflectivity(actors)
        if actor_reflectivity is None
        else np.clip(np.asarray(actor_reflectivity, dtype=np.float64).reshape(n_actor), 0.0, 1.0)
    )
    grid = _lidar_grid(spec)
    cull_range = spec.max_range + ACTOR_POINT_INSET + _NOISE_CLIP + 2.0 * _CULL_GROWTH
    cast = _cast(
        pose[:3, 3],
        pose[:3, :3],
        grid,
        np.vstack([actors, statics]),
        n_actor,
        spec.max_range,
        cull_range,
        True,
    )

    rays = np.flatnonzero(cast.kind != _NO_HIT)
    n_hit = rays.size
    noise = np.clip(rng.normal(0.0, spec.range_noise_std, n_hit), -_NOISE_CLIP, _NOISE_CLIP)
    kept = rng.random(n_hit) >= spec.dropout
    # weak returns: a dark surface far away falls under the detection threshold
    p_return = np.ones(n_hit)
    hit_actor = (cast.kind[rays] >= 0) & (cast.kind[rays] < n_actor)
    r50 = spec.half_return_range * np.sqrt(np.maximum(refl[cast.kind[rays][hit_actor]], 1e-3))
    p_return[hit_actor] = 1.0 / (1.0 + (cast.t[rays][hit_actor] / r50) ** 4)
    kept &= rng.random(n_hit) < p_return

    t = cast.t[rays]
    kind = cast.kind[rays]
    is_actor = (kind >= 0) & (kind < n_actor)
    t_pt = np.maximum(t + noise, 1e-3)
    ta, te = t[is_actor], cast.t_exit[rays[is_actor]]
    inset = np.clip(
        ta + ACTOR_POINT_INSET + noise[is_actor], ta + ACTOR_POINT_MIN_INSET, te - ACTOR_POINT_MIN_INSET
    )
    t_pt[is_actor] = np.where(te - ta < 2.0 * ACTOR_POINT_MIN_INSET, 0.5 * (ta + te), inset)

    rays, kind, t_pt = rays[kept], kind[kept], t_pt[kept]
    is_actor_kept = (kind >= 0) & (kind < n_actor)
    xyz32 = (t_pt[:, None] * grid.dirs[rays]).astype(np.float32)

    # count (and police) points inside actor boxes, after the float32 round trip
    n_pts = rays.size
    inside_count = np.zeros(n_actor, dtype=np.int64)
    good = np.ones(n_pts, dtype=bool)
    if n_actor and n_pts and cast.pair_ray.size:
        point_of_ray = np.full(grid.dirs.shape[0], -1, dtype=np.int64)
        point_of_ray[rays] = np.arange(n_pts)
        pi = point_of_ray[cast.pair_ray]
        m = pi >= 0
        pi, pbox = pi[m], cast.pair_box[m]
        face = _face_distance(pose, xyz32[pi], actors[pbox])
        bad = np.zeros(n_pts, dtype=bool)
        bad[pi[np.abs(face) < FACE_CLEARANCE]] = True
        # an actor return too close to a face (a grazing entry) moves to the middle of its chord,
        # the deepest place on its ray; whatever is still ambiguous after that is dropped
        retry = np.flatnonzero(bad & is_actor_kept)
        if retry.size:
            t_pt[retry] = 0.5 * (cast.t[rays[retry]] + cast.t_exit[rays[retry]])
            xyz32[retry] = (t_pt[retry, None] * grid.dirs[rays[retry]]).astype(np.float32)
            again = bad[pi]
            face[again] = _face_distance(pose, xyz32[pi[again]], actors[pbox[again]])
            bad[:] = False
            bad[pi[np.abs(face) < FACE_CLEARANCE]] = True
        good = ~bad
        inside = (face <= 0.0) & good[pi]
        inside_count = np.bincount(pbox[inside], minlength=n_actor).astype(np.int64)

    rays, kind, t_pt, xyz32 = rays[good], kind[good], t_pt[good], xyz32[good]
    intensity = _intensity(kind, n_actor, refl, cast.cos_incidence[rays], t_pt, spec.max_range)
    points = np.empty((rays.size, 5), dtype=np.float32)
    points[:, :3] = xyz32
    points[:, 3] = intensity
    points[:, 4] = rays // grid.n_az

    first_hits = np.bincount(cast.kind[(cast.kind >= 0) & (cast.kind < n_actor)], minlength=n_actor)
    denom = cast.n_intersecting
    visible = np.divide(first_hits, denom, out=np.zeros(n_actor), where=denom > 0)
    return LidarSweep(points=points, num_points=inside_count, visible_fraction=np.minimum(visible, 1.0))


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
    actors = _as_boxes(actor_boxes)
    n_actor = actors.shape[0]
    refl = np.clip(np.asarray(reflectivity, dtype=np.float64).reshape(n_actor), 0.0, 1.0)
    p_lo, p_hi = spec.detection_prob
    p_detect = p_lo + (p_hi - p_lo) * refl
    boxes = np.vstack([actors, _as_boxes(static_boxes)])
    grid = _radar_grid(spec)
    counts = np.zeros(n_actor, dtype=np.int64)
    for mount in spec.mounts:
        m = pose @ _mount_matrix(*mount)
        cast = _cast(m[:3, 3], m[:3, :3], grid, boxes, n_actor, spec.max_range, spec.max_range, False)
        hit_actor = cast.kind[(cast.kind >= 0) & (cast.kind < n_actor)]
        returned = rng.random(hit_actor.size) < p_detect[hit_actor]
        counts += np.bincount(hit_actor[returned], minlength=n_actor)
    return counts


def write_pcd_bin(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write nuScenes ``.pcd.bin`` rows (float32, 5 per point) atomically (temp file + ``os.replace``).

    Atomic so that a crashed or parallel writer never leaves a truncated file that a later reader
    would silently reshape into wrong points.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 5:
        raise ValueError(f"points must be (P, 5), got shape {pts.shape}")
    data = np.ascontiguousarray(pts, dtype=np.float32).tobytes()
    target = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(target))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pcd.bin", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
