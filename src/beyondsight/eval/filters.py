"""The devkit's box filters (nuscenes.eval.common.loaders `filter_eval_boxes`), on struct-of-arrays.

Every metric filters GT and predictions alike before matching: a box is kept iff its BEV distance to
the ego is below its class range and, for bicycle and motorcycle, its centre is not inside a bike
rack of its sample. The zero-point filter is per subset (`detection.subset_specs`). Also the score
floor that motion and occlusion apply to submissions.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from beyondsight.core.classes import CLASS_RANGE, DETECTION_NAMES
from beyondsight.core.types import NDArrayBool, NDArrayFloat
from beyondsight.eval.inputs import BikeRacks, BoxArrays

#: class index -> range (m), in `DETECTION_NAMES` order.
CLASS_RANGE_ARRAY: Final[NDArrayFloat] = np.array([CLASS_RANGE[n] for n in DETECTION_NAMES], dtype=np.float64)
#: classes the bike-rack rule drops when their centre lies in a rack (devkit `filter_eval_boxes`).
BIKE_RACK_CLASSES: Final[tuple[int, ...]] = (
    DETECTION_NAMES.index("bicycle"),
    DETECTION_NAMES.index("motorcycle"),
)
#: predictions below this detection score take no part in motion and occlusion metrics
#: (UniAD / SparseDrive submit boxes from 0.2 on).
SCORE_THRESHOLD: Final[float] = 0.2


def in_class_range(boxes: BoxArrays) -> NDArrayBool:
    """devkit `filter_eval_boxes` step a: ``ego_dist < class_range[class]`` (strict)."""
    return boxes.ego_dist < CLASS_RANGE_ARRAY[boxes.detection_class]


def _rotation_matrices(q: NDArrayFloat) -> NDArrayFloat:
    q = q / np.sqrt(np.sum(q * q, axis=1, keepdims=True))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def in_bike_rack(boxes: BoxArrays, racks: BikeRacks) -> NDArrayBool:
    """devkit `filter_eval_boxes` step c: bicycle/motorcycle boxes whose centre lies in a bike rack
    of the same sample (the devkit's `points_in_box`: 3D, bounds inclusive, rack rotation honoured)."""
    out = np.zeros(len(boxes), dtype=bool)
    if len(racks.sample) == 0 or len(boxes) == 0:
        return out
    cand = np.flatnonzero(
        np.isin(boxes.detection_class, BIKE_RACK_CLASSES) & np.isin(boxes.sample, racks.sample)
    )
    if cand.size == 0:
        return out
    # pairs (candidate box, rack of the same sample)
    order = np.argsort(racks.sample, kind="stable")
    rs = racks.sample[order]
    lo = np.searchsorted(rs, boxes.sample[cand], side="left")
    hi = np.searchsorted(rs, boxes.sample[cand], side="right")
    n = hi - lo
    pb = np.repeat(cand, n)
    pr = order[np.repeat(lo, n) + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)]
    rot = _rotation_matrices(racks.rotation)[pr]  # (M, 3, 3)
    w, l_, h = racks.size[pr, 0], racks.size[pr, 1], racks.size[pr, 2]
    # corners 0 (front-left-top), 4 (rear-left-top), 1 (front-right-top), 3 (front-left-bottom)
    local = {
        0: np.stack([l_ / 2, w / 2, h / 2], -1),
        4: np.stack([-l_ / 2, w / 2, h / 2], -1),
        1: np.stack([l_ / 2, -w / 2, h / 2], -1),
        3: np.stack([l_ / 2, w / 2, -h / 2], -1),
    }
    c = {k: np.einsum("mij,mj->mi", rot, v) + racks.translation[pr] for k, v in local.items()}
    i_, j_, k_ = c[4] - c[0], c[1] - c[0], c[3] - c[0]
    v = boxes.translation[pb] - c[0]
    inside = np.ones(len(pb), dtype=bool)
    for axis in (i_, j_, k_):
        p = np.sum(axis * v, axis=1)
        inside &= (p >= 0) & (p <= np.sum(axis * axis, axis=1))
    np.logical_or.at(out, pb[inside], True)
    return out


def devkit_filter(boxes: BoxArrays, racks: BikeRacks) -> NDArrayBool:
    """Boxes kept by the devkit's range and bike-rack filters (the zero-point filter is per subset)."""
    return in_class_range(boxes) & ~in_bike_rack(boxes, racks)
