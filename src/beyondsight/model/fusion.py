"""Posterior Fusion Decoder: q_t^post = D_fusion(q_t^prior, q_t^obs) (paper Sec. 4).

The Observation Decoder's slot ``i < K`` continues propagated actor ``i`` (see `detection.py`), so
the two proposals of an actor are aligned by slot. For every propagated actor of a sample with
history, the proposal (prior or observation) with the higher class confidence
(``max_c sigmoid(cls)``) is kept — feature, anchor and all; the other ``N - K`` slots are the
observation's new detections. The class logits of the kept proposal are the base of the posterior's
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
from torch import Tensor, nn

from beyondsight.model.batch import DetOutput
from beyondsight.model.config import ModelConfig
from beyondsight.model.detection import RefineModule
from beyondsight.model.prior import QueryLayer, residual_logits


def select_proposals(
    prior: DetOutput, obs: DetOutput, valid: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per propagated slot, the more confident proposal: ``(feature, anchor, cls, take_prior (B, K))``."""
    k = prior.feature.shape[1]
    conf_prior = prior.cls.sigmoid().max(dim=-1).values
    conf_obs = obs.cls[:, :k].sigmoid().max(dim=-1).values
    take = valid[:, None] & (conf_prior > conf_obs)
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
        self.head = residual_logits(RefineModule(d, cfg.num_classes, with_quality=True, loops=(1, 1)))
        self.observability = (
            nn.Sequential(nn.Linear(d, d // 2), nn.ReLU(inplace=True), nn.Linear(d // 2, 1))
            if cfg.observability_head
            else None
        )

    def forward(
        self,
        prior: DetOutput | None,
        obs: DetOutput,
        valid: Tensor,
        anchor_encoder: nn.Module,
        dt: Tensor,
    ) -> tuple[DetOutput, Tensor | None, Tensor | None]:
        """``(posterior, observability logits (B, N) | None, take_prior (B, K) | None)``."""
        if prior is None:
            feature, anchor, base, take = obs.feature, obs.anchor, obs.cls, None
        else:
            feature, anchor, base, take = select_proposals(prior, obs, valid)
        pos = anchor_encoder(anchor)
        feature = self.layer(feature, pos)
        anchor, delta, quality = self.head(feature, anchor, pos, dt)
        cls = base + delta
        logit = None if self.observability is None else self.observability(feature).squeeze(-1)
        return DetOutput(cls=cls, anchor=anchor, feature=feature, quality=quality), logit, take
