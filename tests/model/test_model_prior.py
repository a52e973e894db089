"""Temporal Prior Decoder and Posterior Fusion Decoder."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from tiny_parts import TINY

from beyondsight.model import Batch, build_model
from beyondsight.model.anchors import AnchorEncoder, encode_boxes
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import preset
from beyondsight.model.fusion import PosteriorFusionDecoder, same_actor_radius, select_proposals
from beyondsight.model.instance_bank import TemporalState, update_evidence
from beyondsight.model.prior import TemporalPriorDecoder, position_at


def _batch(b: int, seed: int, scene_start: bool) -> Batch:
    g = torch.Generator().manual_seed(seed)
    pts = [
        torch.cat([torch.rand(400, 2, generator=g) * 40 - 20, torch.rand(400, 3, generator=g)], 1)
        for _ in range(b)
    ]
    return Batch(
        prev_to_cur=torch.eye(4).expand(b, 4, 4).clone(),
        dt=torch.full((b,), 0.5),
        scene_start=torch.full((b,), scene_start),
        ego_status=torch.zeros(b, 6),
        command=torch.full((b,), 2),
        points=pts,
    )


def test_position_at_interpolates_along_the_forecast() -> None:
    anchor = torch.zeros(1, 1, 11)
    anchor[..., 2] = 0.7
    traj = torch.tensor([[[[1.0, 0.0], [3.0, 1.0], [6.0, 2.0]]]])
    pos = position_at(anchor, traj, torch.tensor([0.25]))
    torch.testing.assert_close(pos, torch.tensor([[[0.5, 0.0, 0.7]]]))
    torch.testing.assert_close(
        position_at(anchor, traj, torch.tensor([0.75]))[..., :2], torch.tensor([[[2.0, 0.5]]])
    )
    torch.testing.assert_close(
        position_at(anchor, traj, torch.tensor([9.0]))[..., :2], torch.tensor([[[6.0, 2.0]]])
    )


def test_prior_moves_actors_by_their_forecast_and_the_ego_motion() -> None:
    torch.manual_seed(0)
    cfg = preset("sim-small", **TINY)
    prior, enc = TemporalPriorDecoder(cfg), AnchorEncoder(cfg.embed_dims)
    s = TemporalState.empty(1, 12, 32, 2, torch.device("cpu"))
    s.anchor[:] = encode_boxes(torch.tensor([[5.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]]))
    s.motion_traj = torch.tensor([6.0, 0.0]).expand(1, 12, 12, 2).clone()  # 1 m ahead after 0.5 s
    s.motion_query = torch.zeros(1, 12, 32)
    shift = torch.eye(4)
    shift[0, 3] = -1.0  # the ego drove 1 m forward
    # the head's residual is learned; with it zeroed, the prior's centre is the moved anchor
    for p in prior.head.reg[-1].parameters():
        torch.nn.init.zeros_(p)
    out = prior(s, shift[None], torch.tensor([0.5]), enc)
    assert out.cls.shape == (1, 12, 10) and out.feature.shape == (1, 12, 32)
    torch.testing.assert_close(out.anchor[0, :, 0], torch.full((12,), 5.0))


def test_query_only_prior_never_reads_bev_features() -> None:
    torch.manual_seed(0)
    model = build_model("sim-small", **TINY).eval()
    with torch.no_grad():
        _, state = model(_batch(2, 0, scene_start=True), None)
        a, _ = model(_batch(2, 1, scene_start=False), state)
        b, _ = model(_batch(2, 2, scene_start=False), state)  # other points, same history
    assert a.prior is not None and b.prior is not None
    torch.testing.assert_close(a.prior.cls, b.prior.cls, rtol=0, atol=0)
    torch.testing.assert_close(a.prior.anchor, b.prior.anchor, rtol=0, atol=0)
    torch.testing.assert_close(a.prior.feature, b.prior.feature, rtol=0, atol=0)
    assert not torch.equal(a.obs_layers[-1].cls, b.obs_layers[-1].cls)  # the observation does read them


def test_fusion_keeps_the_more_confident_proposal_per_propagated_actor() -> None:
    b, k, n, d = 1, 2, 4, 3
    prior = DetOutput(
        cls=torch.tensor([[[3.0, -9.0], [-3.0, -9.0]]]),
        anchor=torch.full((b, k, 11), 1.0),
        feature=torch.full((b, k, d), 1.0),
    )
    obs_anchor = torch.full((b, n, 11), 2.0)
    obs_anchor[0, 1:, :2] = 30.0  # the other actor and the confident new detections are elsewhere
    obs = DetOutput(
        cls=torch.tensor([[[0.0, -9.0], [0.0, -9.0], [5.0, -9.0], [5.0, -9.0]]]),
        anchor=obs_anchor,
        feature=torch.full((b, n, d), 2.0),
    )
    feature, anchor, cls, take = select_proposals(prior, obs, torch.tensor([True]))
    assert take.tolist() == [[True, False]]
    assert feature[0, :, 0].tolist() == [1.0, 2.0, 2.0, 2.0]
    assert anchor[0, :, 2].tolist() == [1.0, 2.0, 2.0, 2.0]
    torch.testing.assert_close(cls[0, 0], prior.cls[0, 0])
    torch.testing.assert_close(cls[0, 1:], obs.cls[0, 1:])
    _, _, _, take = select_proposals(prior, obs, torch.tensor([False]))
    assert not bool(take.any())  # no history: the observation stands


def test_fusion_drops_the_prior_copy_of_an_actor_a_new_query_observes() -> None:
    # prior slot 0: a car at the origin; observation slot 0 lost it, but new query 2 sees it 1 m
    # away, more confidently than the prior: the prior's copy is a duplicate, not a hidden actor
    car = encode_boxes(torch.tensor([0.0, 0, 0, 1.9, 4.6, 1.7, 0, 0, 0]))
    prior = DetOutput(
        cls=torch.tensor([[[2.0]]]), anchor=car[None, None].clone(), feature=torch.ones(1, 1, 3)
    )
    obs_anchor = car.expand(1, 3, 11).clone()
    obs_anchor[0, 1, 0] = 20.0
    obs_anchor[0, 2, 0] = 1.0
    obs = DetOutput(
        cls=torch.tensor([[[-3.0], [4.0], [3.0]]]), anchor=obs_anchor, feature=torch.zeros(1, 3, 3)
    )
    assert select_proposals(prior, obs, torch.tensor([True]))[3].tolist() == [[False]]
    obs.cls[0, 2, 0] = -1.6  # 0.17: below the prior (0.88) and below 0.2: not a detection of its own
    assert select_proposals(prior, obs, torch.tensor([True]))[3].tolist() == [[True]]
    obs.cls[0, 2, 0] = 3.0
    obs_anchor[0, 2, 0] = 3.0  # beyond a car's radius (2.5 m): another actor; the prior is kept
    assert select_proposals(prior, obs, torch.tensor([True]))[3].tolist() == [[True]]
    # a pedestrian's radius is 1 m
    ped = encode_boxes(torch.tensor([0.0, 0, 0, 0.7, 0.7, 1.7, 0, 0, 0]))
    assert same_actor_radius(ped).item() == 1.0
    assert same_actor_radius(car).item() == pytest.approx(0.5 * math.hypot(1.9, 4.6), abs=1e-4)


def test_fusion_decoder_outputs_the_posterior_and_observability() -> None:
    torch.manual_seed(0)
    cfg = preset("sim-small", **TINY)
    fusion, enc = PosteriorFusionDecoder(cfg), AnchorEncoder(32)
    obs = DetOutput(cls=torch.randn(2, 24, 10), anchor=torch.randn(2, 24, 11), feature=torch.randn(2, 24, 32))
    prior = DetOutput(
        cls=torch.randn(2, 12, 10), anchor=torch.randn(2, 12, 11), feature=torch.randn(2, 12, 32)
    )
    post, logit, take = fusion(prior, obs, torch.tensor([True, False]), enc, torch.full((2,), 0.5))
    assert post.cls.shape == (2, 24, 10) and post.quality is not None and post.quality.shape == (2, 24, 2)
    assert logit is not None and logit.shape == (2, 24)
    assert take is not None and not bool(take[1].any())
    no_head = PosteriorFusionDecoder(
        dataclasses.replace(cfg, observability_head=False, posterior_fusion=True)
    )
    assert no_head(None, obs, torch.tensor([False, False]), enc, torch.full((2,), 0.5))[1] is None


def test_untrained_prior_and_fusion_keep_the_cached_confidence() -> None:
    """Existence logits are residuals: before training, an actor keeps the logits it was cached with
    (the prior) and the posterior is the more confident proposal's (the fusion)."""
    torch.manual_seed(0)
    cfg = preset("sim-small", **TINY)
    prior, fusion, enc = TemporalPriorDecoder(cfg), PosteriorFusionDecoder(cfg), AnchorEncoder(32)
    s = TemporalState.empty(1, 12, 32, 2, torch.device("cpu"))
    s.feature = torch.randn(1, 12, 32)
    s.valid[:] = True
    s.cls = torch.randn(1, 12, 10) * 3
    dt = torch.tensor([0.5])
    out = prior(s, torch.eye(4)[None], dt, enc)
    torch.testing.assert_close(out.cls, s.cls)
    obs_anchor = torch.randn(1, 24, 11)
    obs_anchor[..., :2] += 20.0  # away from the propagated actors: none of them is observed
    obs = DetOutput(cls=torch.randn(1, 24, 10) * 3, anchor=obs_anchor, feature=torch.randn(1, 24, 32))
    post, _, take = fusion(out, obs, s.valid, enc, dt)
    assert take is not None and bool(take.any()) and not bool(take.all())
    expected = torch.cat([torch.where(take[..., None], out.cls, obs.cls[:, :12]), obs.cls[:, 12:]], 1)
    torch.testing.assert_close(post.cls, expected)
    empty = TemporalState.empty(1, 12, 32, 2, torch.device("cpu"))  # no cached logits yet
    assert bool((prior(empty, torch.eye(4)[None], dt, enc).cls.sigmoid() < 0.011).all())


def test_evidence_follows_each_slot_peak_age_and_support_count() -> None:
    s = TemporalState.empty(2, 2, 8, 2, torch.device("cpu"))
    s.valid[:] = torch.tensor([True, False])
    s.evidence = torch.tensor([[[0.9, 1.0, 5.0], [0.3, 0.0, 1.0]], [[0.9, 1.0, 5.0], [0.3, 0.0, 1.0]]])
    logit = lambda p: math.log(p / (1 - p))  # noqa: E731
    cls = torch.full((2, 3, 10), -9.0)
    cls[:, 0, 0] = logit(0.1)  # propagated, unsupported now
    cls[:, 1, 0] = logit(0.6)  # propagated, supported now
    cls[:, 2, 0] = logit(0.1)  # fresh, unsupported
    ev = update_evidence(s, cls, torch.tensor([0.5, 0.5]), threshold=0.2)
    torch.testing.assert_close(ev[0], torch.tensor([[0.9, 1.5, 5.0], [0.6, 0.0, 2.0], [0.1, 0.5, 0.0]]))
    # a sample without history starts from zero
    torch.testing.assert_close(ev[1], torch.tensor([[0.1, 0.5, 0.0], [0.6, 0.0, 1.0], [0.1, 0.5, 0.0]]))


def test_untrained_evidence_input_leaves_the_prior_unchanged_and_training_uses_it() -> None:
    torch.manual_seed(0)
    cfg = preset("sim-small", **TINY, prior_evidence=True)
    prior, enc = TemporalPriorDecoder(cfg), AnchorEncoder(32)
    s = TemporalState.empty(1, 12, 32, 2, torch.device("cpu"))
    s.feature, s.cls = torch.randn(1, 12, 32), torch.randn(1, 12, 10)
    s.valid[:] = True
    dt = torch.tensor([0.5])
    without = prior(s, torch.eye(4)[None], dt, enc)
    s.evidence = torch.rand(1, 12, 3) * torch.tensor([1.0, 8.0, 12.0])
    with_ev = prior(s, torch.eye(4)[None], dt, enc)
    torch.testing.assert_close(with_ev.cls, without.cls)
    torch.testing.assert_close(with_ev.anchor, without.anchor)
    with_ev.anchor.sum().backward()
    assert prior.evidence is not None and prior.evidence[-1].weight.grad is not None
    assert bool(prior.evidence[-1].weight.grad.abs().sum() > 0)
    with pytest.raises(ValueError, match="prior_evidence"):
        preset("sim-small", **TINY, prior_evidence=True, temporal_prior=False, posterior_fusion=False,
               observability_head=False)  # fmt: skip


def test_the_model_carries_evidence_in_its_state_only_when_asked() -> None:
    torch.manual_seed(0)
    on = build_model("sim-small", **TINY, prior_evidence=True)
    off = build_model("sim-small", **TINY)
    state_on = state_off = None
    for t in range(3):
        batch = _batch(1, t, t == 0)
        _, state_on = on(batch, state_on, stage=1)
        _, state_off = off(batch, state_off, stage=1)
    assert state_off.evidence is None
    assert state_on.evidence is not None and state_on.evidence.shape == (1, TINY["num_temp_instances"], 3)
    assert bool((state_on.evidence[..., 1] >= 0).all()) and bool((state_on.evidence[..., 2] <= 3).all())
