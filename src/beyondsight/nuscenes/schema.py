"""The nuScenes v1.0 table schema, deterministic tokens, and the constant tables.

Why this module exists: the simulator, the permanence extension and the reader must agree on table
names, field names and tokens without importing nuscenes-devkit (a heavy import). The field lists are
the ones `nuscenes.nuscenes.NuScenes` and its eval loaders read; a version written with them loads in
the devkit unchanged. Tokens are md5 hex digests of a canonical string of their parts, so a rerun of
the same simulation (in any process, on any machine) gives byte-identical tables.

`VersionError` is the one error type for a version that cannot be read or written; its message is a
single line that names the file, the record token and the field, e.g.
``sample_annotation.json token=<32 hex> field=next: points to unknown token '<32 hex>'``.
"""

from __future__ import annotations

import hashlib
from typing import Final

from ..core.classes import ATTRIBUTE_NAMES, NUSCENES_CATEGORIES
from ..core.errors import BeyondSightError

#: the 13 tables `NuScenes.__init__` loads, in its loading order.
TABLE_NAMES: Final[tuple[str, ...]] = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)

#: fields that `REQUIRED_FIELDS` lists (our writer writes them) but a table we read may lack, as long
#: as the devkit loads it: ``category.index`` came with the lidarseg release, so older nuScenes copies
#: and nuScenes-format exports of other datasets do not have it, and no code here reads it.
OPTIONAL_ON_READ: Final[dict[str, frozenset[str]]] = {"category": frozenset({"index"})}

#: the fields of every record, per table, in nuScenes v1.0 order (records may carry more).
REQUIRED_FIELDS: Final[dict[str, tuple[str, ...]]] = {
    "category": ("token", "name", "description", "index"),
    "attribute": ("token", "name", "description"),
    "visibility": ("token", "level", "description"),
    "instance": (
        "token",
        "category_token",
        "nbr_annotations",
        "first_annotation_token",
        "last_annotation_token",
    ),
    "sensor": ("token", "channel", "modality"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "ego_pose": ("token", "timestamp", "rotation", "translation"),
    "log": ("token", "logfile", "vehicle", "date_captured", "location"),
    "scene": (
        "token",
        "log_token",
        "nbr_samples",
        "first_sample_token",
        "last_sample_token",
        "name",
        "description",
    ),
    "sample": ("token", "timestamp", "prev", "next", "scene_token"),
    "sample_data": (
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "timestamp",
        "fileformat",
        "is_key_frame",
        "height",
        "width",
        "filename",
        "prev",
        "next",
    ),
    "sample_annotation": (
        "token",
        "sample_token",
        "instance_token",
        "visibility_token",
        "attribute_tokens",
        "translation",
        "size",
        "rotation",
        "prev",
        "next",
        "num_lidar_pts",
        "num_radar_pts",
    ),
    "map": ("token", "log_tokens", "category", "filename"),
}

#: fields the devkit adds to records while indexing; a reader must not mistake them for extras.
DEVKIT_ADDED_FIELDS: Final[dict[str, tuple[str, ...]]] = {
    "sample_annotation": ("category_name",),
    "sample_data": ("sensor_modality", "channel"),
    "sample": ("data", "anns"),
    "log": ("map_token",),
    "map": ("mask",),
}

#: nuScenes category descriptions (v1.0 category.json, lightly abridged).
CATEGORY_DESCRIPTIONS: Final[dict[str, str]] = {
    "human.pedestrian.adult": "Adult subcategory.",
    "human.pedestrian.child": "Child subcategory.",
    "human.pedestrian.wheelchair": "Wheelchairs. If a person is in the wheelchair, include in the annotation.",
    "human.pedestrian.stroller": "Strollers. If a person is in the stroller, include in the annotation.",
    "human.pedestrian.personal_mobility": (
        "A small electric or self-propelled vehicle, e.g. skateboard, segway, or scooters, on which the "
        "person typically travels in a upright position. Driver and (if applicable) rider should be "
        "included in the bounding box along with the vehicle."
    ),
    "human.pedestrian.police_officer": "Police officer.",
    "human.pedestrian.construction_worker": "Construction worker",
    "animal": "All animals, e.g. cats, rats, dogs, deer, birds.",
    "vehicle.car": (
        "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans, mini-vans, "
        "SUVs and jeeps. If the vehicle is designed to carry more than 10 people use vehicle.bus. If it is "
        "primarily designed to haul cargo use vehicle.truck."
    ),
    "vehicle.motorcycle": (
        "Gasoline or electric powered 2-wheeled vehicle designed to move rapidly (at the speed of standard "
        "cars) on the road surface. This category includes all motorcycles, vespas and scooters."
    ),
    "vehicle.bicycle": (
        "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds either on road "
        "surface, sidewalks or bike paths."
    ),
    "vehicle.bus.bendy": "Bendy bus subcategory. Annotate each section of the bendy bus individually.",
    "vehicle.bus.rigid": "Rigid bus subcategory.",
    "vehicle.truck": (
        "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors. "
        "Trailers hauled after a semi-tractor should be labeled as vehicle.trailer"
    ),
    "vehicle.construction": (
        "Vehicles primarily designed for construction. Typically very slow moving or stationary. Cranes "
        "and extremities of construction vehicles are only included in annotations if they interfere with "
        "traffic. Trucks used to haul rocks or building materials are considered vehicle.truck rather than "
        "construction vehicles."
    ),
    "vehicle.emergency.ambulance": "All types of ambulances.",
    "vehicle.emergency.police": "All types of police vehicles including police bicycles and motorcycles.",
    "vehicle.trailer": "Any vehicle trailer, both for trucks, cars and bikes.",
    "movable_object.barrier": (
        "Temporary road barrier placed in the scene in order to redirect traffic. Commonly used at "
        "construction sites. This includes concrete barrier, metal barrier and water barrier. No fences."
    ),
    "movable_object.trafficcone": "All types of traffic cone.",
    "movable_object.pushable_pullable": (
        "Objects that a pedestrian may push or pull. For example dolleys, wheel barrows, garbage-bins, or "
        "shopping carts."
    ),
    "movable_object.debris": (
        "Movable object that is left on the driveable surface that is too large to be driven over safely, "
        "e.g tree branch, full trash bag etc."
    ),
    "static_object.bicycle_rack": (
        "Area or device intended to park or secure the bicycles in a row. It includes all the bikes parked "
        "in it and any empty slots that are intended for parking bikes."
    ),
}

#: the `index` field of nuScenes v1.0 category.json (the lidarseg class index; 0 is `noise`).
CATEGORY_INDEX: Final[dict[str, int]] = {
    "animal": 1,
    "human.pedestrian.adult": 2,
    "human.pedestrian.child": 3,
    "human.pedestrian.construction_worker": 4,
    "human.pedestrian.personal_mobility": 5,
    "human.pedestrian.police_officer": 6,
    "human.pedestrian.stroller": 7,
    "human.pedestrian.wheelchair": 8,
    "movable_object.barrier": 9,
    "movable_object.debris": 10,
    "movable_object.pushable_pullable": 11,
    "movable_object.trafficcone": 12,
    "static_object.bicycle_rack": 13,
    "vehicle.bicycle": 14,
    "vehicle.bus.bendy": 15,
    "vehicle.bus.rigid": 16,
    "vehicle.car": 17,
    "vehicle.construction": 18,
    "vehicle.emergency.ambulance": 19,
    "vehicle.emergency.police": 20,
    "vehicle.motorcycle": 21,
    "vehicle.trailer": 22,
    "vehicle.truck": 23,
}

ATTRIBUTE_DESCRIPTIONS: Final[dict[str, str]] = {
    "cycle.with_rider": "There is a rider on the bicycle or motorcycle.",
    "cycle.without_rider": "There is NO rider on the bicycle or motorcycle.",
    "pedestrian.moving": "The human is moving.",
    "pedestrian.sitting_lying_down": "The human is sitting or lying down.",
    "pedestrian.standing": "The human is standing.",
    "vehicle.moving": "Vehicle is moving.",
    "vehicle.parked": "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    "vehicle.stopped": "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
}

#: nuScenes visibility bins: (token, level, lower bound of the visible fraction), ascending.
VISIBILITY_LEVELS: Final[tuple[tuple[str, str, float], ...]] = (
    ("1", "v0-40", 0.0),
    ("2", "v40-60", 0.4),
    ("3", "v60-80", 0.6),
    ("4", "v80-100", 0.8),
)


#: where each box of a permanence version comes from (docs/design.md §3.2), in the order of the statistics table.
PROVENANCES: Final[tuple[str, ...]] = ("observable", "zero-point", "interpolated", "extrapolated")
#: the version name suffix of a permanence version (``v1.0-trainval`` -> ``v1.0-trainval-permanence``).
PERMANENCE_SUFFIX: Final[str] = "-permanence"


class VersionError(BeyondSightError):
    """A dataset version that cannot be read or written; the message is one line naming file/token/field."""


def record_error(table: str, token: object, field: str, problem: str) -> VersionError:
    """The standard one-line error ``<table>.json token=<token> field=<field>: <problem>``."""
    return VersionError(f"{table}.json token={token} field={field}: {problem}".replace("\n", " "))


def make_token(*parts: object) -> str:
    """A deterministic 32-hex-digit token: md5 of the parts' reprs joined by a unit separator.

    ``repr`` is stable across processes for str, int, float, bool, None and tuples of them, unlike
    ``hash()``; ``make_token("a", 1) != make_token("a", "1")``.
    """
    canonical = "\x1f".join(repr(p) for p in parts)
    return hashlib.md5(canonical.encode("utf-8")).hexdigest()


def category_token(name: str) -> str:
    """The token of a nuScenes category in `category_table()`; KeyError for an unknown name."""
    if name not in CATEGORY_INDEX:
        raise KeyError(f"unknown nuScenes category {name!r}")
    return make_token("category", name)


def attribute_token(name: str) -> str:
    """The token of a nuScenes attribute in `attribute_table()`; KeyError for an unknown name."""
    if name not in ATTRIBUTE_DESCRIPTIONS:
        raise KeyError(f"unknown nuScenes attribute {name!r}")
    return make_token("attribute", name)


def visibility_token(fraction: float) -> str:
    """The visibility token ("1".."4") of a visible fraction in [0, 1]: bins [0, .4), [.4, .6), [.6, .8), [.8, 1]."""
    f = float(fraction)
    if not 0.0 <= f <= 1.0:  # also rejects NaN
        raise ValueError(f"visible fraction must lie in [0, 1], got {fraction!r}")
    token = VISIBILITY_LEVELS[0][0]
    for tok, _level, lower in VISIBILITY_LEVELS:
        if f >= lower:
            token = tok
    return token


def category_table() -> list[dict]:
    """The 23 nuScenes v1.0 category records, in `NUSCENES_CATEGORIES` order."""
    return [
        {
            "token": category_token(name),
            "name": name,
            "description": CATEGORY_DESCRIPTIONS[name],
            "index": CATEGORY_INDEX[name],
        }
        for name in NUSCENES_CATEGORIES
    ]


def attribute_table() -> list[dict]:
    """The 8 nuScenes attribute records, in `ATTRIBUTE_NAMES` order."""
    return [
        {"token": attribute_token(name), "name": name, "description": ATTRIBUTE_DESCRIPTIONS[name]}
        for name in ATTRIBUTE_NAMES
    ]


def visibility_table() -> list[dict]:
    """The 4 nuScenes visibility records (tokens "1".."4", as in nuScenes)."""
    out = []
    for i, (token, level, lower) in enumerate(VISIBILITY_LEVELS):
        upper = VISIBILITY_LEVELS[i + 1][2] if i + 1 < len(VISIBILITY_LEVELS) else 1.0
        out.append(
            {
                "token": token,
                "level": level,
                "description": (
                    f"visibility of whole object is between {round(lower * 100)} and {round(upper * 100)}%"
                ),
            }
        )
    return out
