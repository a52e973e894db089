"""Training and prediction data: one keyframe of a version as the model's `Batch` inputs and targets.

Per keyframe (docs/design.md §2 train/): the LiDAR points in the ego frame (cropped to the model's
range), the GT boxes in the ego frame with observable flag and provenance, each box's 12 future
positions (the same instance at the next 12 keyframes, in the *current* ego frame), the ego's
6-step future, ego status (velocity, acceleration, yaw rate from the ego poses), the driving
command (SparseDrive: lateral offset of the ego at 3 s beyond 2 m), and the ego-motion transform
from the previous keyframe. Everything is precomputed per scene with NumPy once; a frame is then a
few array slices plus one point-file read.

Which boxes are targets: SparseDrive trains on GT within 55 m that has points (``standard``); a
permanence version adds every unobservable box (``permanence``). ``observability_aware=False``
marks every target observable, which is how a model without the BeyondSight decoders is trained on
permanence annotations (its one decoder learns all boxes).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.classes import DETECTION_NAMES, category_to_detection_name
from ..core.constants import US_PER_S
from ..core.ego import driving_command
from ..core.errors import BeyondSightError
from ..core.geometry import NDArrayFloat, quaternion_to_yaw, se3_inverse, se3_matrix, transform_points
from ..nuscenes.reader import annotation_velocities, load_nuscenes, load_splits
from .cameras import CameraView, ImageAug, keyframe_views, load_views

TRAIN_RANGE_M = 55.0
FUTURE_STEPS = 12
EGO_STEPS = 6
CLASS_INDEX = {n: i for i, n in enumerate(DETECTION_NAMES)}
UNOBS_STATE_FIELDS = ("unobs_duration", "last_obs_speed", "last_obs_accel")


@dataclass
class Frame:
    """One keyframe, NumPy arrays in the ego frame."""

    scene: str
    index: int  # keyframe index in the scene
    sample_token: str
    timestamp: int
    ego_translation: NDArrayFloat
    ego_rotation: NDArrayFloat
    points: NDArrayFloat  # (P, 5)
    boxes: NDArrayFloat  # (M, 9) x, y, z, w, l, h, yaw, vx, vy
    labels: np.ndarray  # (M,)
    observable: np.ndarray  # (M,) bool
    track_ids: np.ndarray  # (M,)
    future: NDArrayFloat  # (M, 12, 2)
    future_mask: np.ndarray  # (M, 12)
    ego_future: NDArrayFloat  # (6, 2)
    ego_future_mask: np.ndarray  # (6,)
    ego_status: NDArrayFloat  # (6,)
    command: int
    prev_to_cur: NDArrayFloat  # (4, 4)
    dt: float
    scene_start: bool
    images: np.ndarray | None = None  # (6, 3, H, W) normalised, camera input only
    lidar2img: NDArrayFloat | None = None  # (6, 4, 4) ego frame -> network-input pixels
    sensor_origin: NDArrayFloat | None = None  # (3,) the LiDAR in the ego frame
    unobs_state: NDArrayFloat | None = None  # (M, 3) t, |v|, |a| (`UNOBS_STATE_FIELDS`)


@dataclass
class _Scene:
    name: str
    sample_tokens: list[str]
    timestamps: np.ndarray
    lidar_files: list[str]
    ego: NDArrayFloat  # (K, 4, 4) ego -> global
    lidar_to_ego: NDArrayFloat  # (K, 4, 4)
    ann_rows: list[np.ndarray]  # per keyframe: rows into the annotation arrays
    views: list[list[CameraView]]  # per keyframe: the six cameras (camera input only)
    sweeps: list[
        list[tuple[str, NDArrayFloat, int]]
    ]  # per keyframe: earlier sweeps (file, sensor -> global, t)


#: the driving command of an ego future (kept under this name for the training code)
command_from_future = driving_command


class SceneDataset:
    """The keyframes of a version's split, scene by scene."""

    def __init__(
        self,
        dataroot: str | os.PathLike[str],
        version: str,
        split: str,
        point_range: tuple[float, ...] = (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0),
        observability_aware: bool = True,
        image_size: tuple[int, int] | None = None,
        lidar_sweeps: int = 1,
    ) -> None:
        """``image_size`` (H, W): load the six camera images at that size (`cameras`) instead of
        the LiDAR points. ``lidar_sweeps``: aggregate the keyframe's LiDAR sweep and the
        ``lidar_sweeps - 1`` sweeps before it (`aggregate_sweeps`)."""
        if type(lidar_sweeps) is not int or lidar_sweeps < 1:
            raise BeyondSightError(f"bev.lidar_sweeps must be an integer >= 1, got {lidar_sweeps!r}")
        self.lidar_sweeps = lidar_sweeps
        self.dataroot = Path(dataroot)
        self.image_size = tuple(image_size) if image_size is not None else None
        self.version = version
        self.point_range = point_range
        self.observability_aware = observability_aware
        nusc = load_nuscenes(self.dataroot, version)
        splits = load_splits(self.dataroot, version)
        if split not in splits:
            raise BeyondSightError(f"{version} has no split {split!r} (it has {sorted(splits)})")
        wanted = set(splits[split])
        anns = nusc.sample_annotation
        cat = {c["token"]: c["name"] for c in nusc.category}
        inst_index = {r["token"]: i for i, r in enumerate(nusc.instance)}
        inst_cls = np.array(
            [
                CLASS_INDEX.get(category_to_detection_name(cat[r["category_token"]]) or "", -1)
                for r in nusc.instance
            ]
        )
        self.translation = np.array([a["translation"] for a in anns], dtype=np.float64).reshape(-1, 3)
        self.size = np.array([a["size"] for a in anns], dtype=np.float64).reshape(-1, 3)
        self.yaw = quaternion_to_yaw(np.array([a["rotation"] for a in anns], dtype=np.float64).reshape(-1, 4))
        self.velocity = np.nan_to_num(annotation_velocities(nusc)[:, :2]) if anns else np.zeros((0, 2))
        self.instance = np.array([inst_index[a["instance_token"]] for a in anns], dtype=np.int64)
        self.label = inst_cls[self.instance] if len(anns) else np.zeros(0, dtype=np.int64)
        self.observable = np.array([a["num_lidar_pts"] + a["num_radar_pts"] > 0 for a in anns], dtype=bool)
        # (t, |v|, |a|) of the evaluation's adaptive tolerance: seconds unobservable, speed and
        # acceleration at the last observable state (permanence fields; 0 in a standard version)
        self.unobs_state = np.abs(
            np.nan_to_num(
                np.array([[a.get(f) or 0.0 for f in UNOBS_STATE_FIELDS] for a in anns], dtype=np.float64)
            )
        ).reshape(-1, 3)
        ann_of_sample: dict[str, list[int]] = {}
        for i, a in enumerate(anns):
            ann_of_sample.setdefault(a["sample_token"], []).append(i)
        self.scenes: list[_Scene] = []
        for sc in nusc.scene:
            if sc["name"] not in wanted:
                continue
            toks, ts, files, ego, l2e, rows, views, sweeps = [], [], [], [], [], [], [], []
            tok = sc["first_sample_token"]
            while tok:
                s = nusc.get("sample", tok)
                sd = nusc.get("sample_data", s["data"]["LIDAR_TOP"])
                pose = nusc.get("ego_pose", sd["ego_pose_token"])
                cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
                toks.append(tok)
                ts.append(s["timestamp"])
                files.append(str(self.dataroot / sd["filename"]))
                ego.append(se3_matrix(pose["translation"], pose["rotation"]))
                l2e.append(se3_matrix(cs["translation"], cs["rotation"]))
                r = np.array(ann_of_sample.get(tok, []), dtype=np.int64)
                rows.append(r[self.label[r] >= 0] if len(r) else r)
                if self.image_size is not None:
                    views.append(keyframe_views(nusc, s, se3_inverse(ego[-1]), self.dataroot))
                sweeps.append(previous_sweeps(nusc, sd, lidar_sweeps - 1, self.dataroot))
                tok = s["next"]
            self.scenes.append(
                _Scene(
                    sc["name"], toks, np.array(ts), files, np.array(ego), np.array(l2e), rows, views, sweeps
                )
            )
        # the next annotation of the same instance at each later keyframe, for futures
        self._ann_at = {}
        for sc in self.scenes:
            for k, r in enumerate(sc.ann_rows):
                for i in r:
                    self._ann_at[(sc.name, k, int(self.instance[i]))] = int(i)

    def __len__(self) -> int:
        return sum(len(s.sample_tokens) for s in self.scenes)

    def scene_lengths(self) -> list[int]:
        return [len(s.sample_tokens) for s in self.scenes]

    def frame(self, scene_idx: int, k: int, image_aug: ImageAug | None = None, sensors: bool = True) -> Frame:
        """Keyframe ``k`` of scene ``scene_idx``; ``image_aug`` the camera augmentation (None: the
        test-time transform; ignored for LiDAR input); ``sensors=False`` skips reading points and
        images (targets only)."""
        sc = self.scenes[scene_idx]
        ego = sc.ego[k]
        to_ego = se3_inverse(ego)
        eyaw = float(np.arctan2(ego[1, 0], ego[0, 0]))
        images = lidar2img = None
        if not sensors:
            raw = np.zeros((0, 5), dtype=np.float32)
        elif self.image_size is not None:
            images, lidar2img = load_views(sc.views[k], self.image_size, image_aug)
            raw = np.zeros((0, 5), dtype=np.float32)  # the camera model reads no points
        else:  # points: sensor -> ego, cropped
            raw = np.fromfile(sc.lidar_files[k], dtype=np.float32).reshape(-1, 5)
        pts = np.concatenate([transform_points(sc.lidar_to_ego[k], raw[:, :3]), raw[:, 3:]], axis=1)
        if self.lidar_sweeps > 1 and self.image_size is None:
            pts = aggregate_sweeps(pts, sc.sweeps[k] if sensors else [], to_ego, sc.timestamps[k])
        x0, y0, z0, x1, y1, z1 = self.point_range
        keep = (
            (pts[:, 0] >= x0)
            & (pts[:, 0] < x1)
            & (pts[:, 1] >= y0)
            & (pts[:, 1] < y1)
            & (pts[:, 2] >= z0)
            & (pts[:, 2] < z1)
        )
        pts = pts[keep]
        rows = sc.ann_rows[k]
        c = transform_points(to_ego, self.translation[rows]) if len(rows) else np.zeros((0, 3))
        near = np.hypot(c[:, 0], c[:, 1]) <= TRAIN_RANGE_M
        rows, c = rows[near], c[near]
        cy, sy = np.cos(eyaw), np.sin(eyaw)
        v = self.velocity[rows]
        v_ego = (
            np.stack([cy * v[:, 0] + sy * v[:, 1], -sy * v[:, 0] + cy * v[:, 1]], -1)
            if len(rows)
            else np.zeros((0, 2))
        )
        yaw = (self.yaw[rows] - eyaw + np.pi) % (2 * np.pi) - np.pi
        boxes = np.column_stack([c, self.size[rows], yaw, v_ego]) if len(rows) else np.zeros((0, 9))
        # futures of the same instances at the next keyframes, in this ego frame
        n = len(sc.sample_tokens)
        if not len(self.translation):
            self.translation = np.zeros((1, 3))
        fut_idx = np.array(
            [[self._ann_at.get((sc.name, k + h, int(self.instance[i])), -1) for h in range(1, FUTURE_STEPS + 1)]
             for i in rows], dtype=np.int64,
        ).reshape(len(rows), FUTURE_STEPS)  # fmt: skip
        fmask = fut_idx >= 0
        future = transform_points(to_ego, self.translation[np.maximum(fut_idx, 0)].reshape(-1, 3))[:, :2]
        future = np.where(fmask[..., None], future.reshape(len(rows), FUTURE_STEPS, 2), 0.0)
        ego_future = np.zeros((EGO_STEPS, 2))
        emask = np.zeros(EGO_STEPS, dtype=bool)
        for h in range(1, EGO_STEPS + 1):
            if k + h < n:
                ego_future[h - 1] = transform_points(to_ego, sc.ego[k + h][:3, 3][None])[0, :2]
                emask[h - 1] = True
        dt = float((sc.timestamps[k] - sc.timestamps[k - 1]) / US_PER_S) if k > 0 else 0.5
        prev = sc.ego[k - 1] if k > 0 else ego
        prev_to_cur = to_ego @ prev
        ego_status = self._ego_status(sc, k)
        observable = self.observable[rows] if self.observability_aware else np.ones(len(rows), dtype=bool)
        return Frame(
            scene=sc.name, index=k, sample_token=sc.sample_tokens[k], timestamp=int(sc.timestamps[k]),
            ego_translation=ego[:3, 3].copy(), ego_rotation=np.array([np.cos(eyaw / 2), 0, 0, np.sin(eyaw / 2)]),
            points=pts.astype(np.float32), boxes=boxes, labels=self.label[rows], observable=observable,
            track_ids=self.instance[rows], future=future, future_mask=fmask, ego_future=ego_future,
            ego_future_mask=emask, ego_status=ego_status, command=command_from_future(ego_future, emask),
            prev_to_cur=prev_to_cur, dt=dt, scene_start=k == 0, images=images,
            sensor_origin=sc.lidar_to_ego[k][:3, 3].copy(),
            unobs_state=self.unobs_state[rows],
            lidar2img=None if lidar2img is None else lidar2img.astype(np.float32),
        )  # fmt: skip

    @staticmethod
    def _ego_status(sc: _Scene, k: int) -> NDArrayFloat:
        """(vx, vy, ax, ay, yaw_rate, speed) in the current ego frame, from past poses only."""

        def vel(j: int) -> NDArrayFloat:
            if j <= 0:
                return np.zeros(2)
            dt = (sc.timestamps[j] - sc.timestamps[j - 1]) / US_PER_S
            d = se3_inverse(sc.ego[j]) @ sc.ego[j - 1]
            return -d[:2, 3] / dt

        v = vel(k)
        a = (v - vel(k - 1)) / 0.5 if k > 1 else np.zeros(2)
        if k > 0:
            d = se3_inverse(sc.ego[k]) @ sc.ego[k - 1]
            yaw_rate = -np.arctan2(d[1, 0], d[0, 0]) / ((sc.timestamps[k] - sc.timestamps[k - 1]) / US_PER_S)
        else:
            yaw_rate = 0.0
        return np.array([v[0], v[1], a[0], a[1], yaw_rate, np.hypot(*v)])


def previous_sweeps(
    nusc: object, keyframe_sd: dict, n: int, dataroot: Path
) -> list[tuple[str, NDArrayFloat, int]]:
    """Up to ``n`` LiDAR sweeps before a keyframe's sample_data, newest first, following ``prev``
    as the devkit's `LidarPointCloud.from_file_multisweep` does (non-keyframe sweeps and earlier
    keyframes alike; fewer at the start of a scene): (file, sensor -> global (4, 4), timestamp)."""
    out = []
    sd = keyframe_sd
    while len(out) < n and sd["prev"]:
        sd = nusc.get("sample_data", sd["prev"])  # type: ignore[attr-defined]
        pose = nusc.get("ego_pose", sd["ego_pose_token"])  # type: ignore[attr-defined]
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])  # type: ignore[attr-defined]
        to_global = se3_matrix(pose["translation"], pose["rotation"]) @ se3_matrix(
            cs["translation"], cs["rotation"]
        )
        out.append((str(dataroot / sd["filename"]), to_global, int(sd["timestamp"])))
    return out


def aggregate_sweeps(
    keyframe_points: NDArrayFloat,
    sweeps: list[tuple[str, NDArrayFloat, int]],
    global_to_ego: NDArrayFloat,
    timestamp: int,
) -> NDArrayFloat:
    """The keyframe's points (P, 5) in its ego frame and those of earlier ``sweeps`` moved into the
    same frame (ego-motion compensation through the global frame: a static point keeps its place, a
    moving actor leaves a trail), each with a sixth column, its time lag before the keyframe in
    seconds (0 for the keyframe's own points), the nuScenes practice (CenterPoint, mmdet3d's
    ``LoadPointsFromMultiSweeps``). Observability stays defined by the keyframe sweep alone."""
    parts = [np.column_stack([keyframe_points, np.zeros(len(keyframe_points))])]
    for path, to_global, t in sweeps:
        raw = np.fromfile(path, dtype=np.float32).reshape(-1, 5)
        xyz = transform_points(global_to_ego @ to_global, raw[:, :3])
        lag = np.full(len(raw), (timestamp - t) / US_PER_S)
        parts.append(np.column_stack([xyz, raw[:, 3:], lag]))
    return np.concatenate(parts, axis=0)
