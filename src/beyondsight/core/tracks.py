"""Track: one instance's annotated states over time, as struct-of-arrays.

A Track is what the permanence code (gaps, CTRA, forecasting, validation) works on. It is built by
`beyondsight.nuscenes.reader` from a nuScenes-format version, in scene (keyframe) order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .constants import US_PER_S
from .geometry import NDArrayFloat


@dataclass
class Track:
    """States of one instance at its annotated keyframes, sorted by time.

    Arrays have one row per annotated keyframe (K rows): ``timestamps`` (K,) in microseconds,
    ``keyframe_index`` (K,) index of the sample within its scene, ``translation`` (K, 3),
    ``size`` (K, 3) as w, l, h, ``yaw`` (K,), ``velocity`` (K, 2) as the devkit's `box_velocity`
    (NaN where it has no neighbour), point counts (K,).
    """

    instance_token: str
    category_name: str
    detection_name: str | None
    scene_name: str
    sample_tokens: list[str]
    annotation_tokens: list[str]
    attribute_names: list[str]
    timestamps: np.ndarray
    keyframe_index: np.ndarray
    translation: NDArrayFloat
    size: NDArrayFloat
    yaw: NDArrayFloat
    velocity: NDArrayFloat
    num_lidar_pts: np.ndarray
    num_radar_pts: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def observable(self) -> np.ndarray:
        """o_t = 1[num_lidar_pts + num_radar_pts > 0] (paper, Eq. 1)."""
        return (self.num_lidar_pts + self.num_radar_pts) > 0

    def seconds(self, t0_us: int) -> NDArrayFloat:
        """Times in seconds relative to ``t0_us``."""
        return (self.timestamps - t0_us).astype(np.float64) / US_PER_S

    @property
    def speed(self) -> NDArrayFloat:
        """BEV speed (m/s) from the devkit-style velocity; NaN where unknown."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])

    def boxes(self) -> NDArrayFloat:
        """The states as boxes ``(K, 7)``: x, y, z, w, l, h, yaw."""
        return np.column_stack([self.translation, self.size, self.yaw])
