"""Tracking metrics (AMOTA, AMOTP, recall, IDS, ...) with nuscenes-devkit's `TrackingEvaluation`.

The metric is nuscenes-devkit 1.2.0's tracking evaluation with its ``tracking_nips_2019`` config
(Caesar et al., "nuScenes", CVPR 2020; AMOTA/AMOTP from Weng et al., "AB3DMOT", 2020), computed by
the devkit's own `TrackingEval.evaluate` (per class `TrackingEvaluation.accumulate`, py-motmetrics
CLEAR-MOT matching at 2 m centre distance, 40 recall thresholds from 0.1 to 1). Only the loading is
ours, because it needs no NuScenes database: the devkit's `create_tracks` is redone here from gt.json
(``scene`` and ``timestamp`` of every sample):

1. Boxes: GT boxes and predictions of the 7 tracking classes (bicycle, bus, car, motorcycle,
   pedestrian, trailer, truck; ``tracking_name = detection_name``), after the devkit's range and
   bike-rack filters (`inputs.devkit_filter`). GT ``tracking_id`` = ``instance_token``; predicted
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
results file should hold what is to be evaluated). Cost: the devkit's py-motmetrics accumulation
dominates, 1.5 to 4 s per scene of 40 keyframes x 40 actors per subset on one core
(`benchmarks/bench_eval.py`; a nuScenes-val sized split of 150 scenes: 7 to 20 min for both
subsets); nothing of it is ours to vectorize.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import DETECTION_NAMES, TRACKING_NAMES
from beyondsight.core.io import is_json_real
from beyondsight.core.types import NDArrayInt
from beyondsight.eval.inputs import EvalInputError, GroundTruth, PredBoxes, devkit_filter

TRACKING_SUBSETS: Final[tuple[str, ...]] = ("nuscenes", "all")
#: overall metrics kept in metrics.json (the devkit's `TrackingMetrics.serialize` keys).
TRACKING_METRICS: Final[tuple[str, ...]] = (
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


@dataclass(frozen=True)
class Timeline:
    """Samples of gt.json in time: scene (S,) index into ``scene_names``, timestamp (S,) us, frame
    (S,) position within the scene in time order, and ``by_scene`` the sample indices of each scene
    in time order."""

    scene: NDArrayInt
    scene_names: tuple[str, ...]
    timestamp: NDArrayInt
    frame: NDArrayInt
    by_scene: tuple[NDArrayInt, ...]

    def later(self, k: int) -> NDArrayInt:
        """(S,) index of the sample ``k`` frames later in the same scene, -1 where the scene ends."""
        out = np.full(len(self.scene), -1, dtype=np.int64)
        for idx in self.by_scene:
            if k < len(idx):
                out[idx[: len(idx) - k]] = idx[k:]
        return out


def scene_timeline(gt_raw: Mapping[str, Any], sample_tokens: Sequence[str]) -> Timeline:
    """The `Timeline` of gt.json's samples (``scene`` and ``timestamp`` of each; `EvalInputError`
    naming the sample when one is missing or malformed)."""
    samples = gt_raw["samples"]
    names: dict[str, int] = {}
    scene = np.zeros(len(sample_tokens), dtype=np.int64)
    ts = np.zeros(len(sample_tokens), dtype=np.int64)
    for i, tok in enumerate(sample_tokens):
        rec = samples[tok]
        s, t = rec.get("scene"), rec.get("timestamp")
        if not isinstance(s, str):
            raise EvalInputError(f"gt: sample {tok!r}: field 'scene': must be a scene name, got {s!r}")
        if not is_json_real(t) or not math.isfinite(t) or not abs(t) < 2**63:
            raise EvalInputError(f"gt: sample {tok!r}: field 'timestamp': must be a number, got {t!r}")
        scene[i] = names.setdefault(s, len(names))
        ts[i] = int(t)
    order = np.lexsort((ts, scene))
    frame = np.zeros(len(scene), dtype=np.int64)
    by_scene = []
    for c in range(len(names)):
        idx = order[scene[order] == c]
        frame[idx] = np.arange(len(idx))
        by_scene.append(idx)
    return Timeline(scene, tuple(names), ts, frame, tuple(by_scene))


def prediction_track_ids(results_raw: Mapping[str, Any]) -> list[str | None]:
    """``tracking_id`` of every predicted box in file order (the order of `load_results`), None where
    absent; ids are strings (an integer id ``3`` becomes ``"3"``)."""
    out: list[str | None] = []
    for tok, boxes in results_raw["results"].items():
        for i, b in enumerate(boxes):
            t = b.get("tracking_id")
            if t is None:
                out.append(None)
            elif isinstance(t, bool) or not isinstance(t, (str, int)):
                raise EvalInputError(
                    f"results: sample {tok!r} box {i}: field 'tracking_id': "
                    f"must be a string or integer, got {t!r}"
                )
            else:
                out.append(str(t))
    return out


def prediction_tracking_scores(results_raw: Mapping[str, Any], preds: PredBoxes) -> npt.NDArray[np.float64]:
    """``tracking_score`` where given, else ``detection_score``, in file order."""
    score = preds.score.copy()
    i = 0
    for tok, boxes in results_raw["results"].items():
        for j, b in enumerate(boxes):
            if "tracking_score" in b:
                x = b["tracking_score"]
                if not is_json_real(x) or not math.isfinite(x):
                    raise EvalInputError(
                        f"results: sample {tok!r} box {j}: field 'tracking_score': "
                        f"must be a finite number, got {x!r}"
                    )
                score[i] = float(x)
            i += 1
    return score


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
    summary = metrics.serialize()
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


def evaluate_tracking(
    gt: GroundTruth,
    preds: PredBoxes,
    timeline: Timeline,
    track_ids: Sequence[str | None],
    tracking_scores: npt.NDArray[np.float64] | None = None,
    subsets: Sequence[str] = TRACKING_SUBSETS,
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """Tracking metrics per subset (see the module docstring): ``{subset: {"amota", "amotp",
    "recall", "ids", ..., "label_metrics": {metric: {class: value}}}}``.

    ``track_ids`` (P,) the predictions' tracking ids in file order (None: not tracked),
    ``tracking_scores`` (P,) their scores (None: ``detection_score``); ``progress``: a bar (or
    periodic lines in a log) over the devkit's per-class accumulations, the slow part.
    """
    from beyondsight.core.progress import progress_bar

    unknown = [s for s in subsets if s not in TRACKING_SUBSETS]
    if unknown:
        raise ValueError(f"unknown tracking subset {unknown[0]!r}; known: {', '.join(TRACKING_SUBSETS)}")
    if len(track_ids) != len(preds):
        raise ValueError("track_ids needs one entry per predicted box")
    _devkit_config()  # sets the devkit's global TRACKING_NAMES that `TrackingBox` checks
    b = gt.boxes
    if (b.instance_token == "").any():
        i = int(np.flatnonzero(b.instance_token == "")[0])
        raise EvalInputError(
            f"gt: sample {gt.sample_tokens[int(b.sample[i])]!r} box {int(b.index_in_sample[i])}: "
            "field 'instance_token': missing (needed for tracking)"
        )
    tracking_cls = np.array([n in TRACKING_NAMES for n in DETECTION_NAMES])
    has_id = np.array([t is not None for t in track_ids], dtype=bool)
    p_keep = np.flatnonzero(
        devkit_filter(preds, gt.bike_racks) & tracking_cls[preds.detection_class] & has_id
    )
    scores = preds.score if tracking_scores is None else np.asarray(tracking_scores, dtype=np.float64)
    p_ids = [str(track_ids[i]) for i in p_keep]
    pred_tracks = _tracks(gt, timeline, preds, p_keep, p_ids, scores[p_keep])
    g_base = devkit_filter(b, gt.bike_racks) & tracking_cls[b.detection_class]
    out: dict[str, dict[str, Any]] = {}
    bar = progress_bar(len(subsets) * len(TRACKING_NAMES), "tracking", "class", progress)
    for s in subsets:
        g_keep = np.flatnonzero(g_base & (b.num_pts != 0) if s == "nuscenes" else g_base)
        gt_tracks = _tracks(gt, timeline, b, g_keep, b.instance_token[g_keep].tolist(), None)
        # the devkit's accumulation mutates nothing, but keep the subsets independent anyway
        out[s] = run_devkit_tracking(gt_tracks, pred_tracks, bar if progress else None)
    bar.close()
    return out
