"""`clear_mot` (the fast tracking engine) equals nuscenes-devkit 1.2.0 + py-motmetrics 1.4.0.

Compared, to 1e-9 with NaN where the devkit has NaN (in practice bit for bit): the devkit's own test
scenarios and test_algo cases, random tracks with wrong classes / ids, the random cases of
`test_tracking.py`, and cases built for each motmetrics event (SWITCH, ASCEND, TRANSFER, MIGRATE),
equal scores, distance ties, a class without GT or without predictions and boxes at exactly 2 m;
at three levels: every event of an accumulation (against `MOTAccumulatorCustom`'s table), every
per-threshold metric of a class (against `TrackingEvaluation.accumulate`) and the final summary
(against `TrackingEval.evaluate`).
"""

from __future__ import annotations

import copy
import math
from collections import defaultdict
from typing import Any

import numpy as np
import pytest
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.tracking.algo import TrackingEvaluation
from nuscenes.eval.tracking.data_classes import TrackingBox, TrackingMetricData
from nuscenes.eval.tracking.loaders import interpolate_tracks
from nuscenes.eval.tracking.tests.scenarios import get_scenarios
from test_tracking import ZERO_TOL, tracking_case

from beyondsight.eval import clear_mot
from beyondsight.eval.clear_mot import (
    ClassData,
    accumulate_class,
    accumulate_threshold,
    compute_thresholds,
    evaluate_tracks,
)
from beyondsight.eval.inputs import load_gt, load_results
from beyondsight.eval.track_arrays import make_tracks, tracks_from_devkit
from beyondsight.eval.tracking import TRACKING_METRICS, evaluate_tracking, run_devkit_tracking

CFG = config_factory("tracking_nips_2019")  # also sets the devkit's TRACKING_NAMES for TrackingBox
CLASSES = tuple(CFG.class_names)
MD_FIELDS = ("confidence", "recall_hypo", *clear_mot.THRESHOLD_METRICS)


# ------------------------------------------------------------------ helpers


def _box(x: float, y: float, tid: str, cls: str = "car", score: float = 0.5) -> TrackingBox:
    return TrackingBox(
        translation=(float(x), float(y), 0.0), tracking_id=tid, tracking_name=cls, tracking_score=float(score)
    )


def _scene(frames: list[list[tuple]]) -> dict[int, list[TrackingBox]]:
    """``{timestamp: [TrackingBox]}`` from per-frame lists of ``(x, y, id[, class[, score]])``."""
    return {500_000 * t: [_box(*b) for b in boxes] for t, boxes in enumerate(frames)}


def _same(a: Any, b: Any, what: str) -> None:
    a, b = float(a), float(b)
    if math.isnan(b):
        assert math.isnan(a), f"{what}: ours {a!r}, devkit {b!r}"
    else:
        assert abs(a - b) <= 1e-9, f"{what}: ours {a!r}, devkit {b!r}"


def _devkit_md(tracks_gt: dict, tracks_pred: dict, cls: str) -> TrackingMetricData:
    ev = TrackingEvaluation(
        tracks_gt,
        tracks_pred,
        cls,
        CFG.dist_fcn_callable,
        CFG.dist_th_tp,
        CFG.min_recall,
        num_thresholds=TrackingMetricData.nelem,
        metric_worst=CFG.metric_worst,
        verbose=False,
    )
    return ev.accumulate()


def assert_class_equal(tracks_gt: dict, tracks_pred: dict, cls: str = "car") -> dict[str, np.ndarray]:
    """Every per-threshold metric of ``cls`` equals the devkit's `accumulate`; returns ours."""
    ref = _devkit_md(tracks_gt, tracks_pred, cls)
    gt, pred = tracks_from_devkit(tracks_gt, tracks_pred, CLASSES)
    ours = accumulate_class(gt, pred, CLASSES.index(cls))
    for name in MD_FIELDS:
        r, o = np.asarray(getattr(ref, name), dtype=float), ours[name]
        assert r.shape == o.shape == (40,), name
        for t in range(40):
            _same(o[t], r[t], f"{cls} {name}[{t}]")
    return ours


def assert_summary_equal(tracks_gt: dict, tracks_pred: dict) -> dict[str, Any]:
    """The whole summary equals the devkit's `TrackingEval.evaluate` (as shipped); returns ours."""
    ref = run_devkit_tracking(tracks_gt, tracks_pred, reference=True)
    ours = evaluate_tracks(*tracks_from_devkit(tracks_gt, tracks_pred, CLASSES), CLASSES)
    for m in TRACKING_METRICS:
        _same(ours[m], ref[m], m)
    assert list(ours["label_metrics"]) == list(ref["label_metrics"])
    for m, per_class in ref["label_metrics"].items():
        assert list(ours["label_metrics"][m]) == list(per_class)
        for c, v in per_class.items():
            _same(ours["label_metrics"][m][c], v, f"{m} {c}")
    return ours


def assert_events_equal(tracks_gt: dict, tracks_pred: dict, cls: str = "car") -> list[str]:
    """The events of every threshold of ``cls`` (and the threshold pass's scores) equal those of
    the devkit's `accumulate_threshold` (motmetrics' merged table, RAW rows aside), ids matched
    one to one; returns the event types seen."""
    ev_ref = TrackingEvaluation(
        tracks_gt,
        tracks_pred,
        cls,
        CFG.dist_fcn_callable,
        CFG.dist_th_tp,
        CFG.min_recall,
        40,
        CFG.metric_worst,
        False,
    )
    gt, pred = tracks_from_devkit(tracks_gt, tracks_pred, CLASSES)
    cd = ClassData(gt, pred, CLASSES.index(cls))
    seen: set[str] = set()
    n_gt = sum(b.tracking_name == cls for s in tracks_gt.values() for f in s.values() for b in f)
    if n_gt:
        th_ref, rec_ref = ev_ref.compute_thresholds(n_gt)
        th, rec = compute_thresholds(cd)
        np.testing.assert_array_equal(th, th_ref)
        np.testing.assert_array_equal(rec, rec_ref)
        thresholds = [None, *sorted({t for t in th if not math.isnan(t)})]
    else:
        thresholds = [None]
    for threshold in thresholds:
        df, scores_ref = ev_ref.accumulate_threshold(threshold)
        ours, scores = accumulate_threshold(cd, threshold)
        assert sorted(scores) == sorted(scores_ref)
        df = df[df.Type != "RAW"]
        assert len(df) == len(ours.kind), threshold
        o_map: dict[int, Any] = {}
        h_map: dict[int, Any] = {}
        for k, (idx, row) in enumerate(df.iterrows()):
            what = f"threshold {threshold} event {k}"
            assert clear_mot.EVENT_NAMES[ours.kind[k]] == row.Type, what
            assert ours.frame[k] == idx[0], what
            for mine, theirs, mapping in ((ours.obj[k], row.OId, o_map), (ours.hyp[k], row.HId, h_map)):
                if mine < 0:
                    assert not isinstance(theirs, str) and math.isnan(theirs), what
                else:
                    assert mapping.setdefault(int(mine), theirs) == theirs, what
            if math.isnan(row.D):
                assert math.isnan(ours.dist[k]), what
            else:
                assert ours.dist[k] == row.D, what  # bit for bit
            seen.add(row.Type)
        assert len(set(o_map.values())) == len(o_map) and len(set(h_map.values())) == len(h_map)
    return sorted(seen)


def _random_tracks(seed: int, n_scenes: int = 2, n_frames: int = 8, n_obj: int = 6) -> tuple[dict, dict]:
    """GT tracks of several classes moving in a crowd; predictions: noisy copies with dropped boxes,
    10 % wrong classes and 10 % wrong ids (as the devkit's mock submission), random scores (some
    tied), false positives; GT with gaps (to interpolate) and empty frames."""
    rng = np.random.default_rng(seed)
    names = ("car", "pedestrian", "bicycle", "truck")
    gt_all: dict[str, dict[int, list[TrackingBox]]] = {}
    pred_all: dict[str, dict[int, list[TrackingBox]]] = {}
    for sc in range(n_scenes):
        start = rng.uniform(-6, 6, (n_obj, 2)) + 1500.0 * sc
        vel = rng.normal(0, 1.5, (n_obj, 2))
        cls = rng.choice(names, n_obj)
        score = rng.choice([0.3, 0.5, 0.7, 0.9], n_obj) if seed % 2 else rng.uniform(0.1, 1.0, n_obj)
        gt: dict[int, list[TrackingBox]] = defaultdict(list)
        pred: dict[int, list[TrackingBox]] = defaultdict(list)
        for t in range(n_frames):
            ts = 1_000_000 * t
            gt[ts] = []
            pred[ts] = []
            if t == 3 and seed % 3 == 0:
                continue  # a frame with nothing
            for i in range(n_obj):
                xy = start[i] + vel[i] * 0.5 * t
                if rng.random() < 0.85 or t in (0, n_frames - 1):
                    gt[ts].append(_box(xy[0], xy[1], f"gt-{sc}-{i}", str(cls[i])))
                if rng.random() < 0.8:
                    c = str(cls[i]) if rng.random() < 0.9 else str(rng.choice(names))
                    tid = f"p-{sc}-{i}" if rng.random() < 0.9 else f"p-{sc}-x{int(rng.integers(0, 4))}"
                    noise = rng.normal(0, 0.6, 2)
                    s = float(score[i]) if seed % 2 else float(rng.uniform(0.1, 1.0))
                    pred[ts].append(_box(xy[0] + noise[0], xy[1] + noise[1], tid, c, s))
            for k in range(int(rng.integers(0, 3))):
                xy = start[0] + rng.uniform(-8, 8, 2)
                pred[ts].append(_box(xy[0], xy[1], f"fp-{sc}-{t}-{k}", "car", float(rng.uniform(0, 0.6))))
        # the devkit's score averaging and interpolation, as `create_tracks` does them
        per_id: dict[str, list[float]] = defaultdict(list)
        for boxes in pred.values():
            for b in boxes:
                per_id[b.tracking_id].append(b.tracking_score)
        for boxes in pred.values():
            for b in boxes:
                b.tracking_score = float(np.mean(per_id[b.tracking_id]))
        gt_all[f"scene-{sc}"] = dict(sorted(interpolate_tracks(gt).items()))
        pred_all[f"scene-{sc}"] = dict(sorted(interpolate_tracks(pred).items()))
    return gt_all, pred_all


# ------------------------------------------------------------------ settings and building blocks


def test_settings_are_the_devkits_and_the_solver_is_scipy() -> None:
    import motmetrics.lap
    from nuscenes.eval.tracking.constants import MOT_METRIC_MAP
    from nuscenes.eval.tracking.constants import TRACKING_METRICS as DEVKIT_METRICS

    from beyondsight.core.classes import TRACKING_NAMES
    from beyondsight.eval.tracking import _CLASS_NAMES

    assert clear_mot.DIST_TH_TP == CFG.dist_th_tp
    assert clear_mot.MIN_RECALL == CFG.min_recall
    assert clear_mot.NUM_THRESHOLDS == CFG.num_thresholds == TrackingMetricData.nelem
    assert dict(clear_mot.METRIC_WORST) == CFG.metric_worst
    assert _CLASS_NAMES == CLASSES and sorted(TRACKING_NAMES) == list(CLASSES)
    assert clear_mot.SUMMARY_METRICS == tuple(DEVKIT_METRICS) == TRACKING_METRICS
    assert clear_mot.THRESHOLD_METRICS == tuple(v for v in MOT_METRIC_MAP.values() if v)
    # motmetrics picks the first installed of lapsolver, lap, scipy, ...; clear_mot reproduces scipy
    assert motmetrics.lap.default_solver == "scipy"


def test_distances_are_sklearns_bit_for_bit() -> None:
    from sklearn.metrics.pairwise import euclidean_distances

    rng = np.random.default_rng(0)
    for n in range(1, 7):
        x = rng.uniform(-2500, 2500, (n, 2)) + rng.normal(0, 1e-3, (n, 2))
        y = x[rng.integers(0, n, 9)] + rng.normal(0, 1.5, (9, 2))
        # a frame's sets of kept predictions (nested, in frame order), one row or column included
        ys = [y[sorted(rng.permutation(9)[:m])] for m in (9, 5, 2, 1)]
        ours = clear_mot.devkit_distances(x, ys)
        offsets = np.cumsum([0] + [len(v) for v in ys])
        for k, v in enumerate(ys):
            ref = euclidean_distances(x, v)
            np.testing.assert_array_equal(ours[:, offsets[k] : offsets[k + 1]], ref)
            direct = np.hypot(*(x[:, None] - v[None]).transpose(2, 0, 1))
            assert np.abs(direct - ref).max() < 1e-6  # the same distances, up to sklearn's rounding


def test_sklearn_rounding_is_not_a_direct_distance() -> None:
    """Why the devkit's formula is kept: at global coordinates it differs from ``hypot``."""
    from sklearn.metrics.pairwise import euclidean_distances

    rng = np.random.default_rng(1)
    x = rng.uniform(500, 2500, (200, 2))
    y = x + rng.normal(0, 1.0, (200, 2))
    ref = np.diag(euclidean_distances(x, y))
    assert np.count_nonzero(ref != np.hypot(*(x - y).T)) > 100


def test_motmetrics_assignment_is_motmetrics_lap() -> None:
    from motmetrics.lap import linear_sum_assignment as mm_lsa

    rng = np.random.default_rng(2)
    for _ in range(200):
        c = rng.choice([0.5, 1.0, 1.5, np.nan], (int(rng.integers(1, 6)), int(rng.integers(1, 6))))
        r, k = mm_lsa(c)
        assert clear_mot.motmetrics_assignment(c) == list(zip(r.tolist(), k.tolist(), strict=True))


def test_make_tracks_equals_create_tracks_score_averaging_and_interpolation() -> None:
    rng = np.random.default_rng(3)
    n_frames = 9
    ts = np.cumsum(rng.integers(400_000, 600_000, n_frames)) + 1_600_000_000_000_000
    frames: list[list[tuple]] = [[] for _ in range(n_frames)]
    for i in range(7):
        present = rng.random(n_frames) < 0.5
        for t in np.flatnonzero(present):
            cls = "car" if rng.random() < 0.8 else "truck"  # a track may change class
            frames[t].append((*rng.uniform(500, 2500, 2), f"id{i}", cls, float(rng.uniform(0.1, 0.9))))
    for t in range(n_frames):
        rng.shuffle(frames[t])
    tracks = {int(ts[t]): [_box(*b) for b in frames[t]] for t in range(n_frames)}
    # the devkit: scores averaged per id, then `interpolate_tracks`, then sorted in time
    ref = copy.deepcopy(tracks)
    per_id: dict[str, list[float]] = defaultdict(list)
    for boxes in ref.values():
        for b in boxes:
            per_id[b.tracking_id].append(b.tracking_score)
    for boxes in ref.values():
        for b in boxes:
            b.tracking_score = np.mean(per_id[b.tracking_id])
    ref = dict(sorted(interpolate_tracks(defaultdict(list, ref)).items()))
    raw, _ = tracks_from_devkit({"s": tracks}, {}, CLASSES)
    ours = make_tracks(np.array([0, n_frames]), ts, raw.frame, raw.xy, raw.label, raw.track, raw.score)
    expect, _ = tracks_from_devkit({"s": ref}, {}, CLASSES)
    assert len(expect.frame) > len(raw.frame)  # something was filled in
    for f in ("frame", "xy", "label", "track", "score"):
        np.testing.assert_array_equal(getattr(ours, f), getattr(expect, f), err_msg=f)


# ------------------------------------------------------------------ the devkit's own tests


def _algo_scene() -> dict[str, dict[int, list[TrackingBox]]]:
    return {"scene-1": {t: [_box(0, 0, "ta")] for t in range(4)}}


@pytest.mark.parametrize("case", ["gt", "empty", "drop1", "drop3", "switch", "drop_gt", "interp"])
def test_the_devkits_test_algo_cases(case: str) -> None:
    gt = _algo_scene()
    pred = copy.deepcopy(gt)
    if case == "empty":
        pred = {"scene-1": {t: [] for t in range(4)}}
    elif case == "drop1":
        pred["scene-1"][1] = []
    elif case == "drop3":
        for t in range(3):
            pred["scene-1"][t] = []
    elif case == "switch":
        pred["scene-1"][2][0].tracking_id = "tb"
    elif case in ("drop_gt", "interp"):
        gt["scene-1"][1] = []
        if case == "interp":
            gt["scene-1"] = dict(interpolate_tracks(defaultdict(list, gt["scene-1"])))
    ours = assert_class_equal(gt, pred)
    assert_summary_equal(gt, pred)
    if case == "switch":
        assert ours["ids"][np.where(ours["recall_hypo"] <= 0.5)[0][0]] == 2  # the devkit's expectation
    if case == "empty":
        assert np.all(ours["lgd"] == 20) and np.all(np.isnan(ours["fp"]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_devkits_scenarios(seed: int) -> None:
    np.random.seed(seed)  # noqa: NPY002 (get_scenarios draws its noise from numpy's global generator)
    for k, sc in enumerate(get_scenarios()):

        def tracks(tag: str, sc: dict = sc) -> dict:
            frames: dict[int, list[TrackingBox]] = {}
            for e, entry in enumerate(sc["input"]["pos_" + tag]):
                for t, pos in enumerate(entry):
                    frames.setdefault(t, []).append(_box(pos[0], pos[1], f"tag_{e}"))
            return {"scene-1": frames}

        gt, pred = tracks("gt"), tracks("pred")
        ours = assert_class_equal(gt, pred)
        assert_events_equal(gt, pred)
        assert_summary_equal(gt, pred)
        ids = ours["ids"][~np.isnan(ours["ids"])]
        assert np.all(ids == sc["output"]["ids"]), k


# ------------------------------------------------------------------ random tracks


@pytest.mark.parametrize("seed", range(4))
def test_random_tracks(seed: int) -> None:
    gt, pred = _random_tracks(seed)
    out = assert_summary_equal(gt, pred)
    assert out["gt"] > 0 and out["amota"] >= 0
    for cls in ("car", "pedestrian"):
        assert_class_equal(gt, pred, cls)
    assert_events_equal(gt, pred, "car")


def _fast_and_devkit(gt_raw: dict, res_raw: dict) -> tuple[dict, dict]:
    g = load_gt(gt_raw, need=("timeline",))
    p = load_results(res_raw, g)
    return evaluate_tracking(g, p), evaluate_tracking(g, p, engine="devkit")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_tracking_cases_of_test_tracking(seed: int) -> None:
    """`evaluate_tracking`'s fast engine (array tracks too) equals its devkit engine."""
    gt_raw, res_raw = tracking_case(seed, n_frames=8, swap=seed % 2 == 1, noise=0.3 + 0.3 * seed)
    fast, ref = _fast_and_devkit(gt_raw, res_raw)
    assert list(fast) == list(ref) == ["nuscenes", "all"]
    for s in ref:
        assert list(fast[s]) == list(ref[s])
        for m in TRACKING_METRICS:
            _same(fast[s][m], ref[s][m], f"{s} {m}")
        for m, per_class in ref[s]["label_metrics"].items():
            for c, v in per_class.items():
                _same(fast[s]["label_metrics"][m][c], v, f"{s} {m} {c}")


def test_evaluate_uses_the_fast_engine() -> None:
    from beyondsight.eval import evaluate

    gt_raw, res_raw = tracking_case(7)
    g = load_gt(gt_raw, need=("timeline",))
    p = load_results(res_raw, g)
    fast = evaluate_tracking(g, p)
    via_evaluate = evaluate(gt_raw, res_raw, ZERO_TOL)["tracking"]  # NaN serialised as None there
    for s in ("nuscenes", "all"):
        assert [via_evaluate[s][m] for m in ("amota", "amotp", "ids", "tp")] == [
            fast[s][m] for m in ("amota", "amotp", "ids", "tp")
        ]
    assert 0 < fast["all"]["amota"] < 1
    with pytest.raises(ValueError, match="unknown tracking engine"):
        evaluate_tracking(g, p, engine="x")


# ------------------------------------------------------------------ built cases


def test_switch_and_ascend() -> None:
    """A's hypothesis h1 ends, a new h2 takes over: SWITCH with ASCEND (h2 never seen)."""
    gt = {"s": _scene([[(0, 0, "A")]] * 4)}
    pred = {"s": _scene([[(0.1, 0, "h1")], [(0.1, 0, "h1")], [(0.2, 0, "h2")], [(0.2, 0, "h2")]])}
    assert assert_events_equal(gt, pred) == ["ASCEND", "MATCH", "SWITCH"]
    out = assert_summary_equal(gt, pred)
    assert out["label_metrics"]["ids"]["car"] == 1


def test_transfer_and_migrate() -> None:
    """h1 follows A, then B (new, never matched) appears where A was: TRANSFER with MIGRATE."""
    gt = {"s": _scene([[(0, 0, "A")], [(0, 0, "A")], [(0, 0, "B")], [(0, 0, "B")]])}
    pred = {"s": _scene([[(0.1, 0, "h1")]] * 4)}
    assert assert_events_equal(gt, pred) == ["MATCH", "MIGRATE", "TRANSFER"]
    assert_summary_equal(gt, pred)


def test_crossing_ids_switch_and_transfer() -> None:
    """Two predicted ids swap their objects: SWITCH + TRANSFER each, no ASCEND / MIGRATE."""
    a = [(0, 0, "A"), (5, 0, "B")]
    gt = {"s": _scene([a] * 4)}
    pred = {"s": _scene([[(0.1, 0, "h1"), (5.1, 0, "h2")]] * 2 + [[(5.1, 0, "h1"), (0.1, 0, "h2")]] * 2)}
    assert assert_events_equal(gt, pred) == ["MATCH", "SWITCH", "TRANSFER"]
    out = assert_summary_equal(gt, pred)
    assert out["label_metrics"]["ids"]["car"] == 2


def test_equal_scores_give_duplicate_thresholds() -> None:
    gt = {"s": _scene([[(0, 0, "A"), (4, 0, "B"), (8, 0, "C")]] * 5)}
    pred = {
        "s": _scene(
            [[(0.2, 0, "h1", "car", 0.6), (4.2, 0, "h2", "car", 0.6), (8.5, 0, "h3", "car", 0.3)]] * 5
        )
    }
    ours = assert_class_equal(gt, pred)
    valid = ours["confidence"][~np.isnan(ours["confidence"])]
    assert len(np.unique(valid)) < len(valid)  # repeated thresholds, repeated metrics
    assert_summary_equal(gt, pred)
    assert_events_equal(gt, pred)


@pytest.mark.parametrize("layout", ["one_pred_two_gt", "square", "two_pred_one_gt"])
def test_distance_ties(layout: str) -> None:
    """Equidistant pairs: the assignment's tie-break must be motmetrics' (scipy on the same matrix)."""
    if layout == "one_pred_two_gt":
        g, p = [(-1, 0, "A"), (1, 0, "B")], [(0, 0, "h1")]
    elif layout == "square":
        g, p = [(0, 1, "A"), (0, -1, "B")], [(1, 0, "h1"), (-1, 0, "h2")]
    else:
        g, p = [(0, 0, "A")], [(0, 1, "h1"), (0, -1, "h2")]
    # a second frame moves things so that the first frame's choice matters (switch or not)
    gt = {"s": _scene([g, g, [(x + 0.5, y, i) for x, y, i in g]])}
    pred = {"s": _scene([p, [(x, y, i) for x, y, i in reversed(p)], p])}
    assert_events_equal(gt, pred)
    assert_class_equal(gt, pred)
    assert_summary_equal(gt, pred)


def test_class_without_gt_and_class_without_predictions() -> None:
    gt = {"s": _scene([[(0, 0, "A", "car"), (10, 0, "T", "truck")]] * 3)}
    pred = {"s": _scene([[(0.1, 0, "h1", "car", 0.8), (20, 0, "b1", "bus", 0.9)]] * 3)}
    out = assert_summary_equal(gt, pred)
    lm = out["label_metrics"]
    assert math.isnan(lm["amota"]["bus"]) and math.isnan(lm["mota"]["bus"])  # no GT: NaN
    assert lm["amota"]["truck"] == 0.0 and lm["amotp"]["truck"] == 2.0  # no predictions: worst
    assert lm["fn"]["truck"] == 3 and lm["ml"]["truck"] == 1 and math.isnan(lm["ids"]["truck"])
    assert_class_equal(gt, pred, "truck")
    assert_class_equal(gt, pred, "bus")
    assert_events_equal(gt, pred, "bus")


@pytest.mark.parametrize("origin", [0.0, 1234.5678])
def test_boxes_at_exactly_two_metres(origin: float) -> None:
    """2 m is no match (``>=`` threshold), just under 2 m is; near global coordinates the devkit's
    rounding decides, and ours is the same."""
    o = origin
    frames_g = [[(o, o, "A"), (o + 10, o, "B"), (o + 20, o, "C")]] * 3
    frames_p = [
        [
            (o + 2.0, o, "h1", "car", 0.9),
            (o + 10, o + 2.0 - 1e-12, "h2", "car", 0.8),
            (o + 21.2, o + 1.5, "h3"),
        ]
    ] * 3
    gt, pred = {"s": _scene(frames_g)}, {"s": _scene(frames_p)}
    assert_events_equal(gt, pred)
    out = assert_summary_equal(gt, pred)
    if origin == 0.0:
        assert out["label_metrics"]["tp"]["car"] == 6  # B and C matched, A (2 m exactly) never
        assert out["label_metrics"]["fn"]["car"] == 3


def test_frames_without_boxes_are_skipped_and_scenes_merge() -> None:
    gt = {
        "s0": _scene([[(0, 0, "A")], [], [], [(0, 0, "A")], [(0, 0, "A")]]),
        "s1": _scene([[(0, 0, "A")], [(1, 0, "A")], [], [(3, 0, "A")]]),
    }
    pred = {
        "s0": _scene([[(0.1, 0, "h")], [], [], [], [(0.1, 0, "h")]]),
        "s1": _scene([[(0.1, 0, "h")], [], [(50, 0, "f")], [(3.1, 0, "h")]]),
    }
    assert_events_equal(gt, pred)
    assert_class_equal(gt, pred)
    assert_summary_equal(gt, pred)


def test_a_predicted_id_twice_in_a_frame() -> None:
    """Two boxes with one id in a frame: motmetrics re-pairs the first free one in step 1 and hands
    the second to B (TRANSFER + MIGRATE); the devkit's threshold pass counts the score of both
    boxes (its ``tracking_id in match_ids``)."""
    g = [(0, 0, "A"), (6, 0, "B"), (12, 0, "C")]
    gt = {"s": _scene([g] * 4)}
    two = [(0.1, 0, "h1", "car", 0.9), (6.1, 0, "h1", "car", 0.9), (12.3, 0, "h3", "car", 0.4)]
    pred = {"s": _scene([[(0.1, 0, "h1", "car", 0.9), (12.3, 0, "h3", "car", 0.4)], two, two, two])}
    assert assert_events_equal(gt, pred) == ["MATCH", "MIGRATE", "MISS", "TRANSFER"]
    assert_class_equal(gt, pred)
    assert_summary_equal(gt, pred)
