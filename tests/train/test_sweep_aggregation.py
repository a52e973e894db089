"""Aggregated LiDAR sweeps in the training data (`SceneDataset(lidar_sweeps=N)`): the devkit's
multi-sweep loader's points and time lags, in the keyframe's ego frame; one sweep is unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud

from beyondsight.core.errors import BeyondSightError
from beyondsight.core.geometry import se3_matrix, transform_points
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.train.dataset import SceneDataset

RANGE = (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep_data")
    simulate(out, scenes=2, seed=3, workers=1, config=SimConfig(n_keyframes=4, lidar_sweeps=True))
    return out


def _devkit_points(root: Path, sample_token: str, nsweeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's multi-sweep points (in the keyframe's ego frame, cropped as the dataset does)
    and their time lags."""
    nusc = NuScenes(version="v1.0-sim", dataroot=str(root), verbose=False)
    sample = nusc.get("sample", sample_token)
    pc, times = LidarPointCloud.from_file_multisweep(
        nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps, min_distance=0.0
    )
    sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    xyz = transform_points(se3_matrix(cs["translation"], cs["rotation"]), pc.points[:3].T.astype(np.float64))
    lo, hi = np.array(RANGE[:3]), np.array(RANGE[3:])
    keep = ((xyz >= lo) & (xyz < hi)).all(axis=1)
    return np.column_stack([xyz, pc.points[3]])[keep], times[0][keep]


@pytest.mark.parametrize("k", [0, 2])
def test_five_sweeps_equal_the_devkits_multisweep_points_and_time_lags(root: Path, k: int) -> None:
    ds = SceneDataset(root, "v1.0-sim", "train", RANGE, lidar_sweeps=5)
    f = ds.frame(0, k)
    ref_pts, ref_lag = _devkit_points(root, f.sample_token, 5)
    assert f.points.shape == (len(ref_pts), 6)
    np.testing.assert_allclose(f.points[:, :4], ref_pts, atol=2e-4)  # the devkit's are float32
    np.testing.assert_allclose(f.points[:, 5], ref_lag, atol=1e-6)
    lags = np.unique(np.round(f.points[:, 5].astype(np.float64), 3))
    # a scene's first keyframe has no sweep before it; later ones the 4 at 0.1 .. 0.4 s
    assert lags.tolist() == ([0.0] if k == 0 else [0.0, 0.1, 0.2, 0.3, 0.4])
    if k:
        assert len(f.points) > 3 * np.count_nonzero(f.points[:, 5] == 0)


def test_one_sweep_is_the_keyframe_alone_and_bad_counts_are_refused(root: Path) -> None:
    one = SceneDataset(root, "v1.0-sim", "train", RANGE)
    five = SceneDataset(root, "v1.0-sim", "train", RANGE, lidar_sweeps=5)
    a, b = one.frame(0, 2), five.frame(0, 2)
    assert a.points.shape[1] == 5
    np.testing.assert_array_equal(b.points[b.points[:, 5] == 0][:, :5], a.points)
    np.testing.assert_array_equal(a.boxes, b.boxes)  # targets do not depend on the sweeps
    with pytest.raises(BeyondSightError, match="lidar_sweeps"):
        SceneDataset(root, "v1.0-sim", "train", RANGE, lidar_sweeps=0)


def test_a_model_with_sweep_inputs_trains_and_predicts(root: Path, tmp_path: Path) -> None:
    from beyondsight.train.loop import TrainConfig, load_model, train
    from beyondsight.train.predict import predict
    from train_overrides import TINY

    bev = TINY["bev"] | {"lidar_sweeps": 5, "sweep_features": True, "subcell": True, "visibility": True}
    cfg = TrainConfig(batch_size=1, max_steps=1, model_overrides=TINY | {"bev": bev}, seed=0)
    ckpt = train(root, "v1.0-sim", tmp_path / "w", cfg)
    model, _ = load_model(ckpt)
    assert model.cfg.bev.lidar_sweeps == 5 and model.encoder.stages[0][0][0].in_channels == 7 + 2 + 2 + 2
    res = predict(ckpt, root, "v1.0-sim", "train")
    assert len(res["results"]) == 2 * 4 and all(  # both scenes of the small root are in train
        np.isfinite(b["detection_score"]) for r in res["results"].values() for b in r
    )
