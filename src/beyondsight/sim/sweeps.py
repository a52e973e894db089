"""Intermediate LiDAR sweeps (opt-in, `SimConfig.lidar_sweeps`): their records and their statistics.

Real nuScenes records LIDAR_TOP at 20 Hz; only the 2 Hz keyframes are annotated. The other sweeps
are ``sample_data`` records with ``is_key_frame: false``, a file under ``sweeps/LIDAR_TOP/``, an
``ego_pose`` of their own and the keyframes' ``calibrated_sensor``, all linked with the keyframes in
one prev/next chain per sensor and scene, in time order; a sweep's ``sample_token`` is the keyframe
sample nearest in time (ties: the earlier one). Detectors aggregate the last N sweeps by following
``prev`` from the keyframe (devkit ``LidarPointCloud.from_file_multisweep``).

The simulator steps at 10 Hz, so with sweeps on it casts one at every step between two keyframes
(4 per interval at ``dt = 0.1 s``), from its own random stream: the keyframe casts draw exactly what
they draw without sweeps, so annotations, point counts, ``sim_truth.json`` and the keyframe point
files are byte-identical with sweeps on or off. Annotations, ``num_lidar_pts`` and observability stay
defined by the keyframe sweep alone, as in nuScenes. There are no sweeps before a scene's first
keyframe (its chain starts with a keyframe).

The statistics (`sweep_counters`, in ``sim_stats.json`` when sweeps are on) count returns by the
actor each ray hit first (`lidar.LidarSweep.actor_returns`), over the actors of ``sim_truth.json``
(released at least once) at every keyframe after the first (those with 4 sweeps before them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from ..core.geometry import yaw_to_quaternion

#: extra entropy word of the sweeps' random stream (the keyframes use ``[seed, scene]``).
SWEEP_STREAM: Final[int] = 0x5EE95
#: sweeps a detector aggregates in the statistic (the keyframe and the ones before it).
AGGREGATED_SWEEPS: Final[int] = 5
#: keyframe-hidden boxes (and the realism counters) look within this BEV distance (m) of the ego.
NEAR_EGO_M: Final[float] = 50.0
#: the points-per-car statistic looks at cars this far (m, BEV) from the ego.
CAR_RANGE_M: Final[tuple[float, float]] = (35.0, 55.0)
CAR_CATEGORY: Final[str] = "vehicle.car"


def sweep_filename(scene_name: str, channel: str, timestamp: int) -> str:
    """Path of a sweep's point file relative to the data root, as nuScenes names them."""
    return f"sweeps/{channel}/{scene_name}__{channel}__{timestamp}.pcd.bin"


@dataclass
class SweepLog:
    """The intermediate sweeps of one scene, in time order.

    ``after[s]`` is the keyframe the sweep follows (it lies between keyframes ``after[s]`` and
    ``after[s] + 1``); ``returns[s]`` the (N,) returns per actor (0 for actors not cast).
    """

    n_actors: int
    after: list[int] = field(default_factory=list)
    timestamps: list[int] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    ego: list[tuple[np.ndarray, float]] = field(default_factory=list)
    returns: list[np.ndarray] = field(default_factory=list)

    def add(
        self, after: int, timestamp: int, file: str, ego: tuple[np.ndarray, float], returns: np.ndarray
    ) -> None:
        self.after.append(after)
        self.timestamps.append(timestamp)
        self.files.append(file)
        self.ego.append(ego)
        self.returns.append(returns)

    def returns_before(self, n_keyframes: int) -> tuple[np.ndarray, np.ndarray]:
        """((K, N) returns per actor summed over the sweeps just before each keyframe, (K,) sweep count)."""
        out = np.zeros((n_keyframes, self.n_actors), dtype=np.int64)
        n = np.zeros(n_keyframes, dtype=np.int64)
        if self.returns:
            kf = np.asarray(self.after, dtype=np.int64) + 1
            np.add.at(out, kf, np.stack(self.returns))
            n = np.bincount(kf, minlength=n_keyframes)[:n_keyframes]
        return out, n


def nearest_keyframe(sweep_ts: np.ndarray, keyframe_ts: np.ndarray) -> np.ndarray:
    """Index of the keyframe nearest in time to each sweep (ties: the earlier); ``keyframe_ts`` ascending."""
    kf = np.asarray(keyframe_ts, dtype=np.int64)
    ts = np.asarray(sweep_ts, dtype=np.int64)
    nxt = np.clip(np.searchsorted(kf, ts, side="left"), 0, kf.size - 1)
    prv = np.clip(nxt - 1, 0, kf.size - 1)
    return np.where(np.abs(ts - kf[prv]) <= np.abs(kf[nxt] - ts), prv, nxt)


def interleave(
    keyframe_sd: list[dict], keyframe_poses: list[dict], sweeps: SweepLog, sample_tokens: list[str],
    calib_token: str, token_of: Callable[[int], str],
) -> tuple[list[dict], list[dict]]:  # fmt: skip
    """(sample_data, ego_pose) records of keyframes and sweeps in time order (chains not linked yet).

    ``token_of(s)`` gives the token of sweep ``s`` (its sample_data and its ego_pose)."""
    kf_ts = np.array([r["timestamp"] for r in keyframe_sd], dtype=np.int64)
    owner = nearest_keyframe(np.array(sweeps.timestamps, dtype=np.int64), kf_ts) if sweeps.timestamps else []
    by_kf: dict[int, list[int]] = {}
    for s, a in enumerate(sweeps.after):
        by_kf.setdefault(a, []).append(s)
    sds, poses = [], []
    for k, (sd, pose) in enumerate(zip(keyframe_sd, keyframe_poses, strict=True)):
        sds.append(sd)
        poses.append(pose)
        for s in by_kf.get(k, []):
            tok = token_of(s)
            (ex, ey), eyaw = sweeps.ego[s]
            ts = sweeps.timestamps[s]
            poses.append(
                {
                    "token": tok,
                    "timestamp": ts,
                    "rotation": yaw_to_quaternion(eyaw).tolist(),
                    "translation": [float(ex), float(ey), 0.0],
                }
            )
            sds.append(
                {
                    "token": tok, "sample_token": sample_tokens[int(owner[s])], "ego_pose_token": tok,
                    "calibrated_sensor_token": calib_token, "timestamp": ts, "fileformat": "pcd",
                    "is_key_frame": False, "height": 0, "width": 0, "filename": sweeps.files[s],
                    "prev": "", "next": "",
                }
            )  # fmt: skip
    return sds, poses


def sweep_counters(
    sweeps: SweepLog, keyframe_returns: np.ndarray, lidar_pts: np.ndarray, visible: np.ndarray,
    in_scene: np.ndarray, dist: np.ndarray, truth_actor: np.ndarray, is_car: np.ndarray,
) -> tuple[dict[str, int], dict[str, list[int]]]:  # fmt: skip
    """(counters, distributions) of one scene's sweeps; the arrays are (K, N) per keyframe and actor.

    Counters: keyframe-hidden boxes (``num_lidar_pts == 0``, actor in the scene) and those with a
    return on their actor in the sweeps just before the keyframe, overall, within 50 m of the ego,
    and within 50 m and occluded (``visible`` fraction 0: no keyframe ray reaches the actor first);
    the sweeps written. Distributions: returns on each car 35-55 m from the ego, in the keyframe sweep
    and in the last 5 sweeps together (the keyframe and the 4 before it), paired by index.
    """
    k_n = lidar_pts.shape[0]
    before, n_before = sweeps.returns_before(k_n)
    has_prev = (n_before > 0)[:, None]
    box = in_scene & truth_actor[None, :] & has_prev
    hidden = box & (lidar_pts == 0)
    hit = hidden & (before > 0)
    near = dist <= NEAR_EGO_M
    occluded = near & (visible == 0.0)
    lo, hi = CAR_RANGE_M
    car = box & is_car[None, :] & (dist >= lo) & (dist <= hi) & (n_before >= AGGREGATED_SWEEPS - 1)[:, None]
    counters = {
        "sweeps": len(sweeps.timestamps),
        "sweep_hidden": int(hidden.sum()),
        "sweep_hidden_hit": int(hit.sum()),
        "sweep_hidden_near": int((hidden & near).sum()),
        "sweep_hidden_near_hit": int((hit & near).sum()),
        "sweep_hidden_near_occluded": int((hidden & occluded).sum()),
        "sweep_hidden_near_occluded_hit": int((hit & occluded).sum()),
    }
    dists = {
        "car_35_55m_points_keyframe": keyframe_returns[car].tolist(),
        "car_35_55m_points_5_sweeps": (keyframe_returns + before)[car].tolist(),
    }
    return counters, dists


def share(counters: dict, a: str, b: str) -> float:
    """``counters[a] / counters[b]``, 0 when there is no ``b``."""
    return counters[a] / counters[b] if counters.get(b) else 0.0


def sweep_stats(counters: dict[str, int], dists: dict[str, list[int]]) -> dict[str, float]:
    """The sweep figures of ``sim_stats.json`` from the summed counters and joined distributions.

    The car medians are over the cars with a return in the keyframe sweep (``visible``) and over all
    of them (``all``: most cars that far are parked and hidden, so that median is mostly 0)."""

    def frac(a: str, b: str) -> float:
        return share(counters, a, b)

    kf = np.asarray(dists.get("car_35_55m_points_keyframe", []), dtype=np.int64)
    five = np.asarray(dists.get("car_35_55m_points_5_sweeps", []), dtype=np.int64)
    seen = kf > 0

    def median(v: np.ndarray) -> float:
        return float(np.median(v)) if v.size else 0.0

    return {
        "sweeps": float(counters["sweeps"]),
        "keyframe_hidden_boxes": float(counters["sweep_hidden"]),
        "keyframe_hidden_hit_in_prev_sweeps": float(counters["sweep_hidden_hit"]),
        "keyframe_hidden_hit_in_prev_sweeps_fraction": frac("sweep_hidden_hit", "sweep_hidden"),
        "keyframe_hidden_boxes_within_50m": float(counters["sweep_hidden_near"]),
        "keyframe_hidden_hit_in_prev_sweeps_within_50m": float(counters["sweep_hidden_near_hit"]),
        "keyframe_hidden_hit_in_prev_sweeps_within_50m_fraction": frac(
            "sweep_hidden_near_hit", "sweep_hidden_near"
        ),
        "keyframe_occluded_boxes_within_50m": float(counters["sweep_hidden_near_occluded"]),
        "keyframe_occluded_hit_in_prev_sweeps_within_50m": float(counters["sweep_hidden_near_occluded_hit"]),
        "keyframe_occluded_hit_in_prev_sweeps_within_50m_fraction": frac(
            "sweep_hidden_near_occluded_hit", "sweep_hidden_near_occluded"
        ),
        "car_35_55m_boxes": float(kf.size),
        "car_35_55m_visible_boxes": float(seen.sum()),
        "car_35_55m_visible_median_points_keyframe": median(kf[seen]),
        "car_35_55m_visible_median_points_5_sweeps": median(five[seen]),
        "car_35_55m_all_median_points_keyframe": median(kf),
        "car_35_55m_all_median_points_5_sweeps": median(five),
    }
