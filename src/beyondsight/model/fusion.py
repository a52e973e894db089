"""Posterior Fusion Decoder: q_t^post = D_fusion(q_t^prior, q_t^obs) (paper Sec. 4).

The Observation Decoder's slot ``i < K`` continues propagated actor ``i`` (see `detection.py`), so
the two proposals of an actor are aligned by slot. For every propagated actor of a sample with
history, the proposal (prior or observation) with the higher class confidence
(``max_c sigmoid(cls)``) is kept — feature, anchor and all; the other ``N - K`` slots are the
observation's new detections. An actor is *observed*, and its prior copy a duplicate that is not
kept, when another observation query on it (centre within the prior box's circumscribed circle,
`same_actor_radius`) reaches ``min(prior confidence, fusion_observed_threshold)`` (0.2, SparseDrive's
tracking threshold: confident enough to be a detection of its own). Why: slot-only selection kept
the prior copy of every actor a fresh query had re-detected (most confident prior-kept slots were
such duplicates); the refine head then learned to lower every prior-kept slot and hidden actors
faded (counts in docs/model.md, "Departure 4"). The class logits of the kept proposal are the base of the posterior's
(the refine head's class layer starts at zero, `prior.residual_logits`), so the posterior starts as
the more confident proposal and refines it. A final refinement stage follows: self-attention over all N queries,
norm, a two-layer MLP, norm, and a refine head (boxes, classes, centerness/yawness) — plus the
observability head predicting o_t (Eq. "L_obs", a logit per query) when switched on.

Its output is the posterior: the set that is cached (instance bank), tracked and passed to motion
and planning. The observation branch never has to hallucinate an occluded actor: the prior wins
where the observation loses confidence.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from beyondsight.model.anchors import L, W, X, Y
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import ModelConfig
from beyondsight.model.detection import RefineModule
from beyondsight.model.encoders import NUM_VISIBILITY_FEATURES
from beyondsight.model.prior import QueryLayer, residual_logits
from beyondsight.model.sampling import FeatureSet, bev_grid, box_keypoints

#: bounds (metres) of the radius within which an observation query counts as the same actor.
SAME_ACTOR_RADIUS_M = (1.0, 2.5)


def same_actor_radius(anchor: Tensor) -> Tensor:
    """``(..., 11)`` anchors -> ``(...)`` radius of the box's circumscribed circle in BEV, clamped to
    `SAME_ACTOR_RADIUS_M` (a car 2.5 m, a pedestrian 1 m: its propagated centre is about 1 m off)."""
    half_diag = 0.5 * anchor[..., W : L + 1].exp().norm(dim=-1)
    return half_diag.clamp(*SAME_ACTOR_RADIUS_M)


def other_observation(prior_anchor: Tensor, obs_anchor: Tensor, obs_conf: Tensor) -> Tensor:
    """``(B, K)``: per propagated actor ``i``, the highest confidence (``obs_conf (B, N)``) of an
    observation query other than its own slot ``i`` whose centre lies within `same_actor_radius` of
    the prior's centre (0 when none does)."""
    k = prior_anchor.shape[1]
    d = torch.cdist(prior_anchor[..., X : Y + 1], obs_anchor[..., X : Y + 1])  # (B, K, N)
    near = d <= same_actor_radius(prior_anchor)[..., None]
    near[..., :k] &= ~torch.eye(k, dtype=torch.bool, device=near.device)
    return torch.where(near, obs_conf[:, None, :], torch.zeros_like(d)).max(dim=-1).values


def select_proposals(
    prior: DetOutput, obs: DetOutput, valid: Tensor, observed_threshold: float = 0.2
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per propagated actor, the more confident proposal: ``(feature, anchor, cls, take_prior (B, K))``.

    The prior is kept where it is more confident than the actor's own observation slot and no other
    observation query on the actor (`other_observation`) reaches ``min(prior confidence,
    observed_threshold)``: such a query means the actor is observed, and the prior is its duplicate.
    """
    k = prior.feature.shape[1]
    conf_prior = prior.cls.detach().sigmoid().max(dim=-1).values
    conf_obs = obs.cls.detach().sigmoid().max(dim=-1).values  # (B, N)
    other = other_observation(prior.anchor.detach(), obs.anchor.detach(), conf_obs)
    observed = other >= conf_prior.clamp(max=observed_threshold)
    take = valid[:, None] & (conf_prior > conf_obs[:, :k]) & ~observed
    m = take[..., None]
    feature = torch.cat([torch.where(m, prior.feature, obs.feature[:, :k]), obs.feature[:, k:]], dim=1)
    anchor = torch.cat([torch.where(m, prior.anchor, obs.anchor[:, :k]), obs.anchor[:, k:]], dim=1)
    cls = torch.cat([torch.where(m, prior.cls, obs.cls[:, :k]), obs.cls[:, k:]], dim=1)
    return feature, anchor, cls, take


class PosteriorFusionDecoder(nn.Module):
    """D_fusion with the observability head (see module doc)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dims
        self.layer = QueryLayer(d, cfg.num_heads, cfg.fusion_ffn_dims, cfg.dropout)
        self.observed_threshold = cfg.fusion_observed_threshold
        self.head = residual_logits(RefineModule(d, cfg.num_classes, with_quality=True, loops=(1, 1)))
        self.observability = (
            nn.Sequential(nn.Linear(d, d // 2), nn.ReLU(inplace=True), nn.Linear(d // 2, 1))
            if cfg.observability_head
            else None
        )
        # zero-initialised: a model trained without the evidence computes the same with it, at first
        self.evidence = nn.Linear(NUM_VISIBILITY_FEATURES, d) if cfg.visibility_evidence else None
        if self.evidence is not None:
            nn.init.zeros_(self.evidence.weight)
            nn.init.zeros_(self.evidence.bias)

    def forward(
        self,
        prior: DetOutput | None,
        obs: DetOutput,
        valid: Tensor,
        anchor_encoder: nn.Module,
        dt: Tensor,
        feats: FeatureSet | None = None,
    ) -> tuple[DetOutput, Tensor | None, Tensor | None]:
        """``(posterior, observability logits (B, N) | None, take_prior (B, K) | None)``; ``feats``
        carries the visibility raster when the model uses it."""
        if prior is None:
            feature, anchor, base, take = obs.feature, obs.anchor, obs.cls, None
        else:
            feature, anchor, base, take = select_proposals(prior, obs, valid, self.observed_threshold)
        if self.evidence is not None:
            if feats is None or feats.visibility is None:
                raise ValueError("visibility_evidence needs the visibility raster in the features")
            feature = feature + self.evidence(box_visibility(feats, anchor))
        pos = anchor_encoder(anchor)
        feature = self.layer(feature, pos)
        anchor, delta, quality = self.head(feature, anchor, pos, dt)
        cls = base + delta
        logit = None if self.observability is None else self.observability(feature).squeeze(-1)
        return DetOutput(cls=cls, anchor=anchor, feature=feature, quality=quality), logit, take


def box_visibility(feats: FeatureSet, anchor: Tensor) -> Tensor:
    """``(B, N, 2)``: the mean free and unknown space at each box's 7 fixed keypoints (centre and
    the faces' centres), bilinear on the visibility raster; 0 and 1 outside its range."""
    assert feats.visibility is not None and feats.point_cloud_range is not None
    keypoints = box_keypoints(anchor.detach())
    grid, valid = bev_grid(keypoints, feats.point_cloud_range)
    sampled = F.grid_sample(
        feats.visibility, grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    outside = sampled.new_tensor([0.0, 1.0])[None, :, None, None]
    sampled = torch.where(valid[:, None], sampled, outside)  # (B, 2, N, P)
    return sampled.mean(dim=-1).permute(0, 2, 1)
