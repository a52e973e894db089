"""Per-class loss weights from class frequencies (beyondsight.train.class_balance)."""

from __future__ import annotations

import numpy as np
import pytest

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model.config import LossConfig
from beyondsight.train.class_balance import class_weights, split_class_counts

COUNTS = {"car": 10000, "pedestrian": 2500, "truck": 400, "bicycle": 4}


def test_weights_follow_the_square_root_of_the_frequency_ratio_capped_and_mean_one() -> None:
    w = dict(zip(DETECTION_NAMES, class_weights(COUNTS, power=0.5, max_weight=10.0), strict=True))
    # before the scaling: car 1, pedestrian 2, truck 5, bicycle sqrt(2500) = 50 -> capped at 10
    assert w["pedestrian"] / w["car"] == pytest.approx(2.0, abs=1e-3)
    assert w["truck"] / w["car"] == pytest.approx(5.0, abs=1e-3)
    assert w["bicycle"] / w["car"] == pytest.approx(10.0, abs=1e-3)
    n = np.array([COUNTS.get(c, 0) for c in DETECTION_NAMES])
    ws = np.array([w[c] for c in DETECTION_NAMES])
    assert (n * ws).sum() / n.sum() == pytest.approx(1.0, abs=1e-3)
    assert w["bus"] == 1.0  # absent from the split: no target to weigh
    LossConfig(class_weights=tuple(ws))  # a valid loss setting


def test_power_zero_and_an_empty_split_weigh_every_class_one() -> None:
    assert class_weights(COUNTS, power=0.0) == (1.0,) * len(DETECTION_NAMES)
    assert class_weights({}) == (1.0,) * len(DETECTION_NAMES)
    with pytest.raises(ValueError, match="power"):
        class_weights(COUNTS, power=-1.0)


def test_split_counts_are_the_annotations_of_the_splits_scenes(tmp_path) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "nuscenes"))
    from test_writer import INSTANCES, write_tiny

    write_tiny(tmp_path, extra={"splits.json": {"train": ["scene-0"], "val": ["scene-1"]}})
    want: dict[str, int] = {}
    names = {"vehicle.car": "car", "human.pedestrian.adult": "pedestrian",
             "movable_object.trafficcone": "traffic_cone", "vehicle.bicycle": "bicycle"}  # fmt: skip
    for scene, _, category, _, frames in INSTANCES:
        if scene == "scene-0" and category in names:
            want[names[category]] = want.get(names[category], 0) + len(frames)
    assert split_class_counts(tmp_path, "v1.0-tiny", "train") == want
