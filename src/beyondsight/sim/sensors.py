"""The simulator's sensors, nuScenes-shaped: one ray-cast LiDAR sweep and five radars per keyframe.

`raycast` finds first hits against the ground and oriented boxes (everything opaque), `lidar` turns
them into points, `counts` counts the points in each actor box exactly as the nuScenes devkit
would, `radar` counts radar returns per actor and `pcd` writes the point files. This module
gathers their public names in one import.
"""

from __future__ import annotations

from .counts import FACE_CLEARANCE
from .lidar import ACTOR_POINT_INSET, ACTOR_POINT_MIN_INSET, LidarSpec, LidarSweep, cast_lidar
from .pcd import write_pcd_bin
from .radar import RADAR_CHANNELS, RADAR_MOUNTS, RadarSpec, cast_radar

__all__ = [
    "ACTOR_POINT_INSET",
    "ACTOR_POINT_MIN_INSET",
    "FACE_CLEARANCE",
    "RADAR_CHANNELS",
    "RADAR_MOUNTS",
    "LidarSpec",
    "LidarSweep",
    "RadarSpec",
    "cast_lidar",
    "cast_radar",
    "write_pcd_bin",
]
