"""The visibility evidence of the Posterior Fusion Decoder: what it reads under a box, that it
starts as a no-op (zero-initialised), and that training reaches it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from beyondsight.model import build_model
from beyondsight.model.fusion import box_visibility
from beyondsight.model.sampling import FeatureSet
from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.train.dataset import SceneDataset
from beyondsight.train.loop import collate, model_overrides
from train_overrides import TINY

VIS = {"bev": {**TINY["bev"], "visibility": True}}


def _anchor(x: float, y: float) -> torch.Tensor:
    a = torch.zeros(1, 1, 11)
    a[..., 0], a[..., 1] = x, y
    a[..., 3:6] = torch.tensor([0.6, 1.5, 0.5])  # log sizes: about 1.8 x 4.5 x 1.6 m
    a[..., 7] = 1.0  # cos yaw
    return a


def test_box_visibility_reads_the_raster_under_the_box() -> None:
    raster = torch.zeros(1, 2, 20, 20)  # 2 m cells over +-20 m
    raster[0, 0, :, 10:] = 1.0  # free where x > 0
    raster[0, 1, :, :10] = 1.0  # unknown where x < 0
    feats = FeatureSet("bev", [], point_cloud_range=(-20.0, -20.0, -3.0, 20.0, 20.0, 5.0), visibility=raster)
    free = box_visibility(feats, _anchor(10.0, 0.0))[0, 0]
    shadow = box_visibility(feats, _anchor(-10.0, 0.0))[0, 0]
    outside = box_visibility(feats, _anchor(100.0, 0.0))[0, 0]
    torch.testing.assert_close(free, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(shadow, torch.tensor([0.0, 1.0]))
    torch.testing.assert_close(outside, torch.tensor([0.0, 1.0]))


@pytest.fixture(scope="module")
def batches(tmp_path_factory: pytest.TempPathFactory) -> list:
    root: Path = tmp_path_factory.mktemp("visibility") / "data"
    simulate(root, scenes=2, seed=9, workers=1, config=SimConfig(n_keyframes=4))
    extend(root, "v1.0-sim", workers=1)
    ds = SceneDataset(root, "v1.0-sim-permanence", "train")
    frames = [ds.frame(0, k) for k in range(3)]
    return [collate([f]) for f in frames]


def test_the_evidence_starts_as_a_no_op_and_training_reaches_it(batches: list) -> None:
    torch.manual_seed(0)
    plain = build_model("sim-small", **model_overrides(TINY | VIS))
    with_evidence = build_model("sim-small", **model_overrides(TINY | VIS | {"visibility_evidence": True}))
    missing, unexpected = with_evidence.load_state_dict(plain.state_dict(), strict=False)
    assert sorted(missing) == ["fusion.evidence.bias", "fusion.evidence.weight"] and not unexpected
    plain.eval()
    with_evidence.eval()
    state_a = state_b = None
    for batch in batches:
        out_a, state_a = plain(batch, state_a, stage=1)
        out_b, state_b = with_evidence(batch, state_b, stage=1)
        torch.testing.assert_close(out_a.posterior.cls, out_b.posterior.cls)
    with_evidence.train()
    state = None
    for batch in batches:
        out, state = with_evidence(batch, state, stage=1)
    with_evidence.loss(out, batches[-1], 1)["total"].backward()
    assert with_evidence.fusion.evidence.weight.grad.abs().sum() > 0


def test_visibility_evidence_needs_the_raster() -> None:
    with pytest.raises(ValueError, match="visibility_evidence needs"):
        build_model("sim-small", **model_overrides(TINY | {"visibility_evidence": True}))
