"""The simulator writes a version the nuscenes-devkit loads, with honest point counts."""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import points_in_box

from beyondsight.cli import main
from beyondsight.sim.simulate import SimConfig, SimulationError, simulate

SMALL = SimConfig(n_keyframes=12)


@pytest.fixture(scope="module")
def small_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "data"
    simulate(root, scenes=2, seed=3, workers=1, config=SMALL)
    return root


@pytest.fixture(scope="module")
def nusc(small_root: Path) -> NuScenes:
    return NuScenes(version="v1.0-sim", dataroot=str(small_root), verbose=False)


def test_devkit_loads_the_version(nusc: NuScenes) -> None:
    assert len(nusc.scene) == 2
    assert len(nusc.sample) == 2 * SMALL.n_keyframes
    assert len(nusc.sample_annotation) > 50
    scene = nusc.scene[0]
    sample = nusc.get("sample", scene["first_sample_token"])
    n = 1
    while sample["next"]:
        sample = nusc.get("sample", sample["next"])
        n += 1
    assert n == scene["nbr_samples"] == SMALL.n_keyframes


def test_num_lidar_pts_equals_devkit_points_in_box(nusc: NuScenes, small_root: Path) -> None:
    checked = 0
    for sample in nusc.sample:
        sd_token = sample["data"]["LIDAR_TOP"]
        path, boxes, _ = nusc.get_sample_data(sd_token)
        pc = LidarPointCloud.from_file(path)
        assert pc.points.shape[0] == 4 and pc.points.shape[1] > 1000
        for box in boxes:
            ann = nusc.get("sample_annotation", box.token)
            assert int(points_in_box(box, pc.points[:3]).sum()) == ann["num_lidar_pts"], ann["token"]
            checked += 1
    assert checked == len(nusc.sample_annotation)


def test_zero_point_boxes_and_gaps_exist(nusc: NuScenes) -> None:
    pts = np.array([a["num_lidar_pts"] + a["num_radar_pts"] for a in nusc.sample_annotation])
    assert (pts == 0).any() and (pts > 0).mean() > 0.5


def test_nothing_is_annotated_after_the_last_observation(nusc: NuScenes) -> None:
    for inst in nusc.instance:
        ann = nusc.get("sample_annotation", inst["last_annotation_token"])
        assert ann["num_lidar_pts"] + ann["num_radar_pts"] > 0


def test_truth_covers_every_released_annotation(nusc: NuScenes, small_root: Path) -> None:
    truth = json.loads((small_root / "v1.0-sim" / "sim_truth.json").read_text())
    released = {(t["sample_token"], t["instance_token"]) for t in truth if t["released"]}
    anns = {(a["sample_token"], a["instance_token"]) for a in nusc.sample_annotation}
    assert released == anns
    per_instance = {}
    for t in truth:
        per_instance[t["instance_token"]] = per_instance.get(t["instance_token"], 0) + 1
    assert set(per_instance.values()) == {SMALL.n_keyframes}  # every keyframe, hidden or not
    assert any(not t["released"] and t["in_scene"] for t in truth)


def test_splits_and_map_files(small_root: Path, nusc: NuScenes) -> None:
    splits = json.loads((small_root / "v1.0-sim" / "splits.json").read_text())
    assert sorted(splits["train"] + splits["val"]) == sorted(s["name"] for s in nusc.scene)
    for m in nusc.map:
        assert (small_root / m["filename"]).exists()
        town = json.loads((small_root / m["filename"]).with_suffix(".json").read_text())
        assert len(town["drivable"]) > 0 and len(town["buildings"]) > 0


def test_attributes_fit_the_category(nusc: NuScenes) -> None:
    for ann in nusc.sample_annotation:
        cat = nusc.get("instance", ann["instance_token"])["category_token"]
        name = nusc.get("category", cat)["name"]
        attrs = [nusc.get("attribute", t)["name"] for t in ann["attribute_tokens"]]
        if name.startswith("movable_object"):
            assert attrs == []
        elif name.startswith("human"):
            assert attrs[0].startswith("pedestrian.")
        elif name in ("vehicle.bicycle", "vehicle.motorcycle"):
            assert attrs[0].startswith("cycle.")
        else:
            assert attrs[0].startswith("vehicle.")


def _tables_bytes(version_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(version_dir.glob("*.json"))}


def test_same_seed_gives_identical_tables_and_another_seed_another_town(
    tmp_path: Path, small_root: Path
) -> None:
    cfg = dataclasses.replace(SMALL, n_keyframes=4)
    a = simulate(tmp_path / "a", scenes=2, seed=5, workers=2, config=cfg)
    b = simulate(tmp_path / "b", scenes=2, seed=5, workers=1, config=cfg)
    simulate(tmp_path / "c", scenes=2, seed=6, workers=1, config=cfg)
    assert _tables_bytes(a) == _tables_bytes(b)
    lidar_a = sorted((tmp_path / "a" / "samples" / "LIDAR_TOP").iterdir())
    lidar_b = sorted((tmp_path / "b" / "samples" / "LIDAR_TOP").iterdir())
    assert [p.read_bytes() for p in lidar_a] == [p.read_bytes() for p in lidar_b]
    maps_a = sorted(p.read_text() for p in (tmp_path / "a" / "maps").glob("*.json"))
    maps_c = sorted(p.read_text() for p in (tmp_path / "c" / "maps").glob("*.json"))
    assert maps_a != maps_c


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scenes", "0"], "--scenes must be positive"),
        (["--seed", "-1"], "--seed must be non-negative"),
        (["--workers", "0"], "--workers must be positive"),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_non_empty_output_is_refused_without_overwrite(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["simulate", "--out", str(out), "--scenes", "1"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"


def test_overwrite_replaces_an_earlier_simulation_only(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    cfg = dataclasses.replace(SMALL, n_keyframes=3)
    with pytest.raises(SimulationError, match="not an earlier simulation's output"):
        simulate(out, scenes=1, workers=1, overwrite=True, config=cfg)
    assert (out / "old.txt").read_text() == "old"  # a folder of something else is never deleted
    (out / "v1.0-sim").mkdir()
    (out / "v1.0-sim" / "sim_stats.json").write_text("{}")
    simulate(out, scenes=1, workers=1, overwrite=True, config=cfg)
    assert not (out / "old.txt").exists()
    assert (out / "v1.0-sim" / "sample.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temp or old folders left behind


def test_a_symlinked_output_is_refused_and_nothing_is_left_behind(tmp_path: Path) -> None:
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    with pytest.raises(SimulationError, match="symbolic link"):
        simulate(tmp_path / "link", scenes=1, workers=1, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_a_file_in_the_way_is_refused(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(SimulationError, match="is not a folder"):
        simulate(tmp_path / "file" / "out", scenes=1)


def test_missing_parent_folders_are_created(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "data"
    simulate(out, scenes=1, workers=1, config=dataclasses.replace(SMALL, n_keyframes=2))
    assert (out / "v1.0-sim" / "scene.json").exists()
    assert sorted(p.name for p in (tmp_path / "a" / "b").iterdir()) == ["data"]


def test_interrupted_run_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = importlib.import_module("beyondsight.sim.simulate")  # the module, not the function

    def boom(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sim, "write_version", boom)
    with pytest.raises(KeyboardInterrupt):
        simulate(tmp_path / "out", scenes=1, workers=1, config=dataclasses.replace(SMALL, n_keyframes=2))
    assert list(tmp_path.iterdir()) == []


def test_unknown_version_for_the_reader_is_a_one_line_error(small_root: Path, tmp_path: Path, capsys) -> None:
    code = main(
        ["plot-scene", "--dataroot", str(small_root), "--version", "v1.0-nope", "--scene", "scene-0000",
         "--out", str(tmp_path / "x.png")]
    )  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "v1.0-nope" in err and "\n" not in err


def test_plot_scene_writes_a_png(small_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "scene.png"
    code = main(
        ["plot-scene", "--dataroot", str(small_root), "--version", "v1.0-sim", "--scene", "scene-0001",
         "--out", str(out), "--frames", "0:12:6"]
    )  # fmt: skip
    assert code == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
