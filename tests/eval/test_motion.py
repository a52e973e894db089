"""Motion metrics (minADE, minFDE, MR, EPA) on hand-built cases."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beyondsight.eval import EvalInputError, evaluate
from beyondsight.eval.motion import batch_trajectory_errors, trajectory_errors

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}
STEPS = np.arange(1, 13)[:, None]


def _future(x: float, y: float, v: tuple[float, float] = (2.0, 0.0)) -> np.ndarray:
    return np.array([x, y]) + 0.5 * STEPS * np.array(v)


def gt_box(x: float, y: float, name: str = "car", observable: bool = True, **kw: Any) -> dict[str, Any]:
    size = [0.7, 0.7, 1.7] if name == "pedestrian" else [1.8, 4.0, 1.5]
    b = {
        "instance_token": f"i{x}-{y}",
        "translation": [x, y, 1.0],
        "size": size,
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [2.0, 0.0],
        "detection_name": name,
        "attribute_name": "",
        "num_pts": 10 if observable else 0,
        "observable": observable,
        "unobs_duration": 0.0 if observable else 1.0,
        "future": _future(x, y).tolist(),
        "future_mask": [True] * 12,
    }
    b.update(kw)
    return b


def pred(
    b: dict[str, Any] | None = None,
    score: float = 0.9,
    offset: tuple[float, float] = (0.0, 0.0),
    at: tuple[float, float] | None = None,
    name: str = "car",
) -> dict[str, Any]:
    if b is not None:
        xy, fut, name = b["translation"][:2], np.array(b["future"], dtype=float), b["detection_name"]
    else:
        assert at is not None
        xy, fut = list(at), _future(*at)
    trajs = np.stack([fut + np.array(offset), fut + 10.0])  # mode 0 close, mode 1 far
    return {
        "translation": [xy[0], xy[1], 1.0],
        "size": [1.8, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [2.0, 0.0],
        "detection_name": name,
        "attribute_name": "",
        "detection_score": score,
        "trajs": trajs.tolist(),
        "traj_scores": [0.6, 0.4],
    }


def run(boxes: list[dict[str, Any]], preds: list[dict[str, Any]]) -> dict[str, Any]:
    gt = {
        "meta": {},
        "samples": {"s0": {"scene": "a", "timestamp": 0, "ego_translation": [0.0, 0.0, 0.0], "boxes": boxes}},
    }
    return evaluate(gt, {"meta": {}, "results": {"s0": preds}}, ZERO_TOL)["motion"]


def test_perfect_forecast_has_zero_error_and_epa_one() -> None:
    boxes = [gt_box(5, 0), gt_box(-10, 4), gt_box(3, 8, "pedestrian")]
    m = run(boxes, [pred(b) for b in boxes])
    for cls in ("car", "pedestrian"):
        r = m["all"][cls]
        assert r["minADE"] == 0 and r["minFDE"] == 0 and r["MR"] == 0
        assert r["EPA"] == pytest.approx(1.0)


def test_false_positive_lowers_epa_by_half_over_gt() -> None:
    boxes = [gt_box(5, 0), gt_box(-10, 4)]
    m = run(boxes, [*(pred(b) for b in boxes), pred(at=(20.0, 20.0), score=0.5)])
    assert m["all"]["car"]["num_fp"] == 1
    assert m["all"]["car"]["EPA"] == pytest.approx((2 - 0.5) / 2)


def test_predictions_below_score_threshold_are_dropped() -> None:
    boxes = [gt_box(5, 0), gt_box(-10, 4)]
    low = pred(boxes[1], score=0.19)
    m = run(boxes, [pred(boxes[0]), low, pred(at=(20.0, 20.0), score=0.1)])["all"]["car"]
    assert m["num_tp"] == 1 and m["num_fp"] == 0
    assert m["EPA"] == pytest.approx(0.5)


def test_errors_take_the_best_mode_and_miss_beyond_two_metres() -> None:
    b = gt_box(5, 0)
    m = run([b], [pred(b, offset=(1.0, 0.0))])["all"]["car"]
    assert m["minADE"] == pytest.approx(1.0) and m["minFDE"] == pytest.approx(1.0) and m["MR"] == 0
    assert m["EPA"] == pytest.approx(1.0)
    m = run([b], [pred(b, offset=(0.0, 3.0))])["all"]["car"]
    assert m["minFDE"] == pytest.approx(3.0) and m["MR"] == 1
    assert m["num_tp"] == 1 and m["EPA"] == 0


def test_errors_use_only_valid_future_steps() -> None:
    fut = np.zeros((3, 12, 2))
    truth = _future(0, 0)
    fut[:] = truth
    fut[0, 9:] += 5.0  # wrong only where the GT is invalid
    valid = np.array([True] * 9 + [False] * 3)
    ade, fde, mr = trajectory_errors(fut[:1], truth, valid)
    assert (ade, fde, mr) == (0.0, 0.0, 0.0)
    assert trajectory_errors(fut, truth, np.zeros(12, bool)) == (0.0, 0.0, 0.0)


def test_unobservable_box_counts_only_in_unobs_and_is_ignored_in_obs() -> None:
    seen, hidden = gt_box(5, 0), gt_box(-10, 4, observable=False)
    m = run([seen, hidden], [pred(seen), pred(hidden)])
    assert m["obs"]["car"]["num_gt"] == 1 and m["obs"]["car"]["num_fp"] == 0
    assert m["obs"]["car"]["EPA"] == pytest.approx(1.0)
    assert m["unobs"]["car"]["num_gt"] == 1 and m["unobs"]["car"]["num_fp"] == 0
    assert m["all"]["car"]["num_gt"] == 2


def test_second_prediction_on_an_observed_car_is_ignored_in_unobs_under_the_paper_rule() -> None:
    # unobs: the hidden car is found; the observed car has two forecasts. "any": both dropped, EPA 1;
    # "one-to-one": the second is a FP, EPA = (1 - 0.5 * 1) / 1 = 0.5
    seen, hidden = gt_box(5, 0), gt_box(-10, 4, observable=False)
    preds = [pred(seen, 0.95), pred(seen, 0.9, offset=(0.3, 0.0)), pred(hidden, 0.8)]
    gt = {
        "meta": {},
        "samples": {
            "s0": {"scene": "a", "timestamp": 0, "ego_translation": [0.0, 0.0, 0.0], "boxes": [seen, hidden]}
        },
    }
    res = {"meta": {}, "results": {"s0": preds}}
    paper = evaluate(gt, res, ZERO_TOL)["motion"]["unobs"]["car"]
    strict = evaluate(gt, res, ZERO_TOL, ignore_rule="one-to-one")["motion"]["unobs"]["car"]
    assert (paper["num_tp"], paper["num_fp"], paper["EPA"]) == (1, 0, 1.0)
    assert (strict["num_tp"], strict["num_fp"], strict["EPA"]) == (1, 1, 0.5)


def test_box_without_future_has_zero_error_as_in_sparsedrive() -> None:
    b = gt_box(5, 0, future_mask=[False] * 12)
    m = run([b], [pred(b, offset=(5.0, 0.0))])["all"]["car"]
    assert m["num_tp"] == 1 and m["minADE"] == 0 and m["EPA"] == pytest.approx(1.0)


def test_bicycles_count_to_the_car_range_and_ignore_bike_racks() -> None:
    far_bike = gt_box(45, 0, name="bicycle")  # beyond the bicycle detection range (40 m), within 50 m
    m = run([far_bike], [pred(far_bike)])["all"]["car"]
    assert m["num_gt"] == 1 and m["num_tp"] == 1


def test_vehicle_classes_match_across_the_car_group() -> None:
    b = gt_box(5, 0, name="truck")
    p = pred(b)
    p["detection_name"] = "bicycle"
    assert run([b], [p])["all"]["car"]["num_tp"] == 1


def test_no_true_positive_gives_null_errors() -> None:
    m = run([gt_box(5, 0)], [pred(at=(30.0, 30.0))])["all"]["car"]
    assert m["minADE"] is None and m["EPA"] == pytest.approx(-0.5)


@pytest.mark.parametrize("bad", [np.zeros((2, 6, 2)), np.zeros((12, 2)), np.full((1, 12, 2), np.nan)])
def test_wrong_trajectory_shape_is_an_input_error(bad: np.ndarray) -> None:
    b = gt_box(5, 0)
    p = pred(b)
    p["trajs"] = (
        [[[None if np.isnan(v) else v for v in r] for r in m] for m in bad.tolist()]
        if bad.ndim == 3
        else bad.tolist()
    )
    p.pop("traj_scores")
    with pytest.raises(EvalInputError, match="trajs"):
        run([b], [p])


def _reference_errors(trajs: np.ndarray, future: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    """SparseDrive's `prediction_metrics` on the valid steps, one forecast at a time."""
    if not valid.any():
        return 0.0, 0.0, 0.0
    dist = np.linalg.norm(trajs[:, valid] - future[valid][None], axis=2)
    return float(dist.mean(axis=1).min()), float(dist[:, -1].min()), float(dist.max(axis=1).min() > 2)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6))
def test_batch_errors_equal_one_at_a_time(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    trajs = [rng.normal(0, 3, (int(rng.integers(1, 7)), 12, 2)) for _ in range(m)]
    future = rng.normal(0, 3, (m, 12, 2))
    valid = rng.random((m, 12)) < rng.uniform(0, 1)
    future[~valid] = np.nan
    ade, fde, mr = batch_trajectory_errors(trajs, future, valid)
    for i in range(m):
        assert (ade[i], fde[i], mr[i]) == pytest.approx(_reference_errors(trajs[i], future[i], valid[i]))
