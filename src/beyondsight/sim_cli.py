"""The ``beyondsight simulate`` command: the simulator's options and its realism statistics."""

from __future__ import annotations

import argparse
import json
import time

#: the names of `sim.population.TRAFFIC_PRESETS` (a literal, not imported: a fast --help; a test
#: ties the two), for ``simulate --traffic`` and ``demo --traffic``
TRAFFIC_CHOICES = ("default", "nuscenes")


def add_simulate_command(sub: argparse._SubParsersAction) -> None:
    """Register ``simulate`` on the ``beyondsight`` parser's subparsers."""
    p = sub.add_parser(
        "simulate",
        help="simulate scenes into a nuScenes-format data root",
        description=(
            "Simulate scenes into a nuScenes-format data root. Writes OUT/VERSION/*.json (the nuScenes "
            "tables, splits.json, sim_truth.json, sim_stats.json), OUT/samples/LIDAR_TOP/*.pcd.bin (the "
            "2 Hz keyframe sweeps: float32 x, y, z, intensity, ring in the sensor frame) and "
            "OUT/maps/<token>.{png,json}; with --sweeps also OUT/sweeps/LIDAR_TOP/*.pcd.bin (the 4 "
            "intermediate sweeps between two keyframes, 10 Hz in all; sample_data with "
            "is_key_frame false). The keyframe data is the same with or without --sweeps."
        ),
    )
    p.add_argument("--out", required=True, help="data root to create")
    p.add_argument("--version", default="v1.0-sim")
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.add_argument(
        "--sweeps",
        action="store_true",
        help="also write the intermediate LiDAR sweeps (sweeps/LIDAR_TOP/, 4 per keyframe interval)",
    )
    p.add_argument(
        "--traffic",
        choices=TRAFFIC_CHOICES,
        default="default",
        help="class mix: the demo's (default), or one closer to nuScenes' (more pedestrians, buses, "
        "motorcycles, cones and barriers; docs/simulator.md)",
    )
    p.set_defaults(func=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> None:
    from .sim.population import TRAFFIC_PRESETS
    from .sim.simulate import SimConfig, simulate

    t0 = time.perf_counter()
    config = SimConfig(lidar_sweeps=args.sweeps, traffic=TRAFFIC_PRESETS[args.traffic])
    path = simulate(
        args.out,
        args.version,
        args.scenes,
        args.seed,
        args.workers,
        args.overwrite,
        config=config,
        progress=True,
    )
    stats = json.loads((path / "sim_stats.json").read_text())
    dt = time.perf_counter() - t0
    print(f"wrote {path} ({args.scenes} scenes, seed {args.seed}) in {dt:.1f} s")
    print(f"  released annotations            {int(stats['released_annotations']):>8d}")
    print(f"  released instances              {int(stats['released_instances']):>8d}")
    print(
        f"  hidden share of once-seen actors within 50 m  {stats['hidden_fraction_near_seen']:6.1%}  (target 15-40 %)"
    )
    print(
        f"  zero-point share of released boxes            {stats['zero_point_fraction_of_released']:6.1%}  (target 10-30 %)"
    )
    print(
        f"  instances with an interior gap                {stats['instances_with_interior_gap']:6.1%}  (target >= 5 %)"
    )
    print(
        f"  instances ending while still in the scene     {stats['instances_ending_in_scene']:6.1%}  (target >= 20 %)"
    )
    if "sweeps" in stats:
        _print_sweep_stats(stats)


def _print_sweep_stats(stats: dict[str, float]) -> None:
    print(f"  intermediate LiDAR sweeps       {int(stats['sweeps']):>8d}")
    print("  keyframe-hidden boxes (no LiDAR point) with returns in the 4 sweeps before:")
    rows = (
        ("all", "hidden_boxes", "hidden_hit_in_prev_sweeps"),
        ("within 50 m", "hidden_boxes_within_50m", "hidden_hit_in_prev_sweeps_within_50m"),
        (
            "within 50 m, occluded at the keyframe",
            "occluded_boxes_within_50m",
            "occluded_hit_in_prev_sweeps_within_50m",
        ),
    )
    for label, boxes, hits in rows:
        n_hit, n_boxes = int(stats[f"keyframe_{hits}"]), int(stats[f"keyframe_{boxes}"])
        print(f"    {label:<40s}{n_hit:>6d} / {n_boxes:<6d} {stats[f'keyframe_{hits}_fraction']:6.1%}")
    print("  median points on a car at 35-55 m, keyframe sweep / last 5 sweeps:")
    for which, n_key in (("visible", "car_35_55m_visible_boxes"), ("all", "car_35_55m_boxes")):
        kf = stats[f"car_35_55m_{which}_median_points_keyframe"]
        five = stats[f"car_35_55m_{which}_median_points_5_sweeps"]
        print(f"    {which + f' ({int(stats[n_key])} boxes)':<40s}{kf:>6.0f} / {five:.0f}")
