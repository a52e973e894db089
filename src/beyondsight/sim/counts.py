"""The per-actor counts of a LiDAR sweep that annotations need: ``num_points`` and ``visible_fraction``.

``num_points`` is *counted*, not assumed: nuScenes' ``num_lidar_pts`` of a box is the devkit's
``points_in_box`` count over the float32 point file, and the simulator's annotations must match it
exactly. So the float32 sensor-frame points are mapped back to the global frame in float64 and
tested against every actor box with the inclusive test of `beyondsight.core.geometry.points_in_boxes`:
any point inside a box (whatever it hit) counts, as the devkit counts it.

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
deep) and checked again, and any point still ambiguous is dropped. The remaining points are at
least 0.1 mm from every actor face, beyond float32 error (ulp/2 < 1e-5 m in the sensor frame within
70 m, < 7e-5 m for global coordinates below 2 km even when a reader transforms in float32 as the
devkit's ``LidarPointCloud.rotate/translate`` do), so any inclusive test agrees with ``num_points``.

``visible_fraction`` of an actor is (rays whose first hit is this actor) / (rays that intersect the
actor box at all, with every occluder ignored), both counted over rays whose entry into the box is
within ``max_range``, before noise and dropout; 0 when no ray intersects the box.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat, transform_points
from ..core.types import NDArrayInt
from .raycast import RayCast, RayGrid

#: points closer than this (m) to an actor face, in face distance, are dropped (see module doc).
FACE_CLEARANCE: Final[float] = 1e-4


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


def count_points(
    pose: NDArrayFloat,
    actors: NDArrayFloat,
    grid: RayGrid,
    cast: RayCast,
    rays: NDArrayInt,
    t_pt: NDArrayFloat,
    xyz32: np.ndarray,
    is_actor: np.ndarray,
) -> tuple[NDArrayInt, np.ndarray]:
    """(points inside each actor box, which points to keep) for the points ``xyz32`` (float32, sensor
    frame) at ranges ``t_pt`` along ``rays`` of ``cast``; ``is_actor`` marks the actor returns.

    An actor return within `FACE_CLEARANCE` of a face moves, in place in ``t_pt`` and ``xyz32``, to
    the middle of its chord; points still that close are not kept and not counted.
    """
    n_actor = actors.shape[0]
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
        retry = np.flatnonzero(bad & is_actor)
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
    return inside_count, good


def visible_fraction(cast: RayCast, n_actor: int) -> NDArrayFloat:
    """(N,) first-hit rays / intersecting rays of each actor box (0 when none intersects), at most 1."""
    first_hits = np.bincount(cast.kind[(cast.kind >= 0) & (cast.kind < n_actor)], minlength=n_actor)
    denom = cast.n_intersecting
    visible = np.divide(first_hits, denom, out=np.zeros(n_actor), where=denom > 0)
    return np.minimum(visible, 1.0)
