"""Which true states become annotations: the simulator's model of the nuScenes annotators.

nuScenes annotators label an actor at a keyframe when they can see it in the LiDAR or radar data.
They also keep labelling it for a short while when it has no points at all (it is still plainly
there, between two sightings or just before it appears) — these are the *zero-point boxes* that
standard training and evaluation drop. When an actor stays hidden longer, the gap stays
unlabelled, and once it has been seen for the last time nothing more is labelled: exactly the
holes that nuScenes-Permanence fills. The rule, per actor and keyframe ``t``:

* observed  = ``num_lidar_pts + num_radar_pts > 0`` and BEV distance to the ego <= ``max_range``;
* released  = observed, or (zero points, distance <= ``zero_point_max_dist``,
  ``|t - nearest observed keyframe| <= zero_point_span_s`` and ``t <= last observed keyframe``).

Actors that have left the simulated area are never released.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReleaseConfig:
    """Annotator model parameters (seconds, metres)."""

    zero_point_span_s: float = 1.5
    zero_point_max_dist: float = 50.0
    max_range: float = 75.0


def observed_mask(
    num_pts: np.ndarray, dist: np.ndarray, in_scene: np.ndarray, cfg: ReleaseConfig
) -> np.ndarray:
    """(K, N) states an annotator sees: points, within range, still in the scene."""
    return (num_pts > 0) & (dist <= cfg.max_range) & in_scene


def release_mask(
    num_pts: np.ndarray, dist: np.ndarray, in_scene: np.ndarray, times: np.ndarray, cfg: ReleaseConfig
) -> np.ndarray:
    """(K, N) released states for K keyframes at ``times`` (s) and N actors (see module docstring)."""
    obs = observed_mask(num_pts, dist, in_scene, cfg)
    k, n = obs.shape
    t = np.broadcast_to(times[:, None], (k, n))
    prev_t = np.where(obs, t, -np.inf)
    prev_t = np.maximum.accumulate(prev_t, axis=0)
    next_t = np.where(obs, t, np.inf)
    next_t = np.minimum.accumulate(next_t[::-1], axis=0)[::-1]
    last_obs_t = np.max(np.where(obs, t, -np.inf), axis=0)
    near = np.minimum(t - prev_t, next_t - t) <= cfg.zero_point_span_s + 1e-9
    zero = (num_pts == 0) & in_scene & (dist <= cfg.zero_point_max_dist) & near & (t <= last_obs_t[None, :])
    return obs | zero
