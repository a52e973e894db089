"""The strata of the label-quality study, shared by the holdout experiments and the generated labels.

Strata: provenance; group (vehicle incl. cyclists, pedestrian, movable = cones and barriers);
duration since the last observation (0-2, 2-4, 4-6 s); motion at the last observable state:
*stationary* (speed < 0.5 m/s), *turning* (|yaw rate| >= 0.1 rad/s), else *straight*.
`prevalence_weights` weights each experiment by (share of generated labels in its stratum) /
(share of experiments in it), strata being provenance x group x duration x motion, so that every
row of the table estimates the error of the labels actually generated.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat
from .gaps import STATIONARY_SPEED

#: |yaw rate| (rad/s) from which a moving state is *turning*.
TURNING_YAW_RATE: Final[float] = 0.1
#: (lower, upper, name) of the duration strata, seconds since the last observation.
DURATION_BINS: Final[tuple[tuple[float, float, str], ...]] = (
    (0.0, 2.0, "0-2s"),
    (2.0, 4.0, "2-4s"),
    (4.0, 6.0 + 1e-6, "4-6s"),
)
#: tolerance (s) on the lower edge of a duration bin.
_BIN_EPS: Final[float] = 1e-9
#: the group and motion rows of the table, in order.
GROUP_ROWS: Final[tuple[str, ...]] = ("vehicle", "pedestrian", "movable")
MOTION_ROWS: Final[tuple[str, ...]] = ("stationary", "straight", "turning")


def duration_bin(t: NDArrayFloat) -> np.ndarray:
    """The duration stratum name of each time since the last observation ("" beyond the last bin)."""
    out = np.full(len(t), "", dtype=object)
    for lo, hi, name in DURATION_BINS:
        out[(t > lo - _BIN_EPS) & (t < hi)] = name
    out[t <= 0] = "0-2s"
    return out


def motion_stratum(speed: NDArrayFloat, yaw_rate: NDArrayFloat) -> np.ndarray:
    """The motion stratum (stationary, straight, turning) of each state from its speed and yaw rate."""
    return np.where(
        np.abs(speed) < STATIONARY_SPEED,
        "stationary",
        np.where(np.abs(yaw_rate) >= TURNING_YAW_RATE, "turning", "straight"),
    ).astype(object)


class Rows:
    """Columns of experiment (or label) rows, appended scene by scene."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {}

    def add(self, **cols) -> None:
        for k, v in cols.items():
            self.cols.setdefault(k, []).append(np.asarray(v))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) if v else np.zeros(0) for k, v in self.cols.items()}


def stratum_keys(d: dict[str, np.ndarray]) -> np.ndarray:
    """The stratum key (provenance|group|duration|motion) of every row of ``d``."""
    return np.array([f"{p}|{g}|{u}|{m}" for p, g, u, m in zip(d["provenance"], d["group"], duration_bin(d["duration"]), d["motion"], strict=True)], dtype=object)  # fmt: skip


def prevalence_weights(
    exp: dict[str, np.ndarray], labels: dict[str, np.ndarray]
) -> tuple[NDArrayFloat, float]:
    """Per-experiment weights so that strata shares match the generated labels'; and label coverage."""
    gen = labels["provenance"] != "zero-point"
    ls = stratum_keys({k: v[gen] for k, v in labels.items()})
    es = stratum_keys(exp)
    lk, lc = np.unique(ls, return_counts=True)
    ek, ec = np.unique(es, return_counts=True)
    lshare = dict(zip(lk, lc / max(lc.sum(), 1), strict=True))
    eshare = dict(zip(ek, ec / max(ec.sum(), 1), strict=True))
    w = np.array([lshare.get(s, 0.0) / eshare[s] for s in es]) if len(es) else np.zeros(0)
    covered = sum(lshare[s] for s in lk if s in eshare)
    return w, float(covered)
