"""Planning metrics: the VAD L2 convention, both collision columns, the high-occlusion subset."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from beyondsight.eval import EvalInputError, evaluate
from beyondsight.eval.planning import ego_boxes

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}
N_FRAMES = 7  # only the first sample has a complete 3 s future
#: the GT ego path bends left, away from the straight plan
GT_PATH = np.array([[2.0 * k, 1.5 * k * k / 2] for k in range(N_FRAMES)])
STRAIGHT = np.array([[2.0 * k, 0.0] for k in range(1, 7)])


def _box(x: float, y: float, observable: bool = True, **kw: Any) -> dict[str, Any]:
    b = {
        "instance_token": f"box-{x}-{y}-{observable}",
        "translation": [x, y, 1.0],
        "size": [1.8, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": "car",
        "attribute_name": "",
        "num_pts": 5 if observable else 0,
        "observable": observable,
        "unobs_duration": 0.0 if observable else 2.0,
        "future": [[x, y]] * 12,
        "future_mask": [True] * 12,
    }
    b.update(kw)
    return b


def case(boxes_at: dict[int, list[dict[str, Any]]] | None = None) -> dict[str, Any]:
    samples = {}
    for k in range(N_FRAMES):
        fut = GT_PATH[k + 1 : k + 7] - GT_PATH[k]
        mask = [True] * len(fut) + [False] * (6 - len(fut))
        fut = np.vstack([fut, np.zeros((6 - len(fut), 2))])
        samples[f"f{k}"] = {
            "scene": "scene-a",
            "timestamp": 10_000_000 + 500_000 * k,
            "ego_translation": [*GT_PATH[k].tolist(), 0.0],
            "ego_rotation": [1.0, 0.0, 0.0, 0.0],
            "ego_future": fut.tolist(),
            "ego_future_mask": mask,
            "boxes": (boxes_at or {}).get(k, []),
        }
    return {"meta": {}, "samples": samples}


def results(gt: dict[str, Any], plan: np.ndarray) -> dict[str, Any]:
    return {
        "meta": {},
        "results": {t: [] for t in gt["samples"]},
        "plans": {t: plan.tolist() for t in gt["samples"]},
    }


def test_l2_at_t_averages_the_steps_up_to_t() -> None:
    gt = case()
    plan = np.array(gt["samples"]["f0"]["ego_future"]) + np.arange(1, 7)[:, None] * np.array([1.0, 0.0])
    p = evaluate(gt, results(gt, plan), ZERO_TOL)["planning"]["all"]
    assert p["num_samples"] == 1
    assert p["L2"] == pytest.approx({"1s": 1.5, "2s": 2.5, "3s": 3.5, "avg": 2.5})


def test_perfect_plan_has_zero_l2_and_no_collision() -> None:
    gt = case({2: [_box(4.5, 0.0)]})
    p = evaluate(gt, results(gt, np.array(gt["samples"]["f0"]["ego_future"])), ZERO_TOL)["planning"]["all"]
    assert p["L2"]["avg"] == 0
    assert p["collision_obs"]["avg"] == 0 and p["collision_all"]["avg"] == 0


def test_box_on_the_plan_at_one_second_is_a_collision() -> None:
    gt = case({2: [_box(4.5, 0.0)]})  # the frame 1 s ahead; the plan is at (4, 0) then
    p = evaluate(gt, results(gt, STRAIGHT), ZERO_TOL)["planning"]["all"]
    per_step = [0, 1, 0, 0, 0, 0]
    expect = {"1s": np.mean(per_step[:2]), "2s": np.mean(per_step[:4]), "3s": np.mean(per_step[:6])}
    expect["avg"] = np.mean(list(expect.values()))
    assert p["collision_obs"] == pytest.approx(expect)
    assert p["collision_all"] == pytest.approx(expect)


def test_unobservable_box_collides_only_in_the_all_column() -> None:
    gt = case({2: [_box(4.5, 0.0, observable=False)]})
    p = evaluate(gt, results(gt, STRAIGHT), ZERO_TOL)["planning"]["all"]
    assert p["collision_obs"]["1s"] == 0
    assert p["collision_all"]["1s"] == pytest.approx(0.5)


def test_box_in_another_frame_is_no_collision() -> None:
    gt = case({5: [_box(4.5, 0.0)]})  # 2.5 s ahead: the plan is at (10, 0) by then
    p = evaluate(gt, results(gt, STRAIGHT), ZERO_TOL)["planning"]["all"]
    assert p["collision_all"]["avg"] == 0


def test_collision_of_the_gt_trajectory_itself_does_not_count() -> None:
    gt = case({2: [_box(float(GT_PATH[2, 0]) + 0.5, float(GT_PATH[2, 1]))]})
    plan = np.array(gt["samples"]["f0"]["ego_future"])
    p = evaluate(gt, results(gt, plan), ZERO_TOL)["planning"]["all"]
    assert p["collision_all"]["avg"] == 0


def test_ego_box_heading_follows_the_trajectory_and_centre_is_shifted_forward() -> None:
    traj = np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 2.0], [1.0, 2.0], [2.0, 2.0], [3.0, 2.0]])
    b = ego_boxes(traj)
    assert b[:2, 6] == pytest.approx([np.pi / 2] * 2)  # central differences (p_0 the origin)
    assert b[2:, 6] == pytest.approx([0.0] * 4)
    assert b[0, :2] == pytest.approx([0.0, 1.5])
    assert b[0, 3:5] == pytest.approx([1.85, 4.084])
    standing = ego_boxes(np.array([[0.0, 0.1]] * 3 + [[0.0, 0.4]] * 3))
    assert standing[:, 6] == pytest.approx([0.0] * 6)


def test_high_occlusion_subset_keeps_samples_with_a_hidden_actor_near_the_ego_future() -> None:
    hidden = _box(6.0, 8.0, observable=False, velocity=[1.0, 0.0])
    far = _box(6.0, 40.0, observable=False, velocity=[1.0, 0.0])
    parked = _box(6.0, 5.0, observable=False, velocity=[0.0, 0.0], last_obs_speed=0.0)
    gt = case({0: [hidden]})
    m = evaluate(gt, results(gt, STRAIGHT), ZERO_TOL, subset="high-occlusion")["planning"]
    assert m["high-occlusion"]["num_samples"] == 1
    for other in (far, parked):
        gt = case({0: [other]})
        m = evaluate(gt, results(gt, STRAIGHT), ZERO_TOL, subset="high-occlusion")["planning"]
        assert m["high-occlusion"]["num_samples"] == 0
        assert m["high-occlusion"]["L2"]["avg"] is None


def test_missing_plan_or_wrong_shape_is_an_input_error() -> None:
    gt = case()
    res = results(gt, STRAIGHT)
    del res["plans"]["f3"]
    with pytest.raises(EvalInputError, match=r"f3.*plans"):
        evaluate(gt, res, ZERO_TOL)
    res = results(gt, STRAIGHT[:5])
    with pytest.raises(EvalInputError, match="plans"):
        evaluate(gt, res, ZERO_TOL)


def test_planning_is_skipped_without_plans() -> None:
    gt = case()
    m = evaluate(gt, {"meta": {}, "results": {t: [] for t in gt["samples"]}}, ZERO_TOL)
    assert "planning" not in m and "planning" in m["meta"]["skipped"]


def test_constant_velocity_plans_go_on_at_the_odometry_in_the_ego_frame() -> None:
    from beyondsight.eval.inputs import load_gt
    from beyondsight.eval.planning import constant_velocity_plans, evaluate_constant_velocity

    # heading +y in the world (yaw 90 deg) at 4 m/s; listed out of time order; a second scene's
    # only sample has no previous one and stands still
    north = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]
    samples = {}
    for k in (2, 0, 1):
        samples[f"a{k}"] = {
            "scene": "scene-a", "timestamp": 10_000_000 + 500_000 * k, "ego_translation": [5.0, 2.0 * k, 0.0],
            "ego_rotation": north, "ego_future": [[0.0, 0.0]] * 6, "boxes": [],
        }  # fmt: skip
    samples["b0"] = dict(samples["a0"], scene="scene-b")
    gt_raw = {"meta": {}, "samples": samples}
    g = load_gt(gt_raw, need=("timeline", "ego_futures"))
    plans = constant_velocity_plans(g)["plans"]
    expected = np.array([[2.0 * k, 0.0] for k in range(1, 7)])
    np.testing.assert_allclose(plans["a1"], expected, atol=1e-9)
    np.testing.assert_allclose(plans["a2"], expected, atol=1e-9)
    np.testing.assert_allclose(plans["a0"], np.zeros((6, 2)))
    np.testing.assert_allclose(plans["b0"], np.zeros((6, 2)))
    # the reference is a valid results file for the planning evaluation
    gt = case()
    cv = constant_velocity_plans(load_gt(gt, need=("timeline", "ego_futures")))
    p = evaluate(gt, {"meta": {}, "results": {t: [] for t in gt["samples"]}} | cv, ZERO_TOL)["planning"]
    assert p["all"]["num_samples"] == 1 and p["all"]["L2"]["avg"] > 0  # f0 is a scene start: stands
    assert evaluate_constant_velocity(gt) == p
