"""nuScenes-Permanence: complete every observed actor's trajectory through its unobservable intervals.

The paper (Sec. 5 and supplementary "nuScenes-Permanence Annotation Generation") keeps zero-point
boxes, interpolates interior gaps with a CTRA fit in SE(2), extrapolates terminal gaps with a
forecasting prior (kinematics for stationary actors and low-confidence forecasts), filters for
physical plausibility, and labels every box with its provenance. `extend` writes that as a new
version ``VERSION-permanence`` beside the input (docs/design.md §3.2): every record of the input kept,
with the fields ``provenance``, ``observable``, ``unobs_duration``, ``last_obs_speed``,
``last_obs_accel`` added; new records (deterministic tokens, sizes, class and attributes of the
nearest reliable annotated state, zero points) linked into each instance's prev/next chain;
instance counts updated; and ``stats.json``.

Definitions, per instance and keyframe t:
* ``observable``: ``num_lidar_pts + num_radar_pts > 0``;
* ``unobs_duration``: ``t - t_obs`` with ``t_obs`` the latest observable state at or before t
  (0 for observable boxes, and for zero-point boxes before any observation);
* ``last_obs_speed`` / ``last_obs_accel``: |speed| and |longitudinal acceleration| at ``t_obs``
  (for an observable box: its own), from the annotations before it (`gaps.backward_states`).

Categories the devkit does not evaluate (ambulance, stroller, animal, debris, bicycle rack, a dataset's
own ``vehicle.*`` / ``human.*`` category) are kept and filled too, moving as the detection class of
`core.classes.MOTION_STAND_IN`; a category under no known prefix is a one-line error.

The same code serves the simulator and real nuScenes (the devkit reads both); work is parallel over
scenes; the output folder appears atomically, and re-running replaces it.

This module is the driver; the parts are `scenes` (the unit of work and its map), `fill` (one
scene's gaps and fields), `prior_training` (the forecasting prior and its cache) and `stats`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ..core.classes import MOTION_STAND_IN, motion_class
from ..core.errors import BeyondSightError
from ..core.tracks import Track
from ..nuscenes.reader import load_nuscenes, load_splits, load_tracks, tables_of
from ..nuscenes.schema import PERMANENCE_SUFFIX
from ..nuscenes.writer import finalize_instances, validate_tables, write_version
from .fill import fill_scene, run_scene
from .prior_training import prior_for
from .scenes import missing_map_expansions, scene_works
from .stats import format_stats, statistics, truth_report

__all__ = ["ExtensionError", "extend", "format_stats", "statistics"]


class ExtensionError(BeyondSightError):
    """Bad input to the extension (one line)."""


def extend(
    dataroot: str | os.PathLike[str],
    version: str,
    workers: int | None = None,
    progress: bool = False,
    log=None,
) -> Path:
    """Write ``VERSION-permanence`` under ``dataroot``; returns its folder (docs/design.md §6)."""
    from ..core.progress import progress_bar
    from ..core.workers import worker_pool

    say = log or (lambda *_: None)
    dataroot = Path(dataroot)
    out_version = version + PERMANENCE_SUFFIX
    if version.endswith(PERMANENCE_SUFFIX):
        raise ExtensionError(f"{version} is already a permanence version")
    if (dataroot / out_version).is_symlink():
        raise ExtensionError(
            f"{dataroot / (out_version)} is a symbolic link: give the data root it points into"
        )
    t_start = time.perf_counter()
    nusc = load_nuscenes(dataroot, version, check=False)
    tables = tables_of(nusc)
    validate_tables(tables)
    tracks = load_tracks(nusc)
    _check_values(tracks)
    works = scene_works(nusc, tracks, dataroot)
    splits = load_splits(dataroot, version)
    train = set(splits.get("train", splits.get("mini_train", [])))
    missing_maps = missing_map_expansions(works)
    for location in missing_maps:
        say(
            f"warning: no map expansion {dataroot / 'maps' / 'expansion' / (location + '.json')}: scenes at "
            f"{location} get no map features in the forecasting prior and no drivable-area check (install "
            "the nuScenes map expansion into maps/expansion/)"
        )
    # one BLAS thread: a multithreaded matrix product sums in another order (last-digit differences,
    # seen as 1e-13 m), and the labels must be the same bytes on every machine, since the demo's
    # committed checkpoints are keyed by their SHA-1; the forked workers inherit the limit
    with threadpool_limits(limits=1):
        prior, how = (
            prior_for(dataroot, version, works, train)
            if train
            else (None, "no training split: kinematics only")
        )
        say(f"forecasting prior: {how}")

        n_workers = max(1, min(workers or os.cpu_count() or 1, len(works)))
        results: list[dict] = []
        bar = progress_bar(len(works), "extend", "scene", progress)
        if n_workers == 1:
            for w in works:
                results.append(fill_scene(w, prior))
                bar.update()
        else:
            with worker_pool(n_workers) as pool:
                for r in pool.map(
                    run_scene, [(w, prior) for w in works], chunksize=max(1, len(works) // (8 * n_workers))
                ):
                    results.append(r)
                    bar.update()
        bar.close()

    anns = tables["sample_annotation"]
    by_token = {r["token"]: r for r in anns}
    for res in results:
        for tok, f in res["fields"].items():
            by_token[tok].update(f)
    new = [rec for res in results for rec in res["new"]]
    for rec in new:
        src = by_token[rec.pop("_source")]
        rec["attribute_tokens"] = list(src["attribute_tokens"])
    anns.extend(new)
    _relink(anns, {s["token"]: s["timestamp"] for s in tables["sample"]})
    finalize_instances(tables)
    truth_rows = [row for res in results for row in res["truth_rows"]]
    stats = statistics(anns, tables, version)
    truth = truth_report(dataroot / version / "sim_truth.json", truth_rows)
    if truth is not None:
        stats["truth"] = truth
    stats["seconds"] = round(time.perf_counter() - t_start, 2)
    stats["prior"] = how
    stats["maps_missing"] = missing_maps
    extra: dict[str, object] = {"stats.json": stats}
    splits_file = dataroot / version / "splits.json"
    if splits_file.exists():  # the simulator's splits travel with the data (real nuScenes: the devkit's)
        extra["splits.json"] = json.loads(splits_file.read_text())
    out = write_version(dataroot, out_version, tables, extra=extra, overwrite=True)
    return out


def _check_values(tracks: dict[str, list[Track]]) -> None:
    for trs in tracks.values():
        for tr in trs:
            if motion_class(tr.category_name) is None:
                prefixes = ", ".join(p for p, _ in MOTION_STAND_IN)
                raise ExtensionError(
                    f"category.json name={tr.category_name!r} (instance {tr.instance_token}): not a nuScenes "
                    f"category nor under a known prefix ({prefixes}), so extend cannot tell how it moves"
                )
            for name, arr in (("translation", tr.translation), ("size", tr.size)):
                bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
                if len(bad):
                    raise ExtensionError(
                        f"sample_annotation.json token={tr.annotation_tokens[bad[0]]} field={name}: not finite"
                    )


def _relink(anns: list[dict], sample_time: dict[str, int]) -> None:
    """Relink every instance's chain in time order (in place), vectorized by one sort."""
    inst = np.array([r["instance_token"] for r in anns])
    ts = np.array([sample_time[r["sample_token"]] for r in anns], dtype=np.int64)
    order = np.lexsort((ts, inst))
    same_prev = np.r_[False, inst[order][1:] == inst[order][:-1]]
    same_next = np.r_[inst[order][1:] == inst[order][:-1], False]
    for pos, i in enumerate(order):
        anns[i]["prev"] = anns[order[pos - 1]]["token"] if same_prev[pos] else ""
        anns[i]["next"] = anns[order[pos + 1]]["token"] if same_next[pos] else ""
