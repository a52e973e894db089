"""gt.json / results.json loading: arrays as the devkit sees them, one-line errors for bad input."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import points_in_box
from pyquaternion import Quaternion

from beyondsight.core.constants import PAPER_TOLERANCE
from beyondsight.eval.box_geometry import devkit_yaw
from beyondsight.eval.filters import devkit_filter, in_bike_rack
from beyondsight.eval.inputs import EvalInputError, load_gt, load_results
from beyondsight.eval.tolerance_apply import box_tolerance, normalize_tolerance


def _gt_box(**kw: Any) -> dict[str, Any]:
    b = {
        "instance_token": "i0",
        "translation": [10.0, 2.0, 1.0],
        "size": [2.0, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [1.0, 0.0],
        "detection_name": "car",
        "attribute_name": "vehicle.moving",
        "num_pts": 3,
        "observable": True,
        "provenance": "observable",
        "unobs_duration": 0.0,
        "last_obs_speed": 0.0,
        "last_obs_accel": 0.0,
    }
    b.update(kw)
    return b


def _pred(**kw: Any) -> dict[str, Any]:
    b = {
        "sample_token": "s0",
        "translation": [10.0, 2.0, 1.0],
        "size": [2.0, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [1.0, 0.0],
        "detection_name": "car",
        "detection_score": 0.5,
        "attribute_name": "vehicle.moving",
    }
    b.update(kw)
    return b


def _split(n_gt: int = 2, n_pred: int = 3) -> tuple[dict, dict]:
    gt = {
        "meta": {},
        "samples": {
            "s0": {"ego_translation": [1.0, 1.0, 0.0], "boxes": [_gt_box() for _ in range(n_gt)]},
            "s1": {"ego_translation": [0.0, 0.0, 0.0], "boxes": []},
        },
    }
    res = {"meta": {}, "results": {"s1": [], "s0": [_pred() for _ in range(n_pred)]}}
    return gt, res


def test_arrays_follow_the_file_order_and_the_gt_sample_index() -> None:
    gt, res = _split()
    res["results"]["s1"] = [_pred(sample_token="s1", detection_score=0.9)]
    g = load_gt(gt)
    p = load_results(res, g)
    assert g.sample_tokens == ("s0", "s1")
    assert len(g.boxes) == 2 and len(p) == 4
    np.testing.assert_array_equal(p.sample, [1, 0, 0, 0])  # results order kept, GT sample index
    np.testing.assert_array_equal(p.index_in_sample, [0, 0, 1, 2])
    assert p.score[0] == 0.9
    assert g.boxes.attribute[0] == 5 and g.boxes.detection_class[0] == 0


def test_ego_distance_and_yaw_are_the_devkits_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    boxes = []
    q = rng.normal(size=(300, 4))
    q[:100] /= np.linalg.norm(q[:100], axis=1, keepdims=True)
    q[100] = [0.0, 0.0, 0.0, 1e-300]  # tiny, not zero: the devkit's normalisation path
    q[101] = [0.0, 0.0, 0.0, 1.0]
    xyz = rng.uniform(-300, 300, (300, 3))
    for i in range(300):
        boxes.append(_gt_box(translation=xyz[i].tolist(), rotation=q[i].tolist()))
    ego = [123.456, -78.9, 0.7]
    g = load_gt({"samples": {"s": {"ego_translation": ego, "boxes": boxes}}})
    ref_yaw = [quaternion_yaw(Quaternion(x)) for x in q]
    np.testing.assert_array_equal(g.boxes.yaw, ref_yaw)
    np.testing.assert_array_equal(devkit_yaw(q), ref_yaw)
    ref_dist = []
    for b in boxes:
        box = DetectionBox(translation=tuple(b["translation"]), size=(1, 1, 1), rotation=(1, 0, 0, 0))
        box.ego_translation = tuple(b["translation"][k] - ego[k] for k in range(3))
        ref_dist.append(box.ego_dist)
    np.testing.assert_array_equal(g.boxes.ego_dist, ref_dist)


@pytest.mark.parametrize(
    ("field", "value", "problem"),
    [
        ("rotation", [0.0, 0.0, 0.0, 0.0], "the zero quaternion is not a rotation"),
        ("translation", [True, 0.0, 0.0], "must be a list of 3 numbers"),
        ("provenance", "guessed", "must be one of extrapolated, interpolated, observable, zero-point"),
    ],
)
def test_silently_wrong_box_values_are_one_line_errors(field: str, value: object, problem: str) -> None:
    boxes = [_gt_box(), _gt_box()]
    boxes[1][field] = value
    with pytest.raises(EvalInputError, match=f"gt: sample 's' box 1: field '{field}': {problem}"):
        load_gt({"samples": {"s": {"ego_translation": [0.0, 0.0, 0.0], "boxes": boxes}}})


def test_a_driving_command_outside_0_1_2_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "gt.json"
    path.write_text(json.dumps({"samples": {"s": {"ego_translation": [0, 0, 0], "boxes": [], "command": 7}}}))
    with pytest.raises(
        EvalInputError, match=f"{path}: sample 's': field 'command': must be 0, 1 or 2, got 7"
    ):
        load_gt(path)


def test_bike_rack_rule_equals_the_devkits_points_in_box() -> None:
    rng = np.random.default_rng(3)
    racks = []
    for _ in range(4):
        q = rng.normal(size=4)
        racks.append(
            {
                "translation": rng.uniform(-3, 3, 3).tolist(),
                "size": rng.uniform(0.5, 4, 3).tolist(),
                "rotation": (q / np.linalg.norm(q)).tolist(),
            }
        )
    pts = rng.uniform(-4, 4, (400, 3))
    cls = rng.choice(["bicycle", "motorcycle", "pedestrian"], 400)
    boxes = [
        _gt_box(translation=pts[i].tolist(), detection_name=str(cls[i]), attribute_name="")
        for i in range(400)
    ]
    gt = {
        "samples": {
            "a": {"ego_translation": [0.0, 0.0, 0.0], "boxes": boxes, "bike_racks": racks},
            "b": {"ego_translation": [0.0, 0.0, 0.0], "boxes": boxes[:50]},
        }
    }
    g = load_gt(gt)
    got = in_bike_rack(g.boxes, g.bike_racks)
    expected = np.zeros(450, dtype=bool)
    for i in range(400):
        if cls[i] in ("bicycle", "motorcycle"):
            for r in racks:
                rb = Box(r["translation"], r["size"], Quaternion(r["rotation"]))
                expected[i] |= bool(points_in_box(rb, pts[i][:, None]).any())
    assert expected.sum() >= 8
    np.testing.assert_array_equal(got, expected)
    keep = devkit_filter(g.boxes, g.bike_racks)
    assert not keep[expected].any()


def test_paths_are_accepted(tmp_path: Path) -> None:
    gt, res = _split()
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "results.json").write_text(json.dumps(res))
    g = load_gt(tmp_path / "gt.json")
    assert len(load_results(str(tmp_path / "results.json"), g)) == 3
    with pytest.raises(EvalInputError, match="cannot read"):
        load_gt(tmp_path / "missing.json")


def test_nan_velocity_is_allowed_and_null_reads_as_nan() -> None:
    gt, res = _split()
    res["results"]["s0"][0]["velocity"] = [math.nan, math.nan]
    res["results"]["s0"][1]["velocity"] = [None, None]
    gt["samples"]["s0"]["boxes"][0]["velocity"] = [math.nan, 1.0]
    g = load_gt(gt)
    p = load_results(res, g)
    assert np.isnan(p.velocity[:2]).all() and np.isnan(g.boxes.velocity[0, 0])


def test_missing_permanence_fields_default_to_observable() -> None:
    gt, _ = _split()
    b = gt["samples"]["s0"]["boxes"][0]
    for k in ("observable", "unobs_duration", "last_obs_speed", "last_obs_accel", "attribute_name"):
        del b[k]
    b["num_pts"] = 0
    g = load_gt(gt)
    assert not g.boxes.observable[0] and g.boxes.observable[1]
    assert g.boxes.unobs_duration[0] == 0.0 and g.boxes.attribute[0] == -1


def _mutate_pred(i: int, **kw: Any) -> dict:
    _, res = _split()
    res["results"]["s0"][i].update(kw)
    return res


BAD_RESULTS = [
    ("unknown class", lambda: _mutate_pred(1, detection_name="tram"), "box 1: field 'detection_name'"),
    ("unknown attribute", lambda: _mutate_pred(2, attribute_name="flying"), "box 2: field 'attribute_name'"),
    (
        "nan translation",
        lambda: _mutate_pred(1, translation=[1.0, math.nan, 0.0]),
        "box 1: field 'translation'",
    ),
    (
        "inf translation",
        lambda: _mutate_pred(0, translation=[1.0, math.inf, 0.0]),
        "box 0: field 'translation'",
    ),
    ("inf velocity", lambda: _mutate_pred(2, velocity=[math.inf, 0.0]), "box 2: field 'velocity'"),
    ("nan rotation", lambda: _mutate_pred(1, rotation=[math.nan, 0, 0, 1]), "box 1: field 'rotation'"),
    ("zero size", lambda: _mutate_pred(1, size=[1.0, 0.0, 1.0]), "box 1: field 'size'"),
    ("negative size", lambda: _mutate_pred(2, size=[-1.0, 2.0, 1.0]), "box 2: field 'size'"),
    ("short size", lambda: _mutate_pred(2, size=[1.0, 2.0]), "box 2: field 'size'"),
    ("string in size", lambda: _mutate_pred(1, size=[1.0, "2", 1.0]), "box 1: field 'size'"),
    ("nan score", lambda: _mutate_pred(1, detection_score=math.nan), "box 1: field 'detection_score'"),
    ("string score", lambda: _mutate_pred(0, detection_score="high"), "box 0: field 'detection_score'"),
    ("bad traj shape", lambda: _mutate_pred(1, trajs=np.zeros((6, 11, 2)).tolist()), "box 1: field 'trajs'"),
    (
        "bad traj scores",
        lambda: _mutate_pred(2, trajs=np.zeros((6, 12, 2)).tolist(), traj_scores=[0.1] * 5),
        "box 2: field 'traj_scores'",
    ),
    (
        "nan traj",
        lambda: _mutate_pred(0, trajs=np.full((2, 12, 2), math.nan).tolist()),
        "box 0: field 'trajs'",
    ),
    ("sample token mismatch", lambda: _mutate_pred(1, sample_token="s1"), "box 1: field 'sample_token'"),
    (
        "nan observability",
        lambda: _mutate_pred(1, observability_score=math.nan),
        "field 'observability_score'",
    ),
]


@pytest.mark.parametrize(("name", "make", "where"), BAD_RESULTS, ids=[b[0] for b in BAD_RESULTS])
def test_bad_results_raise_one_line_naming_sample_box_and_field(name: str, make: Any, where: str) -> None:
    gt, _ = _split()
    with pytest.raises(EvalInputError) as e:
        load_results(make(), load_gt(gt))
    msg = str(e.value)
    assert "sample 's0'" in msg and where in msg, msg
    assert "\n" not in msg
    assert isinstance(e.value, ValueError)


def test_forecasts_are_read_unless_the_caller_scores_none() -> None:
    gt, res = _split()
    res["results"]["s0"][1].update(trajs=np.ones((6, 12, 2)).tolist(), traj_scores=[0.5] * 6)
    g = load_gt(gt)
    p = load_results(res, g)
    assert p.has_trajectories() and p.trajs[1].shape == (6, 12, 2)
    skipped = load_results(res, g, trajectories=False)
    assert not skipped.has_trajectories() and all(t is None for t in skipped.trajs)
    np.testing.assert_array_equal(skipped.score, p.score)
    res["results"]["s0"][1]["trajs"] = "not a forecast"  # not read, so not refused
    assert len(load_results(res, g, trajectories=False)) == len(p)


def test_missing_and_extra_samples_and_too_many_boxes() -> None:
    gt, res = _split()
    g = load_gt(gt)
    r = copy.deepcopy(res)
    del r["results"]["s1"]
    with pytest.raises(EvalInputError, match="sample 's1': field 'results': missing"):
        load_results(r, g)
    r = copy.deepcopy(res)
    r["results"]["s9"] = []
    with pytest.raises(EvalInputError, match=r"sample 's9'.*not a sample of the ground truth"):
        load_results(r, g)
    r = copy.deepcopy(res)
    r["results"]["s0"] = [_pred() for _ in range(501)]
    with pytest.raises(EvalInputError, match="sample 's0' box 500: field 'results': at most 500"):
        load_results(r, g)
    r["results"]["s0"] = r["results"]["s0"][:500]
    assert len(load_results(r, g)) == 500
    with pytest.raises(EvalInputError, match="field 'results'"):
        load_results({"meta": {}}, g)
    r = copy.deepcopy(res)
    del r["results"]["s0"][1]["size"]
    with pytest.raises(EvalInputError, match="sample 's0' box 1: field 'size': missing"):
        load_results(r, g)


BAD_GT = [
    ("unknown class", {"detection_name": "animal"}, "field 'detection_name'"),
    ("nan size", {"size": [1.0, math.nan, 1.0]}, "field 'size'"),
    ("zero size", {"size": [1.0, 0.0, 1.0]}, "field 'size'"),
    ("negative points", {"num_pts": -1}, "field 'num_pts'"),
    ("float points", {"num_pts": 1.5}, "field 'num_pts'"),
    ("negative duration", {"unobs_duration": -0.5}, "field 'unobs_duration'"),
    ("nan speed", {"last_obs_speed": math.nan}, "field 'last_obs_speed'"),
    ("string observable", {"observable": "yes"}, "field 'observable'"),
    ("inf velocity", {"velocity": [0.0, -math.inf]}, "field 'velocity'"),
]


@pytest.mark.parametrize(("name", "change", "where"), BAD_GT, ids=[b[0] for b in BAD_GT])
def test_bad_gt_raises_one_line_naming_sample_box_and_field(name: str, change: dict, where: str) -> None:
    gt, _ = _split()
    gt["samples"]["s0"]["boxes"][1].update(change)
    with pytest.raises(EvalInputError) as e:
        load_gt(gt)
    msg = str(e.value)
    assert "sample 's0' box 1" in msg and where in msg, msg
    assert "\n" not in msg


def test_bad_gt_sample_fields() -> None:
    gt, _ = _split()
    gt["samples"]["s1"]["ego_translation"] = [0.0, math.nan, 0.0]
    with pytest.raises(EvalInputError, match="sample 's1': field 'ego_translation'"):
        load_gt(gt)
    gt, _ = _split()
    gt["samples"]["s1"]["bike_racks"] = [
        {"translation": [0, 0, 0], "size": [1, 1, 1], "rotation": [0, 0, 0, 0]}
    ]
    with pytest.raises(EvalInputError, match="sample 's1' box 0: field 'rotation'"):
        load_gt(gt)
    with pytest.raises(EvalInputError, match="field 'samples'"):
        load_gt({"meta": {}})


def test_tolerance_formula_and_formats() -> None:
    cls = np.array([0, 5, 6, 8, 0])  # car, pedestrian, motorcycle, traffic_cone, car
    t = np.array([2.0, 1.0, 0.5, 3.0, 0.0])
    v = np.array([5.0, 1.0, -2.0, 4.0, 9.0])
    a = np.array([-1.0, 0.5, 1.0, 2.0, 9.0])
    tol = box_tolerance(cls, t, v, a)
    veh, ped, cyc = PAPER_TOLERANCE["vehicle"], PAPER_TOLERANCE["pedestrian"], PAPER_TOLERANCE["cyclist"]
    expected = [
        veh[0] * 2 + veh[1] * 5 * 2 + veh[2] * 1 * 4,
        ped[0] * 1 + ped[1] * 1 * 1 + ped[2] * 0.5 * 1,
        cyc[0] * 0.5 + cyc[1] * 2 * 0.5 + cyc[2] * 1 * 0.25,
        0.0,
        0.0,
    ]
    np.testing.assert_allclose(tol, expected, rtol=0, atol=1e-15)
    dict_form = {g: {"alpha": c[0], "beta": c[1], "gamma": c[2]} for g, c in PAPER_TOLERANCE.items()}
    assert normalize_tolerance({"coefficients": dict_form}) == normalize_tolerance(None)
    no_static = {g: c for g, c in PAPER_TOLERANCE.items() if g != "static"}
    assert normalize_tolerance(no_static)["static"] == (0.0, 0.0, 0.0)
    with pytest.raises(EvalInputError, match="group 'cyclist': missing"):
        normalize_tolerance({"vehicle": (0, 0, 0), "pedestrian": (0, 0, 0)})
    with pytest.raises(EvalInputError, match="group 'vehicle'"):
        normalize_tolerance({**PAPER_TOLERANCE, "vehicle": (0.1, -1.0, 0.0)})
    with pytest.raises(EvalInputError, match="group 'vehicle'"):
        normalize_tolerance({**PAPER_TOLERANCE, "vehicle": (0.1, 0.2)})
