"""Actors of the simulator: the ego, traffic, cyclists, pedestrians and static objects.

Every moving actor follows a dense polyline path (`paths`: lanes with circular-arc turns for
vehicles, sidewalks and crosswalks for pedestrians) with a longitudinal state (s, v) advanced by the
Intelligent Driver Model (`idm`); `population` spawns a town's actors and `actors` holds their
state. Pedestrians only obey signals (and cross mid-block now and then, behind parked cars: the
classic occlusion). This module gathers the public names of the four in one import.
"""

from __future__ import annotations

from .actors import KIND_PEDESTRIAN, KIND_STATIC, KIND_VEHICLE, MEAN_SIZE, REFLECTIVITY, Actors
from .idm import step
from .paths import DIRS, Path, PathSet, pedestrian_path, vehicle_path
from .population import TrafficConfig, populate

__all__ = [
    "DIRS",
    "KIND_PEDESTRIAN",
    "KIND_STATIC",
    "KIND_VEHICLE",
    "MEAN_SIZE",
    "REFLECTIVITY",
    "Actors",
    "Path",
    "PathSet",
    "TrafficConfig",
    "pedestrian_path",
    "populate",
    "step",
    "vehicle_path",
]
