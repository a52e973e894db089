"""The SparseDrive detection decoder (Sparse4D v3 head) — BeyondSight's Observation Decoder.

Declarative, as SparseDrive's ``operation_order``: the first layer is single-frame,
``[deformable, ffn, norm, refine]``, every later one ``[temp_gnn, gnn, norm, deformable, ffn, norm,
refine]``. After the first refine the top ``N - K`` fresh queries (by max class logit) are
concatenated after the ``K`` propagated instances (the instance bank's cache for SparseDrive, the
Temporal Prior Decoder's output for BeyondSight, paper Sec. 4 "Observation Decoder"), so slot
``i < K`` of every later layer continues propagated actor ``i``. ``temp_gnn`` attends from the queries
to the propagated instances (features fixed, positions from their current anchors); ``gnn`` is
self-attention. Attention is "decoupled" (query = cat(feature, anchor embedding), 2D wide).

Refinement (SparseBox3DRefinementModule): residual on centre and log size, yaw as sin/cos directly,
velocity = output / dt + anchor velocity; class logits from the feature; a quality head predicts
centerness and yawness.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from beyondsight.model.anchors import STATE_DIMS, VX, H, X, linear_relu_ln
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import ModelConfig
from beyondsight.model.instance_bank import Propagated
from beyondsight.model.sampling import DeformableAggregation, FeatureSet

SINGLE_FRAME_OPS: tuple[str, ...] = ("deformable", "ffn", "norm", "refine")
TEMPORAL_OPS: tuple[str, ...] = ("temp_gnn", "gnn", "norm", "deformable", "ffn", "norm", "refine")


def operation_order(num_layers: int) -> tuple[str, ...]:
    """SparseDrive's op order for ``num_layers`` decoder layers (the first single-frame)."""
    return SINGLE_FRAME_OPS + TEMPORAL_OPS * (num_layers - 1)


class DecoupledAttention(nn.Module):
    """SparseDrive's decoupled multi-head attention: query/key = cat(feature, pos), 2D wide.

    Returns ``fc_after(cat(query, query_pos) + attention)`` (mmcv MHA's identity residual in 2D).
    """

    def __init__(self, embed_dims: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(embed_dims * 2, num_heads, dropout=dropout, batch_first=True)
        self.fc_before = nn.Linear(embed_dims, embed_dims * 2, bias=False)
        self.fc_after = nn.Linear(embed_dims * 2, embed_dims, bias=False)
        self.drop = nn.Dropout(dropout)

    def forward(
        self,
        query: Tensor,
        query_pos: Tensor,
        key: Tensor | None = None,
        key_pos: Tensor | None = None,
        key_padding_mask: Tensor | None = None,
    ) -> Tensor:
        if key is None:
            key, key_pos = query, query_pos
        assert key_pos is not None
        q = torch.cat([query, query_pos], dim=-1)
        k = torch.cat([key, key_pos], dim=-1)
        out, _ = self.attn(q, k, self.fc_before(key), key_padding_mask=key_padding_mask, need_weights=False)
        return self.fc_after(q + self.drop(out))


class AsymmetricFFN(nn.Module):
    """Pre-norm FFN from ``in_dims`` to ``embed_dims`` with a linear identity path (SparseDrive)."""

    def __init__(self, in_dims: int, embed_dims: int, ffn_dims: int, dropout: float) -> None:
        super().__init__()
        self.pre_norm = nn.LayerNorm(in_dims)
        self.layers = nn.Sequential(
            nn.Linear(in_dims, ffn_dims),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(ffn_dims, embed_dims),
            nn.Dropout(dropout),
        )
        self.identity_fc = nn.Identity() if in_dims == embed_dims else nn.Linear(in_dims, embed_dims)

    def forward(self, x: Tensor) -> Tensor:
        x = self.pre_norm(x)
        return self.identity_fc(x) + self.layers(x)


def _bias_for_prior(prob: float) -> float:
    return -math.log((1 - prob) / prob)


class RefineModule(nn.Module):
    """Box/class refinement with optional quality (centerness, yawness) head; see module doc.

    ``loops`` = (in, out) repetitions of SparseDrive's linear_relu_ln in the regression branch
    (SparseDrive: (2, 2)); the BeyondSight decoders use a lighter (1, 1).
    """

    def __init__(
        self,
        embed_dims: int,
        num_classes: int,
        with_quality: bool = True,
        loops: tuple[int, int] = (2, 2),
    ) -> None:
        super().__init__()
        self.reg = nn.Sequential(*linear_relu_ln(embed_dims, *loops), nn.Linear(embed_dims, STATE_DIMS))
        cls_loops = (1, 2) if loops == (2, 2) else (1, 1)
        self.cls = nn.Sequential(*linear_relu_ln(embed_dims, *cls_loops), nn.Linear(embed_dims, num_classes))
        self.quality = (
            nn.Sequential(*linear_relu_ln(embed_dims, *cls_loops), nn.Linear(embed_dims, 2))
            if with_quality
            else None
        )
        nn.init.constant_(self.cls[-1].bias, _bias_for_prior(0.01))

    def forward(
        self, feature: Tensor, anchor: Tensor, anchor_embed: Tensor, dt: Tensor
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """``(anchor (B, N, 11), cls (B, N, C), quality (B, N, 2) | None)``; ``dt (B,)`` > 0."""
        x = feature + anchor_embed
        out = self.reg(x)
        center_size = out[..., X : H + 1] + anchor[..., X : H + 1]
        yaw = out[..., H + 1 : VX]
        vel = out[..., VX:] / dt[:, None, None] + anchor[..., VX:]
        new_anchor = torch.cat([center_size, yaw, vel], dim=-1)
        quality = None if self.quality is None else self.quality(x)
        return new_anchor, self.cls(feature), quality


def merge_propagated(
    feature: Tensor, anchor: Tensor, cls: Tensor, propagated: Propagated
) -> tuple[Tensor, Tensor]:
    """SparseDrive's ``InstanceBank.update``: cat(K propagated, top N-K fresh) where valid, else fresh."""
    n, k = feature.shape[1], propagated.feature.shape[1]
    conf = cls.max(dim=-1).values
    idx = conf.topk(n - k, dim=1).indices
    sel_f = feature.gather(1, idx[..., None].expand(-1, -1, feature.shape[-1]))
    sel_a = anchor.gather(1, idx[..., None].expand(-1, -1, anchor.shape[-1]))
    merged_f = torch.cat([propagated.feature, sel_f], dim=1)
    merged_a = torch.cat([propagated.anchor, sel_a], dim=1)
    valid = propagated.valid[:, None, None]
    return torch.where(valid, merged_f, feature), torch.where(valid, merged_a, anchor)


class ObservationDecoder(nn.Module):
    """The SparseDrive detection decoder over BEV or multi-view features (see module doc)."""

    def __init__(self, cfg: ModelConfig, num_levels: int, num_views: int) -> None:
        super().__init__()
        d = cfg.embed_dims
        self.ops = operation_order(cfg.num_decoder_layers)
        layers: list[nn.Module] = []
        for op in self.ops:
            if op in ("temp_gnn", "gnn"):
                layers.append(DecoupledAttention(d, cfg.num_heads, cfg.dropout))
            elif op == "norm":
                layers.append(nn.LayerNorm(d))
            elif op == "deformable":
                layers.append(
                    DeformableAggregation(
                        d,
                        cfg.num_groups,
                        num_levels,
                        cfg.num_learned_keypoints,
                        num_views=num_views,
                        use_camera_embed=cfg.input == "camera",
                        dropout=cfg.dropout,
                    )
                )
            elif op == "ffn":
                layers.append(AsymmetricFFN(2 * d, d, d * cfg.ffn_ratio, cfg.dropout))
            elif op == "refine":
                layers.append(RefineModule(d, cfg.num_classes, with_quality=True))
            else:
                raise ValueError(f"unknown op {op!r}")
        self.layers = nn.ModuleList(layers)

    def forward(
        self,
        feats: FeatureSet,
        feature: Tensor,
        anchor: Tensor,
        anchor_encoder: nn.Module,
        dt: Tensor,
        propagated: Propagated | None,
    ) -> list[DetOutput]:
        """Decoder outputs per layer, first to last. ``feature (B, N, D)``, ``anchor (B, N, 11)`` fresh."""
        outputs: list[DetOutput] = []
        anchor_embed = anchor_encoder(anchor)
        temp_key = temp_pos = None
        k = 0 if propagated is None else propagated.feature.shape[1]
        for op, layer in zip(self.ops, self.layers, strict=True):
            if op == "temp_gnn":
                if temp_key is None:  # no sample has history: self-attention, as SparseDrive
                    feature = layer(feature, anchor_embed)
                else:
                    feature = layer(feature, anchor_embed, temp_key, temp_pos)
            elif op == "gnn":
                feature = layer(feature, anchor_embed)
            elif op in ("norm", "ffn"):
                feature = layer(feature)
            elif op == "deformable":
                feature = layer(feature, anchor, anchor_embed, feats)
            elif op == "refine":
                anchor, cls, quality = layer(feature, anchor, anchor_embed, dt)
                outputs.append(DetOutput(cls=cls, anchor=anchor, feature=feature, quality=quality))
                if len(outputs) == 1 and propagated is not None and bool(propagated.valid.any()):
                    feature, anchor = merge_propagated(feature, anchor, cls, propagated)
                    valid = propagated.valid[:, None, None]
                    # keys: the propagated features; invalid samples attend to their own first K queries
                    temp_key = torch.where(valid, propagated.feature, feature[:, :k])
                anchor_embed = anchor_encoder(anchor)
                if temp_key is not None:
                    temp_pos = anchor_embed[:, :k]
        return outputs
