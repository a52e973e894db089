"""Detection metrics (mAP, TP errors, NDS) for the subsets nuscenes / obs / unobs / all.

The metric is nuscenes-devkit 1.2.0's (`nuscenes.eval.detection.algo.accumulate`, `calc_ap`,
`calc_tp`, `DetectionMetrics`; Caesar et al., "nuScenes", CVPR 2020), with the target set G, the
ignore set I and the per-box tolerance of the paper's observability-conditioned evaluation
(docs/design.md §4):

| subset   | G                         | I            | tolerance                  |
|----------|---------------------------|--------------|----------------------------|
| nuscenes | ``num_pts > 0`` (devkit)  | none         | none                       |
| obs      | observable                | unobservable | (observable boxes have 0)  |
| unobs    | unobservable              | observable   | on the boxes of G          |
| all      | all                       | none         | none (the plain devkit)    |

Filtering (devkit `filter_eval_boxes`, on GT and predictions alike): a box is kept iff its BEV
distance to the ego is below its class range, and (bicycle, motorcycle) its centre is not inside a
bike rack of its sample. The devkit's zero-point filter is what makes G = ``num_pts > 0`` in
`nuscenes`; it does not apply to the other subsets.

Matching, the paper's rule (``ignore_rule="any"``, the default; Sec. 5 and the supplementary
"Observability-Conditioned Evaluation"), per class and distance threshold ``d_th`` in (0.5, 1, 2, 4)
m: predictions in descending score order over the whole split (score ties: the later prediction in
the results file first, the devkit's ``sorted((score, idx))[::-1]``) look at the nearest unmatched
box of G in their sample (BEV centre distance); if it lies within *its* threshold ``d_th + tol(box)``
(strict ``<``) the prediction is a TP and takes the box (a farther box with a larger tolerance is
not tried). Otherwise, a prediction within the fixed ``d_th`` of **any** box of I (no tolerance, not
one-to-one: one ignore box absorbs every prediction near it) is dropped (neither TP nor FP); the
rest are false positives.

``ignore_rule="one-to-one"`` is the stricter rule of earlier releases, kept so their numbers can be
reproduced: G is matched to the nearest unmatched box *within its threshold*, the unmatched
predictions are then matched one-to-one to I with the tolerance on I too (a second prediction on an
ignored actor is a false positive), and `all` carries the tolerance.

AP (devkit `accumulate` + `calc_ap`): with ``npos = |G|`` of the class, ``prec = cumTP / (cumTP +
cumFP)``, ``rec = cumTP / npos`` over the (non-dropped) predictions in score order; precision is
interpolated with ``np.interp`` at the 101 recalls ``linspace(0, 1, 101)`` (0 beyond the maximum
recall, no monotone envelope); ``AP = mean(max(prec[11:] - 0.1, 0)) / 0.9`` (min recall and min
precision 0.1). A class with no box in G, or no true positive, has AP 0.

TP errors, from the matches at ``d_th = 2 m`` (devkit `calc_tp`): per match, translation = the BEV
centre distance; scale = ``1 - IoU`` of the boxes aligned at the same centre and heading; orientation
= the absolute yaw difference (period pi for barrier, 2 pi otherwise); velocity = L2 of the xy
velocity difference (NaN when a velocity is NaN: skipped); attribute = ``1 - [attr equal]`` (NaN
when the GT has no attribute: skipped). Each error list becomes its NaN-skipping cumulative mean in
score order (0 before the first valid value, all ones if none is valid), is interpolated as a
function of confidence at the 101 interpolated confidences, and averaged over indices 11 .. the
last index whose interpolated confidence is non-zero; if that index is below 11 (or the class has
no match or no GT) the error is 1. Traffic cone has no orientation, velocity or attribute error,
barrier no velocity or attribute error (NaN, excluded from the class mean).

Aggregation (devkit `DetectionMetrics`): ``mAP`` = mean over the 10 classes of the mean over the 4
thresholds; ``tp_errors[m]`` = nanmean over classes; ``tp_scores[m] = max(0, 1 - tp_errors[m])``;
``NDS = (5 mAP + sum of the 5 tp_scores) / 10``. Every floating-point step is the devkit's own
operation in the devkit's order, so subset `nuscenes` equals the devkit bit for bit. Where the devkit
crashes (an empty submission; negative scores when the maximum recall is below 1) this module
returns the metric instead.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.core.constants import DEFAULT_IGNORE_RULE, DIST_TH_TP, DIST_THRESHOLDS, IGNORE_RULES
from beyondsight.core.types import NDArrayBool, NDArrayFloat
from beyondsight.eval.inputs import (
    EvalInputError,
    GroundTruth,
    PredBoxes,
    devkit_filter,
    load_gt,
    load_results,
)
from beyondsight.eval.matching import candidate_pairs, greedy_match, norm2d
from beyondsight.eval.tolerance_rule import box_tolerance

SUBSETS: Final[tuple[str, ...]] = ("nuscenes", "obs", "unobs", "all")


TP_METRICS: Final[tuple[str, ...]] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
#: devkit `detection_cvpr_2019`.
MIN_RECALL: Final[float] = 0.1
MIN_PRECISION: Final[float] = 0.1
MEAN_AP_WEIGHT: Final[int] = 5
#: number of interpolation points of the devkit's `DetectionMetricData`.
N_INTERP: Final[int] = 101
#: class -> TP metrics the devkit leaves out (NaN).
EXCLUDED_TP_METRICS: Final[dict[str, tuple[str, ...]]] = {
    "traffic_cone": ("attr_err", "vel_err", "orient_err"),
    "barrier": ("attr_err", "vel_err"),
}


def check_ignore_rule(ignore_rule: str) -> str:
    """``ignore_rule`` if it is one of `IGNORE_RULES`, else a one-line `EvalInputError`."""
    if ignore_rule not in IGNORE_RULES:
        raise EvalInputError(f"unknown ignore rule {ignore_rule!r}; known: {', '.join(IGNORE_RULES)}")
    return ignore_rule


@dataclass(frozen=True)
class SubsetSpec:
    """One evaluation subset over all GT boxes of the split (before filtering).

    target (N,) bool: G; ignore (N,) bool or None: I; tolerance (N,) metres added to every
    threshold, or None for none.
    """

    target: NDArrayBool
    ignore: NDArrayBool | None = None
    tolerance: NDArrayFloat | None = None


def subset_specs(
    gt: GroundTruth,
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    subsets: Sequence[str] = SUBSETS,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, SubsetSpec]:
    """The standard subsets of docs/design.md §4 (see the module docstring); under ``"one-to-one"`` `all`
    carries the tolerance, as it did in earlier releases."""
    check_ignore_rule(ignore_rule)
    b = gt.boxes
    unknown = [s for s in subsets if s not in SUBSETS]
    if unknown:
        raise ValueError(f"unknown detection subset {unknown[0]!r}; known: {', '.join(SUBSETS)}")
    tol = None
    if any(s != "nuscenes" for s in subsets):
        tol = box_tolerance(
            b.detection_class, b.unobs_duration, b.last_obs_speed, b.last_obs_accel, tolerance
        )
    obs = b.observable
    table = {
        "nuscenes": lambda: SubsetSpec(b.num_pts != 0),
        "obs": lambda: SubsetSpec(obs, ~obs, tol),
        "unobs": lambda: SubsetSpec(~obs, obs, tol),
        "all": lambda: SubsetSpec(
            np.ones(len(b), dtype=bool), None, tol if ignore_rule == "one-to-one" else None
        ),
    }
    return {s: table[s]() for s in subsets}


def evaluate_detection(
    gt: GroundTruth | Mapping[str, Any] | str | os.PathLike[str],
    results: PredBoxes | Mapping[str, Any] | str | os.PathLike[str],
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    subsets: Sequence[str] = SUBSETS,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, dict[str, Any]]:
    """Detection metrics per subset, in the metrics.json ``"detection"`` shape (docs/design.md §3.5).

    ``gt`` / ``results``: paths, loaded dicts, or the arrays of `inputs.load_gt` / `load_results`;
    ``tolerance``: see `tolerance_rule` (None: the paper's coefficients); ``ignore_rule``: "any"
    (the paper's) or "one-to-one" (module docstring).
    Returns ``{subset: {"mAP", "NDS", "tp_errors", "tp_scores", "mean_dist_aps", "label_aps",
    "label_tp_errors", "label_counts"}}``; label_aps keys are "0.5", "1.0", "2.0", "4.0".
    """
    g = load_gt(gt)
    p = load_results(results, g)
    specs = subset_specs(g, tolerance, subsets, ignore_rule)
    return evaluate_subsets(g, p, specs, ignore_rule)


# --------------------------------------------------------------------------------------------------
# the devkit's per-class steps, same operations in the same order


def _cummean(x: NDArrayFloat) -> NDArrayFloat:
    """devkit `common.utils.cummean`."""
    if np.sum(np.isnan(x)) == len(x):
        return np.ones(len(x))
    sum_vals = np.nancumsum(x.astype(float))
    count_vals = np.cumsum(~np.isnan(x))
    return np.divide(sum_vals, count_vals, out=np.zeros_like(sum_vals), where=count_vals != 0)


@dataclass(frozen=True)
class MetricData:
    """The devkit's `DetectionMetricData`: 101 interpolated precision, confidence and errors."""

    precision: NDArrayFloat
    confidence: NDArrayFloat
    errors: dict[str, NDArrayFloat]

    @classmethod
    def no_predictions(cls) -> MetricData:
        ones = np.ones(N_INTERP)
        return cls(np.zeros(N_INTERP), np.zeros(N_INTERP), {m: ones for m in TP_METRICS})

    @property
    def max_recall_ind(self) -> int:
        non_zero = np.nonzero(self.confidence)[0]
        return 0 if len(non_zero) == 0 else int(non_zero[-1])


def accumulate(
    is_tp: NDArrayBool, conf: NDArrayFloat, npos: int, match_errors: dict[str, NDArrayFloat] | None
) -> MetricData:
    """devkit `accumulate` after matching: ``is_tp`` / ``conf`` (M,) in processing order,
    ``match_errors`` {metric: (number of TP,)} in the same order (None: not needed)."""
    if npos == 0 or not is_tp.any():
        return MetricData.no_predictions()
    tp = np.cumsum(is_tp.astype(np.int64)).astype(float)
    fp = np.cumsum((~is_tp).astype(np.int64)).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, N_INTERP)
    precision = np.interp(rec_interp, rec, prec, right=0)
    confidence = np.interp(rec_interp, rec, conf, right=0)
    errors: dict[str, NDArrayFloat] = {}
    if match_errors is not None:
        match_conf = conf[is_tp]
        for key, values in match_errors.items():
            tmp = _cummean(values)
            errors[key] = np.interp(confidence[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricData(precision, confidence, errors)


def calc_ap(md: MetricData, min_recall: float = MIN_RECALL, min_precision: float = MIN_PRECISION) -> float:
    """devkit `calc_ap`."""
    prec = np.copy(md.precision)
    prec = prec[round(100 * min_recall) + 1 :]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: MetricData, metric_name: str, min_recall: float = MIN_RECALL) -> float:
    """devkit `calc_tp`."""
    first_ind = round(100 * min_recall) + 1
    last_ind = md.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(md.errors[metric_name][first_ind : last_ind + 1]))


def _match_errors(
    gt: GroundTruth,
    preds: PredBoxes,
    pred_idx: npt.NDArray[np.int64],
    gt_idx: npt.NDArray[np.int64],
    period: float,
) -> dict[str, NDArrayFloat]:
    """Per-match errors as the devkit's `center_distance`, `velocity_l2`, `scale_iou`, `yaw_diff`,
    `attr_acc` compute them."""
    b = gt.boxes
    trans = norm2d(preds.translation[pred_idx, :2] - b.translation[gt_idx, :2])
    vel = norm2d(preds.velocity[pred_idx] - b.velocity[gt_idx])
    sa, sr = b.size[gt_idx], preds.size[pred_idx]
    mn = np.minimum(sa, sr)
    inter = mn[:, 0] * mn[:, 1] * mn[:, 2]
    union = sa[:, 0] * sa[:, 1] * sa[:, 2] + sr[:, 0] * sr[:, 1] * sr[:, 2] - inter
    scale = 1 - inter / union
    diff = np.mod(b.yaw[gt_idx] - preds.yaw[pred_idx] + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    orient = np.abs(diff)
    ga, pa = b.attribute[gt_idx], preds.attribute[pred_idx]
    attr = np.where(ga == -1, np.nan, 1 - (ga == pa).astype(float))
    return {"trans_err": trans, "vel_err": vel, "scale_err": scale, "orient_err": orient, "attr_err": attr}


def _summary(
    label_aps: dict[str, dict[float, float]], label_tp: dict[str, dict[str, float]]
) -> dict[str, Any]:
    """devkit `DetectionMetrics` properties."""
    mean_dist_aps = {c: np.mean(list(d.values())) for c, d in label_aps.items()}
    mean_ap = float(np.mean(list(mean_dist_aps.values())))
    tp_errors = {m: float(np.nanmean([label_tp[c][m] for c in DETECTION_NAMES])) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - tp_errors[m]) for m in TP_METRICS}
    nds = float(MEAN_AP_WEIGHT * mean_ap + np.sum(list(tp_scores.values())))
    nds = nds / float(MEAN_AP_WEIGHT + len(tp_scores))
    return {
        "mAP": mean_ap,
        "NDS": nds,
        "tp_errors": tp_errors,
        "tp_scores": tp_scores,
        "mean_dist_aps": {c: float(v) for c, v in mean_dist_aps.items()},
        "label_aps": {c: {str(th): ap for th, ap in d.items()} for c, d in label_aps.items()},
        "label_tp_errors": label_tp,
    }


# --------------------------------------------------------------------------------------------------
# all subsets at once


def evaluate_subsets(
    gt: GroundTruth,
    preds: PredBoxes,
    specs: Mapping[str, SubsetSpec],
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, dict[str, Any]]:
    """Detection metrics for each `SubsetSpec` under ``ignore_rule`` (module docstring): matching
    for all subsets, classes and thresholds in one vectorized pass over the target sets, then one
    over the ignore sets."""
    check_ignore_rule(ignore_rule)
    paper = ignore_rule == "any"
    b = gt.boxes
    for name, spec in specs.items():
        for field in ("target", "ignore", "tolerance"):
            arr = getattr(spec, field)
            if arr is not None and np.shape(arr) != (len(b),):
                raise EvalInputError(f"subset {name!r}: field {field!r}: must have one value per GT box")
    n_samples = len(gt.sample_tokens)
    n_classes = len(DETECTION_NAMES)
    gi = np.flatnonzero(devkit_filter(b, gt.bike_racks))
    pi = np.flatnonzero(devkit_filter(preds, gt.bike_racks))
    n_g, n_p = len(gi), len(pi)
    g_cls = b.detection_class[gi]
    p_cls = preds.detection_class[pi]
    p_score = preds.score[pi]
    g_group = g_cls * n_samples + b.sample[gi]
    p_group = p_cls * n_samples + preds.sample[pi]
    n_base_groups = n_classes * max(n_samples, 1)

    names = list(specs)
    ths = list(DIST_THRESHOLDS)
    k_tp = ths.index(DIST_TH_TP)
    target = {s: np.asarray(specs[s].target, dtype=bool)[gi] for s in names}
    ignore = {s: None if specs[s].ignore is None else np.asarray(specs[s].ignore, bool)[gi] for s in names}
    tol = {
        s: None if specs[s].tolerance is None else np.asarray(specs[s].tolerance, float)[gi] for s in names
    }
    if paper:  # the tolerance widens the threshold of the boxes of G only
        tol = {s: None if tol[s] is None else np.where(target[s], tol[s], 0.0) for s in names}

    # candidate pairs once, within the largest threshold any subset can use (under the paper's rule
    # also the boxes nearer than such a pair: they may be the nearest free box that decides)
    radius = np.full(n_g, max(ths))
    for s in names:
        if tol[s] is not None:
            radius = np.maximum(radius, max(ths) + tol[s])
    pair_pred, pair_gt, pair_dist = candidate_pairs(
        p_group, preds.translation[pi, :2], g_group, b.translation[gi, :2], radius, closer_too=paper
    )

    # devkit order: sorted((score, idx))[::-1]; one global rank is consistent within every class
    order = np.lexsort((np.arange(n_p), p_score))[::-1]
    rank = np.empty(n_p, dtype=np.int64)
    rank[order] = np.arange(n_p, dtype=np.int64)

    n_slots = len(names) * len(ths)

    def match_slots(
        pp: npt.NDArray[np.int64], pg: npt.NDArray[np.int64], pd: NDArrayFloat, ok: NDArrayBool | None
    ) -> npt.NDArray[np.int32]:
        """Greedy matching of slot-encoded pairs (slot * n_p + prediction, slot * n_g + box),
        compressed to the predictions that have a candidate; returns the slot-local box or -1 for
        every (slot, prediction)."""
        full = np.full(n_slots * n_p, -1, dtype=np.int32)
        if len(pp) == 0:
            return full
        new = np.empty(len(pp), dtype=bool)
        new[0] = True
        np.not_equal(pp[1:], pp[:-1], out=new[1:])
        u = pp[new]
        local = np.cumsum(new) - 1
        base = u % n_p
        group = (u // n_p) * n_base_groups + p_group[base]
        m = greedy_match(rank[base], group, local, pg, pd, n_slots * n_g, presorted=True, pair_ok=ok)
        full[u] = np.where(m >= 0, m % max(n_g, 1), -1)
        return full

    pair_tol = {s: None if tol[s] is None else tol[s][pair_gt] for s in names}

    def within(s: str, k: int) -> NDArrayBool:
        t = pair_tol[s]
        return pair_dist < ths[k] if t is None else pair_dist < ths[k] + t

    def slot_pairs(masks: list[tuple[int, NDArrayBool]]) -> tuple[Any, Any, Any]:
        if not masks:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        pp = [pair_pred[m] + slot * n_p for slot, m in masks]
        pg = [pair_gt[m] + slot * n_g for slot, m in masks]
        pd = [pair_dist[m] for _, m in masks]
        return np.concatenate(pp), np.concatenate(pg), np.concatenate(pd)

    # pass 1: target sets
    masks1, oks = [], []
    for si, s in enumerate(names):
        t_max = 0.0 if tol[s] is None or not target[s].any() else float(tol[s][target[s]].max())
        for k in range(len(ths)):
            slot = si * len(ths) + k
            if paper:  # every box of G that could be nearer than an admissible one; ok = admissible
                look = target[s][pair_gt] & (pair_dist < ths[k] + t_max)
                masks1.append((slot, look))
                oks.append(within(s, k)[look])
            else:
                masks1.append((slot, target[s][pair_gt] & within(s, k)))
    pp, pg, pd = slot_pairs(masks1)
    match = match_slots(pp, pg, pd, np.concatenate(oks) if paper and oks else None)
    # pass 2: ignore sets, for the predictions left unmatched
    ignored = np.zeros(n_slots * n_p, dtype=bool)
    masks2 = []
    for si, s in enumerate(names):
        ign = ignore[s]
        if ign is None:
            continue
        for k in range(len(ths)):
            slot = si * len(ths) + k
            free_pred = match[slot * n_p + pair_pred] < 0
            if paper:  # any box of I within the fixed d_th absorbs the prediction
                near = ign[pair_gt] & (pair_dist < ths[k]) & free_pred
                ignored[slot * n_p + pair_pred[near]] = True
            else:
                masks2.append((slot, ign[pair_gt] & within(s, k) & free_pred))
    if not paper:
        pp, pg, pd = slot_pairs(masks2)
        ignored = match_slots(pp, pg, pd, None) >= 0

    class_order = [order[p_cls[order] == c] for c in range(n_classes)]
    out: dict[str, dict[str, Any]] = {}
    for si, s in enumerate(names):
        label_aps: dict[str, dict[float, float]] = {}
        label_tp: dict[str, dict[str, float]] = {}
        counts: dict[str, dict[str, int]] = {}
        for c, cname in enumerate(DETECTION_NAMES):
            npos = int(np.count_nonzero(target[s] & (g_cls == c)))
            oc = class_order[c]
            label_aps[cname] = {}
            md_tp = MetricData.no_predictions()
            for k, th in enumerate(ths):
                slot = si * len(ths) + k
                m = match[slot * n_p + oc]
                keep = ~ignored[slot * n_p + oc]
                m, idx = m[keep], oc[keep]
                is_tp = m >= 0
                errs = None
                if k == k_tp:
                    period = np.pi if cname == "barrier" else 2 * np.pi
                    errs = _match_errors(gt, preds, pi[idx[is_tp]], gi[m[is_tp]], period)
                    counts[cname] = {
                        "num_gt": npos,
                        "num_tp": int(is_tp.sum()),
                        "num_fp": int((~is_tp).sum()),
                        "num_ignored": int((~keep).sum()),
                    }
                md = accumulate(is_tp, p_score[idx], npos, errs)
                label_aps[cname][th] = calc_ap(md)
                if k == k_tp:
                    md_tp = md
            excluded = EXCLUDED_TP_METRICS.get(cname, ())
            label_tp[cname] = {
                metric: (np.nan if metric in excluded else calc_tp(md_tp, metric)) for metric in TP_METRICS
            }
        res = _summary(label_aps, label_tp)
        res["label_counts"] = counts
        out[s] = res
    return out
