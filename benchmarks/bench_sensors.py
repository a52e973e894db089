"""Per-call time of the sensor models on an urban scene (not a test).

The scene is what the simulator produces in a busy keyframe: ~120 actors (cars, trucks,
pedestrians, cyclists) and ~60 buildings within 70 m of the ego, on a grid of streets. Run:

    .venv/bin/python benchmarks/bench_sensors.py [--repeats 30]

It prints the machine, the scene size, and the mean / best time per call of each model, single
threaded (BLAS threads pinned to 1 before numpy is imported).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from beyondsight.core.constants import LIDAR_MOUNT  # noqa: E402
from beyondsight.sim.sensors import cast_lidar, cast_radar  # noqa: E402

#: actor footprint (w, l, h) and share by kind, and the radar reflectivity of each kind.
_KINDS = {
    "car": ((1.9, 4.6, 1.6), 0.55, 0.9),
    "truck": ((2.6, 9.0, 3.2), 0.1, 0.95),
    "pedestrian": ((0.7, 0.7, 1.75), 0.25, 0.1),
    "cyclist": ((0.7, 1.8, 1.5), 0.1, 0.4),
}


def urban_scene(
    rng: np.random.Generator, n_actors: int = 120, n_buildings: int = 60
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Actors along a street grid (blocks of 40 m) and buildings filling the blocks, within 70 m."""
    kinds = list(_KINDS)
    share = np.array([_KINDS[k][1] for k in kinds])
    pick = rng.choice(len(kinds), size=n_actors, p=share / share.sum())
    dims = np.array([_KINDS[kinds[i]][0] for i in pick])
    refl = np.array([_KINDS[kinds[i]][2] for i in pick])
    along = rng.uniform(-65.0, 65.0, n_actors)
    street = rng.integers(-1, 2, n_actors) * 40.0 + rng.choice([-5.0, -1.8, 1.8, 5.0], n_actors)
    vertical = rng.random(n_actors) < 0.5
    x = np.where(vertical, street, along)
    y = np.where(vertical, along, street)
    yaw = (
        np.where(vertical, np.pi / 2, 0.0)
        + rng.choice([0.0, np.pi], n_actors)
        + rng.normal(0, 0.05, n_actors)
    )
    actors = np.column_stack([x, y, dims[:, 2] / 2, dims[:, 0], dims[:, 1], dims[:, 2], yaw])

    blocks = np.array([(bx, by) for bx in (-60.0, -20.0, 20.0, 60.0) for by in (-60.0, -20.0, 20.0, 60.0)])
    which = rng.integers(0, len(blocks), n_buildings)
    centre = blocks[which] + rng.uniform(-9.0, 9.0, (n_buildings, 2))
    w = rng.uniform(6.0, 14.0, n_buildings)
    length = rng.uniform(6.0, 14.0, n_buildings)
    h = rng.uniform(6.0, 40.0, n_buildings)
    statics = np.column_stack([centre, h / 2, w, length, h, rng.normal(0, 0.1, n_buildings)])
    return actors, statics, refl


def _time(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    fn()  # warm-up (grid caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.mean(times)) * 1e3, float(np.min(times)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    actors, statics, refl = urban_scene(rng)
    ego = np.eye(4)
    lidar = ego.copy()
    lidar[:3, 3] = LIDAR_MOUNT
    sweep = cast_lidar(lidar, actors, statics, np.random.default_rng(1))

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(
        f"machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"
    )
    print(
        f"scene: {len(actors)} actors, {len(statics)} buildings; lidar sweep: {len(sweep.points)} points, "
        f"{int((sweep.num_points > 0).sum())} actors with points"
    )
    rows = [
        ("cast_lidar (32 x 1000 rays)", lambda: cast_lidar(lidar, actors, statics, np.random.default_rng(1))),
        (
            "cast_radar (5 x 3 x 121 rays)",
            lambda: cast_radar(ego, actors, statics, refl, np.random.default_rng(1)),
        ),
    ]
    print(f"{'call':<32}{'mean ms':>10}{'best ms':>10}")
    for name, fn in rows:
        mean, best = _time(fn, args.repeats)
        print(f"{name:<32}{mean:>10.2f}{best:>10.2f}")


if __name__ == "__main__":
    main()
