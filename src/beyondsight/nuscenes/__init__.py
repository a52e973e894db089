"""The nuScenes table format: schema and tokens, validated atomic writing, and reading.

The reader needs nuscenes-devkit, a slow import (OpenCV, matplotlib, scikit-learn); its functions are
imported on first use so that writing a version (the simulator) does not pay for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .schema import (
    REQUIRED_FIELDS,
    TABLE_NAMES,
    VersionError,
    attribute_table,
    attribute_token,
    category_table,
    category_token,
    make_token,
    visibility_table,
    visibility_token,
)
from .writer import finalize_instances, link_chain, validate_tables, write_version

if TYPE_CHECKING:
    from .reader import annotation_velocities, load_nuscenes, load_splits, load_tracks, scene_samples

_READER_NAMES = ("annotation_velocities", "load_nuscenes", "load_splits", "load_tracks", "scene_samples")

__all__ = [
    "REQUIRED_FIELDS",
    "TABLE_NAMES",
    "VersionError",
    "annotation_velocities",
    "attribute_table",
    "attribute_token",
    "category_table",
    "category_token",
    "finalize_instances",
    "link_chain",
    "load_nuscenes",
    "load_splits",
    "load_tracks",
    "make_token",
    "scene_samples",
    "validate_tables",
    "visibility_table",
    "visibility_token",
    "write_version",
]


def __getattr__(name: str) -> Any:
    if name in _READER_NAMES:
        from . import reader

        return getattr(reader, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
