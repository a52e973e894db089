"""Metrics by occlusion duration: mAP, NDS, TPR and FDR of the unobservable GT per bucket of time
since last observed (paper, supplementary "Occlusion-Duration Analysis").

Buckets, as the paper: an unobservable GT box (``observable`` false) falls in bucket ``0-2`` when
its time since last observation ``unobs_duration`` t is in (0, 2] s, ``2-4`` when in (2, 4] and
``4-6`` when in (4, 6] (`bucket_of`). Hidden boxes never observed before in the scene (t = 0: the
zero-point boxes before an actor's first observation) and those hidden for more than 6 s are in no
bucket, and neither are observable boxes.

For bucket b the evaluation is the detection evaluation (`detection.evaluate_subsets`, docs/design.md §4,
under the same ``ignore_rule``) with target set G_b = the unobservable boxes of bucket b, each with
its adaptive tolerance, and ignore set I_b = every other GT box (observable, in another bucket or in
none):

* ``mAP``, ``NDS``: as in `detection`, over all predictions.
* ``TPR`` (the paper's TPR_unobs, the fraction of unobservable actors the model maintains):
  ``TP_b / |G_b|`` at the 2 m threshold (+ tolerance), counting only *maintained* predictions:
  ``detection_score >= 0.2`` (the score threshold of the motion protocol) and, when the results
  carry ``observability_score``, ``observability_score < 0.5`` (the model's claim that the object
  is unobservable; a prediction without the field counts as maintained). TP_b = maintained
  predictions matched to a box of G_b; NaN when G_b is empty (after the devkit's range filter).
* ``FDR`` (the paper's FDR_unobs, the fraction of maintained unobservable predictions that match no
  valid unobservable actor): ``FP_b / (TP_b + FP_b)`` over the same maintained predictions, where
  FP_b = those matched neither to G_b nor to I_b (a prediction explained by any other GT box is
  dropped, not counted); NaN when there is no such prediction. FP_b counts the predictions matching
  no GT box at all, so it is (nearly) the same in every bucket; TP_b is the bucket's own.

The counts behind TPR and FDR are reported too (``num_gt``, ``num_tp``, ``num_fp``), and
``observability_head``: whether any prediction carries ``observability_score``. Without it every
prediction above the score threshold counts as maintained, which is not the paper's TPR_unobs of a
model that says what it cannot see; the report shows such rows as "no observability head".
"""

from __future__ import annotations

import dataclasses
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.types import NDArrayFloat, NDArrayInt
from beyondsight.eval.detection import DEFAULT_IGNORE_RULE, SubsetSpec, evaluate_subsets
from beyondsight.eval.filters import SCORE_THRESHOLD
from beyondsight.eval.inputs import GroundTruth, PredBoxes
from beyondsight.eval.tolerance_apply import gt_tolerance

#: bucket name -> (low, high] in seconds since last observation.
BUCKETS: Final[dict[str, tuple[float, float]]] = {"0-2": (0.0, 2.0), "2-4": (2.0, 4.0), "4-6": (4.0, 6.0)}
#: maintained predictions: detection score at least `filters.SCORE_THRESHOLD`, observability score below this.
OBSERVABILITY_THRESHOLD: Final[float] = 0.5


def bucket_of(observable: npt.ArrayLike, unobs_duration: npt.ArrayLike) -> NDArrayInt:
    """(N,) index into `BUCKETS` of each GT box; -1 for boxes in no bucket (observable, never
    observed before, or hidden longer than the last bucket)."""
    obs = np.asarray(observable, dtype=bool)
    t = np.asarray(unobs_duration, dtype=np.float64)
    highs = np.array([hi for _, hi in BUCKETS.values()])
    idx = np.searchsorted(highs, t, side="left")  # 0 < t <= 2 -> 0, 2 < t <= 4 -> 1, 4 < t <= 6 -> 2
    inside = ~obs & (t > 0) & (t <= highs[-1])
    return np.where(inside, idx, -1).astype(np.int64)


def _select(preds: PredBoxes, keep: npt.NDArray[np.bool_]) -> PredBoxes:
    return dataclasses.replace(
        preds, **{f.name: getattr(preds, f.name)[keep] for f in dataclasses.fields(preds)}
    )


def _ratio(num: int, den: int) -> float:
    return num / den if den else float("nan")


def evaluate_occlusion(
    gt: GroundTruth,
    preds: PredBoxes,
    box_tol: NDArrayFloat | None = None,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, dict[str, Any]]:
    """``{bucket: {"mAP", "NDS", "TPR", "FDR", "num_gt", "num_tp", "num_fp"}}`` (module docstring).
    ``box_tol``: the per-box tolerance (`tolerance_apply.gt_tolerance`, None: the paper's); a
    prediction's ``observability_score`` is read from ``preds`` (NaN: counts as maintained)."""
    b = gt.boxes
    bucket = bucket_of(b.observable, b.unobs_duration)
    tol = gt_tolerance(b) if box_tol is None else box_tol
    specs = {name: SubsetSpec(bucket == i, bucket != i, tol) for i, name in enumerate(BUCKETS)}
    det = evaluate_subsets(gt, preds, specs, ignore_rule)
    obs_score = preds.observability_score
    maintained = (preds.score >= SCORE_THRESHOLD) & ~(obs_score >= OBSERVABILITY_THRESHOLD)
    counts = evaluate_subsets(gt, _select(preds, maintained), specs, ignore_rule)
    out: dict[str, dict[str, Any]] = {}
    for name in BUCKETS:
        lc = counts[name]["label_counts"]
        n_gt = sum(c["num_gt"] for c in lc.values())
        n_tp = sum(c["num_tp"] for c in lc.values())
        n_fp = sum(c["num_fp"] for c in lc.values())
        out[name] = {
            "mAP": det[name]["mAP"],
            "NDS": det[name]["NDS"],
            "TPR": _ratio(n_tp, n_gt),
            "FDR": _ratio(n_fp, n_tp + n_fp),
            "num_gt": n_gt,
            "num_tp": n_tp,
            "num_fp": n_fp,
            "observability_head": bool(np.isfinite(obs_score).any()),
        }
    return out
