"""gt.json content from a (permanence) version and a split (docs/design.md §3.2, §3.3).

`export_gt(dataroot, version, split)` reads the version with nuscenes-devkit (`nuscenes.reader`),
takes the scenes of ``split`` (`reader.load_splits`: the version's ``splits.json``, else the devkit's
official splits; a ``VERSION-permanence`` without either uses those of VERSION) and writes, per
sample of those scenes (in scene order, then time order):

* ``scene`` (name), ``timestamp`` (us), ``ego_translation`` / ``ego_rotation``: the ego pose of the
  sample's LIDAR_TOP keyframe (as the devkit's `add_center_dist`);
* ``ego_future`` (6 x [x, y]) and ``ego_future_mask`` (6 booleans): the ego positions of the next 6
  samples of the scene in the current ego frame (BEV: x forward, y left, rotated by the ego yaw);
  steps past the end of the scene are ``[null, null]`` with mask false;
* ``command`` (SparseDrive's rule on the ego future at 3 s, or the last valid step; none: straight):
  ``y <= -2 m`` (2 m to the right) -> 0 (turn right), ``y >= 2 m`` -> 1 (turn left), else 2
  (straight);
* ``bike_racks``: translation, size, rotation of its ``static_object.bicycle_rack`` annotations;
* ``boxes``: its annotations of a detection class (the devkit's category map; others dropped), in
  the sample's annotation order, each with ``instance_token``, ``translation``, ``size``,
  ``rotation``, ``velocity`` (the devkit's `box_velocity`, x and y; NaN -> null), ``detection_name``,
  ``attribute_name`` (the first attribute, or ''), ``num_pts`` (LiDAR + radar points), the
  permanence fields ``observable``, ``provenance``, ``unobs_duration``, ``last_obs_speed``,
  ``last_obs_accel``, and ``future`` (12 x [x, y], global) with ``future_mask``: the instance's
  positions at the next 12 keyframes of the scene (a keyframe where the instance has no annotation
  is ``[null, null]``, mask false).

A version without permanence fields (a plain nuScenes version) is exported with the defaults of
`inputs.load_gt` (``observable = num_pts > 0``, provenance ``observable`` / ``zero-point``, duration,
speed and acceleration 0) and ``meta.permanence = false``; a version where only some annotations
carry them is an error. Everything is computed over all annotations at once (no per-box devkit call).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import CATEGORY_TO_DETECTION
from beyondsight.core.ego import driving_command
from beyondsight.core.geometry import quaternion_to_yaw
from beyondsight.core.types import NDArrayFloat, NDArrayInt
from beyondsight.eval.inputs import TRAJ_STEPS
from beyondsight.nuscenes.reader import annotation_velocities, load_nuscenes, load_splits, scene_samples
from beyondsight.nuscenes.schema import PERMANENCE_SUFFIX, VersionError

PERMANENCE_FIELDS: Final[tuple[str, ...]] = (
    "provenance",
    "observable",
    "unobs_duration",
    "last_obs_speed",
    "last_obs_accel",
)
#: ego future steps (3 s at 2 Hz; the command rule is `core.ego.driving_command`).
EGO_FUTURE_STEPS: Final[int] = 6
BIKE_RACK_CATEGORY: Final[str] = "static_object.bicycle_rack"
#: the folder-name suffix of a permanence version (docs/design.md §3.2).


def _null_xy(xy: NDArrayFloat, mask: npt.NDArray[np.bool_]) -> list[list[float | None]]:
    return [
        [float(p[0]), float(p[1])] if m else [None, None]
        for p, m in zip(xy.tolist(), mask.tolist(), strict=True)
    ]


def _num(x: float) -> float | None:
    return x if np.isfinite(x) else None


def _permanence(anns: list[dict], num_pts: NDArrayInt) -> tuple[dict[str, list[Any]], bool]:
    has = np.array([all(f in r for f in PERMANENCE_FIELDS) for r in anns], dtype=bool)
    if len(anns) and has.any() and not has.all():
        r = anns[int(np.flatnonzero(~has)[0])]
        missing = next(f for f in PERMANENCE_FIELDS if f not in r)
        raise VersionError(f"sample_annotation {r['token']!r}: field {missing!r}: missing (permanence field)")
    if len(anns) and has.all():
        return {f: [r[f] for r in anns] for f in PERMANENCE_FIELDS}, True
    obs = (num_pts > 0).tolist()
    zeros = [0.0] * len(anns)
    return {
        "provenance": ["observable" if o else "zero-point" for o in obs],
        "observable": obs,
        "unobs_duration": zeros,
        "last_obs_speed": zeros,
        "last_obs_accel": zeros,
    }, False


def _splits(dataroot: str | os.PathLike[str], version: str) -> dict[str, list[str]]:
    """`load_splits` of the version, else (a permanence version without its own ``splits.json``)
    of the version it extends: both hold the same scenes."""
    try:
        return load_splits(dataroot, version)
    except VersionError:
        base = version.removesuffix(PERMANENCE_SUFFIX)
        if base == version or not (Path(dataroot) / base).is_dir():
            raise
        return load_splits(dataroot, base)


def export_gt(dataroot: str | os.PathLike[str], version: str, split: str) -> dict[str, Any]:
    """gt.json content (docs/design.md §3.3) for the scenes of ``split`` of ``DATAROOT/VERSION``; see the
    module docstring. `VersionError` (one line) for an unknown split or scene, or a version that
    cannot be loaded."""
    splits = _splits(dataroot, version)
    if split not in splits:
        raise VersionError(f"no split {split!r} for {version} (known: {', '.join(sorted(splits)) or 'none'})")
    nusc = load_nuscenes(dataroot, version)
    known = {s["name"] for s in nusc.scene}
    missing = [s for s in splits[split] if s not in known]
    if missing:
        raise VersionError(f"split {split!r}: scene {missing[0]!r} is not in {version}")

    # samples of the split, scene by scene in time order
    recs: list[dict[str, Any]] = []
    frame_of: dict[str, tuple[int, int]] = {}  # sample token -> (scene position, frame)
    scene_sizes: list[int] = []
    for c, name in enumerate(splits[split]):
        ss = sorted(scene_samples(nusc, name), key=lambda r: r["timestamp"])
        for k, r in enumerate(ss):
            frame_of[r["token"]] = (c, k)
            r["scene_name"] = name
            recs.append(r)
        scene_sizes.append(len(ss))
    n_s = len(recs)
    sample_index = {r["token"]: i for i, r in enumerate(recs)}
    ego_t = np.array([r["ego_translation"] for r in recs], dtype=np.float64).reshape(n_s, 3)
    ego_q = np.array([r["ego_rotation"] for r in recs], dtype=np.float64).reshape(n_s, 4)
    ego_yaw = quaternion_to_yaw(ego_q)
    starts = np.repeat(np.cumsum(scene_sizes) - scene_sizes, scene_sizes).astype(np.int64)
    ends = starts + np.repeat(scene_sizes, scene_sizes).astype(np.int64)
    here = np.arange(n_s)

    # ego future in the current ego frame (BEV)
    ego_fut = np.full((n_s, EGO_FUTURE_STEPS, 2), np.nan)
    ego_mask = np.zeros((n_s, EGO_FUTURE_STEPS), dtype=bool)
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    for k in range(1, EGO_FUTURE_STEPS + 1):
        ok = here + k < ends
        j = np.where(ok, here + k, here)
        d = ego_t[j, :2] - ego_t[:, :2]
        ego_fut[:, k - 1, 0] = np.where(ok, c * d[:, 0] + s * d[:, 1], np.nan)
        ego_fut[:, k - 1, 1] = np.where(ok, -s * d[:, 0] + c * d[:, 1], np.nan)
        ego_mask[:, k - 1] = ok

    # annotations, all at once
    anns = nusc.sample_annotation
    n = len(anns)
    a_sample = np.fromiter((sample_index.get(r["sample_token"], -1) for r in anns), dtype=np.int64, count=n)
    a_frame = np.fromiter(
        (frame_of.get(r["sample_token"], (0, -1))[1] for r in anns), dtype=np.int64, count=n
    )
    ann_index = {r["token"]: i for i, r in enumerate(anns)}
    nxt = np.fromiter((ann_index[r["next"]] if r["next"] else -1 for r in anns), dtype=np.int64, count=n)
    translation = np.array([r["translation"] for r in anns], dtype=np.float64).reshape(n, 3)
    category = [r["category_name"] for r in anns]
    det_name = [CATEGORY_TO_DETECTION.get(cat) for cat in category]
    num_pts = np.fromiter((r["num_lidar_pts"] + r["num_radar_pts"] for r in anns), dtype=np.int64, count=n)
    perm, is_permanence = _permanence(anns, num_pts)
    velocity = annotation_velocities(nusc)[:, :2] if n else np.zeros((0, 2))

    # future positions at the next 12 keyframes of the scene, following the instance's chain
    future = np.full((n, TRAJ_STEPS, 2), np.nan)
    fmask = np.zeros((n, TRAJ_STEPS), dtype=bool)
    cur = nxt.copy()
    for k in range(1, TRAJ_STEPS + 1):
        has = cur >= 0
        at = np.where(has, cur, 0)
        ok = has & (a_frame[at] == a_frame + k)
        future[ok, k - 1] = translation[cur[ok], :2]
        fmask[:, k - 1] = ok
        cur = np.where(ok, nxt[at], cur)

    attr_name = {r["token"]: r["name"] for r in nusc.attribute}
    keep = np.flatnonzero((a_sample >= 0) & np.array([d is not None for d in det_name], dtype=bool))
    keep = keep[np.argsort(a_sample[keep], kind="stable")]
    racks = np.flatnonzero((a_sample >= 0) & np.array([cat == BIKE_RACK_CATEGORY for cat in category], bool))

    samples: dict[str, dict[str, Any]] = {}
    for i, r in enumerate(recs):
        samples[r["token"]] = {
            "scene": r["scene_name"],
            "timestamp": int(r["timestamp"]),
            "ego_translation": ego_t[i].tolist(),
            "ego_rotation": ego_q[i].tolist(),
            "ego_future": _null_xy(ego_fut[i], ego_mask[i]),
            "ego_future_mask": ego_mask[i].tolist(),
            "command": driving_command(ego_fut[i], ego_mask[i]),
            "boxes": [],
            "bike_racks": [],
        }
    tokens = [r["token"] for r in recs]
    vel = velocity.tolist()
    for i in keep.tolist():
        r = anns[i]
        attrs = r["attribute_tokens"]
        samples[tokens[a_sample[i]]]["boxes"].append(
            {
                "instance_token": r["instance_token"],
                "translation": list(r["translation"]),
                "size": list(r["size"]),
                "rotation": list(r["rotation"]),
                "velocity": [_num(vel[i][0]), _num(vel[i][1])],
                "detection_name": det_name[i],
                "attribute_name": attr_name[attrs[0]] if attrs else "",
                "num_pts": int(num_pts[i]),
                "observable": bool(perm["observable"][i]),
                "provenance": perm["provenance"][i],
                "unobs_duration": float(perm["unobs_duration"][i]),
                "last_obs_speed": float(perm["last_obs_speed"][i]),
                "last_obs_accel": float(perm["last_obs_accel"][i]),
                "future": _null_xy(future[i], fmask[i]),
                "future_mask": fmask[i].tolist(),
            }
        )
    for i in racks.tolist():
        r = anns[i]
        samples[tokens[a_sample[i]]]["bike_racks"].append(
            {"translation": list(r["translation"]), "size": list(r["size"]), "rotation": list(r["rotation"])}
        )
    meta = {
        "version": version,
        "split": split,
        "scenes": list(splits[split]),
        "permanence": is_permanence,
        "num_samples": n_s,
        "num_boxes": len(keep),
    }
    return {"meta": meta, "samples": samples}
