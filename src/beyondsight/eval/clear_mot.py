"""nuscenes-devkit 1.2.0's tracking evaluation (CLEAR-MOT, AMOTA/AMOTP) re-done on arrays.

Why: in the devkit (`TrackingEvaluation.accumulate`, py-motmetrics 1.4.0 underneath) nearly all the
time goes to motmetrics' per-event bookkeeping: a pandas event table built for every frame of every
class and score threshold (``acc.events`` of each frame in the threshold pass, `merge_event_dataframes`,
`MetricsHost.compute`), plus scikit-learn's argument checks around every per-frame distance matrix
and the devkit's `TrackingBox` objects. Here the same computation runs on NumPy arrays: what does not
depend on the score threshold (per-class frame lists, the distance matrix of every frame and set of
kept predictions) is built once and shared by the up to 40 thresholds; the per-frame matching stays a
plain Python loop over frames (it is sequential by nature), with no pandas. It is written by hand
because no maintained library offers a motmetrics-exact accumulation without pandas (motmetrics
itself is the only implementation of its event rules; TrackEval and others count differently).

What is reproduced, exactly (the tests compare against the devkit to 1e-9; in practice bit for bit):

* Tracks: `track_arrays` (the devkit's `create_tracks` and `interpolate_tracks` on arrays).
* Per class, the threshold pass (`compute_thresholds`): all predictions, the scores of the
  predictions whose id is among the frame's MATCH events (SWITCHes do not count; a duplicated id in a
  frame counts twice), sorted, interpolated at ``linspace(0.1, 1, 40).round(12)`` with
  ``np.interp(..., right=0)``, NaN above the recall reached; the thresholds reversed.
* For each distinct threshold (`accumulate_threshold`): predictions with score >= threshold; a
  frame with neither GT nor predictions is skipped (it takes no frame id); distances are
  scikit-learn's ``euclidean_distances`` of the x, y centres, computed with its own floating-point
  operations on the same shapes (`devkit_distances`: ``-2 X Y^T + |X|^2 + |Y|^2``, clipped at 0,
  square root). It differs from a direct ``hypot`` by up to ~2e-8 m at global coordinates of a
  few km, and BLAS rounds the product by shape (a column of a frame's matrix with all predictions
  differs in the last bits from the same column with only the kept ones), so every set of kept
  predictions of a frame gets its own product, never a slice of a larger one; ``>= 2 m`` is no
  edge. Then
  motmetrics 1.4's `MOTAccumulator.update` for each frame, one accumulator per scene
  (``max_switch_time`` infinite, as `MOTAccumulatorCustom` leaves it): previous pairings kept
  where still within 2 m (MATCH), the rest by ``scipy.optimize.linear_sum_assignment`` on the
  matrix with non-edges set to motmetrics' large constant ``2 r c + 1``, pairs on non-edges dropped
  (when the remaining edges share no row or column the assignment is those edges, the unique
  optimum, and the solver is skipped), SWITCH / ASCEND / TRANSFER / MIGRATE by the same state
  (``m``, ``res_m``, ``last_match``, ``hypHistory``, ``last_occurrence``), then MISS and FP.
* The metrics the devkit reads from motmetrics (`MOT_METRIC_MAP`) from the event arrays, with
  motmetrics' event sets (``noraw``: MATCH, SWITCH, MISS, FP) and operations: MOTP the pairwise sum
  of the ``noraw`` distances (0 for MISS / FP) over MATCH + SWITCH, mostly tracked / lost by track
  ratio >= 0.8 / < 0.2, recall (MATCH + SWITCH) / GT, MOTAR, MOTA clipped at 0, FAF, and the
  devkit's fragmentations, TID and LGD; then `accumulate`'s padding (unachieved thresholds NaN,
  repeated thresholds repeated, the worst values when none is achieved) and `TrackingEval`'s
  summary (best-MOTA threshold, AMOTA / AMOTP, sums and nanmeans over classes).

The LAP solver is scipy's, as motmetrics uses when neither ``lapsolver`` nor ``lap`` is installed
(the project's environment; `tests/eval/test_clear_mot.py` checks it).
"""

from __future__ import annotations

import math
import warnings
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from scipy.optimize import linear_sum_assignment

from beyondsight.core.types import NDArrayBool, NDArrayFloat, NDArrayInt
from beyondsight.eval.track_arrays import Tracks

#: the devkit's ``tracking_nips_2019`` settings (checked against the devkit's config in the tests).
DIST_TH_TP: Final[float] = 2.0
MIN_RECALL: Final[float] = 0.1
NUM_THRESHOLDS: Final[int] = 40
METRIC_WORST: Final[Mapping[str, float]] = {
    "amota": 0.0,
    "amotp": 2.0,
    "recall": 0.0,
    "motar": 0.0,
    "mota": 0.0,
    "motp": 2.0,
    "mt": 0.0,
    "ml": -1.0,
    "faf": 500,
    "gt": -1,
    "tp": 0.0,
    "fp": -1.0,
    "fn": -1.0,
    "ids": -1.0,
    "frag": -1.0,
    "tid": 20,
    "lgd": 20,
}
#: the devkit's `TRACKING_METRICS`: summary keys, in its order.
SUMMARY_METRICS: Final[tuple[str, ...]] = (
    "amota",
    "amotp",
    "recall",
    "motar",
    "gt",
    "mota",
    "motp",
    "mt",
    "ml",
    "faf",
    "tp",
    "fp",
    "fn",
    "ids",
    "frag",
    "tid",
    "lgd",
)
#: the per-threshold metrics the devkit keeps (`MOT_METRIC_MAP` values), in its order.
THRESHOLD_METRICS: Final[tuple[str, ...]] = (
    "gt",
    "tp",
    "motar",
    "mota",
    "motp",
    "faf",
    "mt",
    "ml",
    "fp",
    "fn",
    "ids",
    "frag",
    "recall",
    "tid",
    "lgd",
)
_SUMMED: Final[frozenset[str]] = frozenset(("mt", "ml", "tp", "fp", "fn", "ids", "frag"))

#: event types (motmetrics' names); the first four are motmetrics' ``noraw`` events.
MATCH, SWITCH, MISS, FP, ASCEND, TRANSFER, MIGRATE = range(7)
EVENT_NAMES: Final[tuple[str, ...]] = ("MATCH", "SWITCH", "MISS", "FP", "ASCEND", "TRANSFER", "MIGRATE")


def devkit_distances(
    x: NDArrayFloat, ys: Sequence[NDArrayFloat], xx: NDArrayFloat | None = None
) -> NDArrayFloat:
    """scikit-learn's ``euclidean_distances(x, y)`` for each float64 ``(m_k, 2)`` array ``y`` of
    ``ys`` against the ``(n, 2)`` array ``x``, side by side: ``(n, sum m_k)``. Its operations in its
    order (`sklearn.metrics.pairwise._euclidean_distances`: ``-2 x y^T + |x|^2 + |y|^2``, clipped
    at 0, square root), minus its checks. Each matrix product and row norm is computed on its own
    ``y`` (BLAS may round differently by shape, as the devkit's per-frame call does); the rest is
    elementwise, so it runs once for all. ``xx`` (n, 1) ``x``'s squared norms when known."""
    if xx is None:
        xx = np.einsum("ij,ij->i", x, x)[:, np.newaxis]
    d = np.concatenate([x @ y.T for y in ys], axis=1)
    d *= -2  # exact, as sklearn's ``-2 * dot``
    d += xx
    d += np.concatenate([np.einsum("ij,ij->i", y, y) for y in ys])[np.newaxis, :]
    np.maximum(d, 0.0, out=d)
    np.sqrt(d, out=d)
    return d


def motmetrics_assignment(costs: NDArrayFloat) -> list[tuple[int, int]]:
    """motmetrics 1.4's ``linear_sum_assignment(costs)`` with the scipy solver: non-edges (NaN) cost
    ``2 r c + 1`` (r the smaller side, c the largest |edge| + 1), pairs on non-edges dropped."""
    valid = np.isfinite(costs)
    if not costs.size or not valid.any():
        return []
    if valid.all():
        finite = costs.copy()
    else:
        r = min(costs.shape)
        c = np.abs(costs[valid]).max() + 1
        large_constant = 2 * r * c + 1
        finite = np.where(valid, costs, large_constant)
    rids, cids = linear_sum_assignment(finite)
    return [(i, j) for i, j in zip(rids.tolist(), cids.tolist(), strict=True) if valid[i, j]]


@dataclass
class Events:
    """Non-RAW events of one accumulation in motmetrics' table order: ``kind`` (E,) an event type
    (`MATCH`, ...), ``obj`` / ``hyp`` (E,) the object / hypothesis (-1: none; one number per scene
    and id), ``dist`` (E,) the distance (NaN for MISS / FP), ``frame`` (E,) the frame id (frames
    numbered as motmetrics' merged table does); ``n_frames`` the frames with an update."""

    kind: NDArrayInt
    obj: NDArrayInt
    hyp: NDArrayInt
    dist: NDArrayFloat
    frame: NDArrayInt
    n_frames: int


class _Frame:
    """One frame's GT of a class: object numbers, centres and their squared norms."""

    __slots__ = ("objs", "x", "xx")

    def __init__(self, objs: list[int], x: NDArrayFloat) -> None:
        self.objs = objs
        self.x = x
        self.xx = np.einsum("ij,ij->i", x, x)[:, np.newaxis]


class _Preds:
    """One frame's predictions of a class: scores, hypothesis numbers, centres, the negated scores
    in order (how many a threshold keeps) and the positions by descending score."""

    __slots__ = ("by_score", "hyps", "neg_sorted", "scores", "y")

    def __init__(self, scores: list[float], hyps: list[int], y: NDArrayFloat) -> None:
        self.scores = scores
        self.hyps = hyps
        self.y = y
        self.neg_sorted = sorted(-s for s in scores)
        self.by_score = sorted(range(len(scores)), key=lambda j: -scores[j])


class _Pairing:
    """One frame's predictions kept at a threshold and their distances to the frame's GT; depends
    on the threshold only through the number kept, so it is cached. ``preds`` the kept predictions
    (positions in the frame), ``hyps`` their hypotheses, ``pos`` each hypothesis' column (None when
    one repeats), ``edges`` the (row, column) pairs under 2 m in row-major order with ``dist`` their
    distances, ``rows`` the rows with an edge, ``d`` the distance matrix (None without GT)."""

    __slots__ = ("d", "dist", "edges", "hyps", "pos", "preds", "rows")

    def __init__(self, preds: _Preds | None, kept: list[int]) -> None:
        self.preds = kept
        self.hyps = [preds.hyps[j] for j in kept] if preds is not None else []
        self.pos = {h: j for j, h in enumerate(self.hyps)} if len(set(self.hyps)) == len(self.hyps) else None
        self.d: NDArrayFloat | None = None
        self.dist: dict[tuple[int, int], float] = {}
        self.edges: list[tuple[int, int]] = []
        self.rows: list[int] = []

    def costs(self, omask: list[bool], hmask: list[bool]) -> NDArrayFloat:
        """motmetrics' step-2 matrix: no edge (NaN) at >= 2 m and in the rows / columns paired in step 1."""
        assert self.d is not None
        c = np.where(self.d >= DIST_TH_TP, np.nan, self.d)
        c[np.array(omask, dtype=bool), :] = np.nan
        c[:, np.array(hmask, dtype=bool)] = np.nan
        return c


def _pairings(frame: _Frame | None, preds: _Preds | None, kept_sets: list[list[int]]) -> list[_Pairing]:
    """The `_Pairing` of each set of kept predictions of one frame (`devkit_distances` for all
    sets at once)."""
    out = [_Pairing(preds, kept) for kept in kept_sets]
    todo = [p for p in out if p.preds]
    if frame is None or not todo:
        return out
    assert preds is not None
    n_all = len(preds.scores)
    ys = [preds.y if len(p.preds) == n_all else preds.y[p.preds] for p in todo]
    d = devkit_distances(frame.x, ys, frame.xx)
    offsets = np.cumsum([0] + [len(p.preds) for p in todo])
    ii, jj = (d < DIST_TH_TP).nonzero()  # row-major over the sets side by side
    which = np.searchsorted(offsets, jj, side="right") - 1
    by_set = np.argsort(which, kind="stable")  # each set's edges together, still row-major
    rows, cols, vals = ii[by_set], (jj - offsets[which])[by_set], d[ii, jj][by_set]
    bounds = np.searchsorted(which[by_set], np.arange(len(todo) + 1)).tolist()
    for k, p in enumerate(todo):
        a, b = bounds[k], bounds[k + 1]
        r = rows[a:b].tolist()
        p.d = d[:, offsets[k] : offsets[k + 1]]
        p.edges = list(zip(r, cols[a:b].tolist(), strict=True))
        p.dist = dict(zip(p.edges, vals[a:b].tolist(), strict=True))
        p.rows = list(dict.fromkeys(r))
    return out


class ClassData:
    """Everything about one class that does not depend on the score threshold."""

    def __init__(self, gt: Tracks, pred: Tracks, label: int) -> None:
        if not np.array_equal(gt.scene_start, pred.scene_start):
            raise ValueError("GT and predictions must share their frames (scene_start)")
        g = np.flatnonzero(gt.label == label)
        p = np.flatnonzero(pred.label == label)
        n_frames = gt.n_frames
        scene_of_frame = np.repeat(np.arange(len(gt.scene_start) - 1), np.diff(gt.scene_start))
        self.gt_box_count = len(g)
        self.gt_track_ids = len(np.unique(gt.track[g]))
        self.scene_start: list[int] = gt.scene_start.tolist()
        # objects / hypotheses: one number per scene and id (motmetrics' merge makes them distinct)
        gf, pf = gt.frame[g], pred.frame[p]
        obj = _numbering(scene_of_frame[gf], gt.track[g])
        hyp = _numbering(scene_of_frame[pf], pred.track[p])
        gs = np.searchsorted(gf, np.arange(n_frames + 1)).tolist()
        ps = np.searchsorted(pf, np.arange(n_frames + 1)).tolist()
        gxy, pxy = gt.xy[g], pred.xy[p]
        obj_l, hyp_l, score_l = obj.tolist(), hyp.tolist(), pred.score[p].tolist()
        self.frames: list[_Frame | None] = []
        self.preds: list[_Preds | None] = []
        for f in range(n_frames):
            a, b = gs[f], gs[f + 1]
            self.frames.append(_Frame(obj_l[a:b], gxy[a:b].copy()) if b > a else None)
            a, b = ps[f], ps[f + 1]
            self.preds.append(_Preds(score_l[a:b], hyp_l[a:b], pxy[a:b].copy()) if b > a else None)
        self._cache: dict[tuple[int, int], _Pairing] = {}

    def _kept(self, f: int, threshold: float | None) -> int:
        """How many of frame ``f``'s predictions have a score >= ``threshold`` (None: all)."""
        preds = self.preds[f]
        if preds is None:
            return 0
        if threshold is None:
            return len(preds.scores)
        return bisect_right(preds.neg_sorted, -threshold)

    def prepare(self, thresholds: Sequence[float | None]) -> None:
        """Build the pairings of every frame at every threshold at once (frame by frame)."""
        for f in range(len(self.frames)):
            preds = self.preds[f]
            if preds is None:
                continue
            ks = sorted(k for k in {self._kept(f, t) for t in thresholds} if (f, k) not in self._cache)
            if not ks:
                continue
            # the k best scores: those >= the threshold (k never splits a tie), in frame order
            kept_sets = [sorted(preds.by_score[:k]) for k in ks]
            for k, pr in zip(ks, _pairings(self.frames[f], preds, kept_sets), strict=True):
                self._cache[(f, k)] = pr

    def pairing(self, f: int, threshold: float | None) -> _Pairing | None:
        """Frame ``f``'s predictions kept at ``threshold`` (None: all) and their distances to its
        GT; None when there are neither."""
        k = self._kept(f, threshold)
        if k == 0 and self.frames[f] is None:
            return None
        out = self._cache.get((f, k))
        if out is None:
            preds = self.preds[f]
            scores = preds.scores if preds is not None else []
            kept = [j for j, s in enumerate(scores) if threshold is None or s >= threshold]
            out = self._cache[(f, k)] = _pairings(self.frames[f], preds, [kept])[0]
        return out


def _numbering(scene: NDArrayInt, track: NDArrayInt) -> NDArrayInt:
    if not len(scene):
        return np.zeros(0, dtype=np.int64)
    _, inv = np.unique(np.stack([scene, track]), axis=1, return_inverse=True)
    return inv.reshape(-1).astype(np.int64)


def accumulate_threshold(
    cd: ClassData, threshold: float | None, max_switch_time: float = math.inf
) -> tuple[Events, list[float]]:
    """The devkit's `accumulate_threshold` for one class: the events of every scene (one
    motmetrics accumulator each, merged), and with ``threshold`` None the scores of the
    predictions whose id is among each frame's MATCH events (module docstring)."""
    events: list[tuple[int, int, int, float, int]] = []  # (kind, obj, hyp, dist, frame id)
    add = events.append
    scores: list[float] = []
    collect = threshold is None
    nan = math.nan
    fid = 0
    for s in range(len(cd.scene_start) - 1):
        # motmetrics' accumulator state, fresh for each scene
        m: dict[int, int] = {}  # object -> its hypothesis
        res_m: dict[int, int] = {}  # hypothesis -> its object
        last_occurrence: dict[int, int] = {}
        last_match: dict[int, int] = {}
        hyp_history: dict[int, int] = {}
        for f in range(cd.scene_start[s], cd.scene_start[s + 1]):
            pr = cd.pairing(f, threshold)
            if pr is None:  # neither GT nor predictions: no update, no frame id
                continue
            frame = cd.frames[f]
            oids = frame.objs if frame is not None else []
            hids = pr.hyps
            omask = [False] * len(oids)
            hmask = [False] * len(hids)
            matched: set[int] = set()
            if pr.edges:
                dist_of = pr.dist
                pos = pr.pos
                # 1. re-establish the previous pairings (only a row with an edge can)
                for i in pr.rows:
                    o = oids[i]
                    hprev = m.get(o)
                    if hprev is None:
                        continue
                    if pos is not None:
                        j = pos.get(hprev, -1)
                        if j < 0 or hmask[j]:
                            continue
                    else:  # the first unpaired column of that hypothesis
                        j = next((jj for jj, h in enumerate(hids) if not hmask[jj] and h == hprev), -1)
                        if j < 0:
                            continue
                    d = dist_of.get((i, j))
                    if d is None:  # no edge
                        continue
                    omask[i] = hmask[j] = True
                    add((MATCH, o, hprev, d, fid))
                    last_match[o] = fid
                    hyp_history[hprev] = fid
                    if collect:
                        matched.add(hprev)
                # 2. the rest by linear assignment (when no two edges left share a row or a
                # column, those edges are the unique optimum)
                rest = [(i, j) for i, j in pr.edges if not omask[i] and not hmask[j]]
                if rest and (len({i for i, _ in rest}) < len(rest) or len({j for _, j in rest}) < len(rest)):
                    rest = motmetrics_assignment(pr.costs(omask, hmask))
                for i, j in rest:
                    o = oids[i]
                    h = hids[j]
                    d = dist_of[(i, j)]
                    mo = m.get(o)
                    is_switch = (
                        mo is not None and mo != h and abs(fid - last_occurrence[o]) <= max_switch_time
                    )
                    if is_switch and h not in hyp_history:
                        add((ASCEND, o, h, d, fid))
                    rh = res_m.get(h)
                    if rh is not None and rh != o:
                        if o not in last_match:
                            add((MIGRATE, o, h, d, fid))
                        add((TRANSFER, o, h, d, fid))
                    hyp_history[h] = fid
                    last_match[o] = fid
                    if is_switch:
                        add((SWITCH, o, h, d, fid))
                    else:
                        add((MATCH, o, h, d, fid))
                        if collect:
                            matched.add(h)
                    omask[i] = hmask[j] = True
                    m[o] = h
                    res_m[h] = o
            # 3. misses, 4. false positives, 5. occurrences
            events.extend([(MISS, o, -1, nan, fid) for o, done in zip(oids, omask, strict=True) if not done])
            events.extend([(FP, -1, h, nan, fid) for h, done in zip(hids, hmask, strict=True) if not done])
            last_occurrence.update(dict.fromkeys(oids, fid))
            if matched:
                preds = cd.preds[f]
                assert preds is not None
                scores.extend(preds.scores[j] for j, h in zip(pr.preds, hids, strict=True) if h in matched)
            fid += 1
    if events:
        kind, obj, hyp, dist, frm = (np.array(c) for c in zip(*events, strict=True))
    else:
        kind = obj = hyp = frm = np.zeros(0, dtype=np.int64)
        dist = np.zeros(0)
    ev = Events(
        kind=kind.astype(np.int64),
        obj=obj.astype(np.int64),
        hyp=hyp.astype(np.int64),
        dist=dist.astype(np.float64),
        frame=frm.astype(np.int64),
        n_frames=fid,
    )
    return ev, scores


def compute_thresholds(cd: ClassData) -> tuple[list[float], list[float]]:
    """The devkit's `compute_thresholds`: (score thresholds, their hypothetical recalls), 40 each,
    in the devkit's order (highest recall first), NaN where the recall is not reached."""
    cd.prepare([None])
    _, scores = accumulate_threshold(cd, None)
    if len(scores) == 0:
        return [np.nan] * NUM_THRESHOLDS, [np.nan] * NUM_THRESHOLDS
    sc = np.array(scores)
    sc.sort()
    sc = sc[::-1]
    tps = np.array(range(1, len(sc) + 1))
    rec = tps / cd.gt_box_count
    # as the devkit asserts (it can fail when a frame holds the same predicted id twice)
    assert len(sc) / cd.gt_box_count <= 1
    max_recall_achieved = np.max(rec)
    rec_interp = np.linspace(MIN_RECALL, 1, NUM_THRESHOLDS).round(12)
    thresholds = np.interp(rec_interp, rec, sc, right=0)
    thresholds[rec_interp > max_recall_achieved] = np.nan
    th = list(thresholds.tolist())
    ri = list(rec_interp.tolist())
    th.reverse()
    ri.reverse()
    return th, ri


def _per_object(ev: Events, noraw: NDArrayBool) -> tuple[int, int, int, float, float]:
    """(mostly tracked, mostly lost, fragmentations, TID, LGD) over the objects' ``noraw`` events,
    with motmetrics' and the devkit's definitions (`tracking_metrics` has them in words)."""
    sel = noraw & (ev.obj >= 0)
    o, fr, miss = ev.obj[sel], ev.frame[sel], ev.kind[sel] == MISS
    order = np.argsort(o, kind="stable")
    o, fr, miss = o[order], fr[order], miss[order]
    n_ev = len(o)
    if n_ev == 0:
        return 0, 0, 0, np.nan, np.nan
    start = np.flatnonzero(np.r_[True, o[1:] != o[:-1]])
    end = np.r_[start[1:], n_ev] - 1
    total = end - start + 1
    tracked = np.add.reduceat((~miss).astype(np.int64), start)
    ratio = tracked / total
    mt = int(np.count_nonzero(ratio >= 0.8))
    ml = int(np.count_nonzero(ratio < 0.2))
    has = tracked > 0
    pos = np.arange(n_ev)
    first = np.minimum.reduceat(np.where(miss, n_ev, pos), start)
    last = np.maximum.reduceat(np.where(miss, -1, pos), start)
    # fragmentations: MISS right after a matched event, between the first and last matched one
    grp = np.repeat(np.arange(len(start)), total)
    step = np.r_[False, miss[1:] & ~miss[:-1] & (grp[1:] == grp[:-1])]
    frag = int(np.count_nonzero(step & has[grp] & (pos > first[grp]) & (pos <= last[grp])))
    n_has = int(np.count_nonzero(has))
    if n_has == 0:
        return mt, ml, frag, np.nan, np.nan
    tid = float(np.sum((fr[first[has]] - fr[start[has]]) * 0.5)) / n_has
    # longest gap: frames from the first to the last event without a matched event
    mf_g, mf = grp[~miss], fr[~miss]
    keep = np.r_[True, (mf_g[1:] != mf_g[:-1]) | (mf[1:] != mf[:-1])]
    mf_g, mf = mf_g[keep], mf[keep]
    gaps = np.zeros(len(start), dtype=np.int64)
    seg = np.searchsorted(mf_g, np.flatnonzero(has))
    seg_end = np.r_[seg[1:], len(mf_g)] - 1
    gaps[has] = np.maximum(mf[seg] - fr[start[has]], fr[end[has]] - mf[seg_end])
    inner = mf_g[1:] == mf_g[:-1]
    if inner.any():
        np.maximum.at(gaps, mf_g[1:][inner], (mf[1:] - mf[:-1] - 1)[inner])
    lgd = float(np.sum(gaps[has] * 0.5)) / n_has
    return mt, ml, frag, tid, lgd


def threshold_metrics(ev: Events) -> dict[str, float]:
    """The devkit's per-threshold metrics (`THRESHOLD_METRICS`) from one accumulation's events,
    with motmetrics' and the devkit's formulas and floating-point operations."""
    noraw = ev.kind <= FP
    counts = np.bincount(ev.kind, minlength=7)
    n_match, n_switch, n_miss, n_fp = (int(x) for x in counts[:4])
    n_obj = n_match + n_switch + n_miss
    n_det = n_match + n_switch
    recall = n_match / n_obj
    nominator = (n_miss + n_switch + n_fp) - (1 - recall) * n_obj
    denominator = recall * n_obj
    motar = np.nan if denominator == 0 else max(0.0, 1 - 1.0 * nominator / denominator)
    mota = max(0.0, 1.0 - (n_miss + n_switch + n_fp) / n_obj)
    if n_det == 0:
        motp = np.nan
    else:
        d = ev.dist[noraw]
        motp = float(np.where(np.isnan(d), 0.0, d).sum()) / n_det
    mt, ml, frag, tid, lgd = _per_object(ev, noraw)
    return {
        "gt": n_obj,
        "tp": n_match,
        "motar": motar,
        "mota": mota,
        "motp": motp,
        "faf": n_fp / ev.n_frames * 100,
        "mt": mt,
        "ml": ml,
        "fp": n_fp,
        "fn": n_miss,
        "ids": n_switch,
        "frag": frag,
        "recall": n_det / n_obj,
        "tid": tid,
        "lgd": lgd,
    }


def accumulate_class(gt: Tracks, pred: Tracks, label: int) -> dict[str, NDArrayFloat]:
    """The devkit's `TrackingEvaluation.accumulate` for class ``label``: ``confidence``,
    ``recall_hypo`` and each of `THRESHOLD_METRICS` over the 40 recall thresholds (all NaN for a
    class without GT)."""
    nan40 = np.full(NUM_THRESHOLDS, np.nan)
    md: dict[str, NDArrayFloat] = {k: nan40.copy() for k in ("confidence", "recall_hypo", *THRESHOLD_METRICS)}
    cd = ClassData(gt, pred, label)
    if cd.gt_box_count == 0:
        return md
    thresholds, recalls = compute_thresholds(cd)
    cd.prepare([t for t in thresholds if not np.isnan(t)])
    md["confidence"] = np.array(thresholds)
    md["recall_hypo"] = np.array(recalls)
    rows: list[dict[str, float]] = []
    for t, threshold in enumerate(thresholds):
        if np.isnan(threshold) or threshold in thresholds[:t]:
            continue
        ev, _ = accumulate_threshold(cd, threshold)
        rows.append(threshold_metrics(ev))
    n_unachieved = sum(1 for t in thresholds if np.isnan(t))
    valid = [t for t in thresholds if not np.isnan(t)]
    assert valid == sorted(valid)
    rep_counts = [int(np.sum(np.array(thresholds) == t)) for t in np.unique(valid)]
    for name in THRESHOLD_METRICS:
        if not rows:
            worst = METRIC_WORST[name]
            if worst == -1:
                if name == "ml":
                    worst = cd.gt_track_ids
                elif name in ("gt", "fn"):
                    worst = cd.gt_box_count
                else:  # fp, ids, frag: unknown without predictions
                    worst = np.nan
            md[name] = np.array([worst] * NUM_THRESHOLDS, dtype=np.float64)
        else:
            values = [v for row, r in zip(rows, rep_counts, strict=True) for v in [row[name]] * r]
            md[name] = np.array([np.nan] * n_unachieved + values, dtype=np.float64)
    return md


def summarize(class_data: Mapping[str, Mapping[str, NDArrayFloat]]) -> dict[str, Any]:
    """`TrackingEval.evaluate` + `TrackingMetrics.serialize` from each class's `accumulate_class`:
    ``{metric: overall value, ..., "label_metrics": {metric: {class: value}}}`` (classes in the
    given order; the devkit sorts them)."""
    label: dict[str, dict[str, float]] = {m: dict.fromkeys(class_data, np.nan) for m in SUMMARY_METRICS}
    for c, md in class_data.items():
        mota = md["mota"]
        if not np.all(np.isnan(mota)):
            best = int(np.nanargmax(mota))
            for name in THRESHOLD_METRICS:
                label[name][c] = float(md[name][best])
        for name, per in (("amota", "motar"), ("amotp", "motp")):
            values = np.array(md[per])
            if np.all(np.isnan(values)):
                label[name][c] = np.nan
            else:
                values[np.isnan(values)] = METRIC_WORST[name]
                label[name][c] = float(np.nanmean(values))
    out: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmean of a metric NaN for every class
        for name in SUMMARY_METRICS:
            data = list(label[name].values())
            if not data:
                out[name] = np.nan
            elif name in _SUMMED:
                out[name] = float(np.nansum(data))
            else:
                out[name] = float(np.nanmean(data))
    out["label_metrics"] = label
    return out


def evaluate_tracks(
    gt: Tracks, pred: Tracks, class_names: Sequence[str], progress: Any = None
) -> dict[str, Any]:
    """The devkit's tracking summary (`summarize`) for classes ``class_names`` (``label`` indexes
    them); ``progress``: a bar whose ``update()`` is called once per class (None: silent)."""
    per_class = {}
    for c in sorted(range(len(class_names)), key=lambda i: class_names[i]):
        per_class[class_names[c]] = accumulate_class(gt, pred, c)
        if progress is not None:
            progress.update()
    return summarize(per_class)
