"""Occlusion-duration metrics: the buckets partition the unobservable GT; TPR and FDR as documented."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beyondsight.eval import evaluate
from beyondsight.eval.occlusion import BUCKETS, bucket_of

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}


def gt_box(x: float, y: float, duration: float | None) -> dict[str, Any]:
    """``duration`` None: observable."""
    return {
        "instance_token": f"i{x}-{y}",
        "translation": [x, y, 1.0],
        "size": [1.8, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": "car",
        "attribute_name": "",
        "num_pts": 5 if duration is None else 0,
        "observable": duration is None,
        "unobs_duration": 0.0 if duration is None else duration,
    }


def pred(x: float, y: float, score: float = 0.9, **kw: Any) -> dict[str, Any]:
    return {
        "translation": [x, y, 1.0],
        "size": [1.8, 4.0, 1.5],
        "rotation": [1.0, 0.0, 0.0, 0.0],
        "velocity": [0.0, 0.0],
        "detection_name": "car",
        "attribute_name": "",
        "detection_score": score,
        **kw,
    }


def run(boxes: list[dict[str, Any]], preds: list[dict[str, Any]]) -> dict[str, Any]:
    gt = {"meta": {}, "samples": {"s0": {"ego_translation": [0.0, 0.0, 0.0], "boxes": boxes}}}
    return evaluate(gt, {"meta": {}, "results": {"s0": preds}}, ZERO_TOL)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(st.booleans(), st.floats(0, 12, allow_nan=False).map(lambda t: round(t * 2) / 2)),
        max_size=40,
    )
)
def test_buckets_hold_the_hidden_boxes_seen_before_and_hidden_up_to_6_s(
    boxes: list[tuple[bool, float]],
) -> None:
    obs = np.array([o for o, _ in boxes], dtype=bool)
    dur = np.array([0.0 if o else t for o, t in boxes])
    b = bucket_of(obs, dur)
    in_some = ~obs & (dur > 0) & (dur <= 6.0)
    assert ((b >= 0) == in_some).all()
    assert (b[~in_some] == -1).all()
    for i, (lo, hi) in enumerate(BUCKETS.values()):
        inside = b == i
        assert ((dur[inside] > lo) & (dur[inside] <= hi)).all()


def test_bucket_counts_and_the_boxes_in_no_bucket() -> None:
    # durations 0 (never observed before) and 7 s (hidden longer than 6 s) are in no bucket
    rng = np.random.default_rng(0)
    xy = rng.uniform(-30, 30, (40, 2))
    dur = rng.choice([None, 0.0, 0.5, 2.0, 2.5, 4.0, 4.5, 6.0, 7.0], 40)
    boxes = [gt_box(float(x), float(y), d) for (x, y), d in zip(xy, dur, strict=True)]
    m = run(boxes, [])
    want = {"0-2": (0.5, 2.0), "2-4": (2.5, 4.0), "4-6": (4.5, 6.0)}
    for name, ts in want.items():
        assert m["occlusion"][name]["num_gt"] == sum(d in ts for d in dur if d is not None)
    n_unobs = m["detection"]["unobs"]["label_counts"]["car"]["num_gt"]
    n_none = sum(d in (0.0, 7.0) for d in dur if d is not None)
    assert n_none > 0
    assert sum(m["occlusion"][b]["num_gt"] for b in BUCKETS) == n_unobs - n_none


def test_a_prediction_on_a_box_in_no_bucket_is_ignored() -> None:
    boxes = [gt_box(0, 10, 1.0), gt_box(10, 0, 7.0), gt_box(-10, 0, 0.0)]
    occ = run(boxes, [pred(0, 10), pred(10, 0), pred(-10, 0)])["occlusion"]
    assert (occ["0-2"]["num_tp"], occ["0-2"]["num_fp"]) == (1, 0)
    assert occ["0-2"]["FDR"] == 0.0


def test_tpr_and_fdr_of_a_bucket() -> None:
    boxes = [
        gt_box(0, 10, 1.0),
        gt_box(10, 0, 1.5),
        gt_box(-10, 0, 0.5),
        gt_box(0, -10, None),
        gt_box(20, 20, 3.0),
    ]
    preds = [
        pred(0, 10),
        pred(10, 0),  # 2 of the 3 actors in 0-2 s
        pred(0, -10),  # on the observable box: ignored, neither TP nor FP
        pred(20, 20),  # on the 2-4 s box: ignored in the 0-2 s evaluation
        pred(-25, 25),  # no box: a false discovery
        pred(-25, -25, score=0.1),  # below the score threshold: not maintained
    ]
    occ = run(boxes, preds)["occlusion"]
    assert occ["0-2"]["num_gt"] == 3
    assert occ["0-2"]["TPR"] == pytest.approx(2 / 3)
    assert occ["0-2"]["FDR"] == pytest.approx(1 / 3)
    assert occ["2-4"]["TPR"] == pytest.approx(1.0)
    assert occ["2-4"]["FDR"] == pytest.approx(1 / 2)
    assert occ["4-6"]["TPR"] is None and occ["4-6"]["num_gt"] == 0


def test_predictions_claiming_observability_are_not_maintained() -> None:
    boxes = [gt_box(0, 10, 1.0)]
    occ = run(boxes, [pred(0, 10, observability_score=0.9), pred(-25, 25, observability_score=0.2)])[
        "occlusion"
    ]
    assert occ["0-2"]["TPR"] == 0
    assert occ["0-2"]["FDR"] == pytest.approx(1.0)
    assert occ["0-2"]["mAP"] > 0  # mAP and NDS use every prediction
