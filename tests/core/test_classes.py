"""The class vocabulary equals the devkit's."""

from __future__ import annotations

from nuscenes.eval.common.config import config_factory
from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES as DEVKIT_ATTRIBUTES
from nuscenes.eval.detection.constants import DETECTION_NAMES as DEVKIT_NAMES
from nuscenes.eval.detection.utils import category_to_detection_name as devkit_map

from beyondsight.core.classes import (
    ATTRIBUTE_NAMES,
    CLASS_RANGE,
    DETECTION_NAMES,
    NUSCENES_CATEGORIES,
    TOLERANCE_GROUP,
    category_to_detection_name,
    tolerance_group,
)


def test_detection_names_and_order_match_the_devkit_config() -> None:
    cfg = config_factory("detection_cvpr_2019")
    assert list(cfg.class_range) == list(DETECTION_NAMES)
    assert cfg.class_range == CLASS_RANGE
    assert set(DETECTION_NAMES) == set(DEVKIT_NAMES)


def test_attributes_match_the_devkit() -> None:
    assert set(ATTRIBUTE_NAMES) == set(DEVKIT_ATTRIBUTES)


def test_category_map_matches_the_devkit_for_every_category() -> None:
    assert len(NUSCENES_CATEGORIES) == 23
    for cat in NUSCENES_CATEGORIES:
        assert category_to_detection_name(cat) == devkit_map(cat), cat


def test_every_class_has_a_tolerance_group() -> None:
    assert set(TOLERANCE_GROUP) == set(DETECTION_NAMES)
    assert tolerance_group("pedestrian") == "pedestrian"
    assert tolerance_group("bicycle") == "cyclist"
    assert tolerance_group("bus") == "vehicle"
    assert tolerance_group("barrier") == "static"


def test_unknown_class_names_itself() -> None:
    import pytest

    with pytest.raises(KeyError, match="'tram'"):
        tolerance_group("tram")
