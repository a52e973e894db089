"""One simulated scene: a fresh town, its traffic stepped in time, and the sensors at every keyframe.

Each scene is seeded by the run seed and the scene index, so scenes run in parallel and reproduce
byte for byte: 20 s of traffic (by default) stepped at 0.1 s after a short warm-up, and a keyframe
every 0.5 s with a LiDAR sweep (written as ``samples/LIDAR_TOP/*.pcd.bin``), radar return counts,
and the annotator model of `release`. With ``SimConfig.lidar_sweeps`` the LiDAR is also cast at
every step between two keyframes (``sweeps/LIDAR_TOP/*.pcd.bin``, from a random stream of their
own, so the keyframe data does not change; see `sweeps`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np

from ..core.constants import KEYFRAME_INTERVAL_S, LIDAR_MOUNT, US_PER_S
from ..core.geometry import se3_matrix, yaw_to_quaternion
from .actors import REFLECTIVITY, Actors
from .idm import step
from .lidar import LidarSpec, cast_lidar
from .pcd import write_pcd_bin
from .population import TrafficConfig, populate
from .radar import RadarSpec, cast_radar
from .release import ReleaseConfig, observed_mask, release_mask
from .sweeps import SWEEP_STREAM, SweepLog, sweep_filename
from .tables import LIDAR_CHANNEL, SceneResult, scene_tables
from .world import make_town

#: timestamp (us) of the first keyframe of scene 0; scene i starts `SCENE_SPACING_S` x i later.
SCENE_T0_US: Final[int] = 1_600_000_000_000_000
SCENE_SPACING_S: Final[int] = 3_600
#: LiDAR reflectivity per actor: the share that is dark (paint, clothes), the range of dark and of
#: bright actors, the log-normal spread of its per-sweep fluctuation and the clip of the result.
DARK_SHARE: Final[float] = 0.3
DARK_REFLECTIVITY: Final[tuple[float, float]] = (0.05, 0.3)
BRIGHT_REFLECTIVITY: Final[tuple[float, float]] = (0.3, 1.0)
SWEEP_REFLECTIVITY_SIGMA: Final[float] = 0.6
SWEEP_REFLECTIVITY_CLIP: Final[tuple[float, float]] = (0.01, 1.0)
#: actors this far (m) beyond the LiDAR's range are still cast (their boxes may reach into it).
LIDAR_ACTOR_MARGIN_M: Final[float] = 15.0
#: static boxes this far (m) beyond the radar's range are still cast (large buildings).
STATIC_MARGIN_M: Final[float] = 60.0


@dataclass(frozen=True)
class SimConfig:
    """A scene: ``n_keyframes`` at 2 Hz, stepped every ``dt`` seconds after ``warmup_s``.

    ``lidar_sweeps``: also cast the LiDAR at every step between two keyframes (nuScenes' non-key
    sweeps, `sweeps`); off by default, and the keyframe data is the same either way."""

    n_keyframes: int = 40
    dt: float = 0.1
    warmup_s: float = 3.0
    lidar_sweeps: bool = False
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    release: ReleaseConfig = field(default_factory=ReleaseConfig)
    lidar: LidarSpec = field(default_factory=LidarSpec)
    #: coarse and sparse, as nuScenes radars: most objects get no radar return at all
    radar: RadarSpec = field(
        default_factory=lambda: RadarSpec(
            azimuth_step_deg=2.0, elevations_deg=(0.0,), detection_prob=(0.0, 0.12)
        )
    )

    @property
    def steps_per_keyframe(self) -> int:
        """Simulation steps (and, with ``lidar_sweeps``, LiDAR casts) from one keyframe to the next."""
        return round(KEYFRAME_INTERVAL_S / self.dt)


def _cast_lidar_now(
    actors: Actors, in_scene: np.ndarray, static: np.ndarray, rng: np.random.Generator, cfg: SimConfig,
    lidar_refl: np.ndarray, lidar_mount: np.ndarray,
):  # fmt: skip
    """The LiDAR cast at the actors' current state: (sweep, cast actor indices, ego pose, boxes, statics).

    ``in_scene`` (N,) excludes the ego. Draws the per-sweep reflectivity fluctuation, then the cast's
    own numbers, from ``rng`` (in this order: the keyframe stream must not change)."""
    n = actors.n
    ego_to_global = se3_matrix([*actors.xy[0], 0.0], yaw_to_quaternion(actors.yaw[0]))
    dist = np.hypot(*(actors.xy - actors.xy[0]).T)
    boxes = actors.boxes()
    near = np.flatnonzero(in_scene & (dist < cfg.lidar.max_range + LIDAR_ACTOR_MARGIN_M))
    # per-sweep fluctuation of the return strength (aspect angle, specular paint, wet clothes)
    refl_k = np.clip(
        lidar_refl * np.exp(rng.normal(0.0, SWEEP_REFLECTIVITY_SIGMA, n)), *SWEEP_REFLECTIVITY_CLIP
    )
    bdist = np.hypot(*(static[:, :2] - actors.xy[0]).T)
    bld = static[bdist < cfg.radar.max_range + STATIC_MARGIN_M]
    sweep = cast_lidar(
        ego_to_global @ lidar_mount, boxes[near], bld, rng, cfg.lidar, actor_reflectivity=refl_k[near]
    )
    return sweep, near, ego_to_global, boxes, bld, dist


def simulate_scene(scene_idx: int, seed: int, root: str, cfg: SimConfig) -> SceneResult:
    """Simulate one scene, write its LiDAR files under ``root``, return its table fragments."""
    rng = np.random.default_rng([seed, scene_idx])
    name = f"scene-{scene_idx:04d}"
    town = make_town(rng, name=f"sim-town-{seed}-{scene_idx:04d}")
    actors, paths = populate(town, rng, cfg.traffic)
    n_warm = round(cfg.warmup_s / cfg.dt)
    per_kf = cfg.steps_per_keyframe
    t = 0.0
    for _ in range(n_warm):
        step(actors, town, paths, t, cfg.dt)
        t += cfg.dt

    n, k_n = actors.n, cfg.n_keyframes
    xy = np.zeros((k_n, n, 2))
    yaw = np.zeros((k_n, n))
    vel = np.zeros((k_n, n, 2))
    in_scene = np.zeros((k_n, n), dtype=bool)
    lidar_pts = np.zeros((k_n, n), dtype=np.int64)
    radar_pts = np.zeros((k_n, n), dtype=np.int64)
    visible = np.zeros((k_n, n))
    reflect = np.array([REFLECTIVITY[c] for c in actors.category])
    # LiDAR reflectivity per actor: a third are dark (paint, clothes) and return weakly at range
    dark = rng.random(n) < DARK_SHARE
    lidar_refl = np.where(dark, rng.uniform(*DARK_REFLECTIVITY, n), rng.uniform(*BRIGHT_REFLECTIVITY, n))
    lidar_mount = se3_matrix(LIDAR_MOUNT, [1.0, 0.0, 0.0, 0.0])
    t0_us = SCENE_T0_US + scene_idx * SCENE_SPACING_S * US_PER_S
    timestamps = [t0_us + k * int(KEYFRAME_INTERVAL_S * US_PER_S) for k in range(k_n)]
    static = town.static_boxes()
    lidar_files: list[str] = []
    ego_hist: list[tuple[np.ndarray, float]] = []
    samples_dir = Path(root) / "samples" / LIDAR_CHANNEL
    # the sweeps draw from a stream of their own, so the keyframes' numbers stay what they are
    sweep_rng = np.random.default_rng([seed, scene_idx, SWEEP_STREAM]) if cfg.lidar_sweeps else None
    sweeps = SweepLog(n) if cfg.lidar_sweeps else None
    kf_returns = np.zeros((k_n, n), dtype=np.int64)
    for k in range(k_n):
        if k > 0:
            for j in range(1, per_kf + 1):
                step(actors, town, paths, t, cfg.dt)
                t += cfg.dt
                if sweep_rng is not None and sweeps is not None and j < per_kf:
                    ts = timestamps[k - 1] + round(j * cfg.dt * US_PER_S)
                    _cast_sweep(
                        actors, static, sweep_rng, cfg, lidar_refl, lidar_mount, sweeps, root, name, k - 1, ts
                    )
        xy[k], yaw[k], vel[k], in_scene[k] = actors.xy, actors.yaw, actors.velocity, actors.in_scene
        in_scene[k, 0] = False  # the ego is never an annotation
        sweep, near, ego_to_global, boxes, bld, dist = _cast_lidar_now(
            actors, in_scene[k], static, rng, cfg, lidar_refl, lidar_mount
        )
        far = np.flatnonzero(in_scene[k] & (dist < cfg.radar.max_range))
        lidar_pts[k, near] = sweep.num_points
        visible[k, near] = sweep.visible_fraction
        kf_returns[k, near] = sweep.actor_returns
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
    return scene_tables(
        scene_idx, seed, name, town, actors, timestamps, lidar_files, ego_hist,
        xy, yaw, vel, in_scene, lidar_pts, radar_pts, visible, dist, released, observed,
        sweeps=sweeps, keyframe_returns=kf_returns if sweeps is not None else None,
    )  # fmt: skip


def _cast_sweep(
    actors: Actors, static: np.ndarray, rng: np.random.Generator, cfg: SimConfig, lidar_refl: np.ndarray,
    lidar_mount: np.ndarray, sweeps: SweepLog, root: str, name: str, after: int, timestamp: int,
) -> None:  # fmt: skip
    """One intermediate sweep at the actors' current state: its point file and its `SweepLog` entry."""
    mask = actors.in_scene.copy()
    mask[0] = False
    sweep, near, *_ = _cast_lidar_now(actors, mask, static, rng, cfg, lidar_refl, lidar_mount)
    fname = sweep_filename(name, LIDAR_CHANNEL, timestamp)
    write_pcd_bin(Path(root) / fname, sweep.points)
    returns = np.zeros(actors.n, dtype=np.int64)
    returns[near] = sweep.actor_returns
    sweeps.add(after, timestamp, fname, (actors.xy[0].copy(), float(actors.yaw[0])), returns)
