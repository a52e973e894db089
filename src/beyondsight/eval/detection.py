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
from beyondsight.eval.ap import TP_METRICS, MetricData, accumulate, calc_ap, calc_tp, match_tp_errors
from beyondsight.eval.filters import devkit_filter
from beyondsight.eval.inputs import EvalInputError, GroundTruth, PredBoxes, load_gt, load_results
from beyondsight.eval.matching import candidate_pairs, greedy_match
from beyondsight.eval.tolerance_apply import gt_tolerance

SUBSETS: Final[tuple[str, ...]] = ("nuscenes", "obs", "unobs", "all")


MEAN_AP_WEIGHT: Final[int] = 5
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
    box_tol: NDArrayFloat | None = None,
    subsets: Sequence[str] = SUBSETS,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, SubsetSpec]:
    """The standard subsets of docs/design.md §4 (see the module docstring); under ``"one-to-one"`` `all`
    carries the tolerance, as it did in earlier releases. ``box_tol``: the per-box tolerance
    (`tolerance_apply.gt_tolerance`), None for the paper's coefficients."""
    check_ignore_rule(ignore_rule)
    b = gt.boxes
    unknown = [s for s in subsets if s not in SUBSETS]
    if unknown:
        raise ValueError(f"unknown detection subset {unknown[0]!r}; known: {', '.join(SUBSETS)}")
    tol = None
    if any(s != "nuscenes" for s in subsets):
        tol = gt_tolerance(b) if box_tol is None else box_tol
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
    ``tolerance``: see `tolerance_apply` (None: the paper's coefficients); ``ignore_rule``: "any"
    (the paper's) or "one-to-one" (module docstring).
    Returns ``{subset: {"mAP", "NDS", "tp_errors", "tp_scores", "mean_dist_aps", "label_aps",
    "label_tp_errors", "label_counts"}}``; label_aps keys are "0.5", "1.0", "2.0", "4.0".
    """
    g = load_gt(gt)
    p = load_results(results, g)
    box_tol = gt_tolerance(g.boxes, tolerance) if any(s != "nuscenes" for s in subsets) else None
    return evaluate_subsets(g, p, subset_specs(g, box_tol, subsets, ignore_rule), ignore_rule)


def _summary(
    label_aps: dict[str, dict[float, float]], label_tp: dict[str, dict[str, float]]
) -> dict[str, Any]:
    """devkit `DetectionMetrics` properties."""
    mean_dist_aps = {c: np.mean(list(d.values())) for c, d in label_aps.items()}
    mean_ap_value = mean_ap(label_aps)
    tp_errors = {m: float(np.nanmean([label_tp[c][m] for c in DETECTION_NAMES])) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - tp_errors[m]) for m in TP_METRICS}
    nds = float(MEAN_AP_WEIGHT * mean_ap_value + np.sum(list(tp_scores.values())))
    nds = nds / float(MEAN_AP_WEIGHT + len(tp_scores))
    return {
        "mAP": mean_ap_value,
        "NDS": nds,
        "tp_errors": tp_errors,
        "tp_scores": tp_scores,
        "mean_dist_aps": {c: float(v) for c, v in mean_dist_aps.items()},
        "label_aps": {c: {str(th): ap for th, ap in d.items()} for c, d in label_aps.items()},
        "label_tp_errors": label_tp,
    }


# --------------------------------------------------------------------------------------------------
# all subsets at once: filter, pair, match the target sets, then the ignore sets, then score


def _check_specs(specs: Mapping[str, SubsetSpec], n_boxes: int) -> None:
    for name, spec in specs.items():
        for field in ("target", "ignore", "tolerance"):
            arr = getattr(spec, field)
            if arr is not None and np.shape(arr) != (n_boxes,):
                raise EvalInputError(f"subset {name!r}: field {field!r}: must have one value per GT box")


@dataclass(frozen=True)
class _Filtered:
    """The boxes and predictions the devkit's filters keep (gi, pi: indices), their classes,
    matching groups (class x sample) and the predictions' global rank (devkit order)."""

    gi: npt.NDArray[np.int64]
    pi: npt.NDArray[np.int64]
    g_cls: npt.NDArray[np.int64]
    p_cls: npt.NDArray[np.int64]
    p_score: NDArrayFloat
    g_group: npt.NDArray[np.int64]
    p_group: npt.NDArray[np.int64]
    n_base_groups: int
    order: npt.NDArray[np.int64]
    rank: npt.NDArray[np.int64]


def devkit_order(score: NDArrayFloat) -> npt.NDArray[np.int64]:
    """The devkit's processing order of predictions with ``score`` (in file order):
    ``sorted((score, idx))[::-1]``, ties broken by the later prediction first; one global rank is
    consistent within every class."""
    return np.lexsort((np.arange(len(score)), score))[::-1]


def _kept(
    match: npt.NDArray[np.int32], ignored: NDArrayBool, offset: int, ranked: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int32]]:
    """Of the filtered predictions ``ranked`` (in score order), those the slot starting at
    ``offset`` does not ignore, and the box each matched there (-1: a false positive)."""
    idx = ranked[~ignored[offset + ranked]]
    return idx, match[offset + idx]


def _filter(gt: GroundTruth, preds: PredBoxes) -> _Filtered:
    b = gt.boxes
    n_samples = len(gt.sample_tokens)
    gi = np.flatnonzero(devkit_filter(b, gt.bike_racks))
    pi = np.flatnonzero(devkit_filter(preds, gt.bike_racks))
    g_cls = b.detection_class[gi]
    p_cls = preds.detection_class[pi]
    p_score = preds.score[pi]
    order = devkit_order(p_score)
    rank = np.empty(len(pi), dtype=np.int64)
    rank[order] = np.arange(len(pi), dtype=np.int64)
    return _Filtered(
        gi,
        pi,
        g_cls,
        p_cls,
        p_score,
        g_cls * n_samples + b.sample[gi],
        p_cls * n_samples + preds.sample[pi],
        len(DETECTION_NAMES) * max(n_samples, 1),
        order,
        rank,
    )


class _SlotMatcher:
    """Greedy matching for every (subset, threshold) slot at once: the candidate pairs are found
    once, and each slot's pairs are encoded as (slot * n_p + prediction, slot * n_g + box)."""

    def __init__(
        self,
        f: _Filtered,
        pair_pred: npt.NDArray[np.int64],
        pair_gt: npt.NDArray[np.int64],
        pair_dist: NDArrayFloat,
        n_slots: int,
    ) -> None:
        self.f = f
        self.pair_pred, self.pair_gt, self.pair_dist = pair_pred, pair_gt, pair_dist
        self.n_p, self.n_g, self.n_slots = len(f.pi), len(f.gi), n_slots

    def within(self, th: float, pair_tol: NDArrayFloat | None) -> NDArrayBool:
        """Pairs closer than ``th`` plus the box's tolerance ``pair_tol`` (per pair; strict)."""
        return self.pair_dist < th if pair_tol is None else self.pair_dist < th + pair_tol

    def pairs(self, masks: list[tuple[int, NDArrayBool]]) -> tuple[Any, Any, Any]:
        """The slot-encoded pairs selected by ``(slot, mask over the candidate pairs)``."""
        if not masks:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        pp = [self.pair_pred[m] + slot * self.n_p for slot, m in masks]
        pg = [self.pair_gt[m] + slot * self.n_g for slot, m in masks]
        pd = [self.pair_dist[m] for _, m in masks]
        return np.concatenate(pp), np.concatenate(pg), np.concatenate(pd)

    def match(
        self, pp: npt.NDArray[np.int64], pg: npt.NDArray[np.int64], pd: NDArrayFloat, ok: NDArrayBool | None
    ) -> npt.NDArray[np.int32]:
        """Greedy matching of slot-encoded pairs, compressed to the predictions that have a
        candidate; the slot-local box or -1 for every (slot, prediction)."""
        full = np.full(self.n_slots * self.n_p, -1, dtype=np.int32)
        if len(pp) == 0:
            return full
        new = np.empty(len(pp), dtype=bool)
        new[0] = True
        np.not_equal(pp[1:], pp[:-1], out=new[1:])
        u = pp[new]
        local = np.cumsum(new) - 1
        base = u % self.n_p
        group = (u // self.n_p) * self.f.n_base_groups + self.f.p_group[base]
        m = greedy_match(
            self.f.rank[base], group, local, pg, pd, self.n_slots * self.n_g, presorted=True, pair_ok=ok
        )
        full[u] = np.where(m >= 0, m % max(self.n_g, 1), -1)
        return full


def _match_targets(
    sm: _SlotMatcher,
    target: dict[str, NDArrayBool],
    tol: dict[str, NDArrayFloat | None],
    paper: bool,
) -> npt.NDArray[np.int32]:
    """Pass 1: every slot's predictions against its target set G."""
    ths = DIST_THRESHOLDS
    masks, oks = [], []
    for si, s in enumerate(target):
        t_max = 0.0 if tol[s] is None or not target[s].any() else float(tol[s][target[s]].max())
        pair_tol = None if tol[s] is None else tol[s][sm.pair_gt]
        for k, th in enumerate(ths):
            slot = si * len(ths) + k
            if paper:  # every box of G that could be nearer than an admissible one; ok = admissible
                look = target[s][sm.pair_gt] & (sm.pair_dist < th + t_max)
                masks.append((slot, look))
                oks.append(sm.within(th, pair_tol)[look])
            else:
                masks.append((slot, target[s][sm.pair_gt] & sm.within(th, pair_tol)))
    pp, pg, pd = sm.pairs(masks)
    return sm.match(pp, pg, pd, np.concatenate(oks) if paper and oks else None)


def _match_ignores(
    sm: _SlotMatcher,
    match: npt.NDArray[np.int32],
    ignore: dict[str, NDArrayBool | None],
    tol: dict[str, NDArrayFloat | None],
    paper: bool,
) -> NDArrayBool:
    """Pass 2: which (slot, prediction) left unmatched an ignore set I drops."""
    ths = DIST_THRESHOLDS
    ignored = np.zeros(sm.n_slots * sm.n_p, dtype=bool)
    masks = []
    for si, s in enumerate(ignore):
        ign = ignore[s]
        if ign is None:
            continue
        for k, th in enumerate(ths):
            slot = si * len(ths) + k
            free_pred = match[slot * sm.n_p + sm.pair_pred] < 0
            if paper:  # any box of I within the fixed d_th absorbs the prediction
                near = ign[sm.pair_gt] & (sm.pair_dist < th) & free_pred
                ignored[slot * sm.n_p + sm.pair_pred[near]] = True
            else:
                pair_tol = None if tol[s] is None else tol[s][sm.pair_gt]
                masks.append((slot, ign[sm.pair_gt] & sm.within(th, pair_tol) & free_pred))
    if paper:
        return ignored
    pp, pg, pd = sm.pairs(masks)
    return sm.match(pp, pg, pd, None) >= 0


def _subset_metrics(
    gt: GroundTruth,
    preds: PredBoxes,
    f: _Filtered,
    si: int,
    target: NDArrayBool,
    match: npt.NDArray[np.int32],
    ignored: NDArrayBool,
) -> dict[str, Any]:
    """AP per class and threshold, TP errors at `DIST_TH_TP`, counts and the summary of subset
    ``si`` from the slot matches."""
    ths = DIST_THRESHOLDS
    k_tp = list(ths).index(DIST_TH_TP)
    n_p = len(f.pi)
    label_aps: dict[str, dict[float, float]] = {}
    label_tp: dict[str, dict[str, float]] = {}
    counts: dict[str, dict[str, int]] = {}
    for c, cname in enumerate(DETECTION_NAMES):
        npos = int(np.count_nonzero(target & (f.g_cls == c)))
        oc = f.order[f.p_cls[f.order] == c]
        label_aps[cname] = {}
        md_tp = MetricData.no_predictions()
        for k, th in enumerate(ths):
            idx, m = _kept(match, ignored, (si * len(ths) + k) * n_p, oc)
            is_tp = m >= 0
            errs = None
            if k == k_tp:
                period = np.pi if cname == "barrier" else 2 * np.pi
                errs = match_tp_errors(gt.boxes, preds, f.pi[idx[is_tp]], f.gi[m[is_tp]], period)
                counts[cname] = {
                    "num_gt": npos,
                    "num_tp": int(is_tp.sum()),
                    "num_fp": int((~is_tp).sum()),
                    "num_ignored": len(oc) - len(idx),
                }
            md = accumulate(is_tp, f.p_score[idx], npos, errs)
            label_aps[cname][th] = calc_ap(md)
            if k == k_tp:
                md_tp = md
        excluded = EXCLUDED_TP_METRICS.get(cname, ())
        label_tp[cname] = {
            metric: (np.nan if metric in excluded else calc_tp(md_tp, metric)) for metric in TP_METRICS
        }
    res = _summary(label_aps, label_tp)
    res["label_counts"] = counts
    return res


@dataclass(frozen=True)
class SubsetMatches:
    """The matching of every subset of ``specs`` (in order) at every threshold: what the metrics
    are computed from. ``match`` / ``ignored`` are (slots * P,) over the filtered predictions
    ``filtered.pi``, slot ``si * len(DIST_THRESHOLDS) + k`` for subset ``si`` and threshold ``k``:
    the matched box (index into ``filtered.gi``) or -1, and whether the ignore set dropped it;
    ``target`` is each subset's G over ``filtered.gi``; ``box_position`` / ``pred_position`` give
    every GT box / prediction its index among the filtered ones (-1: filtered out).

    A prediction's outcome depends only on its own sample (matching is within class x sample, in
    score order, and a sample's predictions keep their relative order in any split that holds the
    sample), which `bootstrap` uses to score scene draws without matching again."""

    filtered: _Filtered
    target: dict[str, NDArrayBool]
    match: npt.NDArray[np.int32]
    ignored: NDArrayBool
    box_position: npt.NDArray[np.int64]
    pred_position: npt.NDArray[np.int64]

    def split_mean_aps(
        self, box_rows: npt.NDArray[np.int64], pred_rows: npt.NDArray[np.int64]
    ) -> list[float]:
        """The mAP of every subset on another split made of the same samples: its GT boxes and
        predictions are ``box_rows`` / ``pred_rows`` (indices into this matching's arrays, repeated
        for a sample that occurs more than once, predictions in the new split's file order). Equal
        bit for bit to `evaluate_subsets` on that split: only the score order is new."""
        f, ths, n_p = self.filtered, DIST_THRESHOLDS, len(self.filtered.pi)
        gpos, ppos = self.box_position[box_rows], self.pred_position[pred_rows]
        gpos, ppos = gpos[gpos >= 0], ppos[ppos >= 0]
        ranked = ppos[devkit_order(f.p_score[ppos])]
        ranked_cls = f.p_cls[ranked]
        by_class = [ranked[ranked_cls == c] for c in range(len(DETECTION_NAMES))]
        out = []
        for si, target in enumerate(self.target.values()):
            npos = np.bincount(f.g_cls[gpos[target[gpos]]], minlength=len(DETECTION_NAMES))
            label_aps: dict[str, dict[float, float]] = {}
            for c, cname in enumerate(DETECTION_NAMES):
                label_aps[cname] = {}
                for k, th in enumerate(ths):
                    idx, m = _kept(self.match, self.ignored, (si * len(ths) + k) * n_p, by_class[c])
                    label_aps[cname][th] = calc_ap(accumulate(m >= 0, f.p_score[idx], int(npos[c]), None))
            out.append(mean_ap(label_aps))
        return out


def match_subsets(
    gt: GroundTruth,
    preds: PredBoxes,
    specs: Mapping[str, SubsetSpec],
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> SubsetMatches:
    """Matching for all subsets, classes and thresholds in one vectorized pass over the target
    sets, then one over the ignore sets, under ``ignore_rule`` (module docstring)."""
    check_ignore_rule(ignore_rule)
    paper = ignore_rule == "any"
    b = gt.boxes
    _check_specs(specs, len(b))
    f = _filter(gt, preds)
    gi = f.gi
    target = {s: np.asarray(spec.target, dtype=bool)[gi] for s, spec in specs.items()}
    ignore = {
        s: None if spec.ignore is None else np.asarray(spec.ignore, bool)[gi] for s, spec in specs.items()
    }
    tol = {
        s: None if spec.tolerance is None else np.asarray(spec.tolerance, float)[gi]
        for s, spec in specs.items()
    }
    if paper:  # the tolerance widens the threshold of the boxes of G only
        tol = {s: None if tol[s] is None else np.where(target[s], tol[s], 0.0) for s in specs}

    # candidate pairs once, within the largest threshold any subset can use (under the paper's rule
    # also the boxes nearer than such a pair: they may be the nearest free box that decides)
    radius = np.full(len(gi), max(DIST_THRESHOLDS))
    for t in tol.values():
        if t is not None:
            radius = np.maximum(radius, max(DIST_THRESHOLDS) + t)
    pair_pred, pair_gt, pair_dist = candidate_pairs(
        f.p_group, preds.translation[f.pi, :2], f.g_group, b.translation[gi, :2], radius, closer_too=paper
    )
    sm = _SlotMatcher(f, pair_pred, pair_gt, pair_dist, len(specs) * len(DIST_THRESHOLDS))
    match = _match_targets(sm, target, tol, paper)
    ignored = _match_ignores(sm, match, ignore, tol, paper)
    box_position, pred_position = np.full(len(b), -1), np.full(len(preds.score), -1)
    box_position[gi], pred_position[f.pi] = np.arange(len(gi)), np.arange(len(f.pi))
    return SubsetMatches(f, target, match, ignored, box_position, pred_position)


def evaluate_subsets(
    gt: GroundTruth,
    preds: PredBoxes,
    specs: Mapping[str, SubsetSpec],
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, dict[str, Any]]:
    """Detection metrics for each `SubsetSpec` under ``ignore_rule`` (module docstring), from
    `match_subsets`."""
    m = match_subsets(gt, preds, specs, ignore_rule)
    return {
        s: _subset_metrics(gt, preds, m.filtered, si, m.target[s], m.match, m.ignored)
        for si, s in enumerate(specs)
    }


def mean_ap(label_aps: Mapping[str, Mapping[float, float]]) -> float:
    """devkit `DetectionMetrics.mean_ap`: the mean over classes of the mean over thresholds."""
    return float(np.mean([np.mean(list(d.values())) for d in label_aps.values()]))
