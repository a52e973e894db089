"""Geometry equals pyquaternion / the devkit's Box on random inputs."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import points_in_box
from pyquaternion import Quaternion

from beyondsight.core import geometry as G

RNG = np.random.default_rng(0)


def _random_boxes(n: int) -> np.ndarray:
    return np.column_stack(
        [
            RNG.uniform(-50, 50, (n, 3)),
            RNG.uniform(0.3, 6, (n, 3)),
            RNG.uniform(-np.pi, np.pi, n),
        ]
    )


@settings(max_examples=50, derandomize=True)
@given(
    st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
        lambda q: sum(x * x for x in q) > 1e-3
    )
)
def test_yaw_equals_the_devkit_rule(q: list[float]) -> None:
    # the devkit: yaw = atan2(R[1,0], R[0,0]) of pyquaternion's rotation matrix
    r = Quaternion(np.array(q) / np.linalg.norm(q)).rotation_matrix
    assume(abs(r[0, 0]) + abs(r[1, 0]) > 1e-6)  # yaw is undefined when the x axis points straight up
    # equal as angles (at yaw = +-pi the sign of a zero may differ)
    diff = G.quaternion_to_yaw(q) - np.arctan2(r[1, 0], r[0, 0])
    assert abs(G.wrap_angle(diff + 1e-3) - 1e-3) < 1e-12


def test_yaw_quaternion_round_trip() -> None:
    yaw = RNG.uniform(-np.pi, np.pi, 100)
    assert np.allclose(G.quaternion_to_yaw(G.yaw_to_quaternion(yaw)), yaw)
    q = G.yaw_to_quaternion(0.7)
    assert np.allclose(q, Quaternion(axis=[0, 0, 1], angle=0.7).elements)


def test_matrix_equals_pyquaternion() -> None:
    q = RNG.normal(size=(20, 4))
    got = G.quaternion_to_matrix(q)
    for qi, m in zip(q, got, strict=True):
        assert np.allclose(m, Quaternion(qi / np.linalg.norm(qi)).rotation_matrix)


def test_box_corners_equal_the_devkit_order() -> None:
    boxes = _random_boxes(20)
    got = G.box_corners(boxes)
    for b, c in zip(boxes, got, strict=True):
        ref = Box(b[:3], b[3:6], Quaternion(axis=[0, 0, 1], angle=b[6])).corners().T
        assert np.allclose(c, ref)


def test_points_in_boxes_equals_the_devkit() -> None:
    boxes = _random_boxes(15)
    pts = RNG.uniform(-55, 55, (4000, 3))
    pts[:1500] = boxes[RNG.integers(0, 15, 1500), :3] + RNG.uniform(-2, 2, (1500, 3))
    mask = G.points_in_boxes(pts, boxes)
    for b, m in zip(boxes, mask, strict=True):
        ref = points_in_box(Box(b[:3], b[3:6], Quaternion(axis=[0, 0, 1], angle=b[6])), pts.T)
        assert np.array_equal(m, ref)


def test_se3_inverse_and_ego_round_trip() -> None:
    t, q = [10.0, -3.0, 0.5], G.yaw_to_quaternion(1.1)
    pts = RNG.uniform(-20, 20, (50, 3))
    ego = G.global_to_ego(pts, t, q)
    assert np.allclose(G.ego_to_global(ego, t, q), pts)
    m = G.se3_matrix(t, q)
    assert np.allclose(G.se3_inverse(m) @ m, np.eye(4))


def test_se2_compose_inverse() -> None:
    a = np.array([3.0, -1.0, 0.4])
    b = np.array([1.0, 2.0, -1.2])
    ab = G.se2_compose(a, b)
    assert np.allclose(G.se2_compose(G.se2_inverse(a), ab), b)
    assert np.allclose(G.se2_compose(a, G.se2_inverse(a)), 0.0, atol=1e-12)
    p = G.se2_transform_points(a, np.array([[1.0, 0.0]]))
    assert np.allclose(p, [[3.0 + np.cos(0.4), -1.0 + np.sin(0.4)]])


def test_wrap_angle() -> None:
    assert np.allclose(G.wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.5]), [-np.pi, -np.pi, -np.pi, 0.5])


def test_bev_iou() -> None:
    a = np.array([[0.0, 0, 0, 2, 4, 1, 0]])
    assert np.allclose(G.bev_iou(a, a), 1.0)
    shifted = a.copy()
    shifted[0, 0] = 2.0  # half the length
    assert np.allclose(G.bev_iou(a, shifted), 4.0 / 12.0)
    rotated = a.copy()
    rotated[0, 6] = np.pi / 2  # 2x4 crossing 4x2: overlap 2x2
    assert np.allclose(G.bev_iou(a, rotated), 4.0 / 12.0)
    far = a.copy()
    far[0, 1] = 10
    assert np.allclose(G.bev_iou(a, far), 0.0)
