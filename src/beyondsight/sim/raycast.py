"""First-hit ray casting against the ground plane and oriented boxes, shared by the LiDAR and radars.

Scene. The world is the global frame (metres): the ground is the plane ``z = 0``; static boxes
(buildings) and actor boxes are oriented 3D boxes ``(x, y, z, w, l, h, yaw)`` in the nuScenes
convention (``z`` is the box centre, length ``l`` along the heading, width ``w`` across). Everything
is opaque, and the first surface along a ray wins. A box that contains the sensor (for example the
ego's own box) is treated as transparent: a sensor inside an opaque box would see nothing.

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
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from ..core.geometry import NDArrayFloat
from ..core.types import NDArrayInt

#: boxes are grown by this (m) on each side for the angular culling, so candidate windows also
#: cover the points within `counts.FACE_CLEARANCE` of a box and every float error.
CULL_GROWTH: Final[float] = 0.01
#: angular slack (rad) added to every culling window.
_ANGLE_SLACK: Final[float] = 1e-7
#: stand-in for a zero direction component in the slab test (avoids 0 * inf).
_TINY: Final[float] = 1e-15
#: the culling windows reach at most this elevation (deg), where the azimuth padding stays finite.
_MAX_WINDOW_ELEVATION_DEG: Final[float] = 89.0

#: hit codes of `RayCast.kind` (box hits are indices >= 0 into actors then statics).
NO_HIT: Final[int] = -2
GROUND: Final[int] = -1


@dataclass(frozen=True)
class RayGrid:
    """Rays ``beam * n_az + col`` at elevation ``elevations[beam]`` and azimuth ``az0 + col * step``."""

    elevations: NDArrayFloat  # (nb,) ascending, radians
    az0: float
    step: float
    n_az: int
    dirs: NDArrayFloat  # (nb * n_az, 3) unit directions in the sensor frame


@dataclass
class RayCast:
    """First hits of every ray of a grid, and the actor candidate pairs for point counting."""

    t: NDArrayFloat  # (R,) range of the first hit, inf when none
    kind: NDArrayInt  # (R,) NO_HIT, GROUND or the box index
    t_exit: NDArrayFloat  # (R,) exit range of the first-hit box (inf otherwise)
    cos_incidence: NDArrayFloat  # (R,) |cos| between the ray and the hit surface normal
    pair_ray: NDArrayInt  # (Q,) candidate pairs (ray, actor box) whose window may hold the ray
    pair_box: NDArrayInt
    n_intersecting: NDArrayInt  # (N,) rays intersecting each actor box within range


def ray_grid(elevations_deg: np.ndarray, az0: float, step: float, n_az: int) -> RayGrid:
    """The read-only grid of rays at ``elevations_deg`` (ascending) and ``n_az`` azimuths from ``az0``."""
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
    return RayGrid(elevations=el, az0=az0, step=step, n_az=n_az, dirs=dirs)


def as_boxes(boxes: npt.ArrayLike) -> NDArrayFloat:
    """``boxes`` as an (N, 7) float64 array (``(0, 7)`` when empty); ValueError for any other shape."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 7))
    b = np.atleast_2d(b)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"boxes must be (N, 7) (x, y, z, w, l, h, yaw), got shape {b.shape}")
    return b


def _column_windows(
    a0: NDArrayFloat, width: NDArrayFloat, full: np.ndarray, grid: RayGrid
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


def cast_rays(
    origin: NDArrayFloat,
    rotation: NDArrayFloat,
    grid: RayGrid,
    boxes: NDArrayFloat,
    n_actor: int,
    max_range: float,
    cull_range: float,
    want_pairs: bool,
) -> RayCast:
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
    kind = np.full(n_rays, NO_HIT, dtype=np.int64)
    t_exit = np.full(n_rays, np.inf)
    cos_inc = np.abs(dz)  # ground normal is +z
    empty_i = np.zeros(0, dtype=np.int64)
    n_intersecting = np.zeros(n_actor, dtype=np.int64)

    k_boxes = boxes.shape[0]
    if k_boxes == 0:
        ground = np.isfinite(t_ground)
        kind[ground] = GROUND
        return RayCast(t_ground, kind, t_exit, cos_inc, empty_i, empty_i, n_intersecting)

    # --- angular windows, in the level frame (origin at the sensor, z up, x = sensor x projected) ---
    psi = math.atan2(rotation[1, 0], rotation[0, 0])
    tilt = math.acos(min(1.0, max(-1.0, float(rotation[2, 2]))))
    el_extreme = min(float(np.max(np.abs(grid.elevations))) + tilt, math.radians(_MAX_WINDOW_ELEVATION_DEG))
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
    ghx, ghy = hx + CULL_GROWTH, hy + CULL_GROWTH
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

    z_top = rel[:, 2] + hz + CULL_GROWTH
    z_bot = rel[:, 2] - hz - CULL_GROWTH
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
        kind[ground] = GROUND
        return RayCast(t_ground, kind, t_exit, cos_inc, empty_i, empty_i, n_intersecting)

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
    ground_rays = (kind == NO_HIT) & np.isfinite(t_ground)
    kind[ground_rays] = GROUND

    h_box = box[hit_idx]
    n_intersecting = np.bincount(h_box[h_box < n_actor], minlength=n_actor).astype(np.int64)
    if want_pairs:
        actor_pairs = box < n_actor
        pair_ray, pair_box = ray[actor_pairs], box[actor_pairs]
    else:
        pair_ray = pair_box = empty_i
    return RayCast(first, kind, t_exit, np.clip(cos_inc, 0.0, 1.0), pair_ray, pair_box, n_intersecting)
