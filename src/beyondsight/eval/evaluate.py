"""All metrics from gt.json + results.json -> metrics.json content (docs/design.md §3.5, §6), and the tables.

`evaluate` runs, on the same loaded and validated inputs (`inputs.load_gt`, `load_results`):

* ``detection``: mAP, TP errors, NDS for the subsets nuscenes / obs / unobs / all (`detection`);
* ``tracking``: AMOTA, AMOTP, recall, IDS, ... for nuscenes / all (`tracking`), only when some
  predicted box has a ``tracking_id`` (needs ``scene`` and ``timestamp`` on every GT sample); boxes
  of a tracking class without one (a tracker's untracked low-score boxes) take no part, and their
  number is ``meta.untracked_boxes`` (printed under the table);
* ``motion``: minADE, minFDE, MR, EPA for obs / unobs / all (`motion`), only when some predicted box
  has ``trajs`` (needs ``future`` on every GT box);
* ``planning``: L2 and the two collision rates (`planning`), only when results.json has ``plans``
  (needs ``scene``, ``timestamp``, ``ego_rotation``, ``ego_future`` on every GT sample); with
  ``subset="high-occlusion"`` also on the high-occlusion samples;
* ``occlusion``: mAP, NDS, TPR, FDR per occlusion-duration bucket (`occlusion`).

``meta`` says what was skipped and why, the tolerance coefficients used and the input sizes. The
result is JSON-ready: NaN and infinities become ``None`` (``null``), NumPy scalars Python numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from beyondsight.eval.detection import (
    DEFAULT_IGNORE_RULE,
    SUBSETS,
    TP_METRICS,
    check_ignore_rule,
    evaluate_subsets,
    subset_specs,
)
from beyondsight.eval.inputs import EvalInputError, load_gt, load_results, read_json_object
from beyondsight.eval.motion import MOTION_CLASSES, evaluate_motion, gt_futures, has_trajectories
from beyondsight.eval.occlusion import BUCKETS, evaluate_occlusion
from beyondsight.eval.planning import (
    HORIZONS,
    PLANNING_SUBSETS,
    evaluate_planning,
    has_plans,
    load_ego_future,
    load_plans,
)
from beyondsight.eval.tolerance_rule import normalize_tolerance
from beyondsight.eval.tracking import (
    evaluate_tracking,
    prediction_track_ids,
    prediction_tracking_scores,
    scene_timeline,
)

EVAL_SUBSETS: tuple[str, ...] = ("high-occlusion",)


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` with NaN / infinity as None, NumPy scalars and arrays as Python values."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def evaluate(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    subset: str | None = None,
    progress: Callable[[Iterator[str]], Iterator[str]] | None = None,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
    tracking_progress: bool = False,
) -> dict[str, Any]:
    """metrics.json content from gt.json and results.json (paths or loaded dicts); see the module
    docstring. ``subset``: None or ``"high-occlusion"`` (planning also on those samples).
    ``ignore_rule``: "any" (the paper's, default) or "one-to-one" (stricter, earlier releases);
    ``tracking_progress``: progress over the devkit's tracking accumulation (minutes on a val split).
    ``progress``: wraps the iterator of step names (e.g. ``tqdm``); None is silent.
    Bad input raises `EvalInputError` (one line)."""
    if subset is not None and subset not in EVAL_SUBSETS:
        raise EvalInputError(f"unknown subset {subset!r}; known: {', '.join(EVAL_SUBSETS)}")
    check_ignore_rule(ignore_rule)
    gt_raw = read_json_object(gt, "gt")
    res_raw = read_json_object(results, "results")
    coefficients = normalize_tolerance(tolerance)
    g = load_gt(gt_raw, None if isinstance(gt, Mapping) else os.fspath(gt))
    p = load_results(res_raw, g, None if isinstance(results, Mapping) else os.fspath(results))
    track_ids = prediction_track_ids(res_raw)
    skipped: dict[str, str] = {}
    steps = ["detection", "occlusion"]
    if any(t is not None for t in track_ids):
        steps.append("tracking")
    else:
        skipped["tracking"] = "no predicted box has a tracking_id"
    if has_trajectories(res_raw):
        steps.append("motion")
    else:
        skipped["motion"] = "no predicted box has trajs"
    if has_plans(res_raw):
        steps.append("planning")
    else:
        skipped["planning"] = "results have no plans"

    # validate everything the steps will read before computing anything
    if "tracking" in steps or "planning" in steps:
        timeline = scene_timeline(gt_raw, g.sample_tokens)
    if "motion" in steps or ("planning" in steps and subset == "high-occlusion"):
        gt_futures(gt_raw, g)
    if "planning" in steps:
        load_plans(res_raw, g)
        load_ego_future(gt_raw, g)

    out: dict[str, Any] = {}
    it: Iterator[str] = iter(steps)
    if progress is not None:
        it = progress(it)
    for step in it:
        if step == "detection":
            out["detection"] = evaluate_subsets(
                g, p, subset_specs(g, coefficients, SUBSETS, ignore_rule), ignore_rule
            )
        elif step == "occlusion":
            out["occlusion"] = evaluate_occlusion(g, p, res_raw, coefficients, ignore_rule)
        elif step == "tracking":
            out["tracking"] = evaluate_tracking(
                g, p, timeline, track_ids, prediction_tracking_scores(res_raw, p), progress=tracking_progress
            )
        elif step == "motion":
            out["motion"] = evaluate_motion(g, p, gt_raw, res_raw, coefficients, ignore_rule=ignore_rule)
        elif step == "planning":
            subs = ("all",) if subset is None else ("all", subset)
            out["planning"] = evaluate_planning(g, gt_raw, res_raw, timeline, subs)
    ordered = {k: out[k] for k in ("detection", "tracking", "motion", "planning", "occlusion") if k in out}
    ordered["meta"] = {
        "skipped": skipped,
        "subset": subset,
        "ignore_rule": ignore_rule,
        "tolerance": {k: list(v) for k, v in coefficients.items()},
        "num_samples": len(g.sample_tokens),
        "num_gt_boxes": len(g.boxes),
        "num_unobservable_gt_boxes": int(np.count_nonzero(~g.boxes.observable)),
        "num_pred_boxes": len(p),
        "untracked_boxes": _untracked(p, track_ids) if "tracking" in steps else None,
        "gt_meta": gt_raw.get("meta", {}),
        "results_meta": res_raw.get("meta", {}),
    }
    return json_safe(ordered)


def _untracked(p: Any, track_ids: list[str | None]) -> int:
    """Predicted boxes of a tracking class without a ``tracking_id``: left out of the tracking
    metrics, so the number is reported rather than silently dropped."""
    from beyondsight.core.classes import DETECTION_NAMES
    from beyondsight.eval.tracking import TRACKING_NAMES

    tracking_cls = np.array([n in TRACKING_NAMES for n in DETECTION_NAMES])
    missing = np.array([t is None for t in track_ids], dtype=bool)
    return int(np.count_nonzero(missing & tracking_cls[p.detection_class])) if len(missing) else 0


# --------------------------------------------------------------------------------------------------
# tables


def _f(x: Any, scale: float = 1.0, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x * scale:.{digits}f}"


def _table(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(r: list[str]) -> str:
        return "  ".join(
            c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))
        )

    sep = "-" * len(line(header))
    return "\n".join([title, sep, line(header), sep, *(line(r) for r in rows), sep])


def format_tables(metrics: Mapping[str, Any]) -> str:
    """The paper's tables in plain text: standard perception and planning; the
    observability-conditioned table (mAP / NDS / minADE / EPA for all / obs / unobs); the
    occlusion-duration table. Missing parts are left out; a missing value prints as ``-``."""
    parts: list[str] = []
    det = metrics.get("detection", {})
    trk = metrics.get("tracking", {})
    if det:
        rows = []
        for s in ("nuscenes", "all"):
            if s not in det:
                continue
            d = det[s]
            t = trk.get(s, {})
            rows.append(
                [s, _f(d["mAP"]), _f(d["NDS"])]
                + [_f(d["tp_errors"][m]) for m in TP_METRICS]
                + [_f(t.get("amota")), _f(t.get("amotp")), _f(t.get("recall")), _f(t.get("ids"), digits=0)]
            )
        header = [
            "subset",
            "mAP",
            "NDS",
            "mATE",
            "mASE",
            "mAOE",
            "mAVE",
            "mAAE",
            "AMOTA",
            "AMOTP",
            "Recall",
            "IDS",
        ]
        parts.append(_table("Perception (detection and tracking)", header, rows))
        untracked = metrics.get("meta", {}).get("untracked_boxes")
        if trk and untracked:
            parts.append(
                f"  ({untracked} predicted boxes of tracking classes have no tracking_id: not tracked)\n"
            )
    plan = metrics.get("planning", {})
    if plan:
        rows = []
        for s in PLANNING_SUBSETS:
            if s not in plan:
                continue
            p = plan[s]
            rows.append(
                [f"{s} ({p['num_samples']})"]
                + [_f(p["L2"][h], digits=2) for h in (*HORIZONS, "avg")]
                + [_f(p["collision_obs"][h], 100, 2) for h in (*HORIZONS, "avg")]
                + [_f(p["collision_all"][h], 100, 2) for h in (*HORIZONS, "avg")]
            )
        hs = [*HORIZONS, "avg"]
        header = [
            "samples",
            *(f"L2 {h}" for h in hs),
            *(f"Col% {h}" for h in hs),
            *(f"ColAll% {h}" for h in hs),
        ]
        parts.append(_table("Planning (L2 m; collision % vs observable GT / all GT)", header, rows))
    mot = metrics.get("motion", {})
    if det:
        rows = []
        for s in ("all", "obs", "unobs"):
            if s not in det:
                continue
            row = [s, _f(det[s]["mAP"]), _f(det[s]["NDS"])]
            for c in MOTION_CLASSES:
                m = mot.get(s, {}).get(c, {})
                row += [_f(m.get("minADE"), digits=2), _f(m.get("EPA"))]
            rows.append(row)
        header = ["subset", "mAP", "NDS"]
        for c in MOTION_CLASSES:
            header += [f"minADE {c}", f"EPA {c}"]
        parts.append(_table("Observability-conditioned evaluation", header, rows))
    occ = metrics.get("occlusion", {})
    if occ:
        rows = [
            [
                b,
                str(occ[b]["num_gt"]),
                _f(occ[b]["mAP"]),
                _f(occ[b]["NDS"]),
                _f(occ[b]["TPR"]),
                _f(occ[b]["FDR"]),
            ]
            for b in BUCKETS
            if b in occ
        ]
        parts.append(
            _table(
                "Occlusion duration (s since last observed)",
                ["bucket", "GT", "mAP", "NDS", "TPR", "FDR"],
                rows,
            )
        )
    skipped = metrics.get("meta", {}).get("skipped", {})
    if skipped:
        parts.append("skipped: " + "; ".join(f"{k} ({v})" for k, v in skipped.items()))
    return "\n\n".join(parts) + "\n"
