"""Detection metrics: subset `nuscenes` equals nuscenes-devkit; obs / unobs / all follow docs/design.md §4.

The reference is the devkit itself: `DetectionEval.evaluate` (accumulate, calc_ap, calc_tp,
DetectionMetrics) on `EvalBoxes` of `DetectionBox` built from the same gt.json / results.json dicts,
after the devkit's own `add_center_dist` and `filter_eval_boxes` (a stub stands in for the NuScenes
database: it only serves the sample, sample_data, ego_pose and bike-rack records those two read).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.eval.detection.evaluate import DetectionEval

from beyondsight.core.classes import ATTRIBUTE_NAMES, DETECTION_NAMES
from beyondsight.core.constants import PAPER_TOLERANCE
from beyondsight.eval.detection import TP_METRICS, evaluate_detection

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in PAPER_TOLERANCE}
THS = ("0.5", "1.0", "2.0", "4.0")


# --------------------------------------------------------------------------------------------------
# the devkit reference


class _StubNuScenes:
    """The records `add_center_dist` and `filter_eval_boxes` read, from a gt.json dict."""

    def __init__(self, gt: dict[str, Any]) -> None:
        self.t: dict[str, dict[str, Any]] = {
            "sample": {},
            "sample_data": {},
            "ego_pose": {},
            "sample_annotation": {},
        }
        for tok, rec in gt["samples"].items():
            anns = []
            for j, r in enumerate(rec.get("bike_racks", [])):
                at = f"rack-{tok}-{j}"
                anns.append(at)
                self.t["sample_annotation"][at] = {"category_name": "static_object.bicycle_rack", **r}
            self.t["sample"][tok] = {"token": tok, "data": {"LIDAR_TOP": "sd-" + tok}, "anns": anns}
            self.t["sample_data"]["sd-" + tok] = {"ego_pose_token": "ep-" + tok}
            self.t["ego_pose"]["ep-" + tok] = {"translation": rec["ego_translation"]}

    def get(self, table: str, token: str) -> dict[str, Any]:
        return self.t[table][token]


def devkit_metrics(gt: dict[str, Any], results: dict[str, Any], all_boxes: bool = False) -> dict[str, Any]:
    """The devkit's metrics; ``all_boxes``: every GT box counts (zero-point ones too)."""
    nusc = _StubNuScenes(gt)
    gtb = EvalBoxes()
    for tok, rec in gt["samples"].items():
        boxes = []
        for b in rec["boxes"]:
            n = b["num_pts"]
            boxes.append(
                DetectionBox(
                    sample_token=tok,
                    translation=tuple(b["translation"]),
                    size=tuple(b["size"]),
                    rotation=tuple(b["rotation"]),
                    velocity=tuple(b["velocity"]),
                    num_pts=max(n, 1) if all_boxes else n,
                    detection_name=b["detection_name"],
                    attribute_name=b["attribute_name"],
                )
            )
        gtb.add_boxes(tok, boxes)
    pred = EvalBoxes.deserialize(results["results"], DetectionBox)
    cfg = config_factory("detection_cvpr_2019")
    for boxes in (pred, gtb):
        add_center_dist(nusc, boxes)
        if boxes.all:  # the devkit's filter crashes on an EvalBoxes without any box
            filter_eval_boxes(nusc, boxes, cfg.class_range)
    ev = DetectionEval.__new__(DetectionEval)
    ev.cfg, ev.gt_boxes, ev.pred_boxes, ev.verbose = cfg, gtb, pred, False
    metrics, _ = ev.evaluate()
    return metrics.serialize()


def assert_equal_to_devkit(ours: dict[str, Any], ref: dict[str, Any], atol: float = 1e-9) -> None:
    def close(a: float, b: float, what: str) -> None:
        if math.isnan(b):
            assert math.isnan(a), what
        else:
            assert abs(a - b) <= atol, f"{what}: ours {a!r} devkit {b!r}"

    for c in DETECTION_NAMES:
        for th in THS:
            close(ours["label_aps"][c][th], ref["label_aps"][c][float(th)], f"AP {c} {th}")
        for m in TP_METRICS:
            close(ours["label_tp_errors"][c][m], ref["label_tp_errors"][c][m], f"{m} {c}")
    for m in TP_METRICS:
        close(ours["tp_errors"][m], ref["tp_errors"][m], m)
    close(ours["mAP"], ref["mean_ap"], "mAP")
    close(ours["NDS"], ref["nd_score"], "NDS")


# --------------------------------------------------------------------------------------------------
# random gt.json / results.json


def _quat(rng: np.random.Generator, n: int) -> np.ndarray:
    kind = rng.integers(0, 3)
    if kind == 0:  # yaw only
        yaw = rng.uniform(-np.pi, np.pi, n)
        return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    q = rng.normal(size=(n, 4))
    if kind == 1:
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def random_case(seed: int, n_samples: int, max_gt: int, max_pred: int, n_cls: int) -> tuple[dict, dict]:
    """A split with near-GT and random predictions, score ties, zero scores, NaN velocities,
    missing attributes, zero-point and unobservable boxes, boxes out of range, bike racks."""
    rng = np.random.default_rng(seed)
    classes = list(rng.choice(DETECTION_NAMES, size=n_cls, replace=False))
    tie_scores = rng.random() < 0.5
    samples: dict[str, Any] = {}
    results: dict[str, Any] = {}
    for s in range(n_samples):
        tok = f"s{seed}-{s}"
        ego = rng.uniform(-100, 100, 3)
        ng = int(rng.integers(0, max_gt + 1))
        np_ = int(rng.integers(0, max_pred + 1))
        radius = rng.choice([5.0, 20.0, 60.0])
        gxy = ego[:2] + rng.uniform(-radius, radius, (ng, 2))
        gcls = rng.choice(classes, ng)
        gq = _quat(rng, ng)
        boxes = []
        for i in range(ng):
            num_pts = int(rng.choice([0, 1, 5, 30], p=[0.25, 0.25, 0.25, 0.25]))
            t = 0.0 if num_pts > 0 else float(rng.choice([0.0, 0.5, 1.5, 3.0]))
            vel = [math.nan, math.nan] if rng.random() < 0.1 else list(rng.normal(0, 3, 2))
            attr = "" if rng.random() < 0.2 else str(rng.choice(ATTRIBUTE_NAMES))
            boxes.append(
                {
                    "instance_token": f"i{s}-{i}",
                    "translation": [float(gxy[i, 0]), float(gxy[i, 1]), float(rng.normal(1, 0.5))],
                    "size": list(rng.uniform(0.3, 5, 3)),
                    "rotation": list(gq[i]),
                    "velocity": vel,
                    "detection_name": str(gcls[i]),
                    "attribute_name": attr,
                    "num_pts": num_pts,
                    "observable": num_pts > 0,
                    "unobs_duration": t,
                    "last_obs_speed": float(rng.uniform(0, 10)),
                    "last_obs_accel": float(rng.normal(0, 2)),
                }
            )
        rec: dict[str, Any] = {"scene": "sc", "timestamp": s, "ego_translation": list(ego), "boxes": boxes}
        if rng.random() < 0.3 and ng:
            j = int(rng.integers(0, ng))
            rec["bike_racks"] = [
                {
                    "translation": boxes[j]["translation"],
                    "size": [3.0, 6.0, 3.0],
                    "rotation": list(_quat(rng, 1)[0] / np.linalg.norm(_quat(rng, 1)[0]) * 0 + [1, 0, 0, 0]),
                }
            ]
        samples[tok] = rec
        preds = []
        for _ in range(np_):
            if ng and rng.random() < 0.7:
                j = int(rng.integers(0, ng))
                base = np.array(boxes[j]["translation"])
                xy = base[:2] + rng.normal(0, rng.choice([0.1, 0.5, 1.5, 3.0]), 2)
                cls = boxes[j]["detection_name"] if rng.random() < 0.9 else str(rng.choice(classes))
                z = base[2]
            else:
                xy = ego[:2] + rng.uniform(-radius, radius, 2)
                cls = str(rng.choice(classes))
                z = 1.0
            score = float(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0])) if tie_scores else float(rng.random())
            vel = [math.nan, math.nan] if rng.random() < 0.1 else list(rng.normal(0, 3, 2))
            preds.append(
                {
                    "sample_token": tok,
                    "translation": [float(xy[0]), float(xy[1]), float(z)],
                    "size": list(rng.uniform(0.3, 5, 3)),
                    "rotation": list(_quat(rng, 1)[0]),
                    "velocity": vel,
                    "detection_name": cls,
                    "detection_score": score,
                    "attribute_name": "" if rng.random() < 0.2 else str(rng.choice(ATTRIBUTE_NAMES)),
                }
            )
        results[tok] = preds
    # the devkit breaks score ties by file order: shuffle the sample order of results
    keys = list(results)
    rng.shuffle(keys)
    return {"meta": {}, "samples": samples}, {"meta": {}, "results": {k: results[k] for k in keys}}


# --------------------------------------------------------------------------------------------------
# subset `nuscenes` (and `all` without tolerance) equals the devkit


@settings(max_examples=60, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n_samples=st.integers(1, 8),
    max_gt=st.integers(0, 15),
    max_pred=st.integers(0, 20),
    n_cls=st.integers(1, 10),
)
def test_nuscenes_and_all_equal_devkit_on_random_splits(
    seed: int, n_samples: int, max_gt: int, max_pred: int, n_cls: int
) -> None:
    gt, res = random_case(seed, n_samples, max_gt, max_pred, n_cls)
    ours = evaluate_detection(gt, res, tolerance=ZERO_TOL, subsets=("nuscenes", "all"))
    assert_equal_to_devkit(ours["nuscenes"], devkit_metrics(gt, res), atol=0.0)
    assert_equal_to_devkit(ours["all"], devkit_metrics(gt, res, all_boxes=True), atol=0.0)


def _box(x: float, y: float, cls: str = "car", **kw: Any) -> dict[str, Any]:
    b = {
        "translation": [x, y, 0.0],
        "size": [2.0, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": cls,
        "attribute_name": "vehicle.moving" if cls in ("car", "truck", "bus") else "",
        "num_pts": 10,
        "observable": True,
        "unobs_duration": 0.0,
        "last_obs_speed": 0.0,
        "last_obs_accel": 0.0,
    }
    b.update(kw)
    return b


def _pred(x: float, y: float, score: float, cls: str = "car", **kw: Any) -> dict[str, Any]:
    b = {
        "translation": [x, y, 0.0],
        "size": [2.0, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": cls,
        "detection_score": score,
        "attribute_name": "vehicle.moving",
    }
    b.update(kw)
    return b


def _split(samples: dict[str, tuple[list, list]]) -> tuple[dict, dict]:
    gt = {"samples": {t: {"ego_translation": [0.0, 0.0, 0.0], "boxes": g} for t, (g, _) in samples.items()}}
    res = {"results": {t: [{"sample_token": t, **b} for b in p] for t, (_, p) in samples.items()}}
    return gt, res


def test_perfect_detection_ap_is_the_devkits_1_0000000000000004() -> None:
    gt, res = _split({"a": ([_box(10, 0), _box(20, 5)], [_pred(10, 0, 0.9), _pred(20, 5, 0.8)])})
    ours = evaluate_detection(gt, res, subsets=("nuscenes",))["nuscenes"]
    assert ours["label_aps"]["car"]["2.0"] == 1.0000000000000004
    assert_equal_to_devkit(ours, devkit_metrics(gt, res), atol=0.0)


def test_distance_and_score_ties_break_as_the_devkit() -> None:
    # two GT at the same place, GT equidistant from a prediction, identical scores across samples
    g1 = [_box(10, 0), _box(10, 0), _box(13, 4), _box(14, 3)]
    p1 = [_pred(10, 0, 0.5), _pred(10, 0, 0.5), _pred(10, 0, 0.5), _pred(10, 0, 0.5, size=[1.0, 1.0, 1.0])]
    g2 = [_box(5, 5)]
    p2 = [_pred(5.5, 5, 0.5), _pred(5, 5, 0.5, size=[3.0, 3.0, 3.0])]
    gt, res = _split({"a": (g1, p1), "b": (g2, p2)})
    ours = evaluate_detection(gt, res, subsets=("nuscenes",))["nuscenes"]
    assert_equal_to_devkit(ours, devkit_metrics(gt, res), atol=0.0)


def test_empty_submission_scores_zero_where_the_devkit_crashes() -> None:
    gt, res = _split({"a": ([_box(10, 0)], []), "b": ([], [])})
    ours = evaluate_detection(gt, res)
    for s in ("nuscenes", "obs", "unobs", "all"):
        assert ours[s]["mAP"] == 0.0
        assert ours[s]["tp_errors"]["trans_err"] == 1.0
        assert ours[s]["NDS"] == 0.0


def test_zero_scores_mean_recall_not_reached_as_in_the_devkit() -> None:
    gt, res = _split({"a": ([_box(10, 0), _box(20, 0)], [_pred(10, 0, 0.0), _pred(20.3, 0, 0.0)])})
    ours = evaluate_detection(gt, res, subsets=("nuscenes",))["nuscenes"]
    assert ours["label_tp_errors"]["car"]["trans_err"] == 1.0
    assert_equal_to_devkit(ours, devkit_metrics(gt, res), atol=0.0)


def test_range_and_bike_rack_filters_as_the_devkit() -> None:
    rack = {
        "translation": [10.0, 10.0, 0.0],
        "size": [2.0, 4.0, 2.0],
        "rotation": [0.92388, 0.0, 0.0, 0.382683],
    }
    g = [
        _box(10, 10, "bicycle"),
        _box(10.5, 10.5, "motorcycle"),
        _box(10, 10, "pedestrian"),
        _box(39.9, 0, "bicycle"),
    ]
    g += [_box(0, 40.0, "pedestrian"), _box(0, 49.99, "car"), _box(30, 0, "barrier")]
    p = [_pred(10, 10, 0.9, "bicycle"), _pred(10, 10, 0.8, "pedestrian"), _pred(39.9, 0.2, 0.7, "bicycle")]
    p += [_pred(0, 40.0, 0.6, "pedestrian"), _pred(0, 49.99, 0.5, "car"), _pred(30, 0, 0.4, "barrier")]
    gt, res = _split({"a": (g, p)})
    gt["samples"]["a"]["bike_racks"] = [rack]
    gt["samples"]["a"]["ego_translation"] = [0.0, 0.0, 5.0]
    ours = evaluate_detection(gt, res, tolerance=ZERO_TOL)
    assert ours["nuscenes"]["label_counts"]["bicycle"]["num_gt"] == 1  # in-rack one dropped
    assert ours["nuscenes"]["label_counts"]["pedestrian"]["num_gt"] == 1  # range is strict
    assert ours["nuscenes"]["label_counts"]["barrier"]["num_gt"] == 0
    assert_equal_to_devkit(ours["nuscenes"], devkit_metrics(gt, res), atol=0.0)


# --------------------------------------------------------------------------------------------------
# obs / unobs / all: the rule of docs/design.md §4 on hand-built cases


def _unobs(x: float, y: float, t: float = 0.0, v: float = 0.0, a: float = 0.0, cls: str = "car") -> dict:
    return _box(x, y, cls, num_pts=0, observable=False, unobs_duration=t, last_obs_speed=v, last_obs_accel=a)


def test_prediction_on_an_ignored_box_is_neither_tp_nor_fp() -> None:
    g = [_box(10, 0), _unobs(20, 0)]
    gt, res = _split({"a": (g, [_pred(10, 0, 0.9), _pred(20, 0, 0.8)])})
    out = evaluate_detection(gt, res)
    obs = out["obs"]["label_counts"]["car"]
    assert (obs["num_gt"], obs["num_tp"], obs["num_fp"], obs["num_ignored"]) == (1, 1, 0, 1)
    unobs = out["unobs"]["label_counts"]["car"]
    assert (unobs["num_gt"], unobs["num_tp"], unobs["num_fp"], unobs["num_ignored"]) == (1, 1, 0, 1)
    nus = out["nuscenes"]["label_counts"]["car"]
    assert (nus["num_gt"], nus["num_tp"], nus["num_fp"]) == (1, 1, 1)
    # dropping the prediction on the ignored box changes nothing
    gt2, res2 = _split({"a": (g, [_pred(10, 0, 0.9)])})
    assert evaluate_detection(gt2, res2)["obs"]["label_aps"] == out["obs"]["label_aps"]
    assert out["obs"]["label_aps"]["car"]["0.5"] == 1.0000000000000004
    all_ = out["all"]["label_counts"]["car"]
    assert (all_["num_gt"], all_["num_tp"], all_["num_fp"]) == (2, 2, 0)


def test_ignore_rule_any_drops_every_prediction_near_an_ignored_box() -> None:
    # two predictions on one observed actor (obs: on the unobservable one); the paper's rule drops
    # both, the one-to-one rule lets the second one be a false positive
    g = [_box(10, 0), _unobs(20, 0)]
    gt, res = _split({"a": (g, [_pred(20, 0, 0.9), _pred(20.1, 0, 0.8)])})
    paper = evaluate_detection(gt, res)["obs"]["label_counts"]["car"]
    assert (paper["num_tp"], paper["num_fp"], paper["num_ignored"]) == (0, 0, 2)
    strict = evaluate_detection(gt, res, ignore_rule="one-to-one")["obs"]["label_counts"]["car"]
    assert (strict["num_tp"], strict["num_fp"], strict["num_ignored"]) == (0, 1, 1)


def test_second_prediction_on_an_observed_actor_in_unobs() -> None:
    # unobs: one hidden car found at score 0.8; an observed car has two predictions, 0.95 and 0.9.
    # "any": both are dropped, so the list is [TP]: precision 1 at recall 1, AP = 0.9 / 0.9 = 1.
    # "one-to-one": the 0.9 one is a FP ranked first: prec = (0, 1/2) at rec = (0, 1), so the
    # interpolated precision is 0.5 r and AP = mean_{r=0.11..1}(max(0.5 r - 0.1, 0)) / 0.9
    # = (0.5 * 48.4 - 0.1 * 80) / 90 / 0.9 = 0.2 (r = 0.21 .. 1.00 contribute: sum r = 48.4).
    g = [_box(10, 0), _unobs(20, 0)]
    p = [_pred(10, 0, 0.95), _pred(10.05, 0, 0.9), _pred(20, 0, 0.8)]
    gt, res = _split({"a": (g, p)})
    paper = evaluate_detection(gt, res, subsets=("unobs",))["unobs"]
    strict = evaluate_detection(gt, res, subsets=("unobs",), ignore_rule="one-to-one")["unobs"]
    pc, sc = paper["label_counts"]["car"], strict["label_counts"]["car"]
    assert (pc["num_tp"], pc["num_fp"], pc["num_ignored"]) == (1, 0, 2)
    assert (sc["num_tp"], sc["num_fp"], sc["num_ignored"]) == (1, 1, 1)
    for th in THS:
        assert paper["label_aps"]["car"][th] == pytest.approx(1.0)
        assert strict["label_aps"]["car"][th] == pytest.approx(0.2)


def test_one_ignore_box_absorbs_two_predictions_within_the_fixed_threshold() -> None:
    # obs: the hidden box at x = 20 absorbs predictions at 0.3 m and 0.8 m under "any" at the
    # thresholds they are within (0.3 m: all four; 0.8 m: 1, 2, 4 m); at 0.5 m the second one is
    # a FP. Under "one-to-one" the second is a FP at every threshold.
    g = [_box(10, 0), _unobs(20, 0)]
    gt, res = _split({"a": (g, [_pred(10, 0, 0.7), _pred(20.3, 0, 0.9), _pred(20.8, 0, 0.85)])})
    paper = evaluate_detection(gt, res, subsets=("obs",))["obs"]
    strict = evaluate_detection(gt, res, subsets=("obs",), ignore_rule="one-to-one")["obs"]
    pc, sc = paper["label_counts"]["car"], strict["label_counts"]["car"]  # counts at 2 m
    assert (pc["num_tp"], pc["num_fp"], pc["num_ignored"]) == (1, 0, 2)
    assert (sc["num_tp"], sc["num_fp"], sc["num_ignored"]) == (1, 1, 1)
    # at 0.5 m "any" has one FP (score 0.85) before the TP: AP 0.2 as in the case above
    assert paper["label_aps"]["car"]["0.5"] == pytest.approx(0.2)
    for th in ("1.0", "2.0", "4.0"):
        assert paper["label_aps"]["car"][th] == pytest.approx(1.0)
        assert strict["label_aps"]["car"][th] == pytest.approx(0.2)


def test_the_nearest_free_box_decides_not_a_farther_one_with_more_tolerance() -> None:
    # unobs, d_th = 1 m. Box A (hidden 0.5 s, standing: tol = 0.0568 * 0.5 = 0.0284 m) at 1.5 m
    # from the prediction; box B (hidden 2 s at 5 m/s: tol = 2.0756 m) at 2.5 m. "any": A is the
    # nearest and 1.5 >= 1.0284, so no TP (and no I box is near): a FP. "one-to-one" tries B too:
    # 2.5 < 3.0756, a TP. At d_th = 2 m A is within 2.0284 m: a TP under both rules.
    g = [_unobs(11.5, 0, t=0.5), _unobs(7.5, 0, t=2.0, v=5.0)]
    gt, res = _split({"a": (g, [_pred(10, 0, 0.9)])})
    paper = evaluate_detection(gt, res, subsets=("unobs",))["unobs"]["label_aps"]["car"]
    strict = evaluate_detection(gt, res, subsets=("unobs",), ignore_rule="one-to-one")["unobs"]
    strict_aps = strict["label_aps"]["car"]
    # one TP of two boxes: recall 0.5 at precision 1, AP = mean over r = 0.11..1 of (r <= 0.5) * 0.9
    # / 0.9 = 40 / 90
    assert paper["1.0"] == 0.0 and strict_aps["1.0"] == pytest.approx(40 / 90)
    assert paper["2.0"] == pytest.approx(40 / 90) and strict_aps["2.0"] == pytest.approx(40 / 90)


def test_tolerance_matches_only_when_on() -> None:
    # vehicle: tol = 0.0568 t + 0.1962 v t + 0.2133 a t^2 = 2.0756 m for t = 2, v = 5, a = 0
    g = [_unobs(20, 0, t=2.0, v=5.0)]
    gt, res = _split({"a": (g, [_pred(22.5, 0, 0.9)])})
    for rule, subsets in (("any", ("unobs",)), ("one-to-one", ("unobs", "all"))):
        on = evaluate_detection(gt, res, subsets=subsets, ignore_rule=rule)
        off = evaluate_detection(gt, res, tolerance=ZERO_TOL, subsets=subsets, ignore_rule=rule)
        for s in subsets:
            assert on[s]["label_counts"]["car"]["num_tp"] == 1
            assert off[s]["label_counts"]["car"]["num_tp"] == 0
            assert on[s]["label_aps"]["car"]["0.5"] > 0.99
            assert off[s]["label_aps"]["car"]["2.0"] == 0.0
            assert off[s]["label_aps"]["car"]["4.0"] > 0.99
            assert on[s]["label_tp_errors"]["car"]["trans_err"] == pytest.approx(2.5)


def test_all_is_the_plain_devkit_metric_without_tolerance() -> None:
    g = [_unobs(20, 0, t=2.0, v=5.0)]
    gt, res = _split({"a": (g, [_pred(22.5, 0, 0.9)])})
    all_ = evaluate_detection(gt, res, subsets=("all",))["all"]
    assert all_["label_counts"]["car"]["num_tp"] == 0
    assert all_["label_aps"]["car"]["4.0"] > 0.99 and all_["label_aps"]["car"]["2.0"] == 0.0


def test_tolerance_applies_to_ignored_boxes_only_one_to_one() -> None:
    g = [_box(10, 0), _unobs(20, 0, t=2.0, v=5.0)]
    gt, res = _split({"a": (g, [_pred(10, 0, 0.9), _pred(22.5, 0, 0.8)])})
    kw = {"subsets": ("obs",), "ignore_rule": "one-to-one"}
    on = evaluate_detection(gt, res, **kw)["obs"]["label_counts"]["car"]
    off = evaluate_detection(gt, res, tolerance=ZERO_TOL, **kw)["obs"]["label_counts"]["car"]
    assert (on["num_tp"], on["num_fp"], on["num_ignored"]) == (1, 0, 1)
    assert (off["num_tp"], off["num_fp"], off["num_ignored"]) == (1, 1, 0)
    # the paper's rule: I is matched within the fixed d_th, 2.5 m is beyond 2 m
    paper = evaluate_detection(gt, res, subsets=("obs",))["obs"]["label_counts"]["car"]
    assert (paper["num_tp"], paper["num_fp"], paper["num_ignored"]) == (1, 1, 0)


def test_unknown_ignore_rule_is_a_one_line_error() -> None:
    from beyondsight.eval.inputs import EvalInputError

    gt, res = _split({"a": ([_box(10, 0)], [_pred(10, 0, 0.9)])})
    with pytest.raises(EvalInputError, match="unknown ignore rule 'some'"):
        evaluate_detection(gt, res, ignore_rule="some")


def test_static_classes_get_no_tolerance() -> None:
    g = [_unobs(10, 0, t=3.0, v=5.0, a=2.0, cls="traffic_cone")]
    gt, res = _split({"a": (g, [_pred(10.7, 0, 0.9, "traffic_cone")])})
    unobs = evaluate_detection(gt, res, subsets=("unobs",))["unobs"]
    assert unobs["label_counts"]["traffic_cone"]["num_tp"] == 1
    assert unobs["label_aps"]["traffic_cone"]["0.5"] == 0.0
    assert math.isnan(unobs["label_tp_errors"]["traffic_cone"]["orient_err"])


def test_target_match_comes_before_ignore_match() -> None:
    # the prediction lies within d_th of both; G wins, so it is a TP and the I box stays free
    g = [_box(10, 0), _unobs(10.2, 0)]
    gt, res = _split({"a": (g, [_pred(10.1, 0, 0.9)])})
    obs = evaluate_detection(gt, res, subsets=("obs",))["obs"]["label_counts"]["car"]
    assert (obs["num_tp"], obs["num_fp"], obs["num_ignored"]) == (1, 0, 0)


def test_metrics_shape_follows_design_3_5() -> None:
    gt, res = _split({"a": ([_box(10, 0)], [_pred(10, 0, 0.9)])})
    out = evaluate_detection(gt, res)
    assert list(out) == ["nuscenes", "obs", "unobs", "all"]
    for s in out.values():
        assert {"mAP", "NDS", "tp_errors", "label_aps", "label_tp_errors"} <= set(s)
        assert list(s["label_aps"]) == list(DETECTION_NAMES)
        assert all(list(v) == list(THS) for v in s["label_aps"].values())
        assert list(s["tp_errors"]) == list(TP_METRICS)
    with pytest.raises(ValueError, match="unknown detection subset"):
        evaluate_detection(gt, res, subsets=("bogus",))


# --------------------------------------------------------------------------------------------------
# obs / unobs / all with tolerance on random splits, against a literal reading of docs/design.md §4 built
# from the devkit: a brute-force loop over the predictions in the devkit's order decides the G match
# and the ignore rule ("any": the nearest free box of G, if within its threshold, else dropped near
# any I box within d_th; "one-to-one": the nearest free box within its threshold, then the same one-
# to-one to I), and the devkit's own `accumulate` replays those matches for AP and the TP errors.


def _rule_reference(
    gt: dict, res: dict, subset: str, tolerance: dict | None, rule: str = "any"
) -> dict[str, Any]:
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
    from nuscenes.eval.detection.data_classes import DetectionMetrics

    from beyondsight.core.classes import TOLERANCE_GROUP

    coef = PAPER_TOLERANCE if tolerance is None else tolerance
    nusc = _StubNuScenes(gt)
    cfg = config_factory("detection_cvpr_2019")
    boxes = EvalBoxes()
    for tok, rec in gt["samples"].items():
        lst = []
        for b in rec["boxes"]:
            box = DetectionBox(
                sample_token=tok,
                translation=tuple(b["translation"]),
                size=tuple(b["size"]),
                rotation=tuple(b["rotation"]),
                velocity=tuple(b["velocity"]),
                num_pts=1,
                detection_name=b["detection_name"],
                attribute_name=b["attribute_name"],
            )
            al, be, ga = coef[TOLERANCE_GROUP[b["detection_name"]]]
            t = b["unobs_duration"]
            box.tol = (
                al * t + be * abs(b["last_obs_speed"]) * t + ga * abs(b["last_obs_accel"]) * t * t
                if t > 0
                else 0.0
            )
            box.observable = b["observable"]
            if rule == "any" and (subset == "all" or box.observable):  # tolerance on G_unobs only
                box.tol = 0.0
            lst.append(box)
        boxes.add_boxes(tok, lst)
    pred = EvalBoxes.deserialize(res["results"], DetectionBox)
    for eb in (pred, boxes):
        add_center_dist(nusc, eb)
        if eb.all:
            filter_eval_boxes(nusc, eb, cfg.class_range)
    in_g = {"obs": lambda b: b.observable, "unobs": lambda b: not b.observable, "all": lambda b: True}[subset]
    in_i = {"obs": lambda b: not b.observable, "unobs": lambda b: b.observable, "all": lambda b: False}[
        subset
    ]
    g_set, i_set = EvalBoxes(), EvalBoxes()
    for tok in boxes.sample_tokens:
        g_set.add_boxes(tok, [b for b in boxes[tok] if in_g(b)])
        i_set.add_boxes(tok, [b for b in boxes[tok] if in_i(b)])

    def nearest_free(p: Any, cands: list, taken: set, th: float) -> int | None:
        """one-to-one: the nearest free box within its threshold; any: the nearest free box, if it is
        within its threshold."""
        best, best_d = None, np.inf
        for j, b in enumerate(cands):
            if b.detection_name == p.detection_name and j not in taken:
                d = center_distance(b, p)
                if (rule == "any" or d < th + b.tol) and d < best_d:
                    best, best_d = j, d
        if best is not None and rule == "any" and not best_d < th + cands[best].tol:
            return None
        return best

    def near_any(p: Any, cands: list, th: float) -> bool:
        return any(b.detection_name == p.detection_name and center_distance(b, p) < th for b in cands)

    metrics = DetectionMetrics(cfg)
    md_tp = {}
    for th in cfg.dist_ths:
        kept = EvalBoxes()
        for c in cfg.class_names:
            plist = [b for b in pred.all if b.detection_name == c]
            order = [i for (_, i) in sorted((b.detection_score, i) for i, b in enumerate(plist))][::-1]
            taken_g: dict[str, set] = {t: set() for t in boxes.sample_tokens}
            taken_i: dict[str, set] = {t: set() for t in boxes.sample_tokens}
            for i in order:
                p = plist[i]
                p.match_box = None
                j = nearest_free(p, g_set[p.sample_token], taken_g[p.sample_token], th)
                if j is not None:
                    taken_g[p.sample_token].add(j)
                    p.match_box = g_set[p.sample_token][j]
                    continue
                if rule == "any":
                    p.ignored = near_any(p, i_set[p.sample_token], th)
                    continue
                j = nearest_free(p, i_set[p.sample_token], taken_i[p.sample_token], th)
                if j is not None:
                    taken_i[p.sample_token].add(j)
                    p.ignored = True
        for tok in pred.sample_tokens:
            kept.add_boxes(tok, [b for b in pred[tok] if not getattr(b, "ignored", False)])
        for b in pred.all:
            b.ignored = False

        def dist(g: Any, p: Any, th: float = th) -> float:
            d = center_distance(g, p)
            return d if d < th + g.tol else np.inf

        def dist_any(g: Any, p: Any) -> float:
            # per-box thresholds with "the nearest free box decides" cannot be one devkit distance;
            # the brute-force loop above decided, and the devkit's accumulate replays its matches
            # (0 for the chosen pair, inf otherwise) and computes AP and TP errors as always
            return 0.0 if p.match_box is g else np.inf

        for c in cfg.class_names:
            if rule == "any":
                md = accumulate(g_set, kept, c, dist_any, 1.0)
            else:
                md = accumulate(g_set, kept, c, dist, np.inf)
            metrics.add_label_ap(c, th, calc_ap(md, cfg.min_recall, cfg.min_precision))
            if th == cfg.dist_th_tp:
                md_tp[c] = md
    for c in cfg.class_names:
        for m in TP_METRICS:
            skip = (c == "traffic_cone" and m in ("attr_err", "vel_err", "orient_err")) or (
                c == "barrier" and m in ("attr_err", "vel_err")
            )
            metrics.add_label_tp(c, m, np.nan if skip else calc_tp(md_tp[c], cfg.min_recall, m))
    return metrics.serialize()


@settings(max_examples=25, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n_samples=st.integers(1, 6), n_cls=st.integers(1, 10))
def test_obs_unobs_all_follow_the_rule_on_random_splits(seed: int, n_samples: int, n_cls: int) -> None:
    gt, res = random_case(seed, n_samples, 12, 15, n_cls)
    for rule in ("any", "one-to-one"):
        ours = evaluate_detection(gt, res, subsets=("obs", "unobs", "all"), ignore_rule=rule)
        for s in ("obs", "unobs", "all"):
            assert_equal_to_devkit(ours[s], _rule_reference(gt, res, s, None, rule), atol=1e-9)


def test_larger_split_with_crowded_samples_equals_devkit() -> None:
    gt, res = random_case(12345, 12, 60, 120, 3)
    ours = evaluate_detection(gt, res, tolerance=ZERO_TOL, subsets=("nuscenes", "all"))
    assert_equal_to_devkit(ours["nuscenes"], devkit_metrics(gt, res), atol=0.0)
    assert_equal_to_devkit(ours["all"], devkit_metrics(gt, res, all_boxes=True), atol=0.0)
    for rule in ("any", "one-to-one"):
        ours_tol = evaluate_detection(gt, res, subsets=("obs", "unobs", "all"), ignore_rule=rule)
        for s in ("obs", "unobs", "all"):
            assert_equal_to_devkit(ours_tol[s], _rule_reference(gt, res, s, None, rule), atol=1e-9)
    # "all" under the paper's rule is the plain devkit metric on every box
    assert_equal_to_devkit(
        evaluate_detection(gt, res, subsets=("all",))["all"],
        devkit_metrics(gt, res, all_boxes=True),
        atol=0.0,
    )


def test_custom_subset_specs_reuse_the_same_machinery() -> None:
    from beyondsight.eval.detection import SubsetSpec, evaluate_subsets, subset_specs
    from beyondsight.eval.inputs import EvalInputError, load_gt, load_results

    gt, res = random_case(7, 4, 12, 15, 5)
    g = load_gt(gt)
    p = load_results(res, g)
    std = subset_specs(g)
    obs = g.boxes.observable
    custom = {"mine": SubsetSpec(obs.copy(), ~obs, std["obs"].tolerance)}
    assert evaluate_subsets(g, p, custom)["mine"] == evaluate_subsets(g, p, {"obs": std["obs"]})["obs"]
    with pytest.raises(EvalInputError, match="subset 'bad': field 'target'"):
        evaluate_subsets(g, p, {"bad": SubsetSpec(obs[:-1])})


def test_samples_without_predictions_and_classes_without_gt() -> None:
    gt, res = _split(
        {
            "a": ([_box(10, 0), _box(12, 0, "pedestrian")], []),
            "b": ([], [_pred(5, 5, 0.7, "truck")]),
            "c": ([_box(1, 1)], [_pred(1, 1, 0.9)]),
        }
    )
    ours = evaluate_detection(gt, res, subsets=("nuscenes",))["nuscenes"]
    assert ours["label_aps"]["truck"]["4.0"] == 0.0
    assert ours["label_tp_errors"]["bus"]["trans_err"] == 1.0
    assert_equal_to_devkit(ours, devkit_metrics(gt, res), atol=0.0)
