"""Named constants shared across BeyondSight; no magic number twice."""

from __future__ import annotations

from typing import Final

#: nuScenes keyframe rate: 2 Hz.
KEYFRAME_INTERVAL_S: Final[float] = 0.5
#: microseconds per second (nuScenes timestamps are in microseconds).
US_PER_S: Final[int] = 1_000_000

#: the devkit's centre-distance thresholds (m) and the TP-error threshold.
DIST_THRESHOLDS: Final[tuple[float, ...]] = (0.5, 1.0, 2.0, 4.0)
DIST_TH_TP: Final[float] = 2.0
MAX_BOXES_PER_SAMPLE: Final[int] = 500
#: how predictions left unmatched by the target set meet the ignore set (`eval.detection`): "any" is
#: the paper's rule (dropped near any ignored box), "one-to-one" the stricter rule of earlier releases.
IGNORE_RULES: Final[tuple[str, ...]] = ("any", "one-to-one")
DEFAULT_IGNORE_RULE: Final[str] = "any"

#: the ego box of the planning collision metric (VAD / SparseDrive protocol), metres.
EGO_LENGTH: Final[float] = 4.084
EGO_WIDTH: Final[float] = 1.85
EGO_HEIGHT: Final[float] = 1.56

#: the paper's adaptive matching coefficients (alpha, beta, gamma) per tolerance group.
PAPER_TOLERANCE: Final[dict[str, tuple[float, float, float]]] = {
    "vehicle": (0.0568, 0.1962, 0.2133),
    "cyclist": (0.1023, 0.1861, 0.2266),
    "pedestrian": (0.2641, 0.1457, 0.1774),
    "static": (0.0, 0.0, 0.0),
}

#: nuScenes-like LIDAR_TOP mounting on the ego (metres, ego frame).
LIDAR_MOUNT: Final[tuple[float, float, float]] = (0.943713, 0.0, 1.84023)

#: `predict --hidden-score`: how a box the observability head calls hidden is scored, as the
#: checkpoint was trained (class x centerness) or by its class confidence alone
HIDDEN_SCORES: Final[tuple[str, ...]] = ("as-trained", "class")
