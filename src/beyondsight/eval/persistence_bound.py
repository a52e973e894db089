"""How much mAP_unobs a perfect temporal path could add to a model's own detections: an upper bound.

A temporal model can only carry into occlusion what its detector saw. This module adds, to a
results file, one prediction at the *true* box of every unobservable GT box whose actor was
detected (same class, centre within ``radius_m``) at its last observable keyframe, and leaves every
original prediction, false positives included, in place. Evaluated like any submission, that is the
mAP_unobs of a model whose temporal path is perfect in position and never forgets, on top of the
given detector:

- ``score="last_sight"``: the added box gets the score of that last detection. The temporal path
  keeps what the detector believed when it last saw the actor.
- ``score="one"``: score 1.0. The temporal path is also perfectly confident, so the hidden actors
  rank above every false positive.

When even the ``"one"`` bound lies below a target, no change to the temporal path alone can reach
it: the detector must first see more actors before they are hidden. `retention` measures the other
half, over the same boxes: how many of them the model still has a prediction for, and how much of
its last-sight score it kept, against time since the last sight. This is a diagnostic with no
counterpart in the paper or the devkit, so it is written here.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from beyondsight.core.constants import DEFAULT_IGNORE_RULE
from beyondsight.eval.filters import devkit_filter
from beyondsight.eval.inputs import (
    EvalInputError,
    GroundTruth,
    PredBoxes,
    load_gt,
    load_results,
    read_json_object,
)
from beyondsight.eval.matching import candidate_pairs

Score = Literal["last_sight", "one"]


@dataclass(frozen=True)
class BoundCounts:
    """``hidden``: unobservable GT boxes the evaluation counts (class range, bike racks); ``seen``:
    those whose actor was detected at its last observable keyframe (the boxes the bound adds)."""

    hidden: int
    seen: int


def last_sight_scores(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    radius_m: float = 2.0,
) -> np.ndarray:
    """Per GT box (file order): for an unobservable box, the best score among the same-class
    predictions within ``radius_m`` of its actor's last observable box; NaN where the actor was
    not observable before, or was missed there. NaN for observable boxes."""
    raw = read_json_object(gt, "gt")
    g = load_gt(raw)
    return _last_sight(raw, g, load_results(results, g), radius_m)[0]


def _last_sight(
    raw_gt: Mapping[str, Any], g: GroundTruth, p: PredBoxes, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(last-sight score as in `last_sight_scores`, best same-class score within ``radius_m`` of every
    GT box in its own sample, -inf where there is none)."""
    b = g.boxes
    n_s = max(len(g.sample_tokens), 1)
    timestamp = np.array([float(raw_gt["samples"][t].get("timestamp", 0)) for t in g.sample_tokens])
    if len(g.sample_tokens) and not np.all(np.isfinite(timestamp)):
        raise EvalInputError("gt: field 'timestamp': must be a number for every sample")

    # best same-class score near every GT box of the same sample
    pp, pg, _ = candidate_pairs(
        p.detection_class * n_s + p.sample,
        p.translation[:, :2],
        b.detection_class * n_s + b.sample,
        b.translation[:, :2],
        np.full(len(b), radius_m),
    )
    best = np.full(len(b), -np.inf)
    np.maximum.at(best, pg, p.score[pp])

    # forward fill of the last observable box's detection along each actor's keyframes
    _, actor = np.unique(b.instance_token.astype(str), return_inverse=True)
    order = np.lexsort((timestamp[b.sample], actor))
    obs = b.observable[order]
    last = np.maximum.accumulate(np.where(obs, np.arange(len(order)), -1))
    same_actor = (last >= 0) & (actor[order][np.maximum(last, 0)] == actor[order])
    carried = best[order][np.maximum(last, 0)]
    ok = same_actor & ~obs & np.isfinite(carried)
    out = np.full(len(b), np.nan)
    out[order[ok]] = carried[ok]
    return out, best


def persistence_oracle(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    score: Score = "last_sight",
    radius_m: float = 2.0,
) -> tuple[dict[str, Any], BoundCounts]:
    """``results`` plus one box at the true pose of every hidden GT box seen at its last sight (see
    the module docstring), and the counts. The input mappings are not modified."""
    if score not in ("last_sight", "one"):
        raise ValueError(f"score must be 'last_sight' or 'one', not {score!r}")
    raw_gt = read_json_object(gt, "gt")
    raw_res = read_json_object(results, "results")
    g = load_gt(raw_gt)
    last = _last_sight(raw_gt, g, load_results(raw_res, g), radius_m)[0]
    return _with_oracle(raw_gt, raw_res, g, last, score)


def _with_oracle(
    raw_gt: Mapping[str, Any], raw_res: Mapping[str, Any], g: GroundTruth, last: np.ndarray, score: Score
) -> tuple[dict[str, Any], BoundCounts]:
    b = g.boxes
    counted = devkit_filter(b, g.bike_racks)
    hidden = ~b.observable & counted
    seen = np.flatnonzero(np.isfinite(last) & counted)
    out = dict(raw_res)
    out["results"] = {tok: list(boxes) for tok, boxes in raw_res["results"].items()}
    for i in seen:
        tok = g.sample_tokens[b.sample[i]]
        src = raw_gt["samples"][tok]["boxes"][b.index_in_sample[i]]
        box = {k: copy.deepcopy(src[k]) for k in ("translation", "size", "rotation", "detection_name")}
        box.update(
            sample_token=tok,
            velocity=list(src.get("velocity", [0.0, 0.0]))[:2],
            attribute_name=src.get("attribute_name", ""),
            detection_score=float(last[i]) if score == "last_sight" else 1.0,
        )
        out["results"].setdefault(tok, []).append(box)
    return out, BoundCounts(hidden=int(hidden.sum()), seen=len(seen))


def persistence_bounds(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    radius_m: float = 2.0,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, Any]:
    """mAP_unobs as submitted and under both bounds (all three under ``ignore_rule``), with the
    per-class APs of the score-1 bound and the `retention` curve: ``{"hidden", "seen", "mAP_unobs",
    "bound_last_sight", "bound_one", "bound_one_class_aps", "retention", "ignore_rule"}``.
    The GT is read and checked once for all three evaluations."""
    from beyondsight.eval.detection import check_ignore_rule, evaluate_detection

    check_ignore_rule(ignore_rule)

    raw_gt = read_json_object(gt, "gt")
    raw_res = read_json_object(results, "results")
    g = load_gt(raw_gt)
    preds = load_results(raw_res, g)
    last, now = _last_sight(raw_gt, g, preds, radius_m)

    def unobs(res: Mapping[str, Any] | PredBoxes) -> dict[str, Any]:
        return evaluate_detection(g, res, tolerance=tolerance, subsets=("unobs",), ignore_rule=ignore_rule)[
            "unobs"
        ]

    last_res, counts = _with_oracle(raw_gt, raw_res, g, last, "last_sight")
    one = unobs(_with_oracle(raw_gt, raw_res, g, last, "one")[0])
    return {
        "hidden": counts.hidden,
        "seen": counts.seen,
        "mAP_unobs": unobs(preds)["mAP"],
        "bound_last_sight": unobs(last_res)["mAP"],
        "bound_one": one["mAP"],
        "bound_one_class_aps": one["mean_dist_aps"],
        "retention": _retention(g, last, now),
        "ignore_rule": ignore_rule,
    }


def retention(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    radius_m: float = 2.0,
    step_s: float = 0.5,
    max_s: float = 4.0,
) -> dict[str, list[float]]:
    """Does a model keep what it saw? Over the counted hidden GT boxes whose actor was detected at its
    last sight (the boxes the bound adds), binned by time since that sight (``step_s`` bins, the last
    one holding every t >= ``max_s``):

    - ``kept``: the share with a same-class prediction within ``radius_m`` now, at any score;
    - ``score_ratio``: the median of (best such score now) / (score at the last sight), 0 where
      nothing is near: how much of its belief the model carries into the occlusion.

    ``{"t", "n", "kept", "score_ratio"}``, one entry per non-empty bin. The paper's claim in one
    curve: a baseline's ``kept`` falls with t, a permanence model's stays."""
    raw_gt = read_json_object(gt, "gt")
    g = load_gt(raw_gt)
    last, now = _last_sight(raw_gt, g, load_results(results, g), radius_m)
    return _retention(g, last, now, step_s, max_s)


def _retention(
    g: GroundTruth, last: np.ndarray, now: np.ndarray, step_s: float = 0.5, max_s: float = 4.0
) -> dict[str, list[float]]:
    b = g.boxes
    seen = np.isfinite(last) & devkit_filter(b, g.bike_racks)
    t = np.minimum(np.round(b.unobs_duration[seen] / step_s) * step_s, max_s)
    ratio = np.where(np.isfinite(now[seen]), now[seen], 0.0) / np.maximum(last[seen], 1e-9)
    out: dict[str, list[float]] = {"t": [], "n": [], "kept": [], "score_ratio": []}
    for tb in np.unique(t):
        m = t == tb
        out["t"].append(float(tb))
        out["n"].append(int(m.sum()))
        out["kept"].append(float(np.isfinite(now[seen][m]).mean()))
        out["score_ratio"].append(float(np.median(ratio[m])))
    return out
