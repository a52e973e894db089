"""`predict._to_global`: the array conversion of decoded boxes to results.json records."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from beyondsight.core.classes import DETECTION_NAMES, TRACKING_NAMES
from beyondsight.train.predict import _to_global

#: box i of `_detections` has class i; this one is a pedestrian
PEDESTRIAN = DETECTION_NAMES.index("pedestrian")


def _reference_attribute(name: str, speed: float) -> str:
    """The nuScenes baselines' attribute rule, written out per class."""
    if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
        return "vehicle.moving" if speed > 0.5 else "vehicle.parked"
    if name == "pedestrian":
        return "pedestrian.moving" if speed > 0.3 else "pedestrian.standing"
    if name in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if speed > 0.5 else "cycle.without_rider"
    return ""


def _reference(frame, det: dict) -> list[dict]:
    """One box at a time, with scalar arithmetic: what `_to_global` must equal."""
    eyaw = 2.0 * np.arctan2(frame.ego_rotation[3], frame.ego_rotation[0])
    c, s = np.cos(eyaw), np.sin(eyaw)
    t = frame.ego_translation
    out = []
    for i in range(len(det["boxes"])):
        x, y, z, w, length, h, yaw, vx, vy = det["boxes"][i].double().tolist()
        name = DETECTION_NAMES[int(det["labels"][i])]
        rec = {
            "sample_token": frame.sample_token,
            "translation": [t[0] + c * x - s * y, t[1] + s * x + c * y, t[2] + z],
            "size": [max(w, 1e-3), max(length, 1e-3), max(h, 1e-3)],
            "rotation": [np.cos(0.5 * (yaw + eyaw)), 0.0, 0.0, np.sin(0.5 * (yaw + eyaw))],
            "velocity": [c * vx - s * vy, s * vx + c * vy],
            "detection_name": name,
            "detection_score": float(det["scores"][i]),
            "attribute_name": _reference_attribute(name, float(np.hypot(vx, vy))),
            "observability_score": float(det["observability"][i]),
        }
        track = int(det["track_ids"][i])
        if track >= 0:
            rec["tracking_id"] = f"{frame.scene}-{track}"
            if name in TRACKING_NAMES:
                rec["tracking_name"] = name
        traj = det["trajs"][i].double().numpy()
        gx = t[0] + c * traj[..., 0] - s * traj[..., 1]
        gy = t[1] + s * traj[..., 0] + c * traj[..., 1]
        rec["trajs"] = np.stack([gx, gy], -1).round(4).tolist()
        rec["traj_scores"] = [float(v) for v in det["traj_scores"][i]]
        out.append(rec)
    return out


def _detections(n: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    boxes = torch.randn(n, 9, generator=g) * torch.tensor([30, 30, 1, 1, 2, 1, 3, 0.4, 0.4])
    boxes[:3, 3] = 0.0  # a degenerate size is clamped to 1 mm
    if n > PEDESTRIAN:
        boxes[PEDESTRIAN, 7:9] = torch.tensor([0.25, 0.0])  # below the pedestrian threshold of 0.3 m/s
    return {
        "boxes": boxes,
        "scores": torch.rand(n, generator=g),
        "labels": torch.arange(n) % len(DETECTION_NAMES),
        "track_ids": torch.where(torch.rand(n, generator=g) < 0.3, -1, torch.arange(n) * 7),
        "observability": torch.rand(n, generator=g),
        "trajs": torch.randn(n, 6, 12, 2, generator=g) * 10,
        "traj_scores": torch.rand(n, 6, generator=g),
    }


def test_boxes_go_to_the_global_frame_as_the_per_box_conversion_does() -> None:
    frame = SimpleNamespace(ego_translation=[1200.5, -340.25, 0.4], ego_rotation=[0.8, 0.0, 0.0, 0.6],
                            sample_token="tok", scene="scene-0007")  # fmt: skip
    det = _detections(120)
    got, want = _to_global(frame, det), _reference(frame, det)
    assert [r.keys() for r in got] == [r.keys() for r in want]
    for g, w in zip(got, want, strict=True):
        rotation_got, rotation_want = g.pop("rotation"), w.pop("rotation")
        np.testing.assert_allclose(rotation_got, rotation_want, rtol=0, atol=1e-15)  # sin/cos: 1 ulp
        assert g == w
    assert {r["attribute_name"] for r in got} >= {
        "vehicle.parked",
        "vehicle.moving",
        "pedestrian.standing",
        "",
    }
    assert got[PEDESTRIAN]["attribute_name"] == "pedestrian.standing"
    assert got[0]["size"][0] == 1e-3


def test_a_model_without_observability_head_reports_no_observability_and_an_empty_sample_is_empty() -> None:
    frame = SimpleNamespace(ego_translation=[0.0, 0.0, 0.0], ego_rotation=[1.0, 0.0, 0.0, 0.0],
                            sample_token="tok", scene="s")  # fmt: skip
    det = _detections(5)
    assert all("observability_score" not in r for r in _to_global(frame, det, with_observability=False))
    empty = {k: v[:0] for k, v in det.items()}
    assert _to_global(frame, empty) == []
