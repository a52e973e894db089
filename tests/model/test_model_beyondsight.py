"""The assembled model: the interface contract, switches, streaming state, determinism, presets."""

from __future__ import annotations

import pytest
import torch
from tiny_parts import TINY, TinyBackbone

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.core.errors import BeyondSightError
from beyondsight.model import Batch, BeyondSightModel, build_model, preset
from beyondsight.model.config import CameraConfig

SWITCH_SETS = {
    "beyondsight": {},
    "baseline": {"baseline": True},
    "baseline+unobs": {
        "temporal_prior": False,
        "posterior_fusion": False,
        "observability_head": False,
        "unobs_supervision": True,
    },
    "prior": {"posterior_fusion": False, "observability_head": False, "unobs_supervision": False},
    "prior+fusion": {"observability_head": False, "unobs_supervision": False},
}


def _targets(b: int, g: torch.Generator) -> dict[str, object]:
    boxes, labels, obs, fut, fmask = [], [], [], [], []
    for i in range(b):
        m = 3 + i
        xy = torch.rand(m, 2, generator=g) * 30 - 15
        bx = torch.cat(
            [xy, torch.zeros(m, 1), torch.tensor([[1.9, 4.5, 1.6]]).expand(m, 3), torch.zeros(m, 3)], 1
        )
        boxes.append(bx)
        labels.append(torch.randint(0, len(DETECTION_NAMES), (m,), generator=g))
        obs.append(torch.arange(m) % 3 != 2)
        fut.append(xy[:, None] + torch.linspace(0.5, 6, 12)[None, :, None] * torch.tensor([1.0, 0.0]))
        mk = torch.ones(m, 12, dtype=torch.bool)
        mk[0, 6:] = False
        fmask.append(mk)
    return dict(
        gt_boxes=boxes,
        gt_labels=labels,
        gt_observable=obs,
        gt_track_ids=[torch.arange(len(x)) for x in boxes],
        gt_future=fut,
        gt_future_mask=fmask,
        ego_future=torch.stack([torch.linspace(1, 6, 6), torch.zeros(6)], -1).expand(b, 6, 2).clone(),
        ego_future_mask=torch.ones(b, 6, dtype=torch.bool),
    )


def lidar_batch(b: int = 2, seed: int = 0, scene_start: bool | list[bool] = False) -> Batch:
    g = torch.Generator().manual_seed(seed)
    pts = [
        torch.cat([torch.rand(300, 2, generator=g) * 40 - 20, torch.rand(300, 3, generator=g)], 1)
        for _ in range(b)
    ]
    start = torch.tensor(scene_start if isinstance(scene_start, list) else [scene_start] * b)
    motion = torch.eye(4).expand(b, 4, 4).clone()
    motion[:, 0, 3] = -1.0
    return Batch(
        prev_to_cur=motion,
        dt=torch.full((b,), 0.5),
        scene_start=start,
        ego_status=torch.randn(b, 6, generator=g),
        command=torch.tensor([i % 3 for i in range(b)]),
        points=pts,
        **_targets(b, g),
    )


@pytest.mark.parametrize("name", list(SWITCH_SETS))
def test_forward_loss_and_decode_follow_the_contract(name: str) -> None:
    torch.manual_seed(0)
    model = build_model("sim-small", **TINY, **SWITCH_SETS[name])
    cfg = model.cfg
    state = None
    for t in range(3):
        batch = lidar_batch(2, seed=t, scene_start=t == 0)
        out, state = model(batch, state)
        losses = model.loss(out, batch, stage=2)
        assert torch.isfinite(losses["total"])
        losses["total"].backward()
    expected_prior = cfg.temporal_prior
    assert (out.prior is not None) == expected_prior
    assert (out.fusion is not None) == cfg.posterior_fusion
    assert ("observability" in losses) == cfg.observability_head
    assert ("prior_cls" in losses) == expected_prior
    assert {"obs_cls", "obs_box", "motion_cls", "motion_reg", "plan_cls", "plan_reg", "ego_status"} <= set(
        losses
    )
    if expected_prior:
        assert model.prior is not None
        assert all(p.grad is not None for p in model.prior.parameters())
    decoded = model.decode(out)
    assert len(decoded) == 2
    k = cfg.num_decode
    r = decoded[0]
    assert r["boxes"].shape == (k, 9) and r["scores"].shape == (k,) and r["labels"].shape == (k,)
    assert r["track_ids"].shape == (k,) and r["observability"].shape == (k,)
    assert (
        r["trajs"].shape == (k, 6, 12, 2) and r["traj_scores"].shape == (k, 6) and r["plan"].shape == (6, 2)
    )
    assert r["labels"].max() < len(DETECTION_NAMES)
    if not cfg.observability_head:
        assert torch.all(r["observability"] == 1)
    assert torch.all(r["scores"][:-1] >= r["scores"][1:])


def test_stage_one_skips_motion_and_its_loss() -> None:
    torch.manual_seed(0)
    model = build_model("sim-small", **TINY)
    batch = lidar_batch(1, scene_start=True)
    out, state = model(batch, None, stage=1)
    assert out.motion_cls is None and state.motion_traj is None
    losses = model.loss(out, batch, stage=1)
    assert not any(k.startswith(("motion", "plan")) for k in losses)
    with pytest.raises(ValueError):
        model.loss(out, batch, stage=2)
    assert "plan" not in model.decode(out)[0]


def test_scene_start_resets_only_its_sample() -> None:
    torch.manual_seed(0)
    model = build_model("sim-small", **TINY).eval()
    with torch.no_grad():
        _, state = model(lidar_batch(2, 0, scene_start=True), None)
        out, state2 = model(lidar_batch(2, 1, scene_start=[True, False]), state)
    assert out.prior_valid is not None and out.prior_valid.tolist() == [False, True]
    assert bool(state2.valid.all())
    # propagated slots of the continuing stream keep their track ids
    ids = out.track_ids[1, : model.cfg.num_temp_instances]
    kept = state.track_ids[1]
    assert torch.equal(ids[kept >= 0], kept[kept >= 0])


def test_model_is_deterministic_given_the_seed() -> None:
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = build_model("sim-small", **TINY)
        state = None
        for t in range(2):
            out, state = model(lidar_batch(2, t, scene_start=t == 0), state)
        outs.append(out)
    torch.testing.assert_close(outs[0].posterior.cls, outs[1].posterior.cls, rtol=0, atol=0)
    torch.testing.assert_close(outs[0].plan_reg, outs[1].plan_reg, rtol=0, atol=0)


def test_config_rejects_inconsistent_switches_and_unknown_fields() -> None:
    with pytest.raises(ValueError):
        preset("sim-small", temporal_prior=False)  # fusion without prior
    with pytest.raises(BeyondSightError, match=r"unknown ModelConfig field.*not_a_field"):
        preset("sim-small", not_a_field=1)
    with pytest.raises(BeyondSightError, match="unknown preset 'nope'"):
        preset("nope")
    with pytest.raises(ValueError, match="track_handover needs decode_nms_radius"):
        preset("nuscenes-r50", track_handover=True)
    assert preset("sim-small").track_handover and not preset("nuscenes-r50").track_handover
    # the simulator's planner uses the odometry and the softmax mode loss; nuScenes keeps SparseDrive's
    sim, nus = preset("sim-small"), preset("nuscenes-r50")
    assert sim.ego_odometry and sim.loss.plan_cls_loss == "ce"
    assert not nus.ego_odometry and nus.loss.plan_cls_loss == "focal"
    assert preset("sim-small", baseline=True).is_baseline
    full = preset("nuscenes-r50")
    assert (full.num_anchors, full.num_decoder_layers, full.num_temp_instances, full.num_keypoints) == (
        900,
        6,
        600,
        13,
    )
    assert full.camera is not None and full.camera.image_size == (256, 704) and full.num_heads == 8


def _lidar2img(image_size: tuple[int, int]) -> torch.Tensor:
    """Six cameras around the ego, 60 degrees apart, pinhole with f = W / 2."""
    h, w = image_size
    mats = []
    for i in range(6):
        yaw = torch.tensor(i * torch.pi / 3)
        c, s = torch.cos(yaw), torch.sin(yaw)
        ego_to_cam = torch.tensor([[s, -c, 0, 0], [0, 0, -1, 0], [c, s, 0, 0], [0, 0, 0, 1]])
        k = torch.tensor([[w / 2, 0, w / 2, 0], [0, w / 2, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        mats.append(k @ ego_to_cam)
    return torch.stack(mats)[None]


def test_nuscenes_r50_forward_on_a_six_camera_sample_with_a_tiny_backbone() -> None:
    torch.manual_seed(0)
    image_size = (64, 176)
    model = build_model(
        "nuscenes-r50", backbone=TinyBackbone(), camera=CameraConfig(image_size=image_size)
    ).eval()
    assert model.cfg.num_anchors == 900 and model.cfg.embed_dims == 256
    batch = Batch(
        prev_to_cur=torch.eye(4)[None],
        dt=torch.tensor([0.5]),
        scene_start=torch.tensor([False]),
        ego_status=torch.zeros(1, 6),
        command=torch.tensor([1]),
        images=torch.randn(1, 6, 3, *image_size),
        lidar2img=_lidar2img(image_size),
    )
    history = model.initial_state(1)
    history.valid[:] = True  # a (zero) previous frame, so that the prior and fusion paths run too
    with torch.no_grad():
        out, _ = model(batch, history)
    assert out.prior is not None and out.prior.cls.shape == (1, 600, 10)
    assert out.posterior.cls.shape == (1, 900, 10)
    r = model.decode(out)[0]
    assert r["boxes"].shape == (300, 9) and r["plan"].shape == (6, 2)


def test_beyondsight_adds_under_five_percent_parameters_in_the_paper_setting() -> None:
    torch.manual_seed(0)
    full = sum(p.numel() for p in build_model("nuscenes-r50").parameters())
    base = sum(p.numel() for p in build_model("nuscenes-r50", baseline=True).parameters())
    assert 0 < full / base - 1 < 0.05


def test_set_anchors_replaces_the_data_free_anchors() -> None:
    model: BeyondSightModel = build_model("sim-small", **TINY)
    det = torch.zeros(24, 11)
    det[:, 7] = 1.0
    model.set_anchors(detection=det, motion=torch.zeros(10, 6, 12, 2), plan=torch.ones(3, 6, 6, 2))
    assert torch.equal(model.anchor.data, det)
    assert torch.all(model.motion.plan_anchor == 1)


def test_ego_odometry_feeds_the_ego_displacement_of_prev_to_cur_to_the_planner() -> None:
    torch.manual_seed(0)
    model = build_model("sim-small", backbone=None, **TINY, ego_odometry=True).eval()
    seen: list = []
    real = model.motion.forward
    model.motion.forward = lambda *a, **k: seen.append(k["ego_velocity"]) or real(*a, **k)
    batch = lidar_batch()  # the previous ego origin lies 1 m behind: 2 m/s forward over 0.5 s
    with torch.no_grad():
        _, state = model(batch, None, stage=2)
        model(batch, state, stage=2)
    assert torch.equal(seen[0], torch.zeros(2, 2))  # no history yet
    torch.testing.assert_close(seen[1], torch.tensor([[2.0, 0.0], [2.0, 0.0]]))
    # off (sim-small's default is on): the head keeps SparseDrive's rule, the last predicted ego status
    seen.clear()
    off = build_model("sim-small", **TINY, ego_odometry=False).eval()
    real_off = off.motion.forward
    off.motion.forward = lambda *a, **k: seen.append(k["ego_velocity"]) or real_off(*a, **k)
    with torch.no_grad():
        off(batch, None, stage=2)
    assert seen == [None]


def test_hidden_boxes_can_be_scored_without_centerness() -> None:
    """Under ``hidden_score_without_centerness`` a box called hidden (o < 0.5) keeps its class
    confidence and an observed one its centerness factor; the flag needs the observability head."""
    import dataclasses

    torch.manual_seed(0)
    model = build_model("sim-small", **TINY, decode_nms_radius=None, track_handover=False).eval()

    def run() -> object:
        state = None
        with torch.no_grad():
            for t in range(2):
                out, state = model(lidar_batch(2, seed=t, scene_start=t == 0), state)
        return out

    with torch.no_grad():  # centre the untrained head's logits so that both kinds of box occur
        model.fusion.observability[-1].bias -= run().observability.median()
    out = run()
    prob = out.posterior.cls.sigmoid().max(dim=-1).values
    cns = out.posterior.quality[..., 0].sigmoid()
    hidden = out.observability < 0
    assert hidden.any() and (~hidden).any()
    plain = model.decode(out)
    model.cfg = dataclasses.replace(model.cfg, hidden_score_without_centerness=True)
    rescored = model.decode(out)
    for i in range(2):
        for scores, expected in ((plain[i]["scores"], prob[i] * cns[i]),
                                 (rescored[i]["scores"], torch.where(hidden[i], prob[i], prob[i] * cns[i]))):  # fmt: skip
            torch.testing.assert_close(scores, expected.topk(model.cfg.num_decode).values)
    assert not torch.equal(plain[0]["scores"], rescored[0]["scores"])
    with pytest.raises(ValueError, match="observability head"):
        preset("sim-small", observability_head=False, hidden_score_without_centerness=True)


def test_the_per_class_decode_outputs_a_query_under_each_class_it_might_be() -> None:
    """``decode_per_class``: the candidates are (query, class) pairs scored cls x centerness, so the
    top ``num_decode`` are the best pairs; a query in doubt between two classes is output under
    both, and only its best class keeps the track id. Class-aware NMS does not merge the two."""
    import dataclasses

    from beyondsight.model.anchors import decode_boxes

    torch.manual_seed(0)
    model = build_model("sim-small", **TINY).eval()
    state = None
    with torch.no_grad():
        for t in range(2):
            out, state = model(lidar_batch(2, seed=t, scene_start=t == 0), state)
    # query 0 reads as a pedestrian (5), perhaps a bicycle (7); nothing else
    out.posterior.cls[:, 0] = -20.0
    out.posterior.cls[:, 0, 5], out.posterior.cls[:, 0, 7] = 6.0, 4.0
    out.track_ids[:, 0] = 7
    pair = out.posterior.cls.sigmoid() * out.posterior.quality[..., :1].sigmoid()  # (B, N, C)
    k = model.cfg.num_decode
    nms_off = dataclasses.replace(model.cfg, decode_nms_radius=None, track_handover=False)
    for cfg in (nms_off, model.cfg):
        model.cfg = dataclasses.replace(cfg, decode_per_class=False)
        one = model.decode(out)
        model.cfg = dataclasses.replace(cfg, decode_per_class=True)
        per_class = model.decode(out)
        for i in range(2):
            box0 = decode_boxes(out.posterior.anchor[i, :1])
            for res, labels in ((one[i], [5]), (per_class[i], [5, 7])):
                at0 = (res["boxes"] == box0).all(dim=-1)
                assert sorted(res["labels"][at0].tolist()) == labels
                assert res["track_ids"][at0].tolist() == [
                    7 if c == 5 else -1 for c in res["labels"][at0].tolist()
                ]
            if cfg.decode_nms_radius is None:
                torch.testing.assert_close(per_class[i]["scores"], pair[i].flatten().topk(k).values)
                torch.testing.assert_close(one[i]["scores"], pair[i].max(dim=-1).values.topk(k).values)
    # the default is SparseDrive's decode, one box per query
    assert not preset("sim-small").decode_per_class


def test_tolerance_centerness_changes_only_the_hidden_targets_centerness_loss() -> None:
    """``loss.hidden_centerness="tolerance"`` reads the batch's (t, v, a): on the same outputs it
    lowers the prior / fusion centerness loss (hidden targets are forgiven part of their error),
    leaves the observation decoder's (observable targets, t = 0) and every other term alone, and
    refuses a batch without the state."""
    from beyondsight.model.config import LossConfig

    torch.manual_seed(0)
    model = build_model("sim-small", **TINY)
    batch = lidar_batch(2, seed=1, scene_start=True)
    out, state = model(batch, None, stage=1)
    batch = lidar_batch(2, seed=2)
    out, _ = model(batch, state, stage=1)
    batch.gt_unobs_state = [
        torch.where(o[:, None], 0.0, torch.tensor([[1.5, 6.0, 1.0]])).expand(len(o), 3)
        for o in batch.gt_observable
    ]
    plain = model.loss(out, batch, stage=1)
    tol = build_model("sim-small", **TINY, loss=LossConfig(hidden_centerness="tolerance"))
    forgiven = tol.loss(out, batch, stage=1)
    assert forgiven["fusion_cns"] < plain["fusion_cns"]
    for key in plain:
        if key not in ("fusion_cns", "prior_cns", "total"):
            torch.testing.assert_close(forgiven[key], plain[key], msg=key)
    batch.gt_unobs_state = None
    with pytest.raises(ValueError, match="gt_unobs_state"):
        tol.loss(out, batch, stage=1)


def test_the_plan_mode_average_weights_each_mode_by_its_rescored_softmax() -> None:
    """``plan_mode_average``: the plan is sum_m softmax(s)_m plan_m over the command's modes, s the
    mode scores after the collision rescoring (`rescore_plans`, tested on its own; here no agent
    takes part); a dominant mode is the plan."""
    import dataclasses

    torch.manual_seed(0)
    model = build_model("sim-small", **TINY).eval()
    with torch.no_grad():
        out, _ = model(lidar_batch(1, scene_start=True), None)
    cmd = int(out.command[0])
    plans, logits = out.plan_reg[0, cmd], out.plan_cls[0, cmd]
    base = dataclasses.replace(model.cfg, collision_score_threshold=2.0)  # no agent takes part
    model.cfg = dataclasses.replace(base, plan_mode_average=False)
    best = model.decode(out)[0]["plan"]
    model.cfg = dataclasses.replace(base, plan_mode_average=True)
    mean = model.decode(out)[0]["plan"]
    torch.testing.assert_close(best, plans[logits.argmax()])
    torch.testing.assert_close(mean, (logits.softmax(0)[:, None, None] * plans).sum(0))
    assert not torch.allclose(mean, best)
    out.plan_cls[0, cmd, 2] = logits.max() + 60.0  # one mode certain: the average is that mode
    torch.testing.assert_close(model.decode(out)[0]["plan"], plans[2])
    assert not preset("sim-small").plan_mode_average  # the default is SparseDrive's best mode
