"""A simulated scene as nuScenes records: the table fragments, the truth records, the realism counters.

Tokens are derived from the seed, the scene name and the indices (`nuscenes.schema.make_token`), so
a scene gives the same records whichever process simulates it; `merge_results` joins the scenes
and adds the tables shared by all of them. With intermediate LiDAR sweeps (`sweeps`) the scene's
sample_data and ego_pose tables also hold one record per sweep, in time order between the keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np

from ..core.classes import category_to_detection_name
from ..core.constants import LIDAR_MOUNT
from ..core.geometry import yaw_to_quaternion
from ..nuscenes import schema
from ..nuscenes.writer import link_chain
from .actors import Actors
from .radar import RADAR_CHANNELS, RADAR_MOUNTS
from .sweeps import CAR_CATEGORY, NEAR_EGO_M, SweepLog, interleave, share, sweep_counters, sweep_stats
from .world import Town

#: the LiDAR's nuScenes channel (the only sensor with sample_data).
LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"
#: speeds (m/s) above which a pedestrian is ``pedestrian.moving`` and a vehicle ``vehicle.moving``.
PEDESTRIAN_MOVING_SPEED: Final[float] = 0.3
VEHICLE_MOVING_SPEED: Final[float] = 0.5


@dataclass
class SceneResult:
    """Table fragments, truth records and realism counters of one simulated scene."""

    tables: dict[str, list[dict]]
    truth: list[dict]
    counters: dict[str, int]
    #: per-box values whose statistics are not sums (medians), joined over the scenes
    distributions: dict[str, list[int]] = field(default_factory=dict)


def _attribute(category: str, parked: bool, kind: int, speed: float) -> str | None:
    if category.startswith("movable_object"):
        return None
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "cycle.without_rider" if parked else "cycle.with_rider"
    if category.startswith("human.pedestrian"):
        return "pedestrian.moving" if speed > PEDESTRIAN_MOVING_SPEED else "pedestrian.standing"
    if parked:
        return "vehicle.parked"
    return "vehicle.moving" if speed > VEHICLE_MOVING_SPEED else "vehicle.stopped"


def sensor_tables() -> tuple[list[dict], list[dict]]:
    """The sensor and calibrated_sensor tables (LIDAR_TOP and the five radars), shared by all scenes."""
    sensors, calibs = [], []
    mounts = [(LIDAR_CHANNEL, "lidar", LIDAR_MOUNT, 0.0)] + [
        (ch, "radar", m[:3], m[3]) for ch, m in zip(RADAR_CHANNELS, RADAR_MOUNTS, strict=True)
    ]
    for channel, modality, xyz, yaw in mounts:
        st = schema.make_token("sensor", channel)
        sensors.append({"token": st, "channel": channel, "modality": modality})
        calibs.append(
            {
                "token": schema.make_token("calibrated_sensor", channel),
                "sensor_token": st,
                "translation": [float(v) for v in xyz],
                "rotation": yaw_to_quaternion(yaw).tolist(),
                "camera_intrinsic": [],
            }
        )
    return sensors, calibs


def scene_tables(
    scene_idx: int, seed: int, name: str, town: Town, actors: Actors, timestamps: list[int],
    lidar_files: list[str], ego_hist: list[tuple[np.ndarray, float]],
    xy: np.ndarray, yaw: np.ndarray, vel: np.ndarray, in_scene: np.ndarray, lidar_pts: np.ndarray,
    radar_pts: np.ndarray, visible: np.ndarray, dist: np.ndarray, released: np.ndarray, observed: np.ndarray,
    sweeps: SweepLog | None = None, keyframe_returns: np.ndarray | None = None,
) -> SceneResult:  # fmt: skip
    """Turn the arrays of one simulated scene into nuScenes records, truth and counters.

    The arrays are per keyframe and actor: positions ``xy`` (K, N, 2), ``yaw``, velocities ``vel``,
    ``in_scene``, LiDAR and radar counts, LiDAR ``visible`` fraction, distance ``dist`` to the ego,
    and the annotator's ``released`` and ``observed`` masks (`release`). With ``sweeps`` (and the
    keyframes' (K, N) ``keyframe_returns`` per actor) the intermediate sweeps get their sample_data
    and ego_pose records and their statistics (`sweeps.sweep_counters`)."""
    mk = schema.make_token
    k_n, _n = released.shape
    log_token = mk("log", seed, name)
    map_token = mk("map", seed, name)
    scene_token = mk("scene", seed, name)
    lidar_calib = mk("calibrated_sensor", LIDAR_CHANNEL)
    samples, sample_data, ego_poses = [], [], []
    for k in range(k_n):
        st = mk("sample", seed, name, k)
        samples.append(
            {"token": st, "timestamp": timestamps[k], "prev": "", "next": "", "scene_token": scene_token}
        )
        sd = mk("sample_data", seed, name, LIDAR_CHANNEL, k)
        (ex, ey), eyaw = ego_hist[k]
        ego_poses.append(
            {
                "token": sd,
                "timestamp": timestamps[k],
                "rotation": yaw_to_quaternion(eyaw).tolist(),
                "translation": [float(ex), float(ey), 0.0],
            }
        )
        sample_data.append(
            {
                "token": sd, "sample_token": st, "ego_pose_token": sd, "calibrated_sensor_token": lidar_calib,
                "timestamp": timestamps[k], "fileformat": "pcd", "is_key_frame": True, "height": 0, "width": 0,
                "filename": lidar_files[k], "prev": "", "next": "",
            }
        )  # fmt: skip
    if sweeps is not None:
        sample_data, ego_poses = interleave(
            sample_data, ego_poses, sweeps, [r["token"] for r in samples], lidar_calib,
            lambda s: mk("sample_data", seed, name, LIDAR_CHANNEL, sweeps.after[s], sweeps.timestamps[s]),
        )  # fmt: skip
    link_chain(samples)
    link_chain(sample_data)

    instances, annotations, truth = [], [], []
    speed = np.hypot(vel[..., 0], vel[..., 1])
    counters = {"instances": 0, "interior_gap": 0, "ends_in_scene": 0}
    for i in np.flatnonzero(released.any(axis=0)):
        cat = actors.category[i]
        if category_to_detection_name(cat) is None:
            continue
        it = mk("instance", seed, name, int(i))
        ks = np.flatnonzero(released[:, i])
        recs = []
        size = [float(v) for v in actors.size[i]]
        for k in ks:
            attr = _attribute(cat, bool(actors.parked[i]), int(actors.kind[i]), float(speed[k, i]))
            vis = schema.visibility_token(float(visible[k, i])) if lidar_pts[k, i] > 0 else "1"
            recs.append(
                {
                    "token": mk("sample_annotation", seed, name, int(i), int(k)),
                    "sample_token": samples[k]["token"],
                    "instance_token": it,
                    "visibility_token": vis,
                    "attribute_tokens": [schema.attribute_token(attr)] if attr else [],
                    "translation": [float(xy[k, i, 0]), float(xy[k, i, 1]), size[2] / 2],
                    "size": size,
                    "rotation": yaw_to_quaternion(yaw[k, i]).tolist(),
                    "prev": "",
                    "next": "",
                    "num_lidar_pts": int(lidar_pts[k, i]),
                    "num_radar_pts": int(radar_pts[k, i]),
                }
            )
        link_chain(recs)
        annotations += recs
        instances.append(
            {
                "token": it,
                "category_token": schema.category_token(cat),
                "nbr_annotations": len(recs),
                "first_annotation_token": recs[0]["token"],
                "last_annotation_token": recs[-1]["token"],
            }
        )
        counters["instances"] += 1
        counters["interior_gap"] += int(ks[-1] - ks[0] + 1 > len(ks))
        counters["ends_in_scene"] += int(ks[-1] < k_n - 1 and in_scene[ks[-1] + 1, i])
        for k in range(k_n):
            truth.append(
                {
                    "sample_token": samples[k]["token"],
                    "instance_token": it,
                    "translation": [float(xy[k, i, 0]), float(xy[k, i, 1]), size[2] / 2],
                    "size": size,
                    "rotation": yaw_to_quaternion(yaw[k, i]).tolist(),
                    "velocity": [float(vel[k, i, 0]), float(vel[k, i, 1])],
                    "num_lidar_pts": int(lidar_pts[k, i]),
                    "num_radar_pts": int(radar_pts[k, i]),
                    "released": bool(released[k, i]),
                    "in_scene": bool(in_scene[k, i]),
                }
            )

    # realism counters: hidden share of once-seen actors near the ego, zero-point share of labels
    seen_before = np.maximum.accumulate(observed, axis=0)
    near = in_scene & (dist <= NEAR_EGO_M) & seen_before
    num_pts = lidar_pts + radar_pts
    counters["near_seen"] = int(near.sum())
    counters["near_seen_hidden"] = int((near & (num_pts == 0)).sum())
    counters["released"] = len(annotations)
    counters["released_zero_point"] = int(
        sum(a["num_lidar_pts"] + a["num_radar_pts"] == 0 for a in annotations)
    )
    distributions: dict[str, list[int]] = {}
    if sweeps is not None and keyframe_returns is not None:
        # the actors of sim_truth.json: released at least once, of a detection category
        truth_actor = released.any(axis=0) & np.array(
            [category_to_detection_name(c) is not None for c in actors.category]
        )
        is_car = np.array([c == CAR_CATEGORY for c in actors.category])
        sweep_c, distributions = sweep_counters(
            sweeps, keyframe_returns, lidar_pts, visible, in_scene, dist, truth_actor, is_car
        )
        counters |= sweep_c

    tables = {
        "log": [
            {"token": log_token, "logfile": town.name, "vehicle": "sim-ego", "date_captured": "2026-01-01",
             "location": town.name}
        ],
        "map": [
            {"token": map_token, "log_tokens": [log_token], "category": "semantic_prior",
             "filename": f"maps/{map_token}.png"}
        ],
        "scene": [
            {"token": scene_token, "log_token": log_token, "nbr_samples": k_n,
             "first_sample_token": samples[0]["token"], "last_sample_token": samples[-1]["token"],
             "name": name, "description": f"simulated town {town.name}, seed {seed}"}
        ],
        "sample": samples,
        "sample_data": sample_data,
        "ego_pose": ego_poses,
        "instance": instances,
        "sample_annotation": annotations,
    }  # fmt: skip
    mask, origin = town.drivable_mask()
    tables["_map_files"] = [
        {"token": map_token, "json": town.to_json() | {"origin": list(origin)}, "mask": mask}
    ]
    return SceneResult(tables=tables, truth=truth, counters=counters, distributions=distributions)


def merge_results(results: list[SceneResult]) -> tuple[dict[str, list[dict]], list[dict], dict[str, int]]:
    """(tables, truth, summed counters) of all scenes, with the tables every scene shares."""
    sensors, calibs = sensor_tables()
    tables: dict[str, list[dict]] = {
        "category": schema.category_table(),
        "attribute": schema.attribute_table(),
        "visibility": schema.visibility_table(),
        "sensor": sensors,
        "calibrated_sensor": calibs,
    }
    truth: list[dict] = []
    counters: dict[str, int] = {}
    for r in results:
        for key, recs in r.tables.items():
            tables.setdefault(key, []).extend(recs)
        truth.extend(r.truth)
        for key, v in r.counters.items():
            counters[key] = counters.get(key, 0) + v
    return tables, truth, counters


def merge_distributions(results: list[SceneResult]) -> dict[str, list[int]]:
    """The scenes' `SceneResult.distributions` joined, key by key, in scene order."""
    out: dict[str, list[int]] = {}
    for r in results:
        for key, values in r.distributions.items():
            out.setdefault(key, []).extend(values)
    return out


def realism_stats(
    counters: dict[str, int], distributions: dict[str, list[int]] | None = None
) -> dict[str, float]:
    """The realism figures of the foundation issue, from the summed scene counters (and, when the
    run cast intermediate sweeps, the sweep figures of `sweeps.sweep_stats` after them)."""

    def frac(a: str, b: str) -> float:
        return share(counters, a, b)

    return {
        "hidden_fraction_near_seen": frac("near_seen_hidden", "near_seen"),
        "zero_point_fraction_of_released": frac("released_zero_point", "released"),
        "instances_with_interior_gap": frac("interior_gap", "instances"),
        "instances_ending_in_scene": frac("ends_in_scene", "instances"),
        "released_annotations": float(counters.get("released", 0)),
        "released_instances": float(counters.get("instances", 0)),
    } | (sweep_stats(counters, distributions or {}) if "sweeps" in counters else {})
