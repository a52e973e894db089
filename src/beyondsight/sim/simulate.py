"""Simulate driving scenes and write them as a nuScenes-format version (the embedded default dataset).

Scenes (`scene`) are simulated in parallel and turned into records (`tables`). The whole data root
is built in a temporary sibling folder and renamed into place at the end, so an interrupted run
leaves nothing half-written.

Besides the 13 nuScenes tables the version folder holds ``splits.json``, ``sim_truth.json``
(the privileged true states of every released instance at every keyframe, hidden or not) and
``sim_stats.json`` (the realism figures), and ``DATAROOT/maps/<map token>.{png,json}`` hold the
drivable-area raster and the vector town. The keyframe LiDAR sweeps are
``DATAROOT/samples/LIDAR_TOP/*.pcd.bin``; with ``SimConfig(lidar_sweeps=True)`` the intermediate
ones are ``DATAROOT/sweeps/LIDAR_TOP/*.pcd.bin`` (`sweeps`).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Final

from ..core.errors import BeyondSightError
from ..nuscenes.writer import write_version
from .scene import SCENE_T0_US, SimConfig, simulate_scene
from .tables import (
    LIDAR_CHANNEL,
    SceneResult,
    merge_distributions,
    merge_results,
    realism_stats,
    sensor_tables,
)

__all__ = [
    "LIDAR_CHANNEL",
    "SCENE_T0_US",
    "SceneResult",
    "SimConfig",
    "SimulationError",
    "realism_stats",
    "sensor_tables",
    "simulate",
    "simulate_scene",
    "train_scene_count",
]

#: share of the scenes in the train split (the first ones); the rest is val.
TRAIN_SHARE: Final[float] = 0.75


def train_scene_count(scenes: int) -> int:
    """How many of ``scenes`` simulated scenes (the first ones) form the train split."""
    return max(1, round(scenes * TRAIN_SHARE)) if scenes > 1 else 1


class SimulationError(BeyondSightError):
    """Bad arguments to the simulator (one line, for the CLI)."""


def _looks_simulated(folder: Path) -> bool:
    """Whether ``folder`` holds a data root this simulator wrote (a version with ``sim_stats.json``)."""
    return any(p.is_file() for p in folder.glob("*/sim_stats.json"))


def _check_args(
    out: Path, version: str, scenes: int, seed: int, workers: int | None, overwrite: bool
) -> None:
    if scenes <= 0:
        raise SimulationError(f"--scenes must be positive, got {scenes}")
    if seed < 0:
        raise SimulationError(f"--seed must be non-negative, got {seed}")
    if workers is not None and workers <= 0:
        raise SimulationError(f"--workers must be positive, got {workers}")
    if not version or "/" in version:
        raise SimulationError(f"invalid version name {version!r}")
    if out.is_symlink():
        raise SimulationError(
            f"output {out} is a symbolic link: give the folder it points to ({out.resolve()})"
        )
    if out.exists() and not out.is_dir():
        raise SimulationError(f"output {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise SimulationError(f"output folder {out} is not empty (pass --overwrite to replace it)")
        if not _looks_simulated(out):
            raise SimulationError(
                f"output folder {out} is not an earlier simulation's output (no */sim_stats.json): "
                "--overwrite only replaces those"
            )
    ancestor = out.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise SimulationError(f"cannot create {out}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK):
        raise SimulationError(f"cannot write to {ancestor}")


def _run_scene(args: tuple[int, int, str, SimConfig]) -> SceneResult:
    return simulate_scene(*args)


def simulate(
    out: str | os.PathLike[str],
    version: str = "v1.0-sim",
    scenes: int = 40,
    seed: int = 0,
    workers: int | None = None,
    overwrite: bool = False,
    config: SimConfig | None = None,
    progress: bool = False,
) -> Path:
    """Simulate ``scenes`` scenes into a new nuScenes data root ``out``; returns the version folder."""
    from ..core.progress import progress_bar
    from ..core.workers import make_temp_dir, worker_pool

    out = Path(out)
    _check_args(out, version, scenes, seed, workers, overwrite)
    cfg = config or SimConfig()
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.absolute().parent, out.name)
    try:
        (tmp / "samples" / LIDAR_CHANNEL).mkdir(parents=True)
        if cfg.lidar_sweeps:
            (tmp / "sweeps" / LIDAR_CHANNEL).mkdir(parents=True)
        (tmp / "maps").mkdir()
        jobs = [(i, seed, str(tmp), cfg) for i in range(scenes)]
        n_workers = min(workers or os.cpu_count() or 1, scenes)
        results: list[SceneResult] = []
        bar = progress_bar(scenes, "simulate", "scene", progress)
        if n_workers == 1:
            for j in jobs:
                results.append(_run_scene(j))
                bar.update()
        else:
            with worker_pool(n_workers) as pool:
                for r in pool.map(_run_scene, jobs):
                    results.append(r)
                    bar.update()
        bar.close()
        tables, truth, counters = merge_results(results)
        for mf in tables.pop("_map_files"):
            _write_map(tmp / "maps", mf)
        n_train = train_scene_count(scenes)
        names = [s["name"] for s in tables["scene"]]
        splits = {"train": names[:n_train], "val": names[n_train:]}
        write_version(tmp, version, tables, extra={"splits.json": splits, "sim_truth.json": truth})
        stats = realism_stats(counters, merge_distributions(results))
        (tmp / version / "sim_stats.json").write_text(json.dumps(stats, indent=1))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / version


def _write_map(folder: Path, mf: dict) -> None:
    from matplotlib.image import imsave

    imsave(folder / f"{mf['token']}.png", mf["mask"][::-1], cmap="gray", vmin=0, vmax=255)
    (folder / f"{mf['token']}.json").write_text(json.dumps(mf["json"]))
