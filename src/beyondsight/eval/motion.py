"""Motion-forecasting metrics minADE, minFDE, MR and EPA per subset obs / unobs / all.

The protocol is UniAD's (Hu et al., "Planning-oriented Autonomous Driving", CVPR 2023) as
SparseDrive reports it (Sun et al., "SparseDrive", 2024), with the target set G, the ignore set I and
the per-box tolerance of the paper's observability-conditioned evaluation (docs/design.md §4).

Classes. ``car`` = car, truck, bus, trailer, construction_vehicle, motorcycle, bicycle; ``pedestrian``
= pedestrian (barrier and traffic cone take no part). Matching is within these two groups, so a
predicted truck can match a GT car.

Boxes. As SparseDrive's `motion_eval_uniad`, which renames the classes before the devkit's
`filter_eval_boxes`: GT and predictions are kept when their BEV distance to the ego is below the
range of their *motion* class (car 50 m, pedestrian 40 m; so bicycles and motorcycles count to 50 m)
and the bike-rack rule does not apply (it only knows the names bicycle / motorcycle). Predictions
also need ``detection_score >= 0.2`` and a ``trajs`` field (``(K, 12, 2)`` global positions at
0.5 .. 6 s; predictions without one, or with K = 0 modes, take no part).

Matching (`beyondsight.eval.matching`), the detection rule of docs/design.md §4 at the 2 m threshold:
predictions in descending score order (ties: the later one in the file first, as the devkit) look at
the nearest unmatched box of G of their sample and class group and take it when it lies within
``2 m + tol(box)`` (BEV centre distance, strict ``<``); of the rest, those within 2 m of any box of I
are dropped; what is left are false positives. ``ignore_rule="one-to-one"`` is the earlier, stricter
rule (`detection`'s module docstring).

Errors of a match, over the GT's valid future steps (``future_mask``) only, with ``d[k, t]`` the
L2 distance between mode k and the GT at step t:
``ADE_k = mean_t d[k, t]``, ``FDE_k = d[k, t_last]`` (t_last the last valid step),
``minADE = min_k ADE_k``, ``minFDE = min_k FDE_k``, ``MR = 1[min_k max_t d[k, t] > 2 m]``.
A GT box without any valid future step (the end of its scene) gets errors 0 (SparseDrive's
`prediction_metrics` quirk, kept so the numbers compare with published ones).

Aggregation (nuScenes `calc_tp` style, as UniAD): each error list in score order becomes its
NaN-skipping cumulative mean, interpolated at the 101 recall points as a function of confidence, and
averaged over recall 0.1 .. the maximum recall reached. Where the devkit would return 1 (no true
positive, maximum recall below 0.1) or every error is NaN, the metric is NaN (null in metrics.json).

``EPA = (hits - 0.5 * FP) / |G|`` (UniAD's end-to-end prediction accuracy), hits = matches whose
``minFDE < 2 m``, FP = the false positives above; NaN when G is empty. A perfect forecast gives
minADE = minFDE = MR = 0 and EPA = 1; every false positive lowers EPA by 0.5 / |G|.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Final

import numpy as np

from beyondsight.core.classes import CLASS_RANGE, DETECTION_NAMES
from beyondsight.core.types import NDArrayBool, NDArrayFloat, NDArrayInt
from beyondsight.eval.ap import MIN_RECALL, accumulate, calc_tp
from beyondsight.eval.detection import (
    DEFAULT_IGNORE_RULE,
    SubsetSpec,
    check_ignore_rule,
    devkit_order,
    subset_specs,
)
from beyondsight.eval.filters import SCORE_THRESHOLD
from beyondsight.eval.inputs import TRAJ_STEPS, BoxArrays, BoxFutures, GroundTruth, PredBoxes
from beyondsight.eval.matching import candidate_pairs, greedy_match

MOTION_SUBSETS: Final[tuple[str, ...]] = ("obs", "unobs", "all")
#: motion class -> detection classes (UniAD's mapping).
MOTION_CLASSES: Final[dict[str, tuple[str, ...]]] = {
    "car": ("car", "truck", "bus", "trailer", "construction_vehicle", "motorcycle", "bicycle"),
    "pedestrian": ("pedestrian",),
}
#: centre-distance threshold of the matching (m).
MATCH_DIST: Final[float] = 2.0
#: a forecast misses (MR) / hits (EPA) by this final or maximal displacement (m).
MISS_DIST: Final[float] = 2.0
#: weight of a false positive in EPA.
EPA_FP_WEIGHT: Final[float] = 0.5
MOTION_METRICS: Final[tuple[str, ...]] = ("minADE", "minFDE", "MR")

#: detection class index -> motion class index (-1: none).
_MOTION_OF_CLASS = np.array(
    [
        next((i for i, members in enumerate(MOTION_CLASSES.values()) if n in members), -1)
        for n in DETECTION_NAMES
    ],
    dtype=np.int64,
)
#: motion class index -> range (m): the devkit's range of the class name it is renamed to.
_MOTION_RANGE = np.array([CLASS_RANGE[c] for c in MOTION_CLASSES], dtype=np.float64)


def motion_filter(boxes: BoxArrays) -> NDArrayBool:
    """(N,) boxes of a motion class within its range (see the module docstring)."""
    cls = _MOTION_OF_CLASS[boxes.detection_class]
    return (cls >= 0) & (boxes.ego_dist < _MOTION_RANGE[np.maximum(cls, 0)])


def match_within(
    rank: NDArrayInt,
    p_group: NDArrayInt,
    p_xy: NDArrayFloat,
    g_group: NDArrayInt,
    g_xy: NDArrayFloat,
    radius: NDArrayFloat,
    target: NDArrayBool,
    ignore: NDArrayBool | None,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
    ignore_radius: float = MATCH_DIST,
) -> tuple[NDArrayInt, NDArrayBool]:
    """Greedy matching to the target set, then to the ignore set (docs/design.md §4, ``ignore_rule`` as in
    `detection`).

    rank (P,) processing order, groups (P,) / (G,) the independent problems, radius (G,) each box's
    threshold (under "any" boxes of I use the fixed ``ignore_radius``). Returns the matched box of
    each prediction (-1: none) and whether it was ignored.
    """
    check_ignore_rule(ignore_rule)
    if ignore_rule == "one-to-one":
        pp, pg, pd = candidate_pairs(p_group, p_xy, g_group, g_xy, radius)
        sel = target[pg]
        match = greedy_match(rank, p_group, pp[sel], pg[sel], pd[sel], len(g_xy), presorted=True)
        ignored = np.zeros(len(rank), dtype=bool)
        if ignore is not None:
            sel = ignore[pg] & (match[pp] < 0)
            ignored = greedy_match(rank, p_group, pp[sel], pg[sel], pd[sel], len(g_xy), presorted=True) >= 0
        return match, ignored
    radius = np.where(target, radius, ignore_radius)
    pp, pg, pd = candidate_pairs(p_group, p_xy, g_group, g_xy, radius, closer_too=True)
    sel = target[pg]
    ok = pd[sel] < radius[pg[sel]]
    match = greedy_match(rank, p_group, pp[sel], pg[sel], pd[sel], len(g_xy), presorted=True, pair_ok=ok)
    ignored = np.zeros(len(rank), dtype=bool)
    if ignore is not None:
        near = ignore[pg] & (pd < ignore_radius) & (match[pp] < 0)
        ignored[pp[near]] = True
    return match, ignored


def trajectory_errors(
    trajs: NDArrayFloat, future: NDArrayFloat, valid: NDArrayBool
) -> tuple[float, float, float]:
    """(minADE, minFDE, MR) of one forecast ``trajs`` (K, 12, 2) against ``future`` (12, 2) over the
    ``valid`` (12,) steps; 0 for all three when no step is valid (SparseDrive)."""
    ade, fde, mr = batch_trajectory_errors([trajs], future[None], valid[None])
    return float(ade[0]), float(fde[0]), float(mr[0])


def batch_trajectory_errors(
    trajs: Sequence[NDArrayFloat], future: NDArrayFloat, valid: NDArrayBool
) -> tuple[NDArrayFloat, NDArrayFloat, NDArrayFloat]:
    """`trajectory_errors` of M forecasts at once: ``trajs`` M arrays (K_m, 12, 2), ``future``
    (M, 12, 2), ``valid`` (M, 12); modes are padded to the largest K with NaN (never the minimum)."""
    m = len(trajs)
    if m == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    k = max(t.shape[0] for t in trajs)
    pad = np.full((m, max(k, 1), TRAJ_STEPS, 2), np.nan)
    for i, t in enumerate(trajs):
        pad[i, : t.shape[0]] = t
    d = np.sqrt(np.sum((pad - np.where(valid[..., None], future, 0.0)[:, None]) ** 2, axis=-1))  # (M, K, 12)
    n_valid = valid.sum(axis=1)
    any_valid = n_valid > 0
    last = np.where(any_valid, TRAJ_STEPS - 1 - np.argmax(valid[:, ::-1], axis=1), 0)
    w = valid[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        ade_k = np.where(w, d, 0.0).sum(axis=-1) / n_valid[:, None]
        ade_k = np.where(np.isnan(pad[..., 0, 0]), np.inf, ade_k)
        fde_k = np.take_along_axis(d, np.broadcast_to(last[:, None, None], (m, d.shape[1], 1)), axis=-1)[
            ..., 0
        ]
        fde_k = np.where(np.isnan(fde_k), np.inf, fde_k)
        max_k = np.where(w, d, -np.inf).max(axis=-1)
        max_k = np.where(np.isnan(max_k), np.inf, max_k)
    ade = np.where(any_valid, ade_k.min(axis=1), 0.0)
    fde = np.where(any_valid, fde_k.min(axis=1), 0.0)
    mr = np.where(any_valid, (max_k.min(axis=1) > MISS_DIST).astype(float), 0.0)
    return ade, fde, mr


def _tp_style(
    is_tp: NDArrayBool, conf: NDArrayFloat, npos: int, errors: dict[str, NDArrayFloat]
) -> dict[str, float]:
    out = {m: np.nan for m in errors}
    if npos == 0 or not is_tp.any():
        return out
    md = accumulate(is_tp, conf, npos, errors)
    if md.max_recall_ind < round(100 * MIN_RECALL) + 1:  # where the devkit's calc_tp returns 1
        return out
    for m, values in errors.items():
        if not np.isnan(values).all():
            out[m] = calc_tp(md, m)
    return out


def evaluate_motion(
    gt: GroundTruth,
    preds: PredBoxes,
    box_tol: NDArrayFloat | None = None,
    subsets: Sequence[str] = MOTION_SUBSETS,
    specs: Mapping[str, SubsetSpec] | None = None,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
) -> dict[str, dict[str, dict[str, float | int]]]:
    """Motion metrics ``{subset: {motion class: {"minADE", "minFDE", "MR", "EPA", "num_gt",
    "num_tp", "num_fp", "num_hits"}}}`` (see the module docstring). ``gt`` needs its `BoxFutures`
    (`load_gt(..., need=("futures",))`); ``box_tol`` the per-box tolerance
    (`tolerance_apply.gt_tolerance`, None: the paper's); ``specs`` overrides the subsets of
    docs/design.md §4 (`detection.subset_specs`)."""
    check_ignore_rule(ignore_rule)
    futures: BoxFutures = gt.require("futures", "motion")
    if specs is None:
        unknown = [s for s in subsets if s not in MOTION_SUBSETS]
        if unknown:
            raise ValueError(f"unknown motion subset {unknown[0]!r}; known: {', '.join(MOTION_SUBSETS)}")
        specs = subset_specs(gt, box_tol, subsets, ignore_rule)
    b = gt.boxes
    n_samples = max(len(gt.sample_tokens), 1)
    future, valid = futures.xy, futures.valid
    g_cls = _MOTION_OF_CLASS[b.detection_class]
    gi = np.flatnonzero(motion_filter(b))
    p_cls = _MOTION_OF_CLASS[preds.detection_class]
    cand = np.flatnonzero(motion_filter(preds) & (preds.score >= SCORE_THRESHOLD))
    trajs_all = preds.trajs[cand]
    with_traj = np.array([t is not None and t.shape[0] > 0 for t in trajs_all], dtype=bool)
    pi = cand[with_traj]
    trajs = [t for t, ok in zip(trajs_all, with_traj, strict=True) if ok]
    score = preds.score[pi]
    order = devkit_order(score)
    rank = np.empty(len(pi), dtype=np.int64)
    rank[order] = np.arange(len(pi))
    p_group = p_cls[pi] * n_samples + preds.sample[pi]
    g_group = g_cls[gi] * n_samples + b.sample[gi]

    out: dict[str, dict[str, dict[str, float | int]]] = {}
    for s, spec in specs.items():
        tol = np.zeros(len(gi)) if spec.tolerance is None else np.asarray(spec.tolerance, float)[gi]
        target = np.asarray(spec.target, bool)[gi]
        ignore = None if spec.ignore is None else np.asarray(spec.ignore, bool)[gi]
        match, ignored = match_within(
            rank,
            p_group,
            preds.translation[pi, :2],
            g_group,
            b.translation[gi, :2],
            MATCH_DIST + tol,
            target,
            ignore,
            ignore_rule,
        )
        res: dict[str, dict[str, float | int]] = {}
        for c, cname in enumerate(MOTION_CLASSES):
            npos = int(np.count_nonzero(target & (g_cls[gi] == c)))
            oc = order[(p_cls[pi][order] == c) & ~ignored[order]]
            m = match[oc]
            is_tp = m >= 0
            tp_p, tp_g = oc[is_tp], gi[m[is_tp]]
            errs = np.stack(batch_trajectory_errors([trajs[p] for p in tp_p], future[tp_g], valid[tp_g]), -1)
            errors = {name: errs[:, k] for k, name in enumerate(MOTION_METRICS)}
            metrics: dict[str, float | int] = dict(_tp_style(is_tp, score[oc], npos, errors))
            hits = int(np.count_nonzero(errs[:, 1] < MISS_DIST))
            n_fp = int(np.count_nonzero(~is_tp))
            metrics["EPA"] = (hits - EPA_FP_WEIGHT * n_fp) / npos if npos else np.nan
            metrics.update(num_gt=npos, num_tp=int(is_tp.sum()), num_fp=n_fp, num_hits=hits)
            res[cname] = metrics
        out[s] = res
    return out
