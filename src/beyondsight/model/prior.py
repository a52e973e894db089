"""Temporal Prior Decoder: q_t^prior = D_prior(q_{t-1}) (paper Sec. 4, "Temporal Prior Decoder").

Input: the previous frame's posterior instances as cached in the `TemporalState` (K features and
anchors) and, for each, the motion head's top-mode query and forecast. Steps:

1. Query fusion: ``q = h + MLP(cat(h, m))`` with ``h`` the historical detection query and ``m`` the
   motion head's predicted query (zeros when the motion head did not run, e.g. stage 1).
2. Anchor motion: each centre moves along its top-mode forecast to the current time (linear
   interpolation between the 0.5 s forecast steps at ``dt``; constant velocity without a forecast),
   then the ego-motion transform maps it into the current frame (yaw and velocity rotated).
3. Query-only transformer layers: self-attention among the K queries (position = anchor embedding),
   norm, a two-layer MLP, norm — and a detection head (refine without quality branch) giving boxes
   and existence (class) scores. The existence logits are a residual on the cached instance's own
   logits (`residual_logits`): the head's class layer starts at zero, so an untrained prior keeps
   every actor at the confidence it had and training teaches it when to let go (an actor that left,
   a duplicate). A head that predicted existence from scratch would first have to learn persistence
   itself, which short trainings never reach (measured: docs/experiments.md).

No image or BEV features enter: the decoder's inputs are the state, the ego motion and dt only, so
an actor's hypothesis persists whether or not it is observed (the permanence constraint, Eq. 2).
Its output replaces the instance bank's constant-velocity cache as the propagated set of the
Observation Decoder, and is one proposal of the Posterior Fusion Decoder.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from beyondsight.core.constants import KEYFRAME_INTERVAL_S
from beyondsight.model.anchors import X, Y, Z, propagate_anchors
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import ModelConfig
from beyondsight.model.detection import RefineModule
from beyondsight.model.instance_bank import TemporalState


def position_at(anchor: Tensor, traj: Tensor, dt: Tensor, step_s: float = KEYFRAME_INTERVAL_S) -> Tensor:
    """Centres ``(B, K, 3)`` after ``dt (B,)`` along forecasts ``traj (B, K, T, 2)`` (positions at
    ``step_s, 2 step_s, ...``), linear between steps, clamped to the horizon; z is kept."""
    b, k, t, _ = traj.shape
    full = torch.cat([anchor[..., X : Y + 1, None].transpose(-1, -2), traj], dim=2)  # (B, K, T+1, 2)
    s = (dt.clamp(0.0, t * step_s) / step_s)[:, None, None]
    i0 = s.floor().clamp(max=t - 1).long()
    frac = (s - i0)[..., None]
    p0 = full.gather(2, i0[..., None].expand(b, k, 1, 2))
    p1 = full.gather(2, (i0 + 1)[..., None].expand(b, k, 1, 2))
    xy = (p0 * (1 - frac) + p1 * frac).squeeze(2)
    return torch.cat([xy, anchor[..., Z : Z + 1]], dim=-1)


class QueryLayer(nn.Module):
    """Post-norm query-only transformer layer: self-attention, norm, two-layer MLP, norm."""

    def __init__(self, embed_dims: int, num_heads: int, ffn_dims: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout, batch_first=True)
        self.norm1 = nn.LayerNorm(embed_dims)
        self.ffn = nn.Sequential(
            nn.Linear(embed_dims, ffn_dims),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(ffn_dims, embed_dims),
        )
        self.norm2 = nn.LayerNorm(embed_dims)
        self.drop = nn.Dropout(dropout)

    def forward(self, feature: Tensor, pos: Tensor) -> Tensor:
        q = feature + pos
        out, _ = self.attn(q, q, feature, need_weights=False)
        feature = self.norm1(feature + self.drop(out))
        return self.norm2(feature + self.drop(self.ffn(feature)))


#: base logit where no cached logits exist yet (an empty state): the detection heads' initial prior 0.01.
EMPTY_LOGIT = -4.59512


def residual_logits(head: RefineModule) -> RefineModule:
    """``head`` with its class layer zeroed, for use as ``base + head.cls(feature)`` (see module doc)."""
    nn.init.zeros_(head.cls[-1].weight)
    nn.init.zeros_(head.cls[-1].bias)
    return head


#: caps of the evidence inputs: the extension's longest terminal gap (6 s) and ten supported frames.
EVIDENCE_AGE_CAP_S = 6.0
EVIDENCE_COUNT_CAP = 10.0


def evidence_features(evidence: Tensor | None, like: Tensor) -> Tensor:
    """``(B, K, 4)`` network inputs from ``evidence (B, K, 3)`` (zeros before the first frame): the
    peak confidence, the capped age and support count scaled to [0, 1], and whether supported now."""
    if evidence is None:
        return like.new_zeros(*like.shape[:2], 4)
    peak, age, count = evidence.unbind(dim=-1)
    return torch.stack(
        [peak, age.clamp(max=EVIDENCE_AGE_CAP_S) / EVIDENCE_AGE_CAP_S, (age == 0).to(peak.dtype),
         count.clamp(max=EVIDENCE_COUNT_CAP) / EVIDENCE_COUNT_CAP],
        dim=-1,
    )  # fmt: skip


class TemporalPriorDecoder(nn.Module):
    """D_prior: previous posterior -> K prior hypotheses in the current frame (see module doc)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dims
        self.fuse = nn.Sequential(nn.Linear(2 * d, d // 2), nn.ReLU(inplace=True), nn.Linear(d // 2, d))
        self.layers = nn.ModuleList(
            QueryLayer(d, cfg.num_heads, cfg.prior_ffn_dims, cfg.dropout) for _ in range(cfg.prior_layers)
        )
        self.head = residual_logits(RefineModule(d, cfg.num_classes, with_quality=False, loops=(1, 1)))
        self.evidence: nn.Module | None = None
        if cfg.prior_evidence:
            # zero last layer: an untrained evidence input leaves the prior as it was
            self.evidence = nn.Sequential(nn.Linear(4, d // 2), nn.ReLU(inplace=True), nn.Linear(d // 2, d))
            nn.init.zeros_(self.evidence[-1].weight)
            nn.init.zeros_(self.evidence[-1].bias)

    def forward(
        self, state: TemporalState, prev_to_cur: Tensor, dt: Tensor, anchor_encoder: nn.Module
    ) -> DetOutput:
        """Prior hypotheses: ``cls (B, K, C)``, ``anchor (B, K, 11)``, ``feature (B, K, D)``; ``dt > 0``."""
        hist = state.feature
        motion = torch.zeros_like(hist) if state.motion_query is None else state.motion_query
        feature = hist + self.fuse(torch.cat([hist, motion], dim=-1))
        if self.evidence is not None:
            feature = feature + self.evidence(evidence_features(state.evidence, hist))
        center = None if state.motion_traj is None else position_at(state.anchor, state.motion_traj, dt)
        anchor = propagate_anchors(state.anchor, prev_to_cur, dt, center=center)
        pos = anchor_encoder(anchor)
        for layer in self.layers:
            feature = layer(feature, pos)
        anchor, delta, _ = self.head(feature, anchor, pos, dt)
        base = state.cls if state.cls is not None else torch.full_like(delta, EMPTY_LOGIT)
        return DetOutput(cls=base + delta, anchor=anchor, feature=feature, quality=None)
