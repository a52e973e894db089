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
def test_buckets_partition_the_unobservable_gt(boxes: list[tuple[bool, float]]) -> None:
    obs = np.array([o for o, _ in boxes], dtype=bool)
    dur = np.array([0.0 if o else t for o, t in boxes])
    b = bucket_of(obs, dur)
    assert ((b == -1) == obs).all()
    assert ((b >= 0) & (b < len(BUCKETS))).sum() == (~obs).sum()
    for i, (lo, hi) in enumerate(BUCKETS.values()):
        inside = b == i
        assert (dur[inside] <= hi).all()
        assert ((dur[inside] > lo) | ((i == 0) & (dur[inside] == 0))).all()


def test_bucket_counts_add_up_to_the_unobs_subset() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-30, 30, (40, 2))
    dur = rng.choice([None, 0.0, 0.5, 2.0, 2.5, 4.0, 4.5, 7.0], 40)
    boxes = [gt_box(float(x), float(y), d) for (x, y), d in zip(xy, dur, strict=True)]
    m = run(boxes, [])
    n_unobs = m["detection"]["unobs"]["label_counts"]["car"]["num_gt"]
    assert sum(m["occlusion"][b]["num_gt"] for b in BUCKETS) == n_unobs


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
