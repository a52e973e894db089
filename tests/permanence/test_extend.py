"""The permanence extension: a valid version, faithful to its input, correct on edge cases."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from handbuilt import build_version, car, moving
from nuscenes.nuscenes import NuScenes

from beyondsight.cli import main
from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import SimConfig, simulate

ext = importlib.import_module("beyondsight.permanence.extend")


def _load(root: Path, version: str) -> NuScenes:
    return NuScenes(version=version, dataroot=str(root), verbose=False)


# ----------------------------------------------------------------------------------------- simulator


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("perm") / "data"
    simulate(root, scenes=3, seed=11, workers=1, config=SimConfig(n_keyframes=24))
    extend(root, "v1.0-sim", workers=1)
    return root


def test_devkit_loads_the_permanence_version(sim_root: Path) -> None:
    nusc = _load(sim_root, "v1.0-sim-permanence")
    provs = {a["provenance"] for a in nusc.sample_annotation}
    assert provs == {"observable", "zero-point", "interpolated", "extrapolated"}


def test_chains_are_time_ordered_without_duplicates_and_start_at_the_first_annotation(sim_root: Path) -> None:
    orig = _load(sim_root, "v1.0-sim")
    perm = _load(sim_root, "v1.0-sim-permanence")
    first_time = {i["token"]: orig.get("sample", orig.get("sample_annotation", i["first_annotation_token"])["sample_token"])["timestamp"] for i in orig.instance}  # fmt: skip
    for inst in perm.instance:
        tok, seen, times = inst["first_annotation_token"], set(), []
        while tok:
            ann = perm.get("sample_annotation", tok)
            assert ann["sample_token"] not in seen
            seen.add(ann["sample_token"])
            times.append(perm.get("sample", ann["sample_token"])["timestamp"])
            tok = ann["next"]
        assert times == sorted(times) and len(times) == inst["nbr_annotations"]
        assert times[0] == first_time[inst["token"]]  # nothing before the first annotation


def test_original_records_are_unchanged_but_for_the_added_fields(sim_root: Path) -> None:
    orig = json.loads((sim_root / "v1.0-sim" / "sample_annotation.json").read_text())
    perm = {
        r["token"]: r
        for r in json.loads((sim_root / "v1.0-sim-permanence" / "sample_annotation.json").read_text())
    }
    added = {"provenance", "observable", "unobs_duration", "last_obs_speed", "last_obs_accel"}
    for r in orig:
        p = perm[r["token"]]
        assert set(p) == set(r) | added
        for k, v in r.items():
            if k in ("prev", "next"):
                if p[k] != v:  # relinked only around an inserted box
                    assert perm[p[k]]["provenance"] in ("interpolated", "extrapolated")
            else:
                assert p[k] == v, (r["token"], k)
    for name in ("sample", "scene", "ego_pose", "sample_data", "category", "log"):
        a = json.loads((sim_root / "v1.0-sim" / f"{name}.json").read_text())
        b = json.loads((sim_root / "v1.0-sim-permanence" / f"{name}.json").read_text())
        assert a == b


def test_every_box_has_the_fields_with_consistent_values(sim_root: Path) -> None:
    anns = json.loads((sim_root / "v1.0-sim-permanence" / "sample_annotation.json").read_text())
    for a in anns:
        obs = a["num_lidar_pts"] + a["num_radar_pts"] > 0
        assert a["observable"] == obs
        assert (a["provenance"] == "observable") == obs
        assert a["unobs_duration"] >= 0 and a["last_obs_speed"] >= 0 and a["last_obs_accel"] >= 0
        if obs:
            assert a["unobs_duration"] == 0
        if a["provenance"] in ("interpolated", "extrapolated"):
            assert 0 < a["unobs_duration"] <= 20.0
            assert a["num_lidar_pts"] == a["num_radar_pts"] == 0


def test_stats_match_the_records(sim_root: Path) -> None:
    stats = json.loads((sim_root / "v1.0-sim-permanence" / "stats.json").read_text())
    anns = json.loads((sim_root / "v1.0-sim-permanence" / "sample_annotation.json").read_text())
    for p, n in stats["boxes"].items():
        assert n == sum(a["provenance"] == p for a in anns)
    assert stats["total"] == len(anns)
    assert "truth" in stats and stats["truth"]["interpolated_n"] > 0


def test_rerun_is_safe_and_deterministic(sim_root: Path) -> None:
    before = {
        p.name: p.read_bytes()
        for p in (sim_root / "v1.0-sim-permanence").glob("*.json")
        if p.name != "stats.json"
    }
    extend(sim_root, "v1.0-sim", workers=2)  # reuses the cached prior, parallel this time
    after = {
        p.name: p.read_bytes()
        for p in (sim_root / "v1.0-sim-permanence").glob("*.json")
        if p.name != "stats.json"
    }
    assert before == after
    assert not [p for p in sim_root.iterdir() if p.name.startswith(".v1.0-sim")]


def test_a_version_with_lidar_sweeps_extends_and_exports_like_one_without(tmp_path: Path) -> None:
    from beyondsight.eval.export_gt import export_gt

    gts, sample_data = [], []
    for sweeps in (False, True):
        root = tmp_path / f"sweeps-{sweeps}"
        simulate(root, scenes=2, seed=7, workers=1, config=SimConfig(n_keyframes=8, lidar_sweeps=sweeps))
        extend(root, "v1.0-sim", workers=1)
        perm = _load(root, "v1.0-sim-permanence")
        assert all(perm.get("sample_data", s["data"]["LIDAR_TOP"])["is_key_frame"] for s in perm.sample)
        sample_data.append(json.loads((root / "v1.0-sim-permanence" / "sample_data.json").read_text()))
        assert sample_data[-1] == json.loads((root / "v1.0-sim" / "sample_data.json").read_text())
        gts.append(export_gt(root, "v1.0-sim-permanence", "val"))
        anns = (root / "v1.0-sim-permanence" / "sample_annotation.json").read_bytes()
        gts[-1]["anns"] = anns
    assert len(sample_data[1]) == 2 * (8 + 4 * 7) and len(sample_data[0]) == 2 * 8
    assert gts[0] == gts[1]  # the permanence labels and gt.json do not see the sweeps


# -------------------------------------------------------------------------------------- edge cases


def test_nothing_to_extend_gives_the_input_plus_fields(tmp_path: Path) -> None:
    actors = [car(moving(range(8))), car({k: (10.0, 5.0, 1.0, 3) for k in range(8)}, "vehicle.parked")]
    build_version(tmp_path, {"s0": (8, actors), "s1": (8, [car(moving(range(8)))])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    a = json.loads((tmp_path / "v1.0-hand" / "sample_annotation.json").read_text())
    b = json.loads((out / "sample_annotation.json").read_text())
    assert len(a) == len(b)
    for r, p in zip(a, b, strict=True):
        assert {k: p[k] for k in r} == r
        assert p["provenance"] == "observable"


def test_interior_gap_is_interpolated_on_the_line(tmp_path: Path) -> None:
    states = moving([0, 1, 2, 3, 7, 8, 9])  # 5 m/s along x, keyframes 4-6 missing
    build_version(tmp_path, {"s0": (10, [car(states)]), "s1": (4, [])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    interp = sorted((a for a in anns if a["provenance"] == "interpolated"), key=lambda a: a["translation"][0])
    assert [round(a["translation"][0], 3) for a in interp] == [10.0, 12.5, 15.0]
    assert all(abs(a["translation"][1]) < 1e-6 for a in interp)
    assert [a["unobs_duration"] for a in interp] == [0.5, 1.0, 1.5]
    assert all(abs(a["last_obs_speed"] - 5.0) < 1e-6 for a in interp)


def test_tables_without_category_index_are_accepted(tmp_path: Path) -> None:
    # category.index came with nuScenes-lidarseg: older copies lack it, and the devkit loads them
    states = moving([0, 1, 2, 3, 7, 8, 9])
    build_version(tmp_path, {"s0": (10, [car(states)]), "s1": (4, [])})
    cat_path = tmp_path / "v1.0-hand" / "category.json"
    cats = json.loads(cat_path.read_text())
    cat_path.write_text(json.dumps([{k: v for k, v in c.items() if k != "index"} for c in cats]))
    _load(tmp_path, "v1.0-hand")  # the devkit reads it
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    assert sum(a["provenance"] == "interpolated" for a in anns) == 3
    _load(tmp_path, out.name)


def _rename_category(root: Path, old: str, new: str) -> None:
    path = root / "v1.0-hand" / "category.json"
    cats = json.loads(path.read_text())
    path.write_text(json.dumps([c | {"name": new} if c["name"] == old else c for c in cats]))


@pytest.mark.parametrize("category", ["vehicle.emergency.ambulance", "vehicle.tram", "animal"])
def test_categories_outside_the_detection_classes_are_kept_and_filled(tmp_path: Path, category: str) -> None:
    states = moving([0, 1, 2, 3, 7, 8, 9], v=2.0 if category == "animal" else 5.0)
    actor = car(states) | {"category": "vehicle.emergency.ambulance"}
    build_version(tmp_path, {"s0": (10, [actor]), "s1": (4, [])})
    if category == "vehicle.tram":  # a dataset's own category under a known prefix
        _rename_category(tmp_path, "vehicle.emergency.ambulance", category)
    elif category == "animal":
        _rename_category(tmp_path, "animal", "animal.unused")
        _rename_category(tmp_path, "vehicle.emergency.ambulance", "animal")
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    interp = sorted((a for a in anns if a["provenance"] == "interpolated"), key=lambda a: a["translation"][0])
    assert len(interp) == 3
    step = 2.0 * 0.5 if category == "animal" else 2.5
    assert np.allclose([a["translation"][0] for a in interp], 3 * step + step * np.arange(1, 4), atol=1e-3)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["per_category"][category]["interpolated"] == 3


def test_a_category_under_no_known_prefix_is_refused(tmp_path: Path) -> None:
    build_version(tmp_path, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (4, [])})
    _rename_category(tmp_path, "vehicle.car", "alien.ufo")
    with pytest.raises(
        ext.ExtensionError, match=r"category\.json name='alien\.ufo'.*cannot tell how it moves"
    ):
        extend(tmp_path, "v1.0-hand", workers=1)
    assert main(["extend", "--dataroot", str(tmp_path), "--version", "v1.0-hand", "--workers", "1"]) == 2
    assert not (tmp_path / "v1.0-hand-permanence").exists()


def test_terminal_gap_is_extrapolated_for_at_most_six_seconds(tmp_path: Path) -> None:
    build_version(tmp_path, {"s0": (30, [car(moving(range(4)))]), "s1": (4, [])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    ext_ = [a for a in anns if a["provenance"] == "extrapolated"]
    assert len(ext_) == 12  # 6 s at 2 Hz, although the scene goes on
    assert max(a["unobs_duration"] for a in ext_) == 6.0
    xs = sorted(a["translation"][0] for a in ext_)
    assert np.allclose(xs, 7.5 + 2.5 * np.arange(1, 13), atol=0.5)  # about constant velocity


def test_empty_scene_and_never_observed_actor(tmp_path: Path) -> None:
    hidden = car({k: (1.0, 1.0, 0.0, 0) for k in (2, 3)}, "vehicle.parked")  # zero-point only
    build_version(tmp_path, {"empty": (6, []), "hidden": (8, [hidden])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    assert [a["provenance"] for a in anns[:2]] == ["zero-point", "zero-point"]
    assert all(a["unobs_duration"] == 0.0 for a in anns if a["provenance"] == "zero-point")
    # a parked car never observed is still carried on through its terminal gap, stationary
    assert all(a["translation"][:2] == [1.0, 1.0] for a in anns)


def test_one_actor_seen_once_while_moving_is_not_extrapolated(tmp_path: Path) -> None:
    build_version(tmp_path, {"s0": (8, [car({3: (0.0, 0.0, 0.0, 5)})]), "s1": (3, [])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    assert [a["provenance"] for a in anns] == ["observable"]


def test_speed_spike_is_not_interpolated(tmp_path: Path) -> None:
    states = {0: (0.0, 0.0, 0.0, 5), 1: (0.5, 0.0, 0.0, 5), 4: (200.0, 0.0, 0.0, 5), 5: (200.5, 0.0, 0.0, 5)}
    build_version(tmp_path, {"s0": (6, [car(states)]), "s1": (3, [])})
    out = extend(tmp_path, "v1.0-hand", workers=1)
    anns = json.loads((out / "sample_annotation.json").read_text())
    assert not any(a["provenance"] == "interpolated" for a in anns)


# ------------------------------------------------------------------------------------------ bad input


def _corrupt(path: Path, fn) -> None:
    recs = json.loads(path.read_text())
    fn(recs)
    path.write_text(json.dumps(recs))


@pytest.mark.parametrize(
    "table, fn, expect",
    [
        ("sample_annotation", lambda r: r[1].__setitem__("prev", "f" * 32), "field=prev"),
        ("sample_annotation", lambda r: r[0].__setitem__("rotation", [1.0, 0.5, 0.0, 0.0]), "field=rotation"),
        (
            "sample_annotation",
            lambda r: r[0]["translation"].__setitem__(0, float("nan")),
            "field=translation",
        ),
    ],
)
def test_bad_input_is_a_one_line_error_and_writes_nothing(tmp_path: Path, capsys, table, fn, expect) -> None:
    build_version(tmp_path, {"s0": (6, [car(moving(range(6)))]), "s1": (3, [])})
    _corrupt(tmp_path / "v1.0-hand" / f"{table}.json", fn)
    code = main(["extend", "--dataroot", str(tmp_path), "--version", "v1.0-hand"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and expect in err and "\n" not in err and "sample_annotation" in err
    assert not (tmp_path / "v1.0-hand-permanence").exists()


def test_missing_table_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    build_version(tmp_path, {"s0": (6, [car(moving(range(6)))]), "s1": (3, [])})
    (tmp_path / "v1.0-hand" / "instance.json").unlink()
    assert main(["extend", "--dataroot", str(tmp_path), "--version", "v1.0-hand"]) == 2
    err = capsys.readouterr().err.strip()
    assert "instance.json" in err and "\n" not in err
    assert not (tmp_path / "v1.0-hand-permanence").exists()


def test_permanence_version_is_not_extended_again(tmp_path: Path) -> None:
    with pytest.raises(ext.ExtensionError, match="already a permanence version"):
        extend(tmp_path, "v1.0-hand-permanence")


def test_prior_is_trained_once_and_reused(tmp_path: Path) -> None:
    actors = [car(moving(range(12), v=4.0 + a)) for a in range(6)]
    build_version(tmp_path, {"s0": (16, actors), "s1": (16, actors[:2])})
    logs: list[str] = []
    extend(tmp_path, "v1.0-hand", workers=1, log=logs.append)
    extend(tmp_path, "v1.0-hand", workers=1, log=logs.append)
    logs = [m for m in logs if m.startswith("forecasting prior")]
    assert logs[0].startswith("forecasting prior: trained") and logs[1].startswith(
        "forecasting prior: reused"
    )
    cache = tmp_path / ".beyondsight" / "forecast-prior-v1.0-hand.npz"
    assert cache.exists()
    # the same tokens with other positions (a root simulated again by other code) retrain it
    table = tmp_path / "v1.0-hand" / "sample_annotation.json"
    anns = json.loads(table.read_text())
    for a in anns:
        a["translation"][1] += 0.5
    table.write_text(json.dumps(anns))
    logs.clear()
    extend(tmp_path, "v1.0-hand", workers=1, log=logs.append)
    assert next(m for m in logs if m.startswith("forecasting prior")).startswith("forecasting prior: trained")
    # a truncated cache (a crash while copying, a full disk) is retrained, not a traceback
    cache.write_bytes(cache.read_bytes()[:100])
    logs.clear()
    extend(tmp_path, "v1.0-hand", workers=1, log=logs.append)
    assert next(m for m in logs if m.startswith("forecasting prior")).startswith("forecasting prior: trained")


def test_a_missing_map_expansion_is_warned_about_and_recorded(tmp_path: Path, sim_root: Path) -> None:
    build_version(tmp_path, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (4, [])})
    logs: list[str] = []
    out = extend(tmp_path, "v1.0-hand", workers=1, log=logs.append)
    assert any(m.startswith("warning: no map expansion") and "expansion/x.json" in m for m in logs)
    assert json.loads((out / "stats.json").read_text())["maps_missing"] == ["x"]
    # the simulator writes its own map json beside each raster: nothing is missing
    assert json.loads((sim_root / "v1.0-sim-permanence" / "stats.json").read_text())["maps_missing"] == []


def test_the_prior_cache_is_keyed_by_the_training_data_not_only_its_tokens(
    sim_root: Path, tmp_path: Path
) -> None:
    """A re-simulated root keeps the simulator's deterministic tokens, and a map can change under
    the same tables: either must retrain the prior, not reuse a prior fitted on other data."""
    import copy
    import shutil
    from dataclasses import replace

    from beyondsight.nuscenes.reader import load_nuscenes, load_splits, load_tracks
    from beyondsight.permanence.prior_training import training_data_digest
    from beyondsight.permanence.scenes import scene_works

    nusc = load_nuscenes(sim_root, "v1.0-sim")
    works = scene_works(nusc, load_tracks(nusc), sim_root)
    train = set(load_splits(sim_root, "v1.0-sim")["train"])
    other = next(w for w in works if w.name not in train)
    base = training_data_digest(works, train)
    assert training_data_digest(works, train) == base  # stable
    assert training_data_digest(copy.deepcopy(works), train) == base
    # a training track moved by 1 cm, its tokens unchanged
    moved = copy.deepcopy(works)
    w = next(w for w in moved if w.name in train and w.tracks)
    w.tracks[0].translation[:, 0] += 0.01
    assert training_data_digest(moved, train) != base
    # a scene outside the training split changes nothing
    moved = copy.deepcopy(works)
    next(w for w in moved if w.name == other.name).tracks[0].translation[:, 0] += 1.0
    assert training_data_digest(moved, train) == base
    # the same tables with one map file edited
    spec = next(w.map_spec for w in works if w.name in train and w.map_spec is not None)
    shutil.copytree(sim_root / "maps", tmp_path / "maps")
    remapped = [replace(w, map_spec=(str(tmp_path), *w.map_spec[1:])) if w.map_spec else w for w in works]
    assert training_data_digest(remapped, train) == base  # the same bytes elsewhere: the same key
    sim_map = (tmp_path / spec[1]["filename"]).with_suffix(".json")
    sim_map.write_text(sim_map.read_text() + " ")
    assert training_data_digest(remapped, train) != base
