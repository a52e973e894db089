"""Intermediate LiDAR sweeps (``SimConfig.lidar_sweeps``): nuScenes-shaped records and files, the
devkit's multi-sweep loader, keyframe data identical with sweeps on and off, and the statistics."""

from __future__ import annotations

import functools
import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud

from beyondsight.cli import main
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.sim.sweeps import nearest_keyframe

N_KF = 5
OFF = SimConfig(n_keyframes=N_KF)
ON = SimConfig(n_keyframes=N_KF, lidar_sweeps=True)
SEED = 4


@pytest.fixture(scope="module")
def roots(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("sweeps")
    on = base / "on"
    off = base / "off"
    simulate(on, scenes=2, seed=SEED, workers=1, config=ON)
    simulate(off, scenes=2, seed=SEED, workers=1, config=OFF)
    return on, off


@pytest.fixture(scope="module")
def nusc(roots: tuple[Path, Path]) -> NuScenes:
    return NuScenes(version="v1.0-sim", dataroot=str(roots[0]), verbose=False)


def _chain(nusc: NuScenes, scene: dict) -> list[dict]:
    first = nusc.get("sample", scene["first_sample_token"])
    sd = nusc.get("sample_data", first["data"]["LIDAR_TOP"])
    assert sd["prev"] == ""
    out = [sd]
    while sd["next"]:
        sd = nusc.get("sample_data", sd["next"])
        out.append(sd)
    return out


def test_devkit_loads_and_samples_point_at_their_keyframes(nusc: NuScenes) -> None:
    assert len(nusc.sample) == 2 * N_KF
    assert len(nusc.sample_data) == 2 * (N_KF + 4 * (N_KF - 1))
    for sample in nusc.sample:
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        assert sd["is_key_frame"] and sd["timestamp"] == sample["timestamp"]
        assert sd["filename"].startswith("samples/LIDAR_TOP/")


def test_one_chain_per_scene_keyframe_then_four_sweeps(nusc: NuScenes, roots: tuple[Path, Path]) -> None:
    calib = {sd["calibrated_sensor_token"] for sd in nusc.sample_data}
    assert len(calib) == 1  # the sweeps share the keyframes' LIDAR_TOP calibration
    for scene in nusc.scene:
        chain = _chain(nusc, scene)
        assert [sd["is_key_frame"] for sd in chain] == ([True] + [False] * 4) * (N_KF - 1) + [True]
        ts = np.array([sd["timestamp"] for sd in chain])
        assert (np.diff(ts) == 100_000).all()  # strictly increasing, one 10 Hz step apart
        poses = [nusc.get("ego_pose", sd["ego_pose_token"]) for sd in chain]
        assert len({p["token"] for p in poses}) == len(chain)
        assert [p["timestamp"] for p in poses] == ts.tolist()
        kf_ts = np.array([sd["timestamp"] for sd in chain if sd["is_key_frame"]])
        kf_tok = [sd["sample_token"] for sd in chain if sd["is_key_frame"]]
        for sd in chain:
            path = roots[0] / sd["filename"]
            assert path.stat().st_size > 0 and path.stat().st_size % 20 == 0
            if sd["is_key_frame"]:
                continue
            assert sd["filename"].startswith("sweeps/LIDAR_TOP/") and sd["fileformat"] == "pcd"
            gap = np.abs(kf_ts - sd["timestamp"])
            assert sd["sample_token"] == kf_tok[int(np.flatnonzero(gap == gap.min())[0])]
            assert nusc.get("sample", sd["sample_token"])["scene_token"] == scene["token"]


def test_multisweep_aggregates_five_sweeps_with_lags_up_to_0_4_s(nusc: NuScenes) -> None:
    scene = nusc.scene[0]
    sample = nusc.get("sample", nusc.get("sample", scene["first_sample_token"])["next"])
    sample = nusc.get("sample", sample["next"])  # keyframe 2: 4 sweeps and a keyframe before it
    key = LidarPointCloud.from_file(nusc.get_sample_data_path(sample["data"]["LIDAR_TOP"]))
    pc, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=5)
    assert 4.5 < pc.nbr_points() / key.nbr_points() < 5.5
    np.testing.assert_allclose(np.unique(np.round(times, 6)), [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)
    # the devkit reads a sweep with the boxes of its samples (interpolated or the nearest keyframe's)
    sweep = nusc.get("sample_data", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["prev"])
    path, boxes, _ = nusc.get_sample_data(sweep["token"])
    assert not sweep["is_key_frame"] and path.endswith(".pcd.bin") and len(boxes) > 0
    # the first keyframe has nothing before it
    first = nusc.get("sample", scene["first_sample_token"])
    _, t0 = LidarPointCloud.from_file_multisweep(nusc, first, "LIDAR_TOP", "LIDAR_TOP", nsweeps=5)
    assert np.unique(t0).tolist() == [0.0]


def _records(path: Path) -> list[dict]:
    return json.loads(path.read_text())


def test_keyframe_outputs_are_identical_with_sweeps_on_and_off(roots: tuple[Path, Path]) -> None:
    on, off = roots
    for name in ("sample", "sample_annotation", "instance", "scene", "sim_truth", "splits", "log", "map",
                 "calibrated_sensor", "sensor", "category", "attribute", "visibility"):  # fmt: skip
        assert (on / "v1.0-sim" / f"{name}.json").read_bytes() == (
            off / "v1.0-sim" / f"{name}.json"
        ).read_bytes()
    files_on = sorted((on / "samples" / "LIDAR_TOP").iterdir())
    files_off = sorted((off / "samples" / "LIDAR_TOP").iterdir())
    assert [p.name for p in files_on] == [p.name for p in files_off]
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(files_on, files_off, strict=True))
    for table in ("sample_data", "ego_pose"):
        recs_on = {r["token"]: r for r in _records(on / "v1.0-sim" / f"{table}.json")}
        recs_off = _records(off / "v1.0-sim" / f"{table}.json")
        for r in recs_off:  # the keyframe records are there, unchanged but for their chain links
            assert {k: v for k, v in recs_on[r["token"]].items() if k not in ("prev", "next")} == {
                k: v for k, v in r.items() if k not in ("prev", "next")
            }
    stats_on = json.loads((on / "v1.0-sim" / "sim_stats.json").read_text())
    stats_off = json.loads((off / "v1.0-sim" / "sim_stats.json").read_text())
    assert {k: stats_on[k] for k in stats_off} == stats_off


def test_default_off_writes_no_sweeps(roots: tuple[Path, Path]) -> None:
    off = roots[1]
    assert sorted(p.name for p in off.iterdir()) == ["maps", "samples", "v1.0-sim"]
    assert all(r["is_key_frame"] for r in _records(off / "v1.0-sim" / "sample_data.json"))
    assert "sweeps" not in json.loads((off / "v1.0-sim" / "sim_stats.json").read_text())


def test_sweep_statistics_are_recorded_and_consistent(roots: tuple[Path, Path]) -> None:
    s = json.loads((roots[0] / "v1.0-sim" / "sim_stats.json").read_text())
    assert s["sweeps"] == 2 * 4 * (N_KF - 1)
    assert 0 < s["keyframe_hidden_boxes_within_50m"] <= s["keyframe_hidden_boxes"]
    assert s["keyframe_hidden_hit_in_prev_sweeps_within_50m"] <= s["keyframe_hidden_hit_in_prev_sweeps"]
    assert s["keyframe_hidden_hit_in_prev_sweeps_fraction"] == pytest.approx(
        s["keyframe_hidden_hit_in_prev_sweeps"] / s["keyframe_hidden_boxes"]
    )
    assert s["keyframe_occluded_boxes_within_50m"] <= s["keyframe_hidden_boxes_within_50m"]
    assert s["car_35_55m_visible_boxes"] <= s["car_35_55m_boxes"]
    assert (
        s["car_35_55m_visible_median_points_5_sweeps"] >= s["car_35_55m_visible_median_points_keyframe"] > 0
    )


def test_nearest_keyframe_breaks_ties_towards_the_earlier() -> None:
    kf = np.array([0, 500, 1000])
    assert nearest_keyframe(np.array([-50, 100, 250, 251, 400, 750, 1200]), kf).tolist() == [
        0,
        0,
        0,
        1,
        1,
        1,
        2,
    ]


def test_cli_sweeps_flag(tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = importlib.import_module("beyondsight.sim.simulate")  # the module, not the function
    monkeypatch.setattr(sim, "SimConfig", functools.partial(SimConfig, n_keyframes=3))
    out = tmp_path / "data"
    assert main(["simulate", "--out", str(out), "--scenes", "1", "--workers", "1", "--sweeps"]) == 0
    text = capsys.readouterr().out
    assert "keyframe-hidden boxes" in text and "median points on a car" in text
    assert len(list((out / "sweeps" / "LIDAR_TOP").iterdir())) == 4 * 2
