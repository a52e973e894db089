"""Greedy confidence-ordered matching with per-box thresholds, vectorized (docs/design.md §4).

The rule (nuscenes-devkit `accumulate`, generalised as in the paper's observability-conditioned
evaluation): predictions are taken in descending score order; each one looks at the nearest
still-unmatched target box (BEV centre distance, distance ties going to the box listed first) and is
matched to it iff the distance is below *that box's* threshold (``d_th + tol(box)``, strict ``<``);
otherwise it stays unmatched (it does not displace an earlier match, and a farther box with a larger
tolerance is not tried). With one threshold for every box this is exactly the devkit's rule.
`greedy_match` takes the pairs a prediction may look at and, in ``pair_ok``, which of them are within
the box's threshold; without ``pair_ok`` every given pair is admissible, which is the earlier
"nearest *admissible* box" rule (kept for `ignore_rule="one-to-one"`).

Vectorization. Greedy matching only interacts within an independent *group* (one class in one
sample; for several thresholds or subsets at once, one group per (subset, threshold, class,
sample)). The global score order therefore only matters inside a group, and the matcher works in
rounds: round ``r`` takes the ``r``-th prediction (in score order) of every group at once, among the
predictions that have at least one candidate box. Within a round no two predictions compete for a
box, so each takes the first still-free box of its candidate list, pre-sorted by (distance, box
index). The number of rounds is the largest number of candidate-bearing predictions in one group;
each round is a handful of NumPy operations over the round's candidate pairs, and the total work is
linear in the number of candidate pairs.

`candidate_pairs` builds those pairs: every (prediction, box) of the same group, with the devkit's
centre distance (``sqrt(dot(d, d))`` of the xy difference, the same floating-point operations as its
``np.linalg.norm``, so ties and threshold comparisons fall the same way).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from beyondsight.core.types import NDArrayFloat, NDArrayInt


def norm2d(d: NDArrayFloat) -> NDArrayFloat:
    """Row norms of (N, 2) vectors computed as ``np.linalg.norm`` does (``sqrt(dot(x, x))``).

    A batched matrix product goes through the same BLAS dot as the devkit's per-pair norm, so the
    result is bit-identical (a plain ``x*x + y*y`` differs in the last bit in ~8% of cases).
    """
    d = np.ascontiguousarray(d, dtype=np.float64)
    if d.shape[0] == 0:
        return np.zeros(0)
    return np.sqrt(np.matmul(d[:, None, :], d[:, :, None])[:, 0, 0])


def candidate_pairs(
    pred_group: NDArrayInt,
    pred_xy: NDArrayFloat,
    gt_group: NDArrayInt,
    gt_xy: NDArrayFloat,
    gt_radius: NDArrayFloat | None = None,
    closer_too: bool = False,
) -> tuple[NDArrayInt, NDArrayInt, NDArrayFloat]:
    """All (prediction, box) pairs of the same group with their BEV centre distance.

    pred_group (P,), pred_xy (P, 2), gt_group (G,), gt_xy (G, 2); if ``gt_radius`` (G,) is given only
    pairs with ``distance < gt_radius[box]`` are kept, and with ``closer_too`` also every pair no
    farther than the farthest such pair of its prediction (the boxes that could be the nearest free
    one when a box within its radius is free). Returns ``(pair_pred, pair_gt, distance)`` sorted by
    (prediction, distance, box index).
    """
    pred_group = np.asarray(pred_group, dtype=np.int64)
    gt_group = np.asarray(gt_group, dtype=np.int64)
    g_order = np.argsort(gt_group, kind="stable")
    gs = gt_group[g_order]
    lo = np.searchsorted(gs, pred_group, side="left")
    hi = np.searchsorted(gs, pred_group, side="right")
    n = hi - lo
    total = int(n.sum())
    pair_pred = np.repeat(np.arange(len(pred_group), dtype=np.int64), n)
    within = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
    pair_gt = g_order[np.repeat(lo, n) + within]
    dist = norm2d(pred_xy[pair_pred] - gt_xy[pair_gt])
    if gt_radius is not None:
        keep = dist < gt_radius[pair_gt]
        if closer_too and total:
            # pairs are contiguous per prediction here (repeat of arange): one reduceat, no Python loop
            starts = (np.cumsum(n) - n)[n > 0]
            reach = np.full(len(pred_group), -np.inf)
            reach[n > 0] = np.maximum.reduceat(np.where(keep, dist, -np.inf), starts)
            keep |= dist <= reach[pair_pred]
        pair_pred, pair_gt, dist = pair_pred[keep], pair_gt[keep], dist[keep]
    o = np.lexsort((pair_gt, dist, pair_pred))
    return pair_pred[o], pair_gt[o], dist[o]


def _order_by_group_then_rank(grp: NDArrayInt, rank: NDArrayInt) -> NDArrayInt:
    """Indices sorting by (group, rank); one int64 key when it fits (several times faster than lexsort)."""
    if len(grp) and grp.min() >= 0 and rank.min() >= 0:
        g1, r1 = int(grp.max()) + 1, int(rank.max()) + 1
        if g1 * r1 < 2**62:
            return np.argsort(grp * r1 + rank)  # keys are unique: ranks are unique within a group
    return np.lexsort((rank, grp))


def greedy_match(
    pred_rank: NDArrayInt,
    pred_group: NDArrayInt,
    pair_pred: NDArrayInt,
    pair_gt: NDArrayInt,
    pair_dist: NDArrayFloat,
    n_gt: int,
    presorted: bool = False,
    pair_ok: npt.NDArray[np.bool_] | None = None,
) -> NDArrayInt:
    """Greedy matching of P predictions to n_gt boxes over the pairs given.

    pred_rank (P,): processing order (lower first; unique within a group), pred_group (P,): the
    independent problem of each prediction; a box may only appear in pairs of one group. The pairs
    (M,) are those a prediction may look at; ``pair_ok`` (M,) says which are within the box's
    threshold: a prediction takes its nearest free box iff that pair is ok (None: every pair is ok).
    ``presorted``: the pairs are already sorted by (prediction, distance, box index). Returns (P,)
    the matched box or -1.
    """
    pred_rank = np.asarray(pred_rank, dtype=np.int64)
    n_pred = pred_rank.shape[0]
    match = np.full(n_pred, -1, dtype=np.int64)
    if len(pair_pred) == 0:
        return match
    ok_all = np.ones(len(pair_pred), dtype=bool) if pair_ok is None else np.asarray(pair_ok, dtype=bool)
    if not presorted:
        o = np.lexsort((pair_gt, pair_dist, pair_pred))
        pair_pred, pair_gt, ok_all = pair_pred[o], pair_gt[o], ok_all[o]
    # candidate lists: one contiguous segment of pairs per prediction
    new = np.empty(len(pair_pred), dtype=bool)
    new[0] = True
    np.not_equal(pair_pred[1:], pair_pred[:-1], out=new[1:])
    seg_start = np.flatnonzero(new)
    seg_len = np.diff(np.append(seg_start, len(pair_pred)))
    cand = pair_pred[seg_start]
    # rank of each candidate-bearing prediction within its group
    grp = np.asarray(pred_group, dtype=np.int64)[cand]
    crank = pred_rank[cand]
    o = _order_by_group_then_rank(grp, crank)
    g_sorted = grp[o]
    first = np.empty(len(o), dtype=bool)
    first[0] = True
    np.not_equal(g_sorted[1:], g_sorted[:-1], out=first[1:])
    pos = np.arange(len(o), dtype=np.int64)
    group_start = np.maximum.accumulate(np.where(first, pos, 0))
    rank_in_group = np.empty(len(o), dtype=np.int64)
    rank_in_group[o] = pos - group_start
    # rounds
    small = rank_in_group.astype(np.int16) if rank_in_group.max() < np.iinfo(np.int16).max else rank_in_group
    by_round = np.argsort(small, kind="stable")  # radix sort for int16
    bounds = np.searchsorted(rank_in_group[by_round], np.arange(int(rank_in_group.max()) + 2))
    free = np.ones(n_gt, dtype=bool)
    for r in range(len(bounds) - 1):
        a = by_round[bounds[r] : bounds[r + 1]]
        starts, lens = seg_start[a], seg_len[a]
        if (lens == 1).all():
            g = pair_gt[starts]
            ok = free[g] & ok_all[starts]
            g = g[ok]
            free[g] = False
            match[cand[a[ok]]] = g
            continue
        offs = np.cumsum(lens) - lens
        total = int(lens.sum())
        idx = np.repeat(starts - offs, lens) + np.arange(total, dtype=np.int64)
        seg = np.repeat(np.arange(len(a), dtype=np.int64), lens)
        g = pair_gt[idx]
        hit = np.flatnonzero(free[g])
        if hit.size == 0:
            continue
        s = seg[hit]
        keep = np.empty(len(s), dtype=bool)
        keep[0] = True
        np.not_equal(s[1:], s[:-1], out=keep[1:])
        hit, s = hit[keep], s[keep]
        ok = ok_all[idx[hit]]
        hit, s = hit[ok], s[ok]
        g = g[hit]
        free[g] = False
        match[cand[a[s]]] = g
    return match
