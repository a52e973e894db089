"""The persistence upper bound: which hidden boxes it adds, with which score, and what it evaluates to."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from beyondsight.eval.detection import evaluate_detection
from beyondsight.eval.persistence_bound import (
    last_sight_scores,
    persistence_bounds,
    persistence_oracle,
    retention,
)

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}


def _pose(x: float, cls: str) -> dict[str, Any]:
    return {"translation": [x, 0.0, 1.0], "size": [1.8, 4.0, 1.5], "rotation": [1.0, 0.0, 0.0, 0.0],
            "velocity": [0.0, 0.0], "detection_name": cls, "attribute_name": ""}  # fmt: skip


def box(inst: str, x: float, hidden: bool = False, cls: str = "car", t: float = 0.5) -> dict[str, Any]:
    return _pose(x, cls) | {"instance_token": inst, "num_pts": 0 if hidden else 5, "observable": not hidden,
                            "unobs_duration": t if hidden else 0.0}  # fmt: skip


def pred(x: float, score: float, cls: str = "car") -> dict[str, Any]:
    return _pose(x, cls) | {"detection_score": score}


def split(frames: list[tuple[list[dict[str, Any]], list[dict[str, Any]]]]) -> tuple[dict, dict]:
    """Keyframes of one scene, in time order (sample tokens written out of order on purpose)."""
    toks = [f"s{9 - i}" for i in range(len(frames))]
    gt = {
        "samples": {
            t: {
                "scene": "sc",
                "timestamp": 1_000_000 + 500_000 * i,
                "ego_translation": [0.0, 0.0, 0.0],
                "boxes": g,
            }
            for i, (t, (g, _)) in enumerate(zip(toks, frames, strict=True))
        }
    }
    res = {
        "results": {t: [{"sample_token": t, **b} for b in p] for t, (_, p) in zip(toks, frames, strict=True)}
    }
    return gt, res


def case() -> tuple[dict, dict]:
    # a: seen at 0.7 in its last observable frame (1), hidden in 2 and 3
    # b: observable but missed in frame 1 (seen in frame 0 only), hidden in 2: not carried
    # c: hidden from its first box: nothing to carry
    # d: a pedestrian; the car prediction near it is of the wrong class
    return split(
        [
            ([box("a", 10), box("b", 30), box("d", -10, cls="pedestrian")], [pred(10.2, 0.4), pred(30, 0.9)]),
            (
                [box("a", 10), box("b", 30), box("d", -10, cls="pedestrian")],
                [pred(10.1, 0.7), pred(-10, 0.8)],
            ),
            (
                [
                    box("a", 10, True),
                    box("b", 30, True),
                    box("c", 40, True),
                    box("d", -10, True, "pedestrian"),
                ],
                [],
            ),
            ([box("a", 10, True)], [pred(45, 0.95)]),
        ]
    )


def test_last_sight_scores_follow_each_actor_to_its_last_observable_box() -> None:
    gt, res = case()
    s = last_sight_scores(gt, res)
    # file order: frame 0 (a, b, d), frame 1 (a, b, d), frame 2 (a, b, c, d), frame 3 (a)
    expect = [np.nan] * 6 + [0.7, np.nan, np.nan, np.nan, 0.7]
    np.testing.assert_array_equal(s, np.array(expect))


@pytest.mark.parametrize(("score", "value"), [("last_sight", 0.7), ("one", 1.0)])
def test_the_oracle_adds_one_true_box_per_carried_hidden_box(score: str, value: float) -> None:
    gt, res = case()
    before = {t: len(v) for t, v in res["results"].items()}
    out, counts = persistence_oracle(gt, res, score=score)  # type: ignore[arg-type]
    assert (counts.hidden, counts.seen) == (5, 2)
    assert {t: len(v) for t, v in res["results"].items()} == before  # input untouched
    added = [b for t in ("s7", "s6") for b in out["results"][t] if b["translation"][0] == 10]
    assert [b["detection_score"] for b in added] == [value, value]
    unobs = evaluate_detection(gt, out, ZERO_TOL, subsets=("unobs",))["unobs"]
    counts_car = unobs["label_counts"]["car"]
    # a's two hidden boxes are found, b's and c's are not; the two car false positives stay
    assert (counts_car["num_gt"], counts_car["num_tp"], counts_car["num_fp"]) == (4, 2, 2)


def test_bounds_rank_as_submitted_then_last_sight_then_score_one() -> None:
    gt, res = case()
    b = persistence_bounds(gt, res, ZERO_TOL)
    assert (b["hidden"], b["seen"]) == (5, 2)
    assert b["mAP_unobs"] == 0.0  # no prediction near a hidden car
    assert 0.0 < b["bound_last_sight"] < b["bound_one"]
    assert b["bound_one"] == pytest.approx(b["bound_one_class_aps"]["car"] / 10)


def test_bad_score_mode_is_refused() -> None:
    gt, res = case()
    with pytest.raises(ValueError, match="score must be"):
        persistence_oracle(gt, res, score="best")  # type: ignore[arg-type]


def test_retention_bins_the_seen_hidden_boxes_by_time_since_last_sight() -> None:
    # a: seen at 0.8, then kept at 0.4 (0.5 s) and lost (1.0 s); e: seen at 0.5, kept at 0.5 (0.5 s);
    # c: never observable, so not counted; a prediction of the wrong class near e does not count
    gt, res = split(
        [
            ([box("a", 10), box("e", 30)], [pred(10, 0.8), pred(30.5, 0.5)]),
            ([box("a", 10, True), box("e", 30, True), box("c", 50, True)],
             [pred(10.5, 0.4), pred(30, 0.5), pred(30, 0.9, "pedestrian"), pred(50, 0.9)]),
            ([box("a", 10, True, t=1.0)], [pred(30, 0.9)]),
        ]
    )  # fmt: skip
    r = retention(gt, res)
    assert r == {"t": [0.5, 1.0], "n": [2, 1], "kept": [1.0, 0.0], "score_ratio": [0.75, 0.0]}
    assert persistence_bounds(gt, res, ZERO_TOL)["retention"] == r
    # the last bin holds every longer gap
    assert retention(gt, res, max_s=0.5)["n"] == [3]
