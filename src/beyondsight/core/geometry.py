"""Geometry in the nuScenes conventions, vectorized.

Conventions (as nuscenes-devkit): rotations are unit quaternions ``[w, x, y, z]``; a box is
``(x, y, z, w, l, h, yaw)`` with its length along the box x axis (the heading) and its width along
the box y axis; ``yaw = atan2(R[1, 0], R[0, 0])`` of the rotation matrix. Arrays of boxes are
``(N, 7)`` float64. SE(2) poses are ``(x, y, yaw)``; SE(3) poses are 4x4 homogeneous matrices.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import shapely

from .types import NDArrayFloat

#: box corner signs in the devkit's `Box.corners()` order: front 4 (x=+l/2) then rear 4.
_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, 1],
        [-1, -1, 1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    dtype=np.float64,
)


def wrap_angle(angle: npt.ArrayLike) -> NDArrayFloat:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def yaw_to_quaternion(yaw: npt.ArrayLike) -> NDArrayFloat:
    """Quaternions ``(..., 4)`` [w, x, y, z] of rotations by ``yaw`` about +z."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def quaternion_to_yaw(q: npt.ArrayLike) -> NDArrayFloat:
    """Yaw of quaternions ``(..., 4)`` exactly as the devkit computes it (atan2 of R[1,0], R[0,0]).

    The quaternion is normalised first, as pyquaternion does; the zero quaternion gives yaw 0.
    """
    q = np.asarray(q, dtype=np.float64)
    norm2 = np.sum(q * q, axis=-1, keepdims=True)
    safe = np.where(norm2 > 0, norm2, 1.0)
    q = q / np.sqrt(safe)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r10 = 2.0 * (x * y + w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    return np.arctan2(r10, r00)


def quaternion_to_matrix(q: npt.ArrayLike) -> NDArrayFloat:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` [w, x, y, z]."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def se3_matrix(translation: npt.ArrayLike, rotation: npt.ArrayLike) -> NDArrayFloat:
    """4x4 homogeneous transform from a translation (3,) and a quaternion (4,)."""
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(rotation)
    m[:3, 3] = np.asarray(translation, dtype=np.float64)
    return m


def se3_inverse(m: NDArrayFloat) -> NDArrayFloat:
    """Inverse of a rigid 4x4 transform."""
    inv = np.eye(4)
    r = m[:3, :3]
    inv[:3, :3] = r.T
    inv[:3, 3] = -r.T @ m[:3, 3]
    return inv


def transform_points(m: NDArrayFloat, points: npt.ArrayLike) -> NDArrayFloat:
    """Apply a 4x4 transform to points ``(N, 3)``."""
    p = np.asarray(points, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def se2_compose(a: npt.ArrayLike, b: npt.ArrayLike) -> NDArrayFloat:
    """Pose composition ``a * b`` of SE(2) poses ``(..., 3)`` (x, y, yaw)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def se2_inverse(a: npt.ArrayLike) -> NDArrayFloat:
    """Inverse of SE(2) poses ``(..., 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def se2_transform_points(pose: npt.ArrayLike, points: npt.ArrayLike) -> NDArrayFloat:
    """Map points ``(N, 2)`` from the frame of ``pose`` (x, y, yaw) into the parent frame."""
    pose = np.asarray(pose, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * p[..., 0] - s * p[..., 1], pose[1] + s * p[..., 0] + c * p[..., 1]], -1)


def global_to_ego(
    points: npt.ArrayLike, ego_translation: npt.ArrayLike, ego_rotation: npt.ArrayLike
) -> NDArrayFloat:
    """Global points ``(N, 3)`` into the ego frame of a pose (translation, quaternion)."""
    return transform_points(se3_inverse(se3_matrix(ego_translation, ego_rotation)), points)


def ego_to_global(
    points: npt.ArrayLike, ego_translation: npt.ArrayLike, ego_rotation: npt.ArrayLike
) -> NDArrayFloat:
    """Ego-frame points ``(N, 3)`` into the global frame."""
    return transform_points(se3_matrix(ego_translation, ego_rotation), points)


def box_corners(boxes: npt.ArrayLike) -> NDArrayFloat:
    """Corners ``(N, 8, 3)`` of boxes ``(N, 7)``, in the devkit's `Box.corners()` order."""
    b = np.atleast_2d(np.asarray(boxes, dtype=np.float64))
    half = np.stack([b[:, 4], b[:, 3], b[:, 5]], axis=-1)[:, None, :] * 0.5  # (l, w, h)/2
    local = _CORNER_SIGNS[None] * half
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    x = c * local[..., 0] - s * local[..., 1] + b[:, 0:1]
    y = s * local[..., 0] + c * local[..., 1] + b[:, 1:2]
    z = local[..., 2] + b[:, 2:3]
    return np.stack([x, y, z], axis=-1)


def box_corners_bev(boxes: npt.ArrayLike) -> NDArrayFloat:
    """BEV footprint corners ``(N, 4, 2)`` (front-left, front-right, rear-right, rear-left)."""
    return box_corners(boxes)[:, [0, 1, 5, 4], :2]


def points_in_boxes(
    points: npt.ArrayLike, boxes: npt.ArrayLike, margin: float = 0.0
) -> npt.NDArray[np.bool_]:
    """Mask ``(N, P)``: point p lies in box n (bounds inclusive, like the devkit's `points_in_box`).

    A positive ``margin`` grows every box by that much on each side.
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    b = np.atleast_2d(np.asarray(boxes, dtype=np.float64))
    d = p[None, :, :] - b[:, None, :3]
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    lx = c * d[..., 0] + s * d[..., 1]
    ly = -s * d[..., 0] + c * d[..., 1]
    return (
        (np.abs(lx) <= b[:, 4:5] * 0.5 + margin)
        & (np.abs(ly) <= b[:, 3:4] * 0.5 + margin)
        & (np.abs(d[..., 2]) <= b[:, 5:6] * 0.5 + margin)
    )


def bev_polygons(boxes: npt.ArrayLike) -> npt.NDArray[np.object_]:
    """Shapely footprints ``(N,)`` of boxes ``(N, 7)`` (vectorized construction)."""
    return shapely.polygons(box_corners_bev(boxes))


def bev_iou(a: npt.ArrayLike, b: npt.ArrayLike) -> NDArrayFloat:
    """Element-wise BEV IoU ``(N,)`` of two equally long box arrays (rotated footprints, shapely)."""
    pa, pb = bev_polygons(a), bev_polygons(b)
    if len(pa) != len(pb):
        raise ValueError(f"bev_iou needs equally many boxes, got {len(pa)} and {len(pb)}")
    inter = shapely.area(shapely.intersection(pa, pb))
    union = shapely.area(pa) + shapely.area(pb) - inter
    return np.divide(inter, union, out=np.zeros(len(pa)), where=union > 0)
