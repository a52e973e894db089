"""The Observation Decoder (SparseDrive's detection decoder): op order, merge, refine, attention."""

from __future__ import annotations

import torch

from beyondsight.model.anchors import AnchorEncoder, encode_boxes, grid_anchors
from beyondsight.model.config import BEVConfig, preset
from beyondsight.model.detection import (
    DecoupledAttention,
    ObservationDecoder,
    RefineModule,
    merge_propagated,
    operation_order,
)
from beyondsight.model.instance_bank import Propagated
from beyondsight.model.sampling import FeatureSet

RANGE = (-25.6, -25.6, -3.0, 25.6, 25.6, 5.0)
CFG = preset(
    "sim-small",
    embed_dims=32,
    num_heads=2,
    num_groups=2,
    num_anchors=20,
    num_temp_instances=8,
    num_decoder_layers=3,
    bev=BEVConfig(point_cloud_range=RANGE, grid=(16, 16), channels=(8, 8)),
)


def test_operation_order_is_sparsedrives() -> None:
    assert operation_order(2) == (
        "deformable", "ffn", "norm", "refine",
        "temp_gnn", "gnn", "norm", "deformable", "ffn", "norm", "refine",
    )  # fmt: skip


def test_merge_puts_propagated_instances_first_then_the_best_fresh_ones() -> None:
    b, n, k = 2, 5, 2
    feature = torch.arange(n, dtype=torch.float32).view(1, n, 1).expand(b, n, 1)
    anchor = torch.zeros(b, n, 11)
    cls = torch.tensor([0.1, 0.9, 0.5, 0.7, 0.2]).view(1, n, 1).expand(b, n, 3)
    prop = Propagated(
        feature=torch.full((b, k, 1), -1.0), anchor=torch.ones(b, k, 11), valid=torch.tensor([True, False])
    )
    f, a = merge_propagated(feature, anchor, cls, prop)
    assert f[0, :, 0].tolist() == [-1.0, -1.0, 1.0, 3.0, 2.0]
    assert a[0, :2].eq(1).all() and a[0, 2:].eq(0).all()
    assert f[1, :, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]  # no history: all fresh


def test_refine_adds_residuals_and_converts_displacement_to_velocity() -> None:
    torch.manual_seed(0)
    refine = RefineModule(16, 10)
    anchor = encode_boxes(torch.tensor([[[1.0, 2.0, 0.0, 2.0, 4.0, 1.5, 0.0, 3.0, 0.0]]]))
    last = refine.reg[-1]
    torch.nn.init.zeros_(last.weight)
    with torch.no_grad():
        last.bias.zero_()
        last.bias[0] = 0.5  # +0.5 m in x
        last.bias[7] = 1.0  # cos yaw
        last.bias[8] = 1.0  # 1 m displacement in x over dt
    new, cls, quality = refine(torch.randn(1, 1, 16), anchor, torch.zeros(1, 1, 16), torch.tensor([0.5]))
    assert new[0, 0, 0].item() == 1.5 and new[0, 0, 1].item() == 2.0
    torch.testing.assert_close(new[0, 0, 3:6], anchor[0, 0, 3:6])
    assert new[0, 0, 8].item() == 3.0 + 1.0 / 0.5
    assert cls.shape == (1, 1, 10) and quality is not None and quality.shape == (1, 1, 2)


def test_decoupled_attention_keeps_the_query_shape() -> None:
    attn = DecoupledAttention(16, 2, 0.0)
    q, p = torch.randn(2, 5, 16), torch.randn(2, 5, 16)
    assert attn(q, p).shape == (2, 5, 16)
    assert attn(q, p, torch.randn(2, 3, 16), torch.randn(2, 3, 16)).shape == (2, 5, 16)


def test_decoder_outputs_every_layer_and_continues_propagated_slots() -> None:
    torch.manual_seed(0)
    dec, enc = ObservationDecoder(CFG, num_levels=2, num_views=1), AnchorEncoder(32)
    feats = FeatureSet("bev", [torch.randn(2, 32, 16, 16), torch.randn(2, 32, 8, 8)], point_cloud_range=RANGE)
    anchor = grid_anchors(20, RANGE, (1.9, 4.6, 1.7))[None].expand(2, -1, -1)
    feature = torch.zeros(2, 20, 32)
    dt = torch.full((2,), 0.5)
    outs = dec(feats, feature, anchor, enc, dt, None)
    assert len(outs) == 3
    assert all(o.cls.shape == (2, 20, 10) and o.anchor.shape == (2, 20, 11) for o in outs)
    prop_anchor = anchor[:, :8].clone()
    prop_anchor[..., 0] += 100.0  # far outside: recognisable
    prop = Propagated(torch.randn(2, 8, 32), prop_anchor, torch.tensor([True, False]))
    outs = dec(feats, feature, anchor, enc, dt, prop)
    # layer 2 refines the propagated anchors of sample 0 (residual from x ~ 100 m), not sample 1
    assert bool((outs[1].anchor[0, :8, 0] > 50).all())
    assert bool((outs[1].anchor[1, :8, 0] < 50).all())
