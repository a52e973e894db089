"""Simulate driving scenes and write them as a nuScenes-format version (the embedded default dataset).

Each scene is a fresh town (seeded by the run seed and the scene index, so scenes run in parallel
and reproduce byte for byte), 20 s of traffic stepped at 0.1 s after a short warm-up, and a
keyframe every 0.5 s with a LiDAR sweep (written as ``samples/LIDAR_TOP/*.pcd.bin``), radar return
counts, and the annotator model of `release`. The whole data root is built in a temporary sibling
folder and renamed into place at the end, so an interrupted run leaves nothing half-written.

Besides the 13 nuScenes tables the version folder holds ``splits.json`` and ``sim_truth.json``
(the privileged true states of every released instance at every keyframe, hidden or not), and
``DATAROOT/maps/<map token>.{png,json}`` hold the drivable-area raster and the vector town.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.classes import category_to_detection_name
from ..core.constants import KEYFRAME_INTERVAL_S, LIDAR_MOUNT, US_PER_S
from ..core.errors import BeyondSightError
from ..core.geometry import se3_matrix, yaw_to_quaternion
from ..nuscenes import schema
from ..nuscenes.writer import write_version
from . import agents as A
from .release import ReleaseConfig, observed_mask, release_mask
from .sensors import RADAR_CHANNELS, RADAR_MOUNTS, LidarSpec, RadarSpec, cast_lidar, cast_radar, write_pcd_bin
from .world import make_town

SCENE_T0_US = 1_600_000_000_000_000
LIDAR_CHANNEL = "LIDAR_TOP"


class SimulationError(BeyondSightError):
    """Bad arguments to the simulator (one line, for the CLI)."""


@dataclass(frozen=True)
class SimConfig:
    """A scene: ``n_keyframes`` at 2 Hz, stepped every ``dt`` seconds after ``warmup_s``."""

    n_keyframes: int = 40
    dt: float = 0.1
    warmup_s: float = 3.0
    traffic: A.TrafficConfig = field(default_factory=A.TrafficConfig)
    release: ReleaseConfig = field(default_factory=ReleaseConfig)
    lidar: LidarSpec = field(default_factory=LidarSpec)
    #: coarse and sparse, as nuScenes radars: most objects get no radar return at all
    radar: RadarSpec = field(
        default_factory=lambda: RadarSpec(
            azimuth_step_deg=2.0, elevations_deg=(0.0,), detection_prob=(0.0, 0.12)
        )
    )


@dataclass
class SceneResult:
    """Table fragments, truth records and realism counters of one simulated scene."""

    tables: dict[str, list[dict]]
    truth: list[dict]
    counters: dict[str, int]


def _attribute(category: str, parked: bool, kind: int, speed: float) -> str | None:
    if category.startswith("movable_object"):
        return None
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "cycle.without_rider" if parked else "cycle.with_rider"
    if category.startswith("human.pedestrian"):
        return "pedestrian.moving" if speed > 0.3 else "pedestrian.standing"
    if parked:
        return "vehicle.parked"
    return "vehicle.moving" if speed > 0.5 else "vehicle.stopped"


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


def _link(records: list[dict]) -> None:
    for k, r in enumerate(records):
        r["prev"] = records[k - 1]["token"] if k > 0 else ""
        r["next"] = records[k + 1]["token"] if k + 1 < len(records) else ""


def simulate_scene(scene_idx: int, seed: int, root: str, cfg: SimConfig) -> SceneResult:
    """Simulate one scene, write its LiDAR files under ``root``, return its table fragments."""
    rng = np.random.default_rng([seed, scene_idx])
    name = f"scene-{scene_idx:04d}"
    town = make_town(rng, name=f"sim-town-{seed}-{scene_idx:04d}")
    actors, paths = A.populate(town, rng, cfg.traffic)
    n_warm = round(cfg.warmup_s / cfg.dt)
    per_kf = round(KEYFRAME_INTERVAL_S / cfg.dt)
    t = 0.0
    for _ in range(n_warm):
        A.step(actors, town, paths, t, cfg.dt)
        t += cfg.dt

    n, k_n = actors.n, cfg.n_keyframes
    xy = np.zeros((k_n, n, 2))
    yaw = np.zeros((k_n, n))
    vel = np.zeros((k_n, n, 2))
    in_scene = np.zeros((k_n, n), dtype=bool)
    lidar_pts = np.zeros((k_n, n), dtype=np.int64)
    radar_pts = np.zeros((k_n, n), dtype=np.int64)
    visible = np.zeros((k_n, n))
    reflect = np.array([A.REFLECTIVITY[c] for c in actors.category])
    # LiDAR reflectivity per actor: a third are dark (paint, clothes) and return weakly at range
    dark = rng.random(n) < 0.3
    lidar_refl = np.where(dark, rng.uniform(0.05, 0.3, n), rng.uniform(0.3, 1.0, n))
    lidar_mount = se3_matrix(LIDAR_MOUNT, [1.0, 0.0, 0.0, 0.0])
    t0_us = SCENE_T0_US + scene_idx * 3_600 * US_PER_S
    timestamps = [t0_us + k * int(KEYFRAME_INTERVAL_S * US_PER_S) for k in range(k_n)]
    static = town.static_boxes()
    lidar_files: list[str] = []
    ego_hist: list[tuple[np.ndarray, float]] = []
    samples_dir = Path(root) / "samples" / LIDAR_CHANNEL
    for k in range(k_n):
        if k > 0:
            for _ in range(per_kf):
                A.step(actors, town, paths, t, cfg.dt)
                t += cfg.dt
        xy[k], yaw[k], vel[k], in_scene[k] = actors.xy, actors.yaw, actors.velocity, actors.in_scene
        in_scene[k, 0] = False  # the ego is never an annotation
        ego_to_global = se3_matrix([*actors.xy[0], 0.0], yaw_to_quaternion(actors.yaw[0]))
        dist = np.hypot(*(actors.xy - actors.xy[0]).T)
        boxes = actors.boxes()
        near = np.flatnonzero(in_scene[k] & (dist < cfg.lidar.max_range + 15.0))
        # per-sweep fluctuation of the return strength (aspect angle, specular paint, wet clothes)
        refl_k = np.clip(lidar_refl * np.exp(rng.normal(0.0, 0.6, n)), 0.01, 1.0)
        far = np.flatnonzero(in_scene[k] & (dist < cfg.radar.max_range))
        bdist = np.hypot(*(static[:, :2] - actors.xy[0]).T)
        bld = static[bdist < cfg.radar.max_range + 60.0]
        sweep = cast_lidar(
            ego_to_global @ lidar_mount, boxes[near], bld, rng, cfg.lidar, actor_reflectivity=refl_k[near]
        )
        lidar_pts[k, near] = sweep.num_points
        visible[k, near] = sweep.visible_fraction
        radar_pts[k, far] = cast_radar(ego_to_global, boxes[far], bld, reflect[far], rng, cfg.radar)
        fname = f"samples/{LIDAR_CHANNEL}/{name}__{LIDAR_CHANNEL}__{timestamps[k]}.pcd.bin"
        write_pcd_bin(samples_dir / Path(fname).name, sweep.points)
        lidar_files.append(fname)
        ego_hist.append((actors.xy[0].copy(), float(actors.yaw[0])))

    times = np.arange(k_n) * KEYFRAME_INTERVAL_S
    ego_xy = np.array([e[0] for e in ego_hist])
    dist = np.hypot(xy[..., 0] - ego_xy[:, None, 0], xy[..., 1] - ego_xy[:, None, 1])
    num_pts = lidar_pts + radar_pts
    released = release_mask(num_pts, dist, in_scene, times, cfg.release)
    observed = observed_mask(num_pts, dist, in_scene, cfg.release)
    return _scene_tables(
        scene_idx, seed, name, town, actors, timestamps, lidar_files, ego_hist,
        xy, yaw, vel, in_scene, lidar_pts, radar_pts, visible, dist, released, observed,
    )  # fmt: skip


def _scene_tables(
    scene_idx, seed, name, town, actors, timestamps, lidar_files, ego_hist,
    xy, yaw, vel, in_scene, lidar_pts, radar_pts, visible, dist, released, observed,
) -> SceneResult:  # fmt: skip
    """Turn the arrays of one simulated scene into nuScenes records, truth and counters."""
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
    _link(samples)
    _link(sample_data)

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
        _link(recs)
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
    near = in_scene & (dist <= 50.0) & seen_before
    num_pts = lidar_pts + radar_pts
    counters["near_seen"] = int(near.sum())
    counters["near_seen_hidden"] = int((near & (num_pts == 0)).sum())
    counters["released"] = len(annotations)
    counters["released_zero_point"] = int(
        sum(a["num_lidar_pts"] + a["num_radar_pts"] == 0 for a in annotations)
    )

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
    return SceneResult(tables=tables, truth=truth, counters=counters)


def _looks_simulated(folder: Path) -> bool:
    """Whether ``folder`` holds a data root this simulator wrote (a version with ``sim_stats.json``)."""
    return any(p.is_file() for p in folder.glob("*/sim_stats.json"))


def _check_args(
    out: Path, version: str, scenes: int, seed: int, workers: int | None, overwrite: bool
) -> None:
    if scenes <= 0:
        raise SimulationError(f"--scenes must be positive, got {scenes}")
    if seed < 0:
        raise SimulationError(f"--seed must be non-negative, got {seed}")
    if workers is not None and workers <= 0:
        raise SimulationError(f"--workers must be positive, got {workers}")
    if not version or "/" in version:
        raise SimulationError(f"invalid version name {version!r}")
    if out.is_symlink():
        raise SimulationError(
            f"output {out} is a symbolic link: give the folder it points to ({out.resolve()})"
        )
    if out.exists() and not out.is_dir():
        raise SimulationError(f"output {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise SimulationError(f"output folder {out} is not empty (pass --overwrite to replace it)")
        if not _looks_simulated(out):
            raise SimulationError(
                f"output folder {out} is not an earlier simulation's output (no */sim_stats.json): "
                "--overwrite only replaces those"
            )
    ancestor = out.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise SimulationError(f"cannot create {out}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK):
        raise SimulationError(f"cannot write to {ancestor}")


def _run_scene(args: tuple[int, int, str, SimConfig]) -> SceneResult:
    return simulate_scene(*args)


def simulate(
    out: str | os.PathLike[str],
    version: str = "v1.0-sim",
    scenes: int = 40,
    seed: int = 0,
    workers: int | None = None,
    overwrite: bool = False,
    config: SimConfig | None = None,
    progress: bool = False,
) -> Path:
    """Simulate ``scenes`` scenes into a new nuScenes data root ``out``; returns the version folder."""
    from ..core.progress import progress_bar
    from ..core.workers import make_temp_dir, worker_pool

    out = Path(out)
    _check_args(out, version, scenes, seed, workers, overwrite)
    cfg = config or SimConfig()
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.absolute().parent, out.name)
    try:
        (tmp / "samples" / LIDAR_CHANNEL).mkdir(parents=True)
        (tmp / "maps").mkdir()
        jobs = [(i, seed, str(tmp), cfg) for i in range(scenes)]
        n_workers = min(workers or os.cpu_count() or 1, scenes)
        results: list[SceneResult] = []
        bar = progress_bar(scenes, "simulate", "scene", progress)
        if n_workers == 1:
            for j in jobs:
                results.append(_run_scene(j))
                bar.update()
        else:
            with worker_pool(n_workers) as pool:
                for r in pool.map(_run_scene, jobs):
                    results.append(r)
                    bar.update()
        bar.close()
        tables, truth, counters = _merge(results)
        for mf in tables.pop("_map_files"):
            _write_map(tmp / "maps", mf)
        n_train = max(1, round(scenes * 0.75)) if scenes > 1 else 1
        names = [s["name"] for s in tables["scene"]]
        splits = {"train": names[:n_train], "val": names[n_train:]}
        write_version(tmp, version, tables, extra={"splits.json": splits, "sim_truth.json": truth})
        (tmp / version / "sim_stats.json").write_text(json.dumps(realism_stats(counters), indent=1))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / version


def _merge(results: list[SceneResult]) -> tuple[dict[str, list[dict]], list[dict], dict[str, int]]:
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


def _write_map(folder: Path, mf: dict) -> None:
    from matplotlib.image import imsave

    imsave(folder / f"{mf['token']}.png", mf["mask"][::-1], cmap="gray", vmin=0, vmax=255)
    (folder / f"{mf['token']}.json").write_text(json.dumps(mf["json"]))


def realism_stats(counters: dict[str, int]) -> dict[str, float]:
    """The realism figures of the foundation issue, from the summed scene counters."""

    def frac(a: str, b: str) -> float:
        return counters[a] / counters[b] if counters.get(b) else 0.0

    return {
        "hidden_fraction_near_seen": frac("near_seen_hidden", "near_seen"),
        "zero_point_fraction_of_released": frac("released_zero_point", "released"),
        "instances_with_interior_gap": frac("interior_gap", "instances"),
        "instances_ending_in_scene": frac("ends_in_scene", "instances"),
        "released_annotations": float(counters.get("released", 0)),
        "released_instances": float(counters.get("instances", 0)),
    }
