"""Tracking metrics (AMOTA, AMOTP, recall, IDS, ...): nuscenes-devkit's `TrackingEvaluation`, on arrays.

The metric is nuscenes-devkit 1.2.0's tracking evaluation with its ``tracking_nips_2019`` config
(Caesar et al., "nuScenes", CVPR 2020; AMOTA/AMOTP from Weng et al., "AB3DMOT", 2020): per class
`TrackingEvaluation.accumulate`, py-motmetrics CLEAR-MOT matching at 2 m centre distance, 40 recall
thresholds from 0.1 to 1, then `TrackingEval.evaluate`'s summary. By default (``engine="fast"``) it
is computed by `clear_mot`, the devkit's and motmetrics' computation re-done on NumPy arrays (same
numbers, checked against the devkit to 1e-9 by `tests/eval/test_clear_mot.py`); ``engine="devkit"``
runs the devkit's own `TrackingEval.evaluate` on `TrackingBox` tracks, the reference. The loading
is ours either way, because it needs no NuScenes database: the devkit's `create_tracks` is redone
here from gt.json (``scene`` and ``timestamp`` of every sample):

1. Boxes: GT boxes and predictions of the 7 tracking classes (bicycle, bus, car, motorcycle,
   pedestrian, trailer, truck; ``tracking_name = detection_name``), after the devkit's range and
   bike-rack filters (`filters.devkit_filter`). GT ``tracking_id`` = ``instance_token``; predicted
   ``tracking_id`` = the box's ``tracking_id`` (as a string; predictions without one take no part),
   ``tracking_score`` = ``tracking_score`` if given, else ``detection_score``.
2. Tracks per scene and timestamp, every timestamp of the scene present (possibly empty).
3. Each prediction's score is replaced by the mean score of its track (per ``tracking_id`` within the
   scene, ``np.mean``), then GT and predicted tracks are interpolated over missing timestamps
   between a track's first and last box (the devkit's `interpolate_tracks`).

Subsets: ``nuscenes`` is the official protocol (GT with ``num_pts > 0``, the devkit's zero-point
filter); ``all`` takes every GT box within class range, observable or not (the permanence GT).
There is no ignore set and no tolerance: the devkit's matcher has a single 2 m threshold.

Per class (devkit): AMOTA = mean of MOTAR over the 40 recall thresholds, an unachieved threshold
counting 0; AMOTP = mean of MOTP (m) over them, unachieved counting 2.0; both NaN for a class without
GT. Overall AMOTA / AMOTP / recall / MOTA / ... are nanmeans over the classes; TP, FP, FN, IDS, FRAG,
MT, ML are sums, each read at the threshold of the class's best MOTA. NaN is serialised as null.

Predictions are not filtered by score here (SparseDrive submits its boxes with score >= 0.2; the
results file should hold what is to be evaluated). Cost (`benchmarks/bench_tracking.py`, one core
of a shared 2-core x86_64): both subsets of the demo's 10 scenes x 40 keyframes (18,045 GT boxes,
40,000 predictions) take 3.5 s with the fast engine, about half of it the per-frame matching loop
and half the per-frame distance matrices, against 105 s with the devkit engine (30x), where
py-motmetrics' pandas event tables, scikit-learn's argument checks and the `TrackingBox` tracks
(4.5 s alone, 0.14 s on arrays) dominate.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import DETECTION_NAMES, TRACKING_NAMES
from beyondsight.core.types import NDArrayInt
from beyondsight.eval.clear_mot import SUMMARY_METRICS, evaluate_tracks
from beyondsight.eval.filters import devkit_filter
from beyondsight.eval.inputs import EvalInputError, GroundTruth, PredBoxes
from beyondsight.eval.timeline import Timeline
from beyondsight.eval.track_arrays import Tracks, make_tracks

TRACKING_SUBSETS: Final[tuple[str, ...]] = ("nuscenes", "all")
#: overall metrics kept in metrics.json (the devkit's `TrackingMetrics.serialize` keys).
TRACKING_METRICS: Final[tuple[str, ...]] = SUMMARY_METRICS
#: `evaluate_tracking` engines: the array re-implementation (default) and the devkit itself.
TRACKING_ENGINES: Final[tuple[str, ...]] = ("fast", "devkit")
#: the devkit's tracking classes (sorted, as its config orders them) and each detection class's
#: index among them (-1: not a tracking class).
_CLASS_NAMES: Final[tuple[str, ...]] = tuple(sorted(TRACKING_NAMES))
_TRACKING_LABEL: Final[NDArrayInt] = np.array(
    [_CLASS_NAMES.index(n) if n in _CLASS_NAMES else -1 for n in DETECTION_NAMES], dtype=np.int64
)


def is_tracking_class(detection_class: NDArrayInt) -> npt.NDArray[np.bool_]:
    """(N,) whether each detection class index is one of the 7 tracking classes."""
    return _TRACKING_LABEL[detection_class] >= 0


def _devkit_config() -> Any:
    from nuscenes.eval.common.config import config_factory

    return config_factory("tracking_nips_2019")


def _tracks(
    gt: GroundTruth,
    timeline: Timeline,
    boxes: Any,
    keep: NDArrayInt,
    ids: Sequence[str],
    scores: npt.NDArray[np.float64] | None,
) -> dict[str, dict[int, list[Any]]]:
    """The devkit's `create_tracks` without a database: ``keep`` the box indices to use, ``ids``
    their tracking ids, ``scores`` their tracking scores (None for GT)."""
    from nuscenes.eval.tracking.data_classes import TrackingBox
    from nuscenes.eval.tracking.loaders import interpolate_tracks

    tracks: dict[str, dict[int, list[Any]]] = {}
    for c, name in enumerate(timeline.scene_names):
        tracks[name] = defaultdict(list)
        for s in timeline.by_scene[c]:
            tracks[name][int(timeline.timestamp[s])] = []
    tokens = gt.sample_tokens
    sample = boxes.sample[keep]
    trans = boxes.translation[keep].tolist()
    size = boxes.size[keep].tolist()
    rot = boxes.rotation[keep].tolist()
    vel = boxes.velocity[keep].tolist()
    ego = (boxes.translation[keep] - gt.ego_translation[sample]).tolist()
    cls = boxes.detection_class[keep].tolist()
    npts = boxes.num_pts[keep].tolist() if scores is None else [-1] * len(keep)
    sc = [-1.0] * len(keep) if scores is None else scores.tolist()
    for j, s in enumerate(sample.tolist()):
        box = TrackingBox(
            sample_token=tokens[s],
            translation=tuple(trans[j]),
            size=tuple(size[j]),
            rotation=tuple(rot[j]),
            velocity=tuple(vel[j]),
            ego_translation=tuple(ego[j]),
            num_pts=int(npts[j]),
            tracking_id=ids[j],
            tracking_name=DETECTION_NAMES[cls[j]],
            tracking_score=float(sc[j]),
        )
        tracks[timeline.scene_names[timeline.scene[s]]][int(timeline.timestamp[s])].append(box)
    if scores is not None:
        for scene_tracks in tracks.values():
            per_id: dict[str, list[float]] = defaultdict(list)
            for frame in scene_tracks.values():
                for box in frame:
                    per_id[box.tracking_id].append(box.tracking_score)
            mean = {k: np.mean(v) for k, v in per_id.items()}
            for frame in scene_tracks.values():
                for box in frame:
                    box.tracking_score = mean[box.tracking_id]
    out: dict[str, dict[int, list[Any]]] = {}
    for name, scene_tracks in tracks.items():
        out[name] = defaultdict(list, sorted(interpolate_tracks(scene_tracks).items(), key=lambda kv: kv[0]))
    return out


def run_devkit_tracking(
    tracks_gt: Mapping[str, Mapping[int, list[Any]]],
    tracks_pred: Mapping[str, Mapping[int, list[Any]]],
    progress: Any = None,
    reference: bool = False,
) -> dict[str, Any]:
    """`TrackingEval.evaluate` of the devkit on ready-made tracks; returns the serialised summary
    without ``cfg`` and ``eval_time``. ``progress``: a bar whose ``update()`` is called once per
    class as the devkit finishes it (None: silent). ``reference``: the devkit exactly as shipped,
    without the faster per-track metrics (same numbers, for tests and timing)."""
    import nuscenes.eval.tracking.algo as devkit_algo
    import nuscenes.eval.tracking.evaluate as devkit_evaluate
    import sklearn
    from nuscenes.eval.tracking.evaluate import TrackingEval

    from beyondsight.eval.tracking_metrics import create_motmetrics

    ev = TrackingEval.__new__(TrackingEval)
    ev.cfg = _devkit_config()
    ev.tracks_gt = tracks_gt
    ev.tracks_pred = tracks_pred
    ev.verbose = False
    ev.output_dir = None
    ev.render_classes = None
    # the same computation, faster: the three per-track metrics vectorised (`tracking_metrics`) and
    # scikit-learn's argument checks of its distance function skipped (finite 2-D arrays by construction)
    if reference:
        metrics = _evaluate_counted(ev, devkit_evaluate, progress)
    else:
        devkit_create = devkit_algo.create_motmetrics
        devkit_algo.create_motmetrics = create_motmetrics
        try:
            with sklearn.config_context(skip_parameter_validation=True, assume_finite=True):
                metrics = _evaluate_counted(ev, devkit_evaluate, progress)
        finally:
            devkit_algo.create_motmetrics = devkit_create
    return _kept(metrics.serialize())


def _kept(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The overall `TRACKING_METRICS` and the per-class ``label_metrics`` of a devkit-shaped summary."""
    out = {m: summary[m] for m in TRACKING_METRICS}
    out["label_metrics"] = summary["label_metrics"]
    return out


def _evaluate_counted(ev: Any, devkit_evaluate: Any, progress: Any) -> Any:
    """``ev.evaluate()``, calling ``progress.update()`` once per class (None: no counting)."""
    if progress is None:
        metrics, _ = ev.evaluate()
    else:
        # the devkit builds one TrackingEvaluation per class and accumulates it: count those calls
        original = devkit_evaluate.TrackingEvaluation

        class Counted(original):  # type: ignore[misc, valid-type]
            def accumulate(self):
                out = super().accumulate()
                progress.update()
                return out

        devkit_evaluate.TrackingEvaluation = Counted
        try:
            metrics, _ = ev.evaluate()
        finally:
            devkit_evaluate.TrackingEvaluation = original
    return metrics


def _frames(timeline: Timeline) -> tuple[NDArrayInt, NDArrayInt, NDArrayInt]:
    """The devkit's frames: per scene (in `Timeline.scene_names` order) its distinct timestamps in
    time order. Returns (scene start (C+1,), timestamp (F,), frame of each sample (S,))."""
    keys, inv = np.unique(np.stack([timeline.scene, timeline.timestamp]), axis=1, return_inverse=True)
    start = np.searchsorted(keys[0], np.arange(len(timeline.scene_names) + 1))
    return start, keys[1], inv.reshape(-1)


def _array_tracks(
    frames: tuple[NDArrayInt, NDArrayInt, NDArrayInt],
    boxes: Any,
    keep: NDArrayInt,
    ids: Sequence[str],
    scores: npt.NDArray[np.float64] | None,
) -> Tracks:
    """`_tracks` on arrays (`track_arrays.make_tracks`): the same boxes, order, scores and
    interpolation, without `TrackingBox` objects."""
    start, timestamp, frame_of_sample = frames
    _, track = np.unique(np.asarray(ids, dtype=object).astype(str), return_inverse=True)
    return make_tracks(
        start,
        timestamp,
        frame_of_sample[boxes.sample[keep]],
        boxes.translation[keep][:, :2],
        _TRACKING_LABEL[boxes.detection_class[keep]],
        track.reshape(-1),
        scores,
    )


def _fast_summary(gt: Tracks, pred: Tracks, progress: Any) -> dict[str, Any]:
    """`run_devkit_tracking`'s result from array tracks, by `clear_mot`."""
    return _kept(evaluate_tracks(gt, pred, _CLASS_NAMES, progress))


def evaluate_tracking(
    gt: GroundTruth,
    preds: PredBoxes,
    subsets: Sequence[str] = TRACKING_SUBSETS,
    progress: bool = False,
    engine: str = "fast",
) -> dict[str, dict[str, Any]]:
    """Tracking metrics per subset (see the module docstring): ``{subset: {"amota", "amotp",
    "recall", "ids", ..., "label_metrics": {metric: {class: value}}}}``.

    ``gt`` needs its `Timeline` (`load_gt(..., need=("timeline",))`); the predictions' ids and
    scores are their ``tracking_id`` (None: not tracked) and ``tracking_score``. ``progress``: a
    bar (or periodic lines in a log) over the per-class accumulations; ``engine``: ``"fast"``
    (`clear_mot`, the default) or ``"devkit"`` (the devkit's own `TrackingEval` on `TrackingBox`
    tracks, the reference: same numbers, ~30x slower).
    """
    from beyondsight.core.progress import progress_bar

    unknown = [s for s in subsets if s not in TRACKING_SUBSETS]
    if unknown:
        raise ValueError(f"unknown tracking subset {unknown[0]!r}; known: {', '.join(TRACKING_SUBSETS)}")
    if engine not in TRACKING_ENGINES:
        raise ValueError(f"unknown tracking engine {engine!r}; known: {', '.join(TRACKING_ENGINES)}")
    timeline: Timeline = gt.require("timeline", "tracking")
    if engine == "devkit":
        _devkit_config()  # sets the devkit's global TRACKING_NAMES that `TrackingBox` checks
    b = gt.boxes
    if (b.instance_token == "").any():
        i = int(np.flatnonzero(b.instance_token == "")[0])
        raise EvalInputError(
            f"gt: sample {gt.sample_tokens[int(b.sample[i])]!r} box {int(b.index_in_sample[i])}: "
            "field 'instance_token': missing (needed for tracking)"
        )
    has_id = np.array([t is not None for t in preds.tracking_id], dtype=bool)
    p_keep = np.flatnonzero(
        devkit_filter(preds, gt.bike_racks) & is_tracking_class(preds.detection_class) & has_id
    )
    scores = preds.tracking_score
    p_ids = preds.tracking_id[p_keep].tolist()
    g_base = devkit_filter(b, gt.bike_racks) & is_tracking_class(b.detection_class)
    out: dict[str, dict[str, Any]] = {}
    bar = progress_bar(len(subsets) * len(TRACKING_NAMES), "tracking", "class", progress)
    if engine == "fast":
        frames = _frames(timeline)
        pred_arrays = _array_tracks(frames, preds, p_keep, p_ids, scores[p_keep])
        for s in subsets:
            g_keep = np.flatnonzero(g_base & (b.num_pts != 0) if s == "nuscenes" else g_base)
            gt_arrays = _array_tracks(frames, b, g_keep, b.instance_token[g_keep].tolist(), None)
            out[s] = _fast_summary(gt_arrays, pred_arrays, bar if progress else None)
    else:
        pred_tracks = _tracks(gt, timeline, preds, p_keep, p_ids, scores[p_keep])
        for s in subsets:
            g_keep = np.flatnonzero(g_base & (b.num_pts != 0) if s == "nuscenes" else g_base)
            gt_tracks = _tracks(gt, timeline, b, g_keep, b.instance_token[g_keep].tolist(), None)
            # the devkit's accumulation mutates nothing, but keep the subsets independent anyway
            out[s] = run_devkit_tracking(gt_tracks, pred_tracks, bar if progress else None)
    bar.close()
    return out
