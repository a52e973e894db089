"""Box encoding, anchors and ego-motion compensation (SparseDrive conventions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from beyondsight.core.geometry import se3_inverse, se3_matrix, transform_points, yaw_to_quaternion
from beyondsight.model.anchors import (
    COS_YAW,
    SIN_YAW,
    AnchorEncoder,
    decode_boxes,
    encode_boxes,
    grid_anchors,
    kmeans_anchors,
    kmeans_trajectories,
    propagate_anchors,
    to_agent_frame,
)


def test_box_encoded_and_decoded_is_unchanged() -> None:
    g = torch.Generator().manual_seed(0)
    boxes = torch.cat(
        [
            torch.rand(50, 3, generator=g) * 80 - 40,
            torch.rand(50, 3, generator=g) * 5 + 0.3,
            torch.rand(50, 1, generator=g) * 2 * math.pi - math.pi,
            torch.randn(50, 2, generator=g) * 3,
        ],
        dim=1,
    ).double()
    enc = encode_boxes(boxes)
    assert enc.shape == (50, 11)
    torch.testing.assert_close(enc[:, 3:6], boxes[:, 3:6].log())
    torch.testing.assert_close(decode_boxes(enc), boxes)


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    return se3_matrix([x, y, 0.0], yaw_to_quaternion(yaw))


def test_ego_motion_compensation_moves_a_static_box_to_its_place_in_the_new_frame() -> None:
    # a static box at a known global pose, seen from two ego poses
    box_prev_xyz = np.array([12.0, -4.0, 0.5])
    box_yaw_prev = 0.7
    prev_pose, cur_pose = _pose(100.0, 50.0, 0.3), _pose(104.0, 51.5, 0.55)
    prev_to_cur = se3_inverse(cur_pose) @ prev_pose
    in_prev = transform_points(se3_inverse(prev_pose), (prev_pose @ np.r_[box_prev_xyz, 1.0])[None, :3])[0]
    in_cur = transform_points(se3_inverse(cur_pose), (prev_pose @ np.r_[box_prev_xyz, 1.0])[None, :3])[0]
    box_prev = torch.tensor([[*in_prev, 1.9, 4.5, 1.6, box_yaw_prev, 0.0, 0.0]], dtype=torch.float64)
    anchor = encode_boxes(box_prev)[None]
    moved = propagate_anchors(
        anchor, torch.tensor(prev_to_cur)[None], torch.tensor([0.5], dtype=torch.float64)
    )
    out = decode_boxes(moved)[0, 0]
    np.testing.assert_allclose(out[:3].numpy(), in_cur, atol=1e-9)
    assert math.isclose(float(out[6]), box_yaw_prev - 0.25, abs_tol=1e-9)  # yaw relative to the new ego
    np.testing.assert_allclose(out[3:6].numpy(), [1.9, 4.5, 1.6], atol=1e-12)


def test_constant_velocity_propagation_moves_by_v_dt_and_rotates_velocity() -> None:
    box = torch.tensor([[10.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 2.0, 0.0]], dtype=torch.float64)
    rot90 = torch.eye(4, dtype=torch.float64)
    rot90[:2, :2] = torch.tensor([[0.0, -1.0], [1.0, 0.0]])
    moved = decode_boxes(
        propagate_anchors(encode_boxes(box)[None], rot90[None], torch.tensor([0.5]).double())
    )
    torch.testing.assert_close(moved[0, 0, :3], torch.tensor([0.0, 11.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(moved[0, 0, 7:9], torch.tensor([0.0, 2.0], dtype=torch.float64))
    assert math.isclose(float(moved[0, 0, 6]), math.pi / 2, abs_tol=1e-9)


def test_kmeans_anchors_find_the_clusters_of_gt_centres() -> None:
    g = torch.Generator().manual_seed(0)
    centers = torch.tensor([[-20.0, 0.0], [0.0, 20.0], [25.0, -10.0]])
    pts = centers.repeat_interleave(40, 0) + torch.randn(120, 2, generator=g) * 0.3
    boxes = torch.zeros(120, 9)
    boxes[:, :2] = pts
    boxes[:, 3:6] = torch.tensor([2.0, 4.0, 1.5])
    anchors = kmeans_anchors(boxes, 3, seed=0)
    assert anchors.shape == (3, 11)
    found = anchors[:, :2][torch.cdist(centers, anchors[:, :2]).argmin(1)]
    torch.testing.assert_close(found, centers, atol=0.2, rtol=0)
    torch.testing.assert_close(anchors[:, 3:6].exp(), torch.tensor([[2.0, 4.0, 1.5]]).expand(3, 3))
    assert torch.all(anchors[:, SIN_YAW] == 0) and torch.all(anchors[:, COS_YAW] == 1)
    torch.testing.assert_close(kmeans_anchors(boxes, 3, seed=0), anchors)  # deterministic


def test_kmeans_anchors_pad_when_gt_is_scarce_and_reject_empty_input() -> None:
    boxes = torch.tensor([[1.0, 2.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]])
    assert kmeans_anchors(boxes, 5).shape == (5, 11)
    with pytest.raises(ValueError):
        kmeans_anchors(torch.zeros(0, 9), 5)


def test_kmeans_trajectories_give_mode_anchors() -> None:
    t = torch.linspace(0.5, 6, 12)
    straight = torch.stack([t * 5, torch.zeros(12)], -1)
    left = torch.stack([t * 5, t * 1.0], -1)
    trajs = torch.stack([straight] * 10 + [left] * 10)
    modes = kmeans_trajectories(trajs, 2)
    assert modes.shape == (2, 12, 2)
    assert torch.cdist(modes.flatten(1), torch.stack([straight, left]).flatten(1)).min(0).values.max() < 1e-4


def test_grid_anchors_cover_the_range_and_the_encoder_gives_embed_dims() -> None:
    a = grid_anchors(300, (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0), (1.9, 4.6, 1.7))
    assert a.shape == (300, 11)
    assert a[:, :2].abs().max() < 51.2
    enc = AnchorEncoder(64)
    assert enc(a[None]).shape == (1, 300, 64)


def test_futures_in_the_agent_frame_run_along_its_heading() -> None:
    box = torch.tensor([[10.0, 5.0, 0.0, 2.0, 4.0, 1.5, math.pi / 2, 0.0, 0.0]])
    future = torch.tensor([[[10.0, 7.0], [9.0, 5.0]]])  # 2 m ahead (+y); 1 m to its left (-x)
    torch.testing.assert_close(
        to_agent_frame(box, future), torch.tensor([[[2.0, 0.0], [0.0, 1.0]]]), atol=1e-6, rtol=0
    )


finite = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(finite, finite, angle, finite, finite, angle, st.floats(-10.0, 10.0), st.floats(-10.0, 10.0))
def test_compensating_there_and_back_is_the_identity(
    x: float, y: float, yaw: float, ex: float, ey: float, eyaw: float, vx: float, vy: float
) -> None:
    box = torch.tensor([[[x, y, 0.3, 1.0, 2.0, 1.5, yaw, vx, vy]]], dtype=torch.float64)
    t = torch.tensor(_pose(ex, ey, eyaw))[None]
    zero = torch.zeros(1, dtype=torch.float64)
    there = propagate_anchors(encode_boxes(box), t, zero)
    back = propagate_anchors(there, torch.linalg.inv(t), zero)
    torch.testing.assert_close(back, encode_boxes(box), atol=1e-9, rtol=0)
