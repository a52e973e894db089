"""Motion and planning head: instance queue, mode anchors, outputs and collision-aware rescoring."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from beyondsight.model.anchors import AnchorEncoder
from beyondsight.model.config import BEVConfig, preset
from beyondsight.model.instance_bank import TemporalState
from beyondsight.model.motion_planning import (
    MotionPlanningHead,
    compensate_queue,
    constant_velocity_plan,
    default_motion_anchors,
    default_plan_anchors,
    push_queue,
    queue_history,
    rescore_plans,
    sine_embed,
)

CFG = preset(
    "sim-small",
    embed_dims=32,
    num_heads=2,
    num_groups=2,
    num_anchors=16,
    num_temp_instances=8,
    bev=BEVConfig(grid=(16, 16), channels=(8,)),
    num_det_keys=4,
)


def _state(b: int = 1, k: int = 3, d: int = 4, q: int = 2) -> TemporalState:
    return TemporalState.empty(b, k, d, q, torch.device("cpu"))


def test_queue_history_finds_each_track_in_past_frames_by_id() -> None:
    s = _state()
    anchor, ego = torch.zeros(1, 3, 11), torch.zeros(1, 4)
    feature_a = torch.tensor([10.0, 20.0, 30.0])[None, :, None].expand(1, 3, 4)
    s = push_queue(s, feature_a, anchor, torch.tensor([[4, 7, -1]]), ego)  # frame A
    feature_b = torch.tensor([70.0, 90.0, 0.0])[None, :, None].expand(1, 3, 4)
    s = push_queue(
        s, feature_b, anchor, torch.tensor([[7, 9, -1]]), ego, torch.ones(1, 6)
    )  # frame B (newest)
    assert s.queue_valid.tolist() == [[True, True]] and s.ego_status.sum() == 6
    feat, _, missing = queue_history(s, torch.tensor([[7, 4, 9, -1, 5]]))
    assert missing.tolist() == [[[False, False], [False, True], [True, False], [True, True], [True, True]]]
    assert feat[0, 0, :, 0].tolist() == [20.0, 70.0]
    assert feat[0, 1, 0, 0].item() == 10.0 and feat[0, 2, 1, 0].item() == 90.0


def test_queue_anchors_follow_the_ego_motion() -> None:
    s = _state(q=1)
    s.queue_anchor[0, 0, 0, :3] = torch.tensor([5.0, 0.0, 0.0])
    s.queue_anchor[0, 0, 0, 7] = 1.0
    shift = torch.eye(4)
    shift[0, 3] = -2.0
    out = compensate_queue(s, shift[None])
    assert out.queue_anchor[0, 0, 0, 0].item() == 3.0


def test_default_mode_anchors_have_the_configured_shapes() -> None:
    assert default_motion_anchors(6, 12).shape == (10, 6, 12, 2)
    plans = default_plan_anchors(3, 6, 6)
    assert plans.shape == (3, 6, 6, 2)
    assert plans[0, -1, -1, 1] < 0 < plans[1, -1, -1, 1]  # right turns go to -y, left to +y
    assert sine_embed(torch.randn(5, 2), 32).shape == (5, 32)


def test_head_predicts_modes_for_every_agent_and_plans_per_command() -> None:
    torch.manual_seed(0)
    head, enc = MotionPlanningHead(CFG, 32), AnchorEncoder(32)
    b, n = 2, 16
    s = TemporalState.empty(b, 8, 32, CFG.queue_length, torch.device("cpu"))
    ids = torch.arange(n).expand(b, n)
    anchor = torch.randn(b, n, 11)
    out = head(torch.randn(b, n, 32), anchor, torch.randn(b, n, 10), ids, torch.randn(b, 32), s, enc)
    assert out["motion_cls"].shape == (b, n, 6)
    assert out["motion_reg"].shape == (b, n, 6, 12, 2)
    assert out["plan_cls"].shape == (b, 3, 6)
    assert out["plan_reg"].shape == (b, 3, 6, 6, 2)
    assert out["ego_status"].shape == (b, 6)
    assert out["top_query"].shape == (b, n, 32) and out["top_traj"].shape == (b, n, 12, 2)
    best = out["motion_cls"].argmax(-1)
    rel = out["motion_reg"][torch.arange(b)[:, None], torch.arange(n)[None], best]
    torch.testing.assert_close(out["top_traj"], rel + anchor[:, :, None, :2])


def test_the_ego_anchor_moves_at_the_given_odometry_or_the_last_predicted_status() -> None:
    torch.manual_seed(0)
    head, enc = MotionPlanningHead(CFG, 32).eval(), AnchorEncoder(32)
    b, n = 2, 16
    s = TemporalState.empty(b, 8, 32, CFG.queue_length, torch.device("cpu"))
    s.ego_status[:] = torch.tensor([4.0, 0.0, 0.0, 0.0, 0.0, 4.0])
    args = (torch.randn(b, n, 32), torch.randn(b, n, 11), torch.randn(b, n, 10), torch.arange(n).expand(b, n),
            torch.randn(b, 32), s, enc)  # fmt: skip
    default = head(*args)["plan_cls"]
    # odometry equal to the predicted status changes nothing; another speed changes the plan scores
    torch.testing.assert_close(head(*args, ego_velocity=s.ego_status[:, :2])["plan_cls"], default)
    faster = head(*args, ego_velocity=torch.tensor([[12.0, 0.0], [12.0, 0.0]]))["plan_cls"]
    assert not torch.allclose(faster, default)


def test_plans_from_the_odometry_are_offsets_from_its_constant_velocity_plan() -> None:
    torch.manual_seed(0)
    cfg = dataclasses.replace(CFG, plan_from_odometry=True)
    head, enc = MotionPlanningHead(cfg, 32).eval(), AnchorEncoder(32)
    plain = MotionPlanningHead(CFG, 32).eval()
    plain.load_state_dict(head.state_dict())
    b, n = 2, 16
    s = TemporalState.empty(b, 8, 32, CFG.queue_length, torch.device("cpu"))
    args = (torch.randn(b, n, 32), torch.randn(b, n, 11), torch.randn(b, n, 10), torch.arange(n).expand(b, n),
            torch.randn(b, 32), s, enc)  # fmt: skip
    v = torch.tensor([[8.0, 0.5], [0.0, 0.0]])
    cv = torch.tensor([[8.0 * 0.5 * k, 0.5 * 0.5 * k] for k in range(1, 7)])  # 0.5 s keyframes
    torch.testing.assert_close(constant_velocity_plan(v, 6)[0], cv)
    out = head(*args, ego_velocity=v)["plan_reg"]
    torch.testing.assert_close(out, plain(*args, ego_velocity=v)["plan_reg"]
                               + constant_velocity_plan(v, 6)[:, None, None])  # fmt: skip
    # with no learned displacement every mode is the constant-velocity plan
    torch.nn.init.zeros_(head.plan_reg[-1].weight)
    torch.nn.init.zeros_(head.plan_reg[-1].bias)
    torch.testing.assert_close(head(*args, ego_velocity=v)["plan_reg"][0], cv.expand(3, 6, 6, 2))
    with pytest.raises(ValueError, match="needs the ego odometry"):
        head(*args)
    with pytest.raises(ValueError, match="needs ego_odometry=True"):
        dataclasses.replace(CFG, plan_from_odometry=True, ego_odometry=False)


def test_rescoring_ranks_a_colliding_plan_below_a_free_one() -> None:
    t = torch.arange(1, 7, dtype=torch.float32)
    straight = torch.stack([t * 2.0, torch.zeros(6)], -1)
    swerve = torch.stack([t * 2.0, t * 1.0], -1)
    plans = torch.stack([straight, swerve])
    scores = torch.tensor([2.0, 1.0])  # straight preferred
    agent = torch.stack([torch.full((12,), 6.0), torch.zeros(12)], -1)[None]  # parked on the lane at x = 6
    box = torch.tensor([[6.0, 0.0, 0.0, 1.9, 4.5, 1.6, 0.0, 0.0, 0.0]])
    new = rescore_plans(plans, scores, agent, box, torch.tensor([True]))
    assert new.argmax().item() == 1
    unchanged = rescore_plans(plans, scores, agent, box, torch.tensor([False]))
    torch.testing.assert_close(unchanged, scores)
