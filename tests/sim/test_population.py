"""The traffic presets: the default stays the demo's town, `NUSCENES_MIX` has nuScenes' rarer classes."""

from __future__ import annotations

from collections import Counter

import numpy as np

from beyondsight.sim import world as W
from beyondsight.sim.population import MOVING_MIX, NUSCENES_MIX, TRAFFIC_PRESETS, TrafficConfig, populate


def _classes(cfg: TrafficConfig, seeds: range = range(4)) -> Counter:
    counts: Counter = Counter()
    for seed in seeds:
        rng = np.random.default_rng(seed)
        actors, _ = populate(W.make_town(rng), rng, cfg)
        counts.update(actors.category[1:])  # row 0 is the ego
    return counts


def test_the_default_traffic_draws_the_default_mix_and_zones() -> None:
    cfg = TrafficConfig()
    assert dict(cfg.moving_mix) == MOVING_MIX and cfg.work_zones == (1, 4)
    assert TRAFFIC_PRESETS["default"] == cfg and TRAFFIC_PRESETS["nuscenes"] == NUSCENES_MIX
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    a, _ = populate(W.make_town(rng_a), rng_a)
    b, _ = populate(W.make_town(rng_b), rng_b, TrafficConfig(moving_mix=tuple(MOVING_MIX.items())))
    assert a.category == b.category and np.array_equal(a.xy, b.xy)


def test_the_nuscenes_mix_has_many_more_cones_barriers_motorcycles_and_buses_per_car() -> None:
    default, nusc = _classes(TrafficConfig()), _classes(NUSCENES_MIX)

    def per_car(c: Counter, cat: str) -> float:
        return c[cat] / c["vehicle.car"]

    for cat, factor in (
        ("movable_object.trafficcone", 3.0),
        ("movable_object.barrier", 3.0),
        ("vehicle.motorcycle", 3.0),
        ("vehicle.bus.rigid", 2.0),
        ("human.pedestrian.adult", 1.2),
    ):
        assert per_car(nusc, cat) > factor * per_car(default, cat), cat


def test_simulate_traffic_nuscenes_writes_a_root_with_the_preset(tmp_path) -> None:
    import contextlib
    import io
    import json

    from beyondsight.cli import build_parser, main

    simulate = build_parser()._subparsers._group_actions[0].choices["simulate"]
    (traffic,) = [a for a in simulate._actions if a.dest == "traffic"]
    assert set(traffic.choices) == set(TRAFFIC_PRESETS)  # the CLI lists every preset, and no other

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        for name in ("default", "nuscenes"):
            args = ["simulate", "--out", str(tmp_path / name), "--scenes", "1", "--workers", "1"]
            assert main([*args, "--traffic", name]) == 0
    counts = {}
    for name in ("default", "nuscenes"):
        root = tmp_path / name / "v1.0-sim"
        cat = {c["token"]: c["name"] for c in json.loads((root / "category.json").read_text())}
        inst = json.loads((root / "instance.json").read_text())
        counts[name] = Counter(cat[i["category_token"]] for i in inst)
    static = ("movable_object.trafficcone", "movable_object.barrier")
    assert sum(counts["nuscenes"][c] for c in static) > 2 * sum(counts["default"][c] for c in static)
