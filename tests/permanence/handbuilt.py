"""Hand-built nuScenes-format versions for the permanence tests (not a test module)."""

from __future__ import annotations

from pathlib import Path

from beyondsight.core.geometry import yaw_to_quaternion
from beyondsight.nuscenes.schema import (
    attribute_table,
    attribute_token,
    category_table,
    category_token,
    make_token,
    visibility_table,
)
from beyondsight.nuscenes.writer import link_chain, write_version


def build_version(root: Path, scenes: dict[str, tuple[int, list[dict]]], version: str = "v1.0-hand") -> Path:
    """A version from scene name -> (n keyframes, actors); an actor is a dict with ``category``,
    ``attribute`` and ``states``: {keyframe: (x, y, yaw, num_pts)}."""
    log = {
        "token": make_token("log"),
        "logfile": "hand",
        "vehicle": "v",
        "date_captured": "2026-01-01",
        "location": "x",
    }
    sensor = {"token": make_token("sensor"), "channel": "LIDAR_TOP", "modality": "lidar"}
    calib = {"token": make_token("calib"), "sensor_token": sensor["token"], "translation": [0.0, 0.0, 1.8],
             "rotation": [1.0, 0.0, 0.0, 0.0], "camera_intrinsic": []}  # fmt: skip
    (root / "maps").mkdir(parents=True, exist_ok=True)
    (root / "maps" / "m.png").write_bytes(b"\x89PNG")
    t = {
        "category": category_table(), "attribute": attribute_table(), "visibility": visibility_table(),
        "instance": [], "sensor": [sensor], "calibrated_sensor": [calib], "ego_pose": [], "log": [log],
        "scene": [], "sample": [], "sample_data": [], "sample_annotation": [],
        "map": [{"token": make_token("map"), "log_tokens": [log["token"]], "category": "semantic_prior",
                 "filename": "maps/m.png"}],
    }  # fmt: skip
    splits = {"train": [], "val": []}
    for s, (name, (n, actors)) in enumerate(scenes.items()):
        splits["train" if s % 2 == 0 else "val"].append(name)
        samples, sds = [], []
        for k in range(n):
            ts = 1_600_000_000_000_000 + s * 10**9 + k * 500_000
            tok = make_token("sample", name, k)
            samples.append(
                {
                    "token": tok,
                    "timestamp": ts,
                    "prev": "",
                    "next": "",
                    "scene_token": make_token("scene", name),
                }
            )
            sd = make_token("sd", name, k)
            t["ego_pose"].append(
                {"token": sd, "timestamp": ts, "rotation": [1.0, 0, 0, 0], "translation": [0.0, 0, 0]}
            )
            sds.append({"token": sd, "sample_token": tok, "ego_pose_token": sd, "calibrated_sensor_token": calib["token"],
                        "timestamp": ts, "fileformat": "pcd", "is_key_frame": True, "height": 0, "width": 0,
                        "filename": f"samples/LIDAR_TOP/{name}-{k}.pcd.bin", "prev": "", "next": ""})  # fmt: skip
        link_chain(samples)
        link_chain(sds)
        t["sample"] += samples
        t["sample_data"] += sds
        t["scene"].append({"token": make_token("scene", name), "log_token": log["token"], "nbr_samples": n,
                           "first_sample_token": samples[0]["token"], "last_sample_token": samples[-1]["token"],
                           "name": name, "description": ""})  # fmt: skip
        for a, actor in enumerate(actors):
            it = make_token("instance", name, a)
            anns = []
            for k in sorted(actor["states"]):
                x, y, yaw, pts = actor["states"][k]
                anns.append({"token": make_token("ann", name, a, k), "sample_token": samples[k]["token"],
                             "instance_token": it, "visibility_token": "4",
                             "attribute_tokens": [attribute_token(actor["attribute"])] if actor.get("attribute") else [],
                             "translation": [x, y, 0.85], "size": [1.9, 4.6, 1.7],
                             "rotation": yaw_to_quaternion(yaw).tolist(), "prev": "", "next": "",
                             "num_lidar_pts": pts, "num_radar_pts": 0})  # fmt: skip
            link_chain(anns)
            t["sample_annotation"] += anns
            t["instance"].append({"token": it, "category_token": category_token(actor["category"]),
                                  "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                                  "last_annotation_token": anns[-1]["token"]})  # fmt: skip
    return write_version(root, version, t, extra={"splits.json": splits})


def car(states: dict[int, tuple[float, float, float, int]], attribute: str = "vehicle.moving") -> dict:
    return {"category": "vehicle.car", "attribute": attribute, "states": states}


def moving(frames, v: float = 5.0, pts=lambda k: 10) -> dict[int, tuple[float, float, float, int]]:
    return {k: (v * 0.5 * k, 0.0, 0.0, pts(k)) for k in frames}
