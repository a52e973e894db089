"""Hungarian matching, focal and box losses, winner-takes-all motion and plan losses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from beyondsight.eval.json_fields import EvalInputError
from beyondsight.eval.tolerance_apply import box_tolerance
from beyondsight.model.anchors import encode_boxes
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import LossConfig
from beyondsight.model.losses import (
    Targets,
    detection_loss,
    focal_cost,
    hungarian,
    match,
    observability_loss,
    planning_loss,
    select_targets,
    sigmoid_focal,
    tolerance_slack,
    winner_takes_all,
)

CFG = LossConfig()


def test_hungarian_assignment_on_a_hand_built_cost() -> None:
    cost = torch.tensor([[1.0, 2.0, 9.0], [2.0, 9.0, 9.0], [9.0, 9.0, 3.0], [9.0, 9.0, 9.0]])
    rows, cols = hungarian(cost)
    # greedy would take (0, 0) first and pay 1 + 3 + 9; the optimum pays 2 + 2 + 3; query 3 stays unmatched
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 1), (1, 0), (2, 2)]
    assert hungarian(torch.zeros(5, 0))[0].numel() == 0


def test_focal_cost_prefers_confident_correct_class() -> None:
    logits = torch.tensor([[5.0, -5.0], [-5.0, 5.0]])
    c = focal_cost(logits, torch.tensor([0, 1]), 0.25, 2.0)
    assert c[0, 0] < c[1, 0] and c[1, 1] < c[0, 1]


def test_sigmoid_focal_matches_its_formula() -> None:
    x, t = torch.tensor([0.3, -1.2]), torch.tensor([1.0, 0.0])
    p = torch.sigmoid(x)
    ref = -0.25 * (1 - p[0]) ** 2 * torch.log(p[0]) - 0.75 * p[1] ** 2 * torch.log(1 - p[1])
    torch.testing.assert_close(sigmoid_focal(x, t, 0.25, 2.0), ref)


def _det(boxes: torch.Tensor, labels: torch.Tensor, n_extra: int = 3) -> tuple[DetOutput, Targets]:
    m = len(boxes)
    anchor = torch.cat([encode_boxes(boxes), torch.zeros(n_extra, 11)])[None]
    anchor[0, m:, :2] = 40.0
    cls = torch.full((1, m + n_extra, 10), -8.0)
    cls[0, torch.arange(m), labels] = 8.0
    quality = torch.full((1, m + n_extra, 2), 8.0)
    det = DetOutput(cls=cls, anchor=anchor, feature=torch.zeros(1, m + n_extra, 4), quality=quality)
    return det, Targets(
        boxes=boxes, labels=labels, observable=torch.ones(m, dtype=torch.bool), index=torch.arange(m)
    )


def test_matching_pairs_each_gt_with_its_own_prediction_and_perfect_boxes_cost_nothing() -> None:
    boxes = torch.tensor(
        [[5.0, 1.0, 0.0, 2.0, 4.0, 1.5, 0.2, 1.0, 0.0], [-3.0, 8.0, 0.0, 0.7, 0.7, 1.8, 1.0, 0.0, 0.0]]
    )
    det, tgt = _det(boxes, torch.tensor([0, 5]))
    det.anchor = det.anchor[:, [1, 0, 2, 3, 4]]
    det.cls = det.cls[:, [1, 0, 2, 3, 4]]
    ((qi, ti),) = match(det, [tgt], CFG)
    assert sorted(zip(ti.tolist(), qi.tolist(), strict=True)) == [(0, 1), (1, 0)]
    loss = detection_loss(det, [tgt], [(qi, ti)], CFG)
    assert loss["box"].item() < 1e-5
    assert loss["cls"].item() < 1e-3
    assert set(loss) == {"cls", "box", "cns", "yns"}


def test_box_loss_ignores_traffic_cone_yaw() -> None:
    boxes = torch.tensor([[5.0, 1.0, 0.0, 0.4, 0.4, 0.8, 0.0, 0.0, 0.0]])
    det, tgt = _det(boxes, torch.tensor([8]), n_extra=0)
    rotated = det.anchor.clone()
    rotated[0, 0, 6:8] = torch.tensor([math.sin(1.0), math.cos(1.0)])
    det.anchor = rotated
    loss = detection_loss(det, [tgt], [(torch.tensor([0]), torch.tensor([0]))], CFG)
    assert loss["box"].item() < 1e-6


def test_observable_targets_exclude_unobservable_and_far_gt() -> None:
    boxes = [
        torch.tensor(
            [[1.0, 0, 0, 1, 1, 1, 0, 0, 0], [2.0, 0, 0, 1, 1, 1, 0, 0, 0], [60.0, 0, 0, 1, 1, 1, 0, 0, 0]]
        )
    ]
    labels = [torch.tensor([0, 1, 2])]
    obs = [torch.tensor([True, False, True])]
    assert select_targets(boxes, labels, obs, True)[0].index.tolist() == [0]
    assert select_targets(boxes, labels, obs, False)[0].index.tolist() == [0, 1]


def test_observability_bce_uses_matched_queries_only() -> None:
    logits = torch.tensor([[10.0, -10.0, 0.0]])
    tgt = Targets(
        torch.zeros(2, 9), torch.zeros(2, dtype=torch.long), torch.tensor([True, False]), torch.arange(2)
    )
    loss = observability_loss(logits, [tgt], [(torch.tensor([0, 1]), torch.tensor([0, 1]))], 1.0)
    assert loss.item() < 1e-3


def test_winner_takes_all_regresses_the_nearest_mode_only() -> None:
    target = torch.stack([torch.linspace(1, 6, 6), torch.zeros(6)], -1)[None]
    near = target[:, None] + 0.1
    far = target[:, None] + 10.0
    pred = torch.cat([far, near], dim=1)
    scores = torch.zeros(1, 2)
    mask = torch.ones(1, 6, dtype=torch.bool)
    lc, lr = winner_takes_all(pred, target, mask, scores, 1.0, 1.0, CFG)
    torch.testing.assert_close(lr, torch.tensor(0.2))  # |0.1| on x and y, mean over 6 steps
    assert lc > 0
    lc2, _ = winner_takes_all(pred, target, mask, torch.tensor([[-5.0, 5.0]]), 1.0, 1.0, CFG)
    assert lc2 < lc


def test_winner_takes_all_cross_entropy_mode_loss() -> None:
    """``cls_loss="ce"``: softmax cross-entropy to the nearest mode (log 2 at equal scores)."""
    target = torch.stack([torch.linspace(1, 6, 6), torch.zeros(6)], -1)[None]
    pred = torch.cat([target[:, None] + 10.0, target[:, None] + 0.1], dim=1)
    mask = torch.ones(1, 6, dtype=torch.bool)
    lc, lr = winner_takes_all(pred, target, mask, torch.zeros(1, 2), 0.5, 1.0, CFG, cls_loss="ce")
    torch.testing.assert_close(lc, torch.tensor(0.5 * math.log(2.0)))
    torch.testing.assert_close(lr, torch.tensor(0.2))
    right, _ = winner_takes_all(pred, target, mask, torch.tensor([[-5.0, 5.0]]), 0.5, 1.0, CFG, cls_loss="ce")
    torch.testing.assert_close(right, 0.5 * torch.nn.functional.softplus(torch.tensor(-10.0)))


def test_plan_cls_loss_is_checked() -> None:
    with pytest.raises(ValueError, match="plan_cls_loss"):
        LossConfig(plan_cls_loss="softmax")  # type: ignore[arg-type]


def test_planning_loss_uses_the_command_modes() -> None:
    plan_reg = torch.zeros(1, 3, 2, 6, 2)
    plan_reg[0, 1, 0] = 5.0
    ego_future = torch.full((1, 6, 2), 5.0)
    loss = planning_loss(
        torch.zeros(1, 3, 2),
        plan_reg,
        torch.zeros(1, 6),
        torch.tensor([1]),
        ego_future,
        torch.ones(1, 6, dtype=torch.bool),
        torch.zeros(1, 6),
        CFG,
    )
    assert loss["plan_reg"].item() == 0.0 and loss["ego_status"].item() == 0.0


FITTED = {"vehicle": [0.0, 0.32, 0.39], "cyclist": [0.91, 0.18, 0.33], "pedestrian": [0.0, 0.001, 0.92]}


def test_tolerance_slack_equals_the_evaluations_box_tolerance() -> None:
    """The loss's slack is the evaluation's per-box tolerance (the reference, `box_tolerance`), per
    class and for observable boxes (t = 0) too."""
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 10, 64)
    state = np.abs(rng.normal(size=(64, 3))) * [2.0, 8.0, 1.5]
    state[::4, 0] = 0.0
    for table in (None, FITTED):
        coef = torch.tensor(LossConfig(hidden_centerness_tolerance=table).tolerance_coefficients())
        got = tolerance_slack(torch.tensor(state), torch.tensor(labels), coef)
        ref = box_tolerance(labels, state[:, 0], state[:, 1], state[:, 2], table)
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-12, atol=1e-12)
        assert (got[::4] == 0).all() and (got[1::4] > 0).any()


def test_hidden_centerness_target_forgives_the_error_within_the_tolerance() -> None:
    """Target ``exp(-max(0, |dxyz| - slack))``: a hidden box 3 m off with 2 m of slack is
    supervised like a box 1 m off, one 1 m off with 2 m of slack like a perfect box; no slack is
    the usual ``exp(-|dxyz|)``."""
    boxes = torch.tensor(
        [[5.0, 1.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0], [-8.0, 6.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]]
    )
    det, tgt = _det(boxes, torch.tensor([0, 0]), n_extra=0)
    det.anchor[0, 0, 0] += 3.0
    det.anchor[0, 1, 1] += 1.0
    det.quality = torch.zeros(1, 2, 2)  # sigmoid 0.5: the BCE tells the target apart
    m = [(torch.tensor([0, 1]), torch.tensor([0, 1]))]

    def bce(targets: list[float]) -> torch.Tensor:
        return F.binary_cross_entropy_with_logits(torch.zeros(2), torch.tensor(targets), reduction="sum") / 2

    plain = detection_loss(det, [tgt], m, CFG)["cns"]
    torch.testing.assert_close(plain, bce([math.exp(-3.0), math.exp(-1.0)]))
    tgt.slack = torch.tensor([2.0, 2.0])
    forgiven = detection_loss(det, [tgt], m, CFG)["cns"]
    torch.testing.assert_close(forgiven, bce([math.exp(-1.0), 1.0]))
    assert tgt.subset(torch.tensor([1])).slack.tolist() == [2.0]


def test_hidden_centerness_options_are_checked() -> None:
    with pytest.raises(ValueError, match="hidden_centerness"):
        LossConfig(hidden_centerness="tolerant")  # type: ignore[arg-type]
    with pytest.raises(EvalInputError, match="group 'cyclist'"):
        LossConfig(hidden_centerness_tolerance={"vehicle": [0, 0, 0]})
    with pytest.raises(EvalInputError, match=">= 0"):
        LossConfig(hidden_centerness_tolerance=dict(FITTED, vehicle=[0.1, -0.2, 0.0]))


def _focal_elements(x: torch.Tensor, t: torch.Tensor, alpha: float, gamma: float) -> torch.Tensor:
    p = torch.sigmoid(x)
    return -alpha * t * (1 - p) ** gamma * torch.log(p) - (1 - alpha) * (1 - t) * p**gamma * torch.log(1 - p)


def test_class_weights_scale_each_targets_terms_by_its_class() -> None:
    """A car (weight 3) and a pedestrian (weight 0.5), both predicted imperfectly: the box, centerness
    and yawness terms are the weighted mean of each target's own terms, and in the classification
    loss only each target's positive entry is weighted; all-ones weights change nothing."""
    boxes = torch.tensor(
        [[5.0, 1.0, 0.0, 2.0, 4.0, 1.5, 0.2, 1.0, 0.0], [-3.0, 8.0, 0.0, 0.7, 0.7, 1.8, 1.0, 0.0, 0.0]]
    )
    det, tgt = _det(boxes, torch.tensor([0, 5]), n_extra=1)
    det.anchor[0, 0, 0] += 0.7
    det.anchor[0, 1, 1] -= 0.4
    det.cls = torch.randn(det.cls.shape, generator=torch.Generator().manual_seed(0))
    det.quality = torch.tensor([[[0.3, -0.2], [-0.5, 0.4], [0.0, 0.0]]])
    both = [(torch.tensor([0, 1]), torch.tensor([0, 1]))]
    w = [1.0] * 10
    w[0], w[5] = 3.0, 0.5
    weighted = detection_loss(det, [tgt], both, LossConfig(class_weights=tuple(w)))
    plain = detection_loss(det, [tgt], both, CFG)
    ones = detection_loss(det, [tgt], both, LossConfig(class_weights=(1.0,) * 10))
    for key in plain:
        torch.testing.assert_close(ones[key], plain[key])
    alone = [detection_loss(det, [tgt], [(torch.tensor([i]), torch.tensor([i]))], CFG) for i in (0, 1)]
    for key in ("box", "cns", "yns"):
        torch.testing.assert_close(weighted[key], (3.0 * alone[0][key] + 0.5 * alone[1][key]) / 2)
    cls_t = torch.zeros_like(det.cls)
    cls_t[0, 0, 0] = cls_t[0, 1, 5] = 1.0
    elem_w = torch.ones_like(det.cls)
    elem_w[0, 0, 0], elem_w[0, 1, 5] = 3.0, 0.5
    ref = CFG.cls_weight * (_focal_elements(det.cls, cls_t, 0.25, 2.0) * elem_w).sum() / 2
    torch.testing.assert_close(weighted["cls"], ref)


def test_class_weights_are_checked() -> None:
    with pytest.raises(ValueError, match="10 finite weights > 0"):
        LossConfig(class_weights=(1.0, 2.0))
    with pytest.raises(ValueError, match="10 finite weights > 0"):
        LossConfig(class_weights=(1.0,) * 9 + (0.0,))
    assert LossConfig(class_weights=[2] * 10).class_weights == (2.0,) * 10  # type: ignore[arg-type]
