"""Scene-consistent augmentation: every geometric field moves with the same transform, the
frame-to-frame motion stays consistent with it, and a training with it runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from beyondsight.core.geometry import transform_points
from beyondsight.train.augment import SceneAug, augment_frame
from beyondsight.train.config import TrainConfig
from beyondsight.train.dataset import SceneDataset
from beyondsight.train.loop import train
from sim_data import simulated_root
from train_overrides import TINY

VERSION = "v1.0-sim-permanence"


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    root = simulated_root(tmp_path_factory.mktemp("augment") / "data", 2, 6, 6)
    return SceneDataset(root, VERSION, "train")


def test_a_quarter_turn_moves_points_boxes_futures_and_ego_alike(ds: SceneDataset) -> None:
    f = ds.frame(0, 2)
    g = augment_frame(f, SceneAug(yaw=np.pi / 2))
    rot = lambda xy: np.stack([-xy[..., 1], xy[..., 0]], -1)  # noqa: E731  (x, y) -> (-y, x)
    np.testing.assert_allclose(g.points[:, :2], rot(f.points[:, :2]), atol=1e-4)
    np.testing.assert_allclose(g.boxes[:, :2], rot(f.boxes[:, :2]), atol=1e-9)
    np.testing.assert_allclose(g.boxes[:, 7:9], rot(f.boxes[:, 7:9]), atol=1e-9)
    d = np.angle(np.exp(1j * (g.boxes[:, 6] - f.boxes[:, 6] - np.pi / 2)))
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    np.testing.assert_allclose(g.future[f.future_mask], rot(f.future[f.future_mask]), atol=1e-9)
    np.testing.assert_allclose(g.ego_future, rot(f.ego_future), atol=1e-9)
    np.testing.assert_allclose(g.ego_status[:2], rot(f.ego_status[:2]), atol=1e-9)
    assert g.command == f.command and np.allclose(g.boxes[:, 3:6], f.boxes[:, 3:6])


def test_a_mirror_swaps_left_and_right_and_a_scale_scales_sizes(ds: SceneDataset) -> None:
    f = ds.frame(0, 3)
    g = augment_frame(f, SceneAug(flip=True, scale=1.05))
    np.testing.assert_allclose(g.boxes[:, 1], -1.05 * f.boxes[:, 1], atol=1e-9)
    np.testing.assert_allclose(g.boxes[:, 3:6], 1.05 * f.boxes[:, 3:6], atol=1e-9)
    d = np.angle(np.exp(1j * (g.boxes[:, 6] + f.boxes[:, 6])))
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    assert g.ego_status[4] == -f.ego_status[4]
    assert {0: 1, 1: 0, 2: 2}[f.command] == g.command


@pytest.mark.parametrize("aug", [SceneAug(yaw=0.3), SceneAug(yaw=-0.2, flip=True, scale=0.96)])
def test_the_frame_to_frame_motion_stays_consistent(ds: SceneDataset, aug: SceneAug) -> None:
    prev, cur = ds.frame(0, 2), ds.frame(0, 3)
    a, b = augment_frame(prev, aug), augment_frame(cur, aug)
    # the previous frame's boxes carried by prev_to_cur land where the augmented ones are carried
    want = transform_points(cur.prev_to_cur, prev.boxes[:, :3]) @ aug.matrix().T
    np.testing.assert_allclose(transform_points(b.prev_to_cur, a.boxes[:, :3]), want, atol=1e-9)
    r = b.prev_to_cur[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)  # still a rigid motion
    np.testing.assert_allclose(b.sensor_origin, aug.matrix() @ cur.sensor_origin, atol=1e-12)


def test_training_with_augmentation_runs_and_differs(ds: SceneDataset, tmp_path: Path) -> None:
    import torch

    cfg = TrainConfig(batch_size=1, max_steps=2, model_overrides=TINY, seed=2)
    plain = train(ds.dataroot, VERSION, tmp_path / "plain", cfg)
    aug = train(ds.dataroot, VERSION, tmp_path / "aug", TrainConfig(**{**cfg.__dict__, "augment": True}))
    la = torch.load(plain, weights_only=True)["history"][0]["loss"]
    lb = torch.load(aug, weights_only=True)["history"][0]["loss"]
    assert np.isfinite(lb) and la != lb
