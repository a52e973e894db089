"""Reading versions (beyondsight.nuscenes.reader), checked against nuscenes-devkit itself."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from test_writer import INSTANCES, SCENES, make_tables, write_tiny

from beyondsight.core.geometry import quaternion_to_yaw
from beyondsight.nuscenes.reader import (
    annotation_velocities,
    load_nuscenes,
    load_splits,
    load_tracks,
    scene_samples,
)
from beyondsight.nuscenes.schema import VersionError, make_token
from beyondsight.nuscenes.writer import write_version


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    write_tiny(root, extras=True)
    return root, load_nuscenes(root, "v1.0-tiny")


def test_load_is_silent_and_gives_a_devkit_object(tmp_path, capsys):
    write_tiny(tmp_path)
    nusc = load_nuscenes(tmp_path, "v1.0-tiny")
    assert capsys.readouterr().out == ""
    assert gc.isenabled()
    assert len(nusc.scene) == 2
    load_nuscenes(tmp_path, "v1.0-tiny", verbose=True)
    assert "Loading NuScenes tables" in capsys.readouterr().out


def test_unknown_version_is_one_line_listing_versions(tmp_path):
    write_tiny(tmp_path, "v1.0-sim")
    write_tiny(tmp_path, "v1.0-sim-permanence")
    with pytest.raises(VersionError) as info:
        load_nuscenes(tmp_path, "v1.0-foo")
    assert str(info.value) == (
        f"no nuScenes version 'v1.0-foo' under {tmp_path} (found: v1.0-sim, v1.0-sim-permanence)"
    )
    with pytest.raises(VersionError, match=r"\(found: none\)"):
        load_nuscenes(tmp_path / "missing", "v1.0-sim")


def test_missing_table_and_malformed_json_name_the_file(tmp_path):
    folder = write_tiny(tmp_path)
    (folder / "ego_pose.json").unlink()
    with pytest.raises(VersionError, match=r"missing nuScenes table file .*ego_pose\.json$"):
        load_nuscenes(tmp_path, "v1.0-tiny")
    folder = write_tiny(tmp_path, overwrite=True)
    (folder / "sample.json").write_text('[{"token": ')
    with pytest.raises(VersionError, match=r"malformed JSON in .*sample\.json") as info:
        load_nuscenes(tmp_path, "v1.0-tiny")
    assert "\n" not in str(info.value)
    assert gc.isenabled()  # the cycle collector paused for the devkit's loading is back on failure too


def test_missing_map_file_is_a_version_error(tmp_path):
    write_tiny(tmp_path)
    (tmp_path / "maps" / "tiny.png").unlink()
    with pytest.raises(VersionError, match=r"tiny\.png"):
        load_nuscenes(tmp_path, "v1.0-tiny")


def test_tracks_per_scene_in_time_order(tiny):
    _, nusc = tiny
    tracks = load_tracks(nusc)
    assert list(tracks) == list(SCENES)
    for scene_name, key, category, attribute, frames in INSTANCES:
        track = next(t for t in tracks[scene_name] if t.instance_token == make_token("instance", key))
        assert track.scene_name == scene_name and track.category_name == category
        assert list(track.keyframe_index) == list(frames)
        assert np.all(np.diff(track.timestamps) > 0)
        assert track.annotation_tokens == [make_token("sample_annotation", key, k) for k in frames]
        assert track.sample_tokens == [make_token("sample", scene_name, k) for k in frames]
        assert track.attribute_names == [attribute or ""] * len(frames)
        assert track.translation.shape == (len(frames), 3) and track.velocity.shape == (len(frames), 2)
    starts = [(int(t.timestamps[0]), t.instance_token) for t in tracks["scene-1"]]
    assert starts == sorted(starts) and len(starts) == 3
    car = tracks["scene-0"][0]
    assert car.detection_name == "car"
    rack = next(t for t in tracks["scene-1"] if t.category_name == "static_object.bicycle_rack")
    assert rack.detection_name is None


def test_track_values_match_the_records(tiny):
    _, nusc = tiny
    for tracks in load_tracks(nusc).values():
        for track in tracks:
            recs = [nusc.get("sample_annotation", tok) for tok in track.annotation_tokens]
            np.testing.assert_array_equal(track.translation, [r["translation"] for r in recs])
            np.testing.assert_array_equal(track.size, [r["size"] for r in recs])
            np.testing.assert_array_equal(track.yaw, quaternion_to_yaw([r["rotation"] for r in recs]))
            np.testing.assert_array_equal(track.num_lidar_pts, [r["num_lidar_pts"] for r in recs])
            np.testing.assert_array_equal(track.num_radar_pts, [r["num_radar_pts"] for r in recs])
            np.testing.assert_array_equal(
                track.timestamps, [nusc.get("sample", r["sample_token"])["timestamp"] for r in recs]
            )


def test_extra_fields_become_arrays(tiny):
    _, nusc = tiny
    for tracks in load_tracks(nusc).values():
        for track in tracks:
            assert set(track.extra) == {"provenance", "unobs_duration"}
            recs = [nusc.get("sample_annotation", tok) for tok in track.annotation_tokens]
            assert track.extra["provenance"].tolist() == [r["provenance"] for r in recs]
            np.testing.assert_array_equal(track.extra["unobs_duration"], [r["unobs_duration"] for r in recs])


def test_no_extras_for_plain_versions(tmp_path):
    write_tiny(tmp_path)
    tracks = load_tracks(load_nuscenes(tmp_path, "v1.0-tiny"))
    assert all(t.extra == {} for ts in tracks.values() for t in ts)


def test_velocity_equals_devkit_box_velocity_bit_for_bit(tiny):
    _, nusc = tiny
    tracks = load_tracks(nusc)
    n_nan = 0
    for ts in tracks.values():
        for track in ts:
            want = np.array([nusc.box_velocity(tok)[:2] for tok in track.annotation_tokens])
            np.testing.assert_array_equal(track.velocity, want)  # NaN where the devkit has NaN
            n_nan += int(np.isnan(want[:, 0]).sum())
    # single annotation (cone), both ends of the 2 s gap (bike), the one-sided end after the gap (car-b)
    assert n_nan == 4
    every = annotation_velocities(nusc)
    want = np.array([nusc.box_velocity(r["token"]) for r in nusc.sample_annotation])
    np.testing.assert_array_equal(every, want)


def test_scene_samples_carry_ego_pose(tiny):
    _, nusc = tiny
    samples = scene_samples(nusc, "scene-1")
    assert [s["token"] for s in samples] == [make_token("sample", "scene-1", k) for k in range(6)]
    poses = {p["token"]: p for p in make_tables()["ego_pose"]}
    for k, s in enumerate(samples):
        pose = poses[make_token("ego_pose", "scene-1", k)]
        assert s["ego_translation"] == pose["translation"] and s["ego_rotation"] == pose["rotation"]
    assert "ego_translation" not in nusc.get("sample", samples[0]["token"])
    with pytest.raises(KeyError, match="scene-9"):
        scene_samples(nusc, "scene-9")


def test_splits_from_file_or_devkit(tmp_path):
    write_tiny(tmp_path, extra={"splits.json": {"train": ["scene-0"], "val": ["scene-1"]}})
    assert load_splits(tmp_path, "v1.0-tiny") == {"train": ["scene-0"], "val": ["scene-1"]}
    mini = load_splits(tmp_path, "v1.0-mini")
    assert set(mini) == {"mini_train", "mini_val", "train", "val"} and len(mini["mini_train"]) == 8
    # the defaults (train / val) work on the mini copy: they name its own two splits
    assert mini["train"] == mini["mini_train"] and mini["val"] == mini["mini_val"]
    trainval = load_splits(tmp_path, "v1.0-trainval")
    assert (len(trainval["train"]), len(trainval["val"])) == (700, 150)
    with pytest.raises(VersionError, match=r"v1\.0-other"):
        load_splits(tmp_path, "v1.0-other")


def test_version_without_annotations(tmp_path):
    tables = make_tables()
    tables["sample_annotation"].clear()
    tables["instance"].clear()
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "tiny.png").write_bytes(b"")
    write_version(tmp_path, "v1.0-empty", tables)
    assert load_tracks(load_nuscenes(tmp_path, "v1.0-empty")) == {"scene-0": [], "scene-1": []}


def test_tracks_do_not_depend_on_record_order(tiny, tmp_path):
    _, nusc = tiny
    tables = make_tables(extras=True)
    rng = np.random.default_rng(1)
    for table in ("sample", "sample_annotation", "instance"):
        tables[table] = [tables[table][i] for i in rng.permutation(len(tables[table]))]
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "tiny.png").write_bytes(b"")
    write_version(tmp_path, "v1.0-shuffled", tables)
    want, got = load_tracks(nusc), load_tracks(load_nuscenes(tmp_path, "v1.0-shuffled"))
    assert list(want) == list(got)
    for name in want:
        assert [t.annotation_tokens for t in want[name]] == [t.annotation_tokens for t in got[name]]
        for a, b in zip(want[name], got[name], strict=True):
            np.testing.assert_array_equal(a.velocity, b.velocity)
            np.testing.assert_array_equal(a.keyframe_index, b.keyframe_index)
