"""The camera data path on a tiny nuScenes copy with six cameras and small JPEGs: the projection
matrices agree with the devkit's own projection, the warped images agree with the matrices, and the
paper's camera preset trains a few steps and predicts a file the evaluation accepts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes.utils.geometry_utils import view_points
from PIL import Image

from beyondsight.eval.evaluate import evaluate
from beyondsight.eval.export_gt import export_gt
from beyondsight.permanence.extend import extend
from beyondsight.train.cameras import CAMERAS, IMAGE_MEAN, IMAGE_STD, ImageAug, image_transform, load_views
from beyondsight.train.config import TrainConfig
from beyondsight.train.dataset import SceneDataset
from beyondsight.train.loop import train
from beyondsight.train.predict import predict
from permanence.handbuilt import build_version, car, moving
from train.camera_copy import HEIGHT, INTRINSIC, MOUNT, WIDTH, add_cameras, camera_rotation

FINAL = (48, 128)  # 90 x 160 originals -> resize 0.8 to 72 x 128, crop 24 rows at the top
TINY_CAMERA = {
    "embed_dims": 32, "num_heads": 2, "num_groups": 2, "num_anchors": 32, "num_decoder_layers": 2,
    "num_temp_instances": 16, "num_decode": 20, "num_det_keys": 8, "prior_ffn_dims": 32, "fusion_ffn_dims": 32,
    "camera": {"image_size": list(FINAL), "layers": [1, 1, 1, 1], "fpn_channels": 32},
}  # fmt: skip


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cameras") / "data"
    build_version(root, {"s0": (6, [car(moving([0, 1, 2, 4, 5]))]), "s1": (5, [car(moving(range(5)))])})
    add_cameras(root)
    extend(root, "v1.0-hand", workers=1)
    return root


def _devkit_pixels(channel: str, point_ego: np.ndarray) -> np.ndarray:
    """The devkit's projection of an ego-frame point into the original image (the ego poses of the
    copy are the identity, so ego frame = global frame at every time)."""
    p = camera_rotation(channel).inverse.rotate(point_ego - np.array(MOUNT))
    return view_points(p.reshape(3, 1), np.array(INTRINSIC), normalize=True)[:2, 0]


def _project(lidar2img: np.ndarray, point: np.ndarray) -> np.ndarray:
    h = lidar2img @ np.r_[point, 1.0]
    return h[:2] / h[2]


def test_lidar2img_equals_the_devkit_projection_through_the_augmentation(root: Path) -> None:
    ds = SceneDataset(root, "v1.0-hand-permanence", "train", image_size=FINAL)
    f = ds.frame(0, 2)
    assert f.images.shape == (6, 3, *FINAL) and f.lidar2img.shape == (6, 4, 4)
    point = np.array([10.0, 1.0, 1.2])
    uv0 = _devkit_pixels("CAM_FRONT", point)
    assert np.allclose(_project(f.lidar2img[0], point), [0.8 * uv0[0], 0.8 * uv0[1] - 24.0], atol=1e-3)
    back = np.array([-8.0, -0.5, 1.0])
    assert np.allclose(_project(f.lidar2img[CAMERAS.index("CAM_BACK")], back),
                       0.8 * _devkit_pixels("CAM_BACK", back) - [0.0, 24.0], atol=1e-3)  # fmt: skip
    flipped = ds.frame(0, 2, ImageAug(flip=True))
    assert np.allclose(
        _project(flipped.lidar2img[0], point), [128 - 0.8 * uv0[0], 0.8 * uv0[1] - 24.0], atol=1e-3
    )


@pytest.mark.parametrize(
    "aug", [ImageAug(), ImageAug(flip=True), ImageAug(scale=1.05, crop_x=0.7, rotation_deg=4.0)]
)
def test_the_warped_image_agrees_with_its_matrix(tmp_path: Path, aug: ImageAug) -> None:
    from beyondsight.train.cameras import CameraView

    pixels = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
    pixels[50:56, 100:106] = 255  # a white square, centre (102.5, 52.5) in pixel-centre coordinates
    Image.fromarray(pixels).save(tmp_path / "im.png")
    view = CameraView("CAM_FRONT", tmp_path / "im.png", np.array(INTRINSIC), np.eye(4))
    images, _ = load_views([view], FINAL, aug)
    white = (images[0] * IMAGE_STD[:, None, None] + IMAGE_MEAN[:, None, None]).mean(0) > 128
    ys, xs = np.nonzero(white)
    m = image_transform((HEIGHT, WIDTH), FINAL, aug)
    want = m @ np.array([103.0, 53.0, 1.0])  # the square's centre in Pillow's corner coordinates
    assert len(xs) > 10
    assert abs(xs.mean() + 0.5 - want[0]) < 1.0 and abs(ys.mean() + 0.5 - want[1]) < 1.0


def test_a_missing_camera_is_a_one_line_error(tmp_path: Path) -> None:
    from beyondsight.core.errors import BeyondSightError

    build_version(tmp_path, {"s0": (3, [car(moving(range(3)))])})
    with pytest.raises(BeyondSightError, match="no CAM_FRONT sample_data"):
        SceneDataset(tmp_path, "v1.0-hand", "train", image_size=FINAL)


@pytest.fixture(scope="module")
def camera_model(root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    # every box tracked (an untrained model's scores are below the default tracking threshold)
    over = TINY_CAMERA | {"tracking_threshold": 0.0}
    cfg = TrainConfig(preset="nuscenes-r50", batch_size=1, max_steps=2, model_overrides=over, seed=1)
    return train(root, "v1.0-hand-permanence", tmp_path_factory.mktemp("camera-model"), cfg)


def test_the_camera_preset_trains_and_predicts_on_the_tiny_copy(root: Path, camera_model: Path) -> None:
    payload = torch.load(camera_model, weights_only=True)
    assert all(np.isfinite(h["loss"]) for h in payload["history"]) and len(payload["history"]) == 4
    res = predict(camera_model, root, "v1.0-hand-permanence", "val", batch_size=1)
    assert res["meta"]["use_camera"] and not res["meta"]["use_lidar"]
    metrics = evaluate(export_gt(root, "v1.0-hand-permanence", "val"), res)
    assert "detection" in metrics and "tracking" in metrics
    json.dumps(metrics)


def _gt_as_results(gt: dict, template: dict) -> dict:
    """predict's result layout with the GT boxes in place of the model's (tracked by instance), so
    that the tracking metrics have something to match."""
    results = {
        tok: [{"sample_token": tok, "translation": b["translation"], "size": b["size"], "rotation": b["rotation"],
               "velocity": b["velocity"], "detection_name": b["detection_name"], "detection_score": 0.9,
               "attribute_name": b["attribute_name"], "tracking_id": b["instance_token"],
               "tracking_name": b["detection_name"]}
              for b in s["boxes"] if b["num_pts"] > 0]
        for tok, s in gt["samples"].items()
    }  # fmt: skip
    return {"meta": template["meta"], "results": results}


@pytest.mark.parametrize("source", ["predict", "ground truth"])
def test_the_devkits_tracking_eval_scores_the_tracking_file_as_evaluate_does(
    root: Path, camera_model: Path, tmp_path: Path, source: str
) -> None:
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.tracking.evaluate import TrackingEval

    from beyondsight.train.predict import tracking_results, write_results

    gt = export_gt(root, "v1.0-hand-permanence", "val")
    res = predict(camera_model, root, "v1.0-hand-permanence", "val", batch_size=1)
    if source == "ground truth":
        res = _gt_as_results(gt, res)
    path = write_results(tracking_results(res), tmp_path / "tracking.json")
    # the devkit reads custom splits from VERSION/splits.json under names it does not predefine
    splits_file = root / "v1.0-hand-permanence" / "splits.json"
    splits = json.loads(splits_file.read_text())
    splits_file.write_text(json.dumps(splits | {"tiny_val": splits["val"]}))
    try:
        devkit = TrackingEval(config_factory("tracking_nips_2019"), str(path), "tiny_val", str(tmp_path / "out"),
                              "v1.0-hand-permanence", str(root), verbose=False).main()  # fmt: skip
    finally:
        splits_file.write_text(json.dumps(splits))
    ours = evaluate(gt, res)["tracking"]["nuscenes"]
    if source == "ground truth":
        assert devkit["recall"] == 1.0 and devkit["amota"] > 0.5  # the GT tracks itself
    for key in ("amota", "amotp", "recall", "mota", "ids"):
        a, b = devkit[key], ours[key]
        assert (a is None and b is None) or np.isclose(a, b, atol=1e-9, equal_nan=True), (key, a, b)
