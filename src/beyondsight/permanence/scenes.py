"""The extension's unit of work: one scene's tracks, sample times and map, and the scene's map
context (drivable area, intersections, reference lines), cached per worker process."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..core.constants import US_PER_S
from ..core.geometry import NDArrayFloat
from ..core.tracks import Track
from .map_context import MapContext, map_context, map_file
from .plausibility import DrivableFn, drivable_area


@dataclass
class SceneWork:
    """What one worker needs for a scene."""

    name: str
    sample_tokens: list[str]
    times: NDArrayFloat  # (S,) seconds since the first sample
    t0_us: int  # timestamp of the first sample
    tracks: list[Track]
    map_spec: tuple[str, dict, str] | None  # (dataroot, map record, location)


def scene_works(nusc, tracks: dict[str, list[Track]], dataroot: Path) -> list[SceneWork]:
    maps_by_log = {}
    for m in nusc.map:
        for lt in m["log_tokens"]:
            maps_by_log[lt] = {k: m[k] for k in ("token", "filename", "category", "log_tokens")}
    works = []
    for scene in nusc.scene:
        tokens, ts = [], []
        tok = scene["first_sample_token"]
        while tok:
            s = nusc.get("sample", tok)
            tokens.append(tok)
            ts.append(s["timestamp"])
            tok = s["next"]
        log = nusc.get("log", scene["log_token"])
        rec = maps_by_log.get(log["token"])
        spec = (str(dataroot), rec, log["location"]) if rec is not None else None
        ts_arr = np.array(ts, dtype=np.int64)
        t0 = int(ts_arr[0]) if len(ts_arr) else 0
        times = (ts_arr - t0).astype(np.float64) / US_PER_S
        works.append(SceneWork(scene["name"], tokens, times, t0, tracks[scene["name"]], spec))
    return works


@lru_cache(maxsize=16)
def _map_cached(kind: str, dataroot: str, map_json: str, location: str) -> DrivableFn | MapContext | None:
    load = drivable_area if kind == "drivable" else map_context
    return load(dataroot, json.loads(map_json), location)


def _scene_map(work: SceneWork, kind: str) -> DrivableFn | MapContext | None:
    """The scene's map as ``kind`` ("drivable" or "context"), loaded once per map; None without a map."""
    if work.map_spec is None:
        return None
    root, rec, location = work.map_spec
    return _map_cached(kind, root, json.dumps(rec, sort_keys=True), location)


def missing_map_expansions(works: list[SceneWork]) -> list[str]:
    """Locations whose scenes have a nuScenes map raster but no map expansion (the simulator writes
    its own map json instead): the labels are then made without map context, which is worth a
    warning, since real nuScenes users download the expansion separately."""
    missing = set()
    for w in works:
        if w.map_spec is None:
            continue
        root, rec, location = w.map_spec
        if map_file(root, rec, location)[0] is None:
            missing.add(location)
    return sorted(missing)


def scene_drivable(work: SceneWork) -> DrivableFn | None:
    """The drivable-area test of the scene's map, or None without a map."""
    return _scene_map(work, "drivable")  # type: ignore[return-value]


def scene_map_context(work: SceneWork) -> MapContext | None:
    """The map context of the scene's map (intersections, reference lines), or None without a map."""
    return _scene_map(work, "context")  # type: ignore[return-value]
