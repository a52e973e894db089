"""A tiny nuScenes copy with six cameras (not a test module): `add_cameras` gives a hand-built
version the six ``CAM_*`` sensors of nuScenes' layout, a key-frame ``sample_data`` per camera and
keyframe, and small JPEGs, written through the package's own version writer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image
from pyquaternion import Quaternion

from beyondsight.nuscenes.schema import TABLE_NAMES, make_token
from beyondsight.nuscenes.writer import link_chain, write_version
from beyondsight.train.cameras import CAMERAS

#: camera yaw in the ego frame (degrees), as nuScenes mounts them
YAW = {"CAM_FRONT": 0, "CAM_FRONT_RIGHT": -55, "CAM_FRONT_LEFT": 55, "CAM_BACK": 180,
       "CAM_BACK_LEFT": 110, "CAM_BACK_RIGHT": -110}  # fmt: skip
HEIGHT, WIDTH = 90, 160
INTRINSIC = [[114.0, 0.0, 80.0], [0.0, 114.0, 45.0], [0.0, 0.0, 1.0]]
MOUNT = [1.5, 0.0, 1.5]


def camera_rotation(channel: str) -> Quaternion:
    """Camera -> ego rotation: the camera's z (forward) along the ego's heading + yaw, x right, y down."""
    front = Quaternion(matrix=np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    return Quaternion(axis=[0, 0, 1], degrees=YAW[channel]) * front


def add_cameras(root: Path, version: str = "v1.0-hand", seed: int = 0) -> Path:
    """Rewrite ``root/version`` with six cameras; returns the version folder."""
    folder = root / version
    tables = {t: json.loads((folder / f"{t}.json").read_text()) for t in TABLE_NAMES}
    extra = {p.name: json.loads(p.read_text()) for p in folder.glob("*.json") if p.stem not in TABLE_NAMES}
    rng = np.random.default_rng(seed)
    lidar_sd = {sd["sample_token"]: sd for sd in tables["sample_data"] if sd["is_key_frame"]}
    for channel in CAMERAS:
        sensor = {"token": make_token("sensor", channel), "channel": channel, "modality": "camera"}
        calib = {"token": make_token("calib", channel), "sensor_token": sensor["token"], "translation": MOUNT,
                 "rotation": list(camera_rotation(channel).elements), "camera_intrinsic": INTRINSIC}  # fmt: skip
        tables["sensor"].append(sensor)
        tables["calibrated_sensor"].append(calib)
        per_scene: dict[str, list[dict]] = {}
        for sample in sorted(tables["sample"], key=lambda s: s["timestamp"]):
            lidar = lidar_sd[sample["token"]]
            name = f"samples/{channel}/{sample['token']}.jpg"
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            pixels = rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
            Image.fromarray(pixels).save(root / name, quality=90)
            sd = {"token": make_token("sd", channel, sample["token"]), "sample_token": sample["token"],
                  "ego_pose_token": lidar["ego_pose_token"], "calibrated_sensor_token": calib["token"],
                  "timestamp": sample["timestamp"], "fileformat": "jpg", "is_key_frame": True, "height": HEIGHT,
                  "width": WIDTH, "filename": name, "prev": "", "next": ""}  # fmt: skip
            per_scene.setdefault(sample["scene_token"], []).append(sd)
        for sds in per_scene.values():
            link_chain(sds)
            tables["sample_data"] += sds
    return write_version(root, version, tables, extra=extra, overwrite=True)
