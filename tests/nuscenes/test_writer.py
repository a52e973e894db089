"""Validated, atomic writing of nuScenes-format versions (beyondsight.nuscenes.writer).

`make_tables` builds a tiny hand-made version (also used by test_reader.py): two scenes, one
LIDAR_TOP sensor, ego poses, and instances whose prev/next-linked annotations cover the velocity
rule's cases (centred difference, one-sided, single annotation, gaps beyond max_time_diff).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from beyondsight.core.constants import LIDAR_MOUNT
from beyondsight.core.geometry import yaw_to_quaternion
from beyondsight.nuscenes import writer
from beyondsight.nuscenes.schema import (
    TABLE_NAMES,
    VersionError,
    attribute_table,
    attribute_token,
    category_table,
    category_token,
    make_token,
    visibility_table,
    visibility_token,
)
from beyondsight.nuscenes.writer import finalize_instances, link_chain, validate_tables, write_version

MAP_FILE = "maps/tiny.png"
#: scene name -> number of keyframes; scene-1 starts 100 s after scene-0.
SCENES = {"scene-0": 4, "scene-1": 6}
#: (scene, instance key, category, attribute, keyframes annotated)
INSTANCES = (
    ("scene-0", "car-a", "vehicle.car", "vehicle.moving", (0, 1, 2, 3)),
    ("scene-0", "ped-a", "human.pedestrian.adult", "pedestrian.moving", (1, 2)),
    ("scene-0", "cone-a", "movable_object.trafficcone", None, (2,)),
    ("scene-1", "car-b", "vehicle.car", "vehicle.parked", (0, 1, 5)),
    ("scene-1", "bike-b", "vehicle.bicycle", "cycle.with_rider", (0, 4)),
    ("scene-1", "rack-b", "static_object.bicycle_rack", None, (1, 2, 3)),
)


def make_tables(extras: bool = False) -> dict[str, list[dict]]:
    """A small valid version; with ``extras`` every annotation carries provenance / unobs_duration."""
    log = {
        "token": make_token("log", 0),
        "logfile": "tiny-log",
        "vehicle": "sim",
        "date_captured": "2026-01-01",
        "location": "tiny-town",
    }
    sensor = {"token": make_token("sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"}
    calib = {
        "token": make_token("calibrated_sensor", "LIDAR_TOP"),
        "sensor_token": sensor["token"],
        "translation": list(LIDAR_MOUNT),
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "camera_intrinsic": [],
    }
    t = {
        "category": category_table(),
        "attribute": attribute_table(),
        "visibility": visibility_table(),
        "instance": [],
        "sensor": [sensor],
        "calibrated_sensor": [calib],
        "ego_pose": [],
        "log": [log],
        "scene": [],
        "sample": [],
        "sample_data": [],
        "sample_annotation": [],
        "map": [
            {
                "token": make_token("map", 0),
                "log_tokens": [log["token"]],
                "category": "semantic_prior",
                "filename": MAP_FILE,
            }
        ],
    }
    samples_of: dict[str, list[dict]] = {}
    for s, (name, n) in enumerate(SCENES.items()):
        scene = {
            "token": make_token("scene", name),
            "log_token": log["token"],
            "nbr_samples": 0,
            "first_sample_token": "",
            "last_sample_token": "",
            "name": name,
            "description": f"tiny test {name}",
        }
        t["scene"].append(scene)
        samples, sds = [], []
        for k in range(n):
            ts = 1_600_000_000_000_000 + s * 100_000_000 + k * 500_000
            pose = {
                "token": make_token("ego_pose", name, k),
                "timestamp": ts,
                "rotation": yaw_to_quaternion(0.1 * k).tolist(),
                "translation": [10.0 * s + 2.0 * k, 1.0, 0.0],
            }
            sample = {
                "token": make_token("sample", name, k),
                "timestamp": ts,
                "prev": "",
                "next": "",
                "scene_token": scene["token"],
            }
            sd = {
                "token": make_token("sample_data", name, k),
                "sample_token": sample["token"],
                "ego_pose_token": pose["token"],
                "calibrated_sensor_token": calib["token"],
                "timestamp": ts,
                "fileformat": "pcd",
                "is_key_frame": True,
                "height": 0,
                "width": 0,
                "filename": f"samples/LIDAR_TOP/{name}-{k}.pcd.bin",
                "prev": "",
                "next": "",
            }
            t["ego_pose"].append(pose)
            samples.append(sample)
            sds.append(sd)
        link_chain(samples)
        link_chain(sds)
        t["sample"] += samples
        t["sample_data"] += sds
        samples_of[name] = samples
    for j, (scene_name, key, category, attribute, frames) in enumerate(INSTANCES):
        inst = {
            "token": make_token("instance", key),
            "category_token": category_token(category),
            "nbr_annotations": 0,
            "first_annotation_token": "",
            "last_annotation_token": "",
        }
        t["instance"].append(inst)
        anns = []
        for k in frames:
            ann = {
                "token": make_token("sample_annotation", key, k),
                "sample_token": samples_of[scene_name][k]["token"],
                "instance_token": inst["token"],
                "visibility_token": visibility_token(0.25 * (k % 4) + 0.1),
                "attribute_tokens": [attribute_token(attribute)] if attribute else [],
                "translation": [3.0 * j + 1.5 * k + 0.1 * k * k, -2.0 * j + 0.3 * k, 0.8],
                "size": [1.9, 4.6, 1.7],
                "rotation": yaw_to_quaternion(0.2 * j + 0.05 * k).tolist(),
                "prev": "",
                "next": "",
                "num_lidar_pts": (k * 7 + j) % 5,
                "num_radar_pts": k % 2,
            }
            if extras:
                ann["provenance"] = (
                    "observable" if ann["num_lidar_pts"] + ann["num_radar_pts"] else "zero-point"
                )
                ann["unobs_duration"] = 0.5 * k
            anns.append(ann)
        link_chain(anns)
        t["sample_annotation"] += anns
    finalize_instances(t)
    return t


def write_tiny(dataroot: Path, version: str = "v1.0-tiny", extras: bool = False, **kw: object) -> Path:
    """Write `make_tables` under ``dataroot`` together with the map file the devkit asserts exists."""
    (dataroot / "maps").mkdir(parents=True, exist_ok=True)
    (dataroot / MAP_FILE).write_bytes(b"\x89PNG")
    return write_version(dataroot, version, make_tables(extras), **kw)


def _by_token(tables: dict, table: str, token: str) -> dict:
    return next(r for r in tables[table] if r["token"] == token)


def test_tiny_tables_are_valid():
    validate_tables(make_tables())
    validate_tables(make_tables(extras=True))


def test_written_version_loads_in_devkit(tmp_path):
    from nuscenes.nuscenes import NuScenes

    folder = write_tiny(tmp_path, extra={"splits.json": {"train": ["scene-0"], "val": ["scene-1"]}})
    assert folder == tmp_path / "v1.0-tiny"
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [f"{t}.json" for t in TABLE_NAMES] + ["splits.json"]
    )
    nusc = NuScenes(version="v1.0-tiny", dataroot=str(tmp_path), verbose=False)
    tables = make_tables()
    assert len(nusc.sample_annotation) == len(tables["sample_annotation"])
    assert nusc.get("scene", tables["scene"][1]["token"])["nbr_samples"] == 6
    assert all("LIDAR_TOP" in s["data"] for s in nusc.sample)
    assert json.loads((folder / "splits.json").read_text()) == {"train": ["scene-0"], "val": ["scene-1"]}
    # the only leftovers beside the version are the map folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps", "v1.0-tiny"]


def test_written_json_keeps_record_field_order(tmp_path):
    folder = write_tiny(tmp_path)
    ann = json.loads((folder / "sample_annotation.json").read_text())[0]
    assert list(ann) == list(make_tables()["sample_annotation"][0])
    assert (folder / "sample_annotation.json").read_text().startswith("[\n{")


def test_refuses_to_overwrite_without_flag(tmp_path):
    write_tiny(tmp_path)
    with pytest.raises(VersionError, match="exists"):
        write_tiny(tmp_path)


def test_overwrite_replaces_and_cleans_up(tmp_path):
    write_tiny(tmp_path)
    tables = make_tables()
    tables["scene"][0]["description"] = "second write"
    write_version(tmp_path, "v1.0-tiny", tables, overwrite=True)
    scenes = json.loads((tmp_path / "v1.0-tiny" / "scene.json").read_text())
    assert scenes[0]["description"] == "second write"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps", "v1.0-tiny"]


def test_exception_mid_write_leaves_nothing(tmp_path, monkeypatch):
    real = writer._dump_json
    calls = []

    def failing(obj, path):
        calls.append(path)
        if len(calls) == 5:
            raise OSError("disk full")
        real(obj, path)

    monkeypatch.setattr(writer, "_dump_json", failing)
    with pytest.raises(OSError, match="disk full"):
        write_tiny(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps"]


def test_failed_overwrite_keeps_old_version(tmp_path, monkeypatch):
    write_tiny(tmp_path)
    before = (tmp_path / "v1.0-tiny" / "scene.json").read_text()

    def failing(obj, path):
        raise OSError("disk full")

    monkeypatch.setattr(writer, "_dump_json", failing)
    with pytest.raises(OSError):
        write_tiny(tmp_path, overwrite=True)
    assert (tmp_path / "v1.0-tiny" / "scene.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps", "v1.0-tiny"]


def test_invalid_tables_write_nothing(tmp_path):
    tables = make_tables()
    tables["sample"][0]["timestamp"] = "soon"
    with pytest.raises(VersionError):
        write_version(tmp_path, "v1.0-bad", tables)
    assert not tmp_path.exists() or list(tmp_path.iterdir()) == []


def test_unknown_table_and_bad_extra_names_are_refused(tmp_path):
    tables = make_tables()
    with pytest.raises(VersionError, match="unknown table"):
        write_version(tmp_path, "v", {**tables, "lidarseg": []})
    with pytest.raises(VersionError, match="extra file name"):
        write_version(tmp_path, "v", tables, extra={"scene.json": []})
    with pytest.raises(VersionError, match="version name"):
        write_version(tmp_path, "../v", tables)


def test_numpy_values_and_devkit_fields_are_written_plainly(tmp_path):
    tables = make_tables()
    tables["sample_annotation"][0]["num_lidar_pts"] = np.int64(3)
    tables["sample_annotation"][0]["category_name"] = "vehicle.car"  # added by the devkit when loading
    (tmp_path / "maps").mkdir()
    (tmp_path / MAP_FILE).write_bytes(b"")
    folder = write_version(tmp_path, "v1.0-np", tables, extra={"arr.json": np.arange(3)})
    ann = json.loads((folder / "sample_annotation.json").read_text())[0]
    assert ann["num_lidar_pts"] == 3 and "category_name" not in ann
    assert json.loads((folder / "arr.json").read_text()) == [0, 1, 2]


def test_link_chain_sorts_by_key_and_marks_ends():
    recs = [{"token": t, "t": v} for t, v in (("b", 2), ("a", 1), ("c", 3))]
    ordered = link_chain(recs, key=lambda r: r["t"])
    assert [r["token"] for r in ordered] == ["a", "b", "c"]
    assert [(r["prev"], r["next"]) for r in ordered] == [("", "b"), ("a", "c"), ("b", "")]
    single = link_chain([{"token": "x"}])
    assert single[0]["prev"] == single[0]["next"] == ""


def test_finalize_recomputes_counts_and_drops_empty_instances():
    tables = make_tables()
    for inst in tables["instance"]:
        inst.update(nbr_annotations=99, first_annotation_token="", last_annotation_token="")
    orphan = {"token": "orphan", "category_token": category_token("animal"), "nbr_annotations": 0}
    tables["instance"].append({**orphan, "first_annotation_token": "", "last_annotation_token": ""})
    tables["scene"][0]["nbr_samples"] = 0
    finalize_instances(tables)
    validate_tables(tables)
    assert [i["nbr_annotations"] for i in tables["instance"]] == [len(x[4]) for x in INSTANCES]
    assert tables["scene"][0]["nbr_samples"] == SCENES["scene-0"]


# ----------------------------------------------------------------------- every validation failure


def _anns_of(tables, key):
    inst = make_token("instance", key)
    return [a for a in tables["sample_annotation"] if a["instance_token"] == inst]


def _drop_table(t):
    del t["map"]
    return "map.json", None, None


def _drop_field(t):
    r = t["sample_data"][2]
    del r["ego_pose_token"]
    return "sample_data.json", r["token"], "ego_pose_token"


def _duplicate_token(t):
    r = copy.deepcopy(t["ego_pose"][0])
    t["ego_pose"].append(r)
    return "ego_pose.json", r["token"], "token"


def _dangling_next(t):
    a = _anns_of(t, "car-a")[1]
    a["next"] = "f" * 32
    return "sample_annotation.json", a["token"], "next"


def _dangling_sample_token(t):
    a = _anns_of(t, "ped-a")[0]
    a["sample_token"] = "nope"
    return "sample_annotation.json", a["token"], "sample_token"


def _dangling_attribute(t):
    a = _anns_of(t, "car-b")[0]
    a["attribute_tokens"] = [attribute_token("vehicle.moving"), "nope"]
    return "sample_annotation.json", a["token"], "attribute_tokens"


def _dangling_log_in_map(t):
    m = t["map"][0]
    m["log_tokens"].append("nope")
    return "map.json", m["token"], "log_tokens"


def _dangling_category(t):
    i = t["instance"][2]
    i["category_token"] = category_token("animal")[:-1]
    return "instance.json", i["token"], "category_token"


def _dangling_calibrated_sensor(t):
    i = t["sample_data"][0]
    i["calibrated_sensor_token"] = ""
    return "sample_data.json", i["token"], "calibrated_sensor_token"


def _one_sided_link(t):
    a, b = _anns_of(t, "car-a")[1:3]
    b["prev"] = ""  # a.next still points to b
    return "sample_annotation.json", a["token"], "next"


def _one_sided_prev(t):
    samples = [s for s in t["sample"] if s["scene_token"] == make_token("scene", "scene-1")]
    samples[0]["prev"] = samples[2]["token"]  # every next is consistent; samples[2].next is samples[3]
    return "sample.json", samples[0]["token"], "prev"


def _sample_time_order(t):
    s = t["sample"][1]
    for r in (s, *(d for d in t["sample_data"] if d["sample_token"] == s["token"])):
        r["timestamp"] = t["sample"][0]["timestamp"] - 1
    return "sample.json", t["sample"][0]["token"], "next"


def _annotation_time_order(t):
    a = _anns_of(t, "rack-b")
    s1 = make_token("sample", "scene-1", 1)
    a[1]["sample_token"] = s1  # same sample as a[0]: not after it
    return "sample_annotation.json", a[0]["token"], "next"


def _chain_mixes_instances(t):
    a = _anns_of(t, "car-a")[3]
    b = _anns_of(t, "car-b")[0]  # later in time, and both are chain ends: only the mixing is wrong
    a["next"], b["prev"] = b["token"], a["token"]
    return "sample_annotation.json", a["token"], "next"


def _chain_mixes_scenes(t):
    last0 = next(s for s in t["sample"] if s["token"] == make_token("sample", "scene-0", 3))
    first1 = next(s for s in t["sample"] if s["token"] == make_token("sample", "scene-1", 0))
    last0["next"], first1["prev"] = first1["token"], last0["token"]
    return "sample.json", last0["token"], "next"


def _split_chain(t):
    a = _anns_of(t, "car-a")
    a[1]["next"], a[2]["prev"] = "", ""
    return "sample_annotation.json", a[2]["token"], "prev"


def _wrong_count(t):
    i = t["instance"][0]
    i["nbr_annotations"] = 3
    return "instance.json", i["token"], "nbr_annotations"


def _wrong_first(t):
    i = t["instance"][0]
    i["first_annotation_token"] = _anns_of(t, "car-a")[1]["token"]
    return "instance.json", i["token"], "first_annotation_token"


def _wrong_last(t):
    i = t["instance"][3]
    i["last_annotation_token"] = _anns_of(t, "car-b")[0]["token"]
    return "instance.json", i["token"], "last_annotation_token"


def _instance_without_annotations(t):
    i = t["instance"][2]
    a = _anns_of(t, "cone-a")[0]
    t["sample_annotation"].remove(a)
    i["nbr_annotations"] = 0
    i["first_annotation_token"] = i["last_annotation_token"] = _anns_of(t, "ped-a")[0]["token"]
    return "instance.json", i["token"], "first_annotation_token"


def _wrong_scene_count(t):
    s = t["scene"][1]
    s["nbr_samples"] = 5
    return "scene.json", s["token"], "nbr_samples"


def _wrong_scene_first(t):
    s = t["scene"][0]
    s["first_sample_token"] = make_token("sample", "scene-0", 1)
    return "scene.json", s["token"], "first_sample_token"


def _wrong_scene_last(t):
    s = t["scene"][0]
    s["last_sample_token"] = make_token("sample", "scene-1", 5)
    return "scene.json", s["token"], "last_sample_token"


def _non_unit_quaternion(t):
    a = _anns_of(t, "ped-a")[1]
    a["rotation"] = [1.0, 0.0, 0.0, 3e-3]  # norm - 1 = 4.5e-6
    return "sample_annotation.json", a["token"], "rotation"


def _non_unit_ego_rotation(t):
    p = t["ego_pose"][3]
    p["rotation"] = [0.0, 0.0, 0.0, 0.0]
    return "ego_pose.json", p["token"], "rotation"


def _nan_translation(t):
    a = _anns_of(t, "bike-b")[1]
    a["translation"] = [1.0, float("nan"), 0.0]
    return "sample_annotation.json", a["token"], "translation"


def _inf_size(t):
    a = _anns_of(t, "bike-b")[0]
    a["size"] = [1.0, float("inf"), 1.0]
    return "sample_annotation.json", a["token"], "size"


def _zero_size(t):
    a = _anns_of(t, "rack-b")[2]
    a["size"] = [1.0, 0.0, 1.0]
    return "sample_annotation.json", a["token"], "size"


def _short_translation(t):
    p = t["ego_pose"][1]
    p["translation"] = [1.0, 2.0]
    return "ego_pose.json", p["token"], "translation"


def _string_in_rotation(t):
    c = t["calibrated_sensor"][0]
    c["rotation"] = ["1", 0, 0, 0]
    return "calibrated_sensor.json", c["token"], "rotation"


def _float_timestamp(t):
    s = t["sample_data"][4]
    s["timestamp"] = float(s["timestamp"])
    return "sample_data.json", s["token"], "timestamp"


def _negative_points(t):
    a = _anns_of(t, "car-a")[0]
    a["num_radar_pts"] = -1
    return "sample_annotation.json", a["token"], "num_radar_pts"


def _sample_without_lidar(t):
    sd = t["sample_data"][2]
    sd["is_key_frame"] = False
    return "sample.json", sd["sample_token"], "data"


def _log_without_map(t):
    log = dict(t["log"][0], token=make_token("log", 1))
    t["log"].append(log)
    return "log.json", log["token"], "token"


def _empty_map(t):
    t["map"].clear()
    return "map.json", None, None


CASES = [
    _drop_table,
    _drop_field,
    _duplicate_token,
    _dangling_next,
    _dangling_sample_token,
    _dangling_attribute,
    _dangling_log_in_map,
    _dangling_category,
    _dangling_calibrated_sensor,
    _one_sided_link,
    _one_sided_prev,
    _sample_time_order,
    _annotation_time_order,
    _chain_mixes_instances,
    _chain_mixes_scenes,
    _split_chain,
    _wrong_count,
    _wrong_first,
    _wrong_last,
    _instance_without_annotations,
    _wrong_scene_count,
    _wrong_scene_first,
    _wrong_scene_last,
    _non_unit_quaternion,
    _non_unit_ego_rotation,
    _nan_translation,
    _inf_size,
    _zero_size,
    _short_translation,
    _string_in_rotation,
    _float_timestamp,
    _negative_points,
    _sample_without_lidar,
    _log_without_map,
    _empty_map,
]


@pytest.mark.parametrize("corrupt", CASES, ids=[c.__name__.strip("_") for c in CASES])
def test_validation_error_names_table_token_and_field(corrupt):
    tables = make_tables()
    table, token, field = corrupt(tables)
    with pytest.raises(VersionError) as info:
        validate_tables(tables)
    msg = str(info.value)
    assert "\n" not in msg
    if token is None:
        assert msg.startswith(f"{table}: ")
    else:
        assert msg.startswith(f"{table} token={token} field={field}: "), msg


def test_validation_does_not_depend_on_record_order():
    rng = np.random.default_rng(0)
    tables = make_tables()
    for table in ("sample", "sample_data", "sample_annotation", "instance", "ego_pose"):
        order = rng.permutation(len(tables[table]))
        tables[table] = [tables[table][i] for i in order]
    validate_tables(tables)


def test_unserializable_value_is_a_version_error_naming_the_file(tmp_path):
    with pytest.raises(VersionError, match=r"^stats\.json: cannot write as JSON"):
        write_tiny(tmp_path, extra={"stats.json": {"x": object()}})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps"]


# ------------------------------------------------------------------------------ intermediate sweeps


def with_sweeps(t: dict, follows: bool = False) -> dict:
    """``t`` with four LIDAR_TOP sweeps (non-key-frame sample_data, own ego poses) between every two
    keyframes of each scene, linked with them into one chain per scene; tokens ``("sweep", scene, k, j)``.

    A sweep's sample is the keyframe nearest in time (nuScenes), or with ``follows`` the one after it
    (the schema text's reading)."""
    key_sd = {d["token"]: d for d in t["sample_data"]}
    for name, n in SCENES.items():
        chain = []
        for k in range(n):
            kd = key_sd[make_token("sample_data", name, k)]
            chain.append(kd)
            for j in range(1, 5) if k + 1 < n else ():
                ts = kd["timestamp"] + 100_000 * j
                tok = make_token("sweep", name, k, j)
                owner = k + 1 if follows or j > 2 else k
                pose = {
                    "token": tok,
                    "timestamp": ts,
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "translation": [0.0, 0.0, 0.0],
                }
                sweep = dict(kd, token=tok, sample_token=make_token("sample", name, owner), ego_pose_token=tok,
                             timestamp=ts, is_key_frame=False, filename=f"sweeps/LIDAR_TOP/{name}-{k}-{j}.pcd.bin")  # fmt: skip
                t["ego_pose"].append(pose)
                t["sample_data"].append(sweep)
                chain.append(sweep)
        link_chain(chain)
    return t


def _sweep(t, name="scene-0", k=0, j=1):
    return next(d for d in t["sample_data"] if d["token"] == make_token("sweep", name, k, j))


def test_tables_with_sweeps_are_valid_and_the_devkit_keeps_the_keyframes(tmp_path):
    from nuscenes.nuscenes import NuScenes

    validate_tables(with_sweeps(make_tables(), follows=True))  # the schema text's reading passes too
    tables = with_sweeps(make_tables())
    validate_tables(tables)
    (tmp_path / "maps").mkdir()
    (tmp_path / MAP_FILE).write_bytes(b"\x89PNG")
    write_version(tmp_path, "v1.0-tiny", tables)
    nusc = NuScenes(version="v1.0-tiny", dataroot=str(tmp_path), verbose=False)
    assert len(nusc.sample_data) == sum(n + 4 * (n - 1) for n in SCENES.values())
    for s in nusc.sample:
        sd = nusc.get("sample_data", s["data"]["LIDAR_TOP"])
        assert sd["is_key_frame"] and sd["timestamp"] == s["timestamp"]


def _sweep_far_from_its_sample(t):
    d = _sweep(t, k=0, j=1)
    d["sample_token"] = make_token("sample", "scene-0", 2)
    return "sample_data.json", d["token"], "sample_token"


def _sweep_chain_mixes_scenes(t):
    last0 = next(d for d in t["sample_data"] if d["token"] == make_token("sample_data", "scene-0", 3))
    first1 = next(d for d in t["sample_data"] if d["token"] == make_token("sample_data", "scene-1", 0))
    last0["next"], first1["prev"] = first1["token"], last0["token"]
    return "sample_data.json", last0["token"], "next"


def _sweep_marked_key_frame(t):
    d = _sweep(t, k=1, j=1)
    d["is_key_frame"] = True
    return "sample_data.json", d["token"], "is_key_frame"


def _sweep_out_of_time_order(t):
    a, b = _sweep(t, k=1, j=2), _sweep(t, k=1, j=3)
    a["timestamp"], b["timestamp"] = b["timestamp"], a["timestamp"]
    return "sample_data.json", a["token"], "next"


SWEEP_CASES = [
    _sweep_far_from_its_sample,
    _sweep_chain_mixes_scenes,
    _sweep_marked_key_frame,
    _sweep_out_of_time_order,
]


@pytest.mark.parametrize("corrupt", SWEEP_CASES, ids=[c.__name__.strip("_") for c in SWEEP_CASES])
def test_sweep_errors_name_table_token_and_field(corrupt):
    tables = with_sweeps(make_tables())
    table, token, field = corrupt(tables)
    with pytest.raises(VersionError) as info:
        validate_tables(tables)
    assert str(info.value).startswith(f"{table} token={token} field={field}: "), str(info.value)
