"""The nuScenes detection vocabulary: classes, the devkit's category map, ranges and groups.

The class order is the devkit's `detection_cvpr_2019` order (the JSON key order of `class_range`);
it matters for float summation when metrics must equal the devkit's to the last bit.
"""

from __future__ import annotations

from typing import Final

DETECTION_NAMES: Final[tuple[str, ...]] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)

#: metres, BEV distance from the ego (devkit `detection_cvpr_2019`, kept iff dist < range).
CLASS_RANGE: Final[dict[str, float]] = {
    "car": 50.0,
    "truck": 50.0,
    "bus": 50.0,
    "trailer": 50.0,
    "construction_vehicle": 50.0,
    "pedestrian": 40.0,
    "motorcycle": 40.0,
    "bicycle": 40.0,
    "traffic_cone": 30.0,
    "barrier": 30.0,
}

ATTRIBUTE_NAMES: Final[tuple[str, ...]] = (
    "cycle.with_rider",
    "cycle.without_rider",
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)

#: nuScenes categories (v1.0) -> detection class, as `nuscenes.eval.detection.utils.category_to_detection_name`.
CATEGORY_TO_DETECTION: Final[dict[str, str]] = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

#: all 23 nuScenes v1.0 categories, in the order of the official category table.
NUSCENES_CATEGORIES: Final[tuple[str, ...]] = (
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.wheelchair",
    "human.pedestrian.stroller",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.construction_worker",
    "animal",
    "vehicle.car",
    "vehicle.motorcycle",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.truck",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.trailer",
    "movable_object.barrier",
    "movable_object.trafficcone",
    "movable_object.pushable_pullable",
    "movable_object.debris",
    "static_object.bicycle_rack",
)

#: class -> group of the adaptive matching tolerance (paper, supplementary "Adaptive matching coefficients").
TOLERANCE_GROUP: Final[dict[str, str]] = {
    "car": "vehicle",
    "truck": "vehicle",
    "bus": "vehicle",
    "trailer": "vehicle",
    "construction_vehicle": "vehicle",
    "pedestrian": "pedestrian",
    "motorcycle": "cyclist",
    "bicycle": "cyclist",
    "traffic_cone": "static",
    "barrier": "static",
}

TOLERANCE_GROUPS: Final[tuple[str, ...]] = ("vehicle", "cyclist", "pedestrian", "static")

#: class -> group of the label-quality table (paper: Vehicle / Pedestrian / Movable).
LABEL_GROUP: Final[dict[str, str]] = {
    name: ("pedestrian" if g == "pedestrian" else "movable" if g == "static" else "vehicle")
    for name, g in TOLERANCE_GROUP.items()
}


def category_to_detection_name(category_name: str) -> str | None:
    """The detection class of a nuScenes category, or None when the devkit drops it."""
    return CATEGORY_TO_DETECTION.get(category_name)


#: by category prefix, the detection class whose motion (speed and turn-rate limits, heading from
#: motion or not, forecasting group) fills the gaps of a category the devkit does not evaluate
#: (ambulance, stroller, animal, debris, a dataset's own category): such boxes are kept and filled,
#: and take no part in the detection metrics.
MOTION_STAND_IN: Final[tuple[tuple[str, str], ...]] = (
    ("human.", "pedestrian"),
    ("animal", "pedestrian"),
    ("vehicle.", "car"),
    ("movable_object.", "barrier"),
    ("static_object.", "barrier"),
)


def motion_class(category_name: str) -> str | None:
    """The detection class whose motion model fills a category's gaps: its own detection class, else
    the stand-in of its prefix (`MOTION_STAND_IN`); None for a category under no known prefix."""
    own = CATEGORY_TO_DETECTION.get(category_name)
    if own is not None:
        return own
    return next((cls for prefix, cls in MOTION_STAND_IN if category_name.startswith(prefix)), None)


def tolerance_group(detection_name: str) -> str:
    """The tolerance group of a detection class; raises KeyError naming an unknown class."""
    try:
        return TOLERANCE_GROUP[detection_name]
    except KeyError:
        raise KeyError(f"unknown detection class {detection_name!r}") from None


#: the classes of `tracking_nips_2019` (sorted, as the devkit's `TrackingConfig.class_names`).
TRACKING_NAMES: Final[tuple[str, ...]] = (
    "bicycle",
    "bus",
    "car",
    "motorcycle",
    "pedestrian",
    "trailer",
    "truck",
)
