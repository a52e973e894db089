"""Tracking metrics: our database-free path equals the devkit's own `TrackingEval` path.

The reference loads the same dicts the devkit's way: `EvalBoxes.deserialize` of `TrackingBox`,
`add_center_dist`, `filter_eval_boxes`, `create_tracks` (a stub stands in for the NuScenes database,
serving the sample, scene, sample_data, ego_pose and bike-rack records these read) and then
`TrackingEval.evaluate`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes
from nuscenes.eval.tracking import loaders as devkit_loaders
from nuscenes.eval.tracking.data_classes import TrackingBox
from nuscenes.eval.tracking.evaluate import TrackingEval

from beyondsight.eval import evaluate
from beyondsight.eval.tracking import TRACKING_METRICS

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}
CLASSES = ("car", "pedestrian", "bicycle")


class _StubNuScenes:
    def __init__(self, gt: dict[str, Any]) -> None:
        self.t: dict[str, dict[str, Any]] = {
            k: {} for k in ("sample", "sample_data", "ego_pose", "sample_annotation", "scene")
        }
        by_scene: dict[str, list[str]] = {}
        for tok, rec in gt["samples"].items():
            by_scene.setdefault(rec["scene"], []).append(tok)
            self.t["sample"][tok] = {
                "token": tok,
                "timestamp": rec["timestamp"],
                "scene_token": rec["scene"],
                "data": {"LIDAR_TOP": "sd-" + tok},
                "anns": [],
            }
            self.t["sample_data"]["sd-" + tok] = {"ego_pose_token": "ep-" + tok}
            self.t["ego_pose"]["ep-" + tok] = {"translation": rec["ego_translation"]}
        for name, toks in by_scene.items():
            toks.sort(key=lambda t: gt["samples"][t]["timestamp"])
            for a, b in zip(toks, [*toks[1:], ""], strict=True):
                self.t["sample"][a]["next"] = b
            self.t["scene"][name] = {
                "name": name,
                "first_sample_token": toks[0],
                "last_sample_token": toks[-1],
            }

    def get(self, table: str, token: str) -> dict[str, Any]:
        return self.t[table][token]


def devkit_tracking(
    gt: dict[str, Any], results: dict[str, Any], monkeypatch: pytest.MonkeyPatch, all_boxes: bool
) -> dict[str, Any]:
    cfg = config_factory("tracking_nips_2019")
    nusc = _StubNuScenes(gt)
    monkeypatch.setattr(devkit_loaders, "get_scenes_of_split", lambda split_name, nusc: list(nusc.t["scene"]))
    gtb = EvalBoxes()
    for tok, rec in gt["samples"].items():
        gtb.add_boxes(
            tok,
            [
                TrackingBox(
                    sample_token=tok,
                    translation=tuple(b["translation"]),
                    size=tuple(b["size"]),
                    rotation=tuple(b["rotation"]),
                    velocity=tuple(b["velocity"]),
                    num_pts=max(b["num_pts"], 1) if all_boxes else b["num_pts"],
                    tracking_id=b["instance_token"],
                    tracking_name=b["detection_name"],
                )
                for b in rec["boxes"]
            ],
        )
    content = {
        tok: [
            {
                **b,
                "sample_token": tok,
                "tracking_name": b["detection_name"],
                "tracking_score": b["detection_score"],
            }
            for b in boxes
        ]
        for tok, boxes in results["results"].items()
    }
    pred = EvalBoxes.deserialize(content, TrackingBox)
    for boxes in (pred, gtb):
        add_center_dist(nusc, boxes)
        filter_eval_boxes(nusc, boxes, cfg.class_range)
    ev = TrackingEval.__new__(TrackingEval)
    ev.cfg, ev.verbose, ev.output_dir, ev.render_classes = cfg, False, None, None
    ev.tracks_gt = devkit_loaders.create_tracks(gtb, nusc, "val", gt=True)
    ev.tracks_pred = devkit_loaders.create_tracks(pred, nusc, "val", gt=False)
    metrics, _ = ev.evaluate()
    return metrics.serialize()


def tracking_case(
    seed: int, n_frames: int = 6, n_inst: int = 5, swap: bool = False, noise: float = 0.3
) -> tuple[dict, dict]:
    """Two scenes of linearly moving actors; predictions are noisy copies with dropped boxes, false
    positives, an optional id swap, zero-point GT boxes and a box out of range."""
    rng = np.random.default_rng(seed)
    samples: dict[str, Any] = {}
    results: dict[str, Any] = {}
    for sc in range(2):
        start = rng.uniform(-10, 10, (n_inst, 2))
        vel = rng.uniform(-3, 3, (n_inst, 2))
        cls = rng.choice(CLASSES, n_inst)
        for f in range(n_frames):
            tok = f"t{seed}-{sc}-{f}"
            ego = np.array([0.0, 0.0, 0.0])
            boxes, preds = [], []
            for i in range(n_inst):
                xy = start[i] + vel[i] * 0.5 * f
                if i == 0 and f == n_frames - 1:
                    xy = np.array([80.0, 0.0])  # out of range
                b = {
                    "instance_token": f"inst-{sc}-{i}",
                    "translation": [float(xy[0]), float(xy[1]), 1.0],
                    "size": [1.8, 4.0, 1.5],
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "velocity": [float(vel[i, 0]), float(vel[i, 1])],
                    "detection_name": str(cls[i]),
                    "attribute_name": "",
                    "num_pts": int(rng.integers(0, 3)),
                }
                boxes.append(b)
                if rng.random() < 0.15:
                    continue
                tid = f"trk-{sc}-{i}"
                if swap and i in (1, 2) and f >= n_frames // 2:
                    tid = f"trk-{sc}-{3 - i}"
                p = dict(b)
                del p["instance_token"], p["num_pts"]
                p["translation"] = [
                    float(xy[0] + rng.normal(0, noise)),
                    float(xy[1] + rng.normal(0, noise)),
                    1.0,
                ]
                p["detection_score"] = float(rng.uniform(0.1, 1.0))
                p["tracking_id"] = tid
                preds.append(p)
            if rng.random() < 0.5:
                preds.append(
                    {
                        "translation": [float(rng.uniform(-20, 20)), float(rng.uniform(-20, 20)), 1.0],
                        "size": [0.7, 0.7, 1.7],
                        "rotation": [1.0, 0.0, 0.0, 0.0],
                        "velocity": [0.0, 0.0],
                        "detection_name": "pedestrian",
                        "attribute_name": "",
                        "detection_score": float(rng.uniform(0.0, 0.5)),
                        "tracking_id": f"fp-{sc}-{f}",
                    }
                )
            samples[tok] = {
                "scene": f"scene-{sc}",
                "timestamp": 1_000_000 * sc * 100 + 500_000 * f,
                "ego_translation": ego.tolist(),
                "ego_rotation": [1.0, 0.0, 0.0, 0.0],
                "boxes": boxes,
            }
            results[tok] = preds
    return {"meta": {}, "samples": samples}, {"meta": {}, "results": results}


def _close(a: Any, b: Any, what: str) -> None:
    if b is None or (isinstance(b, float) and math.isnan(b)):
        assert a is None, f"{what}: ours {a!r} devkit {b!r}"
    else:
        assert a is not None and abs(a - b) <= 1e-9, f"{what}: ours {a!r} devkit {b!r}"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracking_equals_devkit_tracking_eval(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    gt, res = tracking_case(seed, swap=seed == 1)
    ours = evaluate(gt, res, ZERO_TOL)["tracking"]
    for subset, all_boxes in (("nuscenes", False), ("all", True)):
        ref = devkit_tracking(gt, res, monkeypatch, all_boxes)
        for m in TRACKING_METRICS:
            _close(ours[subset][m], ref[m], f"{subset} {m}")
        for m, per_class in ref["label_metrics"].items():
            for c, v in per_class.items():
                _close(ours[subset]["label_metrics"][m][c], v, f"{subset} {m} {c}")


def test_tracking_progress_counts_the_devkits_classes_and_changes_nothing(
    capsys: pytest.CaptureFixture,
) -> None:
    gt, res = tracking_case(5, n_frames=6, n_inst=3)
    quiet = evaluate(gt, res, ZERO_TOL)["tracking"]
    counted = evaluate(gt, res, ZERO_TOL, tracking_progress=True)["tracking"]
    assert counted == quiet
    err = capsys.readouterr().err
    assert "tracking" in err and "14/14" in err  # 7 classes x 2 subsets, in a log: one line at the end


def _perfect(gt: dict[str, Any]) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for tok, rec in gt["samples"].items():
        res[tok] = [
            {
                **{k: b[k] for k in ("translation", "size", "rotation", "velocity", "detection_name")},
                "attribute_name": "",
                "detection_score": 0.9,
                "tracking_id": b["instance_token"],
            }
            for b in rec["boxes"]
        ]
    return {"meta": {}, "results": res}


def test_perfect_tracker_has_amota_one_on_all() -> None:
    gt, _ = tracking_case(5)
    out = evaluate(gt, _perfect(gt), ZERO_TOL)["tracking"]["all"]
    assert out["amota"] == pytest.approx(1.0)
    assert out["ids"] == 0
    assert out["recall"] == pytest.approx(1.0)


def test_id_swap_counts_an_id_switch() -> None:
    gt, _ = tracking_case(5, n_frames=6, n_inst=3)
    res = _perfect(gt)
    for tok in sorted(res["results"], key=lambda t: gt["samples"][t]["timestamp"]):
        rec = gt["samples"][tok]
        if rec["scene"] == "scene-0" and rec["timestamp"] >= 3 * 500_000:
            for p in res["results"][tok]:
                p["tracking_id"] = {"inst-0-1": "inst-0-2", "inst-0-2": "inst-0-1"}.get(
                    p["tracking_id"], p["tracking_id"]
                )
    out = evaluate(gt, res, ZERO_TOL)["tracking"]["all"]
    assert out["ids"] >= 1
    assert out["amota"] < 1.0


def test_tracking_is_skipped_without_tracking_ids() -> None:
    gt, _ = tracking_case(5)
    res = _perfect(gt)
    for boxes in res["results"].values():
        for p in boxes:
            del p["tracking_id"]
    m = evaluate(gt, res, ZERO_TOL)
    assert "tracking" not in m
    assert "tracking" in m["meta"]["skipped"]
