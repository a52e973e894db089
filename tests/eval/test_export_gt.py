"""export-gt on a small simulated permanence version, and its round trip through evaluate."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from beyondsight.cli import main
from beyondsight.core.ego import COMMAND_LEFT, COMMAND_RIGHT, COMMAND_STRAIGHT
from beyondsight.core.ego import driving_command as _command
from beyondsight.core.geometry import quaternion_to_yaw
from beyondsight.eval import evaluate, export_gt
from beyondsight.nuscenes.writer import write_version
from beyondsight.sim import SimConfig, simulate

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}
VERSION = "v1.0-sim-permanence"


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two simulated scenes of 14 keyframes, with permanence fields added by hand (provenance from
    the point count, unobs_duration 0 for observable boxes) and both scenes in ``val``."""
    root = tmp_path_factory.mktemp("export") / "root"
    v = simulate(root, scenes=2, config=SimConfig(n_keyframes=14), workers=1)
    tables = {
        p.stem: json.loads(p.read_text())
        for p in v.glob("*.json")
        if p.stem not in ("splits", "sim_truth", "sim_stats")
    }
    for r in tables["sample_annotation"]:
        n = r["num_lidar_pts"] + r["num_radar_pts"]
        r["provenance"] = "observable" if n > 0 else "zero-point"
        r["observable"] = n > 0
        r["unobs_duration"] = 0.0 if n > 0 else 1.5
        r["last_obs_speed"] = 0.0 if n > 0 else 2.0
        r["last_obs_accel"] = 0.0
    scenes = [s["name"] for s in tables["scene"]]
    write_version(root, VERSION, tables, extra={"splits.json": {"train": [], "val": scenes}})
    return root


@pytest.fixture(scope="module")
def gt(dataroot: Path) -> dict[str, Any]:
    return export_gt(dataroot, VERSION, "val")


def test_export_has_every_sample_and_the_box_fields(gt: dict[str, Any], dataroot: Path) -> None:
    samples = json.loads((dataroot / VERSION / "sample.json").read_text())
    assert set(gt["samples"]) == {s["token"] for s in samples}
    assert gt["meta"]["permanence"] is True
    fields = {
        "instance_token", "translation", "size", "rotation", "velocity", "detection_name", "attribute_name",
        "num_pts", "observable", "provenance", "unobs_duration", "last_obs_speed", "last_obs_accel",
        "future", "future_mask",
    }  # fmt: skip
    boxes = [b for s in gt["samples"].values() for b in s["boxes"]]
    assert boxes and all(set(b) == fields for b in boxes)
    assert any(not b["observable"] for b in boxes)
    for s in gt["samples"].values():
        assert {
            "scene",
            "timestamp",
            "ego_translation",
            "ego_rotation",
            "ego_future",
            "ego_future_mask",
        } <= set(s)
        assert s["command"] in (0, 1, 2)


def test_future_is_the_same_instance_at_the_next_keyframes(gt: dict[str, Any]) -> None:
    by_scene: dict[str, list[dict[str, Any]]] = {}
    for s in gt["samples"].values():
        by_scene.setdefault(s["scene"], []).append(s)
    for frames in by_scene.values():
        frames.sort(key=lambda s: s["timestamp"])
        pos = [{b["instance_token"]: b["translation"][:2] for b in s["boxes"]} for s in frames]
        for f, s in enumerate(frames):
            for b in s["boxes"]:
                for k in range(12):
                    later = pos[f + k + 1] if f + k + 1 < len(frames) else {}
                    assert b["future_mask"][k] == (b["instance_token"] in later)
                    if b["future_mask"][k]:
                        assert b["future"][k] == pytest.approx(later[b["instance_token"]])
                    else:
                        assert b["future"][k] == [None, None]


def test_ego_future_is_in_the_current_ego_frame(gt: dict[str, Any]) -> None:
    frames = sorted(
        (s for s in gt["samples"].values() if s["scene"] == "scene-0000"), key=lambda s: s["timestamp"]
    )
    a, b = frames[0], frames[1]
    yaw = float(quaternion_to_yaw(np.array(a["ego_rotation"])))
    d = np.array(b["ego_translation"][:2]) - np.array(a["ego_translation"][:2])
    local = [np.cos(yaw) * d[0] + np.sin(yaw) * d[1], -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]]
    assert a["ego_future"][0] == pytest.approx(local)
    assert frames[-1]["ego_future_mask"] == [False] * 6
    assert frames[-3]["ego_future_mask"] == [True, True] + [False] * 4


def test_command_rule_from_the_lateral_offset_at_three_seconds() -> None:
    mask = np.ones(6, dtype=bool)
    fut = np.zeros((6, 2))
    fut[-1] = [10.0, -2.5]
    assert _command(fut, mask) == COMMAND_RIGHT
    fut[-1] = [10.0, 2.0]
    assert _command(fut, mask) == COMMAND_LEFT
    fut[-1] = [10.0, 1.0]
    assert _command(fut, mask) == COMMAND_STRAIGHT
    assert _command(fut, np.zeros(6, dtype=bool)) == COMMAND_STRAIGHT


def test_gt_as_predictions_gives_ap_one_on_all_at_zero_tolerance(gt: dict[str, Any]) -> None:
    gt = json.loads(json.dumps(gt))  # the file round trip: NaN velocities are null
    res = {
        tok: [
            {
                **{k: b[k] for k in ("translation", "size", "rotation", "detection_name", "attribute_name")},
                "velocity": [0.0 if v is None else v for v in b["velocity"]],
                "detection_score": 0.5,
            }
            for b in s["boxes"]
        ]
        for tok, s in gt["samples"].items()
    }
    m = evaluate(gt, {"meta": {}, "results": res}, ZERO_TOL)
    det = m["detection"]["all"]
    present = [c for c, n in det["label_counts"].items() if n["num_gt"] > 0]
    assert present
    for c in present:
        assert det["mean_dist_aps"][c] == pytest.approx(1.0)
    assert det["mAP"] == pytest.approx(len(present) / 10)


def test_plain_version_exports_with_default_observability(dataroot: Path) -> None:
    anns = json.loads((dataroot / "v1.0-sim" / "sample_annotation.json").read_text())
    assert "provenance" not in anns[0]
    gt = export_gt(dataroot, "v1.0-sim", "train")  # the simulator's own split: both scenes in train
    assert gt["meta"]["permanence"] is False
    boxes = [b for s in gt["samples"].values() for b in s["boxes"]]
    assert all(b["observable"] == (b["num_pts"] > 0) for b in boxes)


def test_cli_export_gt_writes_the_file_and_rejects_an_unknown_split(
    dataroot: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "gt.json"
    assert (
        main(
            [
                "export-gt",
                "--dataroot",
                str(dataroot),
                "--version",
                VERSION,
                "--split",
                "val",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert set(json.loads(out.read_text())["samples"])
    assert (
        main(
            [
                "export-gt",
                "--dataroot",
                str(dataroot),
                "--version",
                VERSION,
                "--split",
                "nope",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope" in err


def _gt_as_results(gt: dict[str, Any]) -> dict[str, Any]:
    """Every GT box as a prediction, with its future as the forecast (invalid steps held) and the
    GT ego future as the plan."""
    res, plans = {}, {}
    for tok, s in gt["samples"].items():
        lst = []
        for b in s["boxes"]:
            fut, last = [], b["translation"][:2]
            for xy, ok in zip(b["future"], b["future_mask"], strict=True):
                last = xy if ok else last
                fut.append(last)
            lst.append(
                {
                    **{
                        k: b[k]
                        for k in ("translation", "size", "rotation", "detection_name", "attribute_name")
                    },
                    "velocity": [0.0 if v is None else v for v in b["velocity"]],
                    "detection_score": 0.5,
                    "tracking_id": b["instance_token"],
                    "trajs": [fut],
                    "traj_scores": [1.0],
                }
            )
        res[tok] = lst
        plans[tok] = [
            xy if ok else [0.0, 0.0] for xy, ok in zip(s["ego_future"], s["ego_future_mask"], strict=True)
        ]
    return {"meta": {}, "results": res, "plans": plans}


def test_extend_version_round_trips_through_evaluate(tmp_path: Path) -> None:
    """The permanence version of `beyondsight.permanence.extend` (its own data root)."""
    permanence = pytest.importorskip("beyondsight.permanence")
    v = simulate(tmp_path / "root", scenes=2, config=SimConfig(n_keyframes=14), workers=1)
    folder = permanence.extend(v.parent, v.name, workers=1)
    gt = json.loads(json.dumps(export_gt(v.parent, folder.name, "train")))
    assert gt["meta"]["permanence"] is True
    m = evaluate(gt, _gt_as_results(gt), ZERO_TOL)
    det = m["detection"]["all"]
    for c, n in det["label_counts"].items():
        if n["num_gt"]:
            assert det["mean_dist_aps"][c] == pytest.approx(1.0), c
    for cls in ("car", "pedestrian"):
        if m["motion"]["all"][cls]["num_gt"]:
            assert m["motion"]["all"][cls]["EPA"] == pytest.approx(1.0)
    assert m["planning"]["all"]["L2"]["avg"] == 0
    assert m["tracking"]["all"]["amota"] == pytest.approx(1.0)
    n_unobs = sum(m["detection"]["unobs"]["label_counts"][c]["num_gt"] for c in det["label_counts"])
    in_buckets = sum(b["num_gt"] for b in m["occlusion"].values())
    assert 0 < in_buckets <= n_unobs  # never-observed and > 6 s hidden boxes are in no bucket
