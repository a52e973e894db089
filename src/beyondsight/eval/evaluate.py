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
from beyondsight.eval.inputs import EvalInputError, EvalInputs, PredBoxes, load_inputs
from beyondsight.eval.motion import MOTION_CLASSES, MOTION_SUBSETS, evaluate_motion
from beyondsight.eval.occlusion import BUCKETS, evaluate_occlusion
from beyondsight.eval.planning import HORIZONS, PLANNING_SUBSETS, evaluate_planning
from beyondsight.eval.tolerance_apply import gt_tolerance, normalize_tolerance
from beyondsight.eval.tracking import TRACKING_ENGINES, evaluate_tracking, is_tracking_class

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
    tracking_engine: str = "fast",
) -> dict[str, Any]:
    """metrics.json content from gt.json and results.json (paths or loaded dicts); see the module
    docstring. ``subset``: None or ``"high-occlusion"`` (planning also on those samples).
    ``ignore_rule``: "any" (the paper's, default) or "one-to-one" (stricter, earlier releases);
    ``tracking_progress``: progress over the tracking accumulation; ``tracking_engine``: "fast"
    (`clear_mot`, the default) or "devkit" (the devkit's `TrackingEval`, the reference).
    ``progress``: wraps the iterator of step names (e.g. ``tqdm``); None is silent.
    Bad input raises `EvalInputError` (one line)."""
    if subset is not None and subset not in EVAL_SUBSETS:
        raise EvalInputError(f"unknown subset {subset!r}; known: {', '.join(EVAL_SUBSETS)}")
    check_ignore_rule(ignore_rule)
    if tracking_engine not in TRACKING_ENGINES:
        raise EvalInputError(
            f"unknown tracking engine {tracking_engine!r}; known: {', '.join(TRACKING_ENGINES)}"
        )
    coefficients = normalize_tolerance(tolerance)
    inputs = load_inputs(gt, results, subset)
    g, p = inputs.gt, inputs.preds
    box_tol = gt_tolerance(g.boxes, coefficients)
    specs = subset_specs(g, box_tol, SUBSETS, ignore_rule)
    out: dict[str, Any] = {}
    it: Iterator[str] = iter(inputs.steps)
    if progress is not None:
        it = progress(it)
    for step in it:
        if step == "detection":
            out["detection"] = evaluate_subsets(g, p, specs, ignore_rule)
        elif step == "occlusion":
            out["occlusion"] = evaluate_occlusion(g, p, box_tol, ignore_rule)
        elif step == "tracking":
            out["tracking"] = evaluate_tracking(g, p, progress=tracking_progress, engine=tracking_engine)
        elif step == "motion":
            motion_specs = {s: specs[s] for s in MOTION_SUBSETS}
            out["motion"] = evaluate_motion(g, p, specs=motion_specs, ignore_rule=ignore_rule)
        elif step == "planning":
            assert inputs.plans is not None
            out["planning"] = evaluate_planning(
                g, inputs.plans, ("all",) if subset is None else ("all", subset)
            )
    ordered = {k: out[k] for k in ("detection", "tracking", "motion", "planning", "occlusion") if k in out}
    ordered["meta"] = _meta(inputs, subset, ignore_rule, coefficients)
    return json_safe(ordered)


def _meta(inputs: EvalInputs, subset: str | None, ignore_rule: str, coefficients: Any) -> dict[str, Any]:
    """What was skipped and why, the rule and tolerance used, and the input sizes."""
    g, p = inputs.gt, inputs.preds
    return {
        "skipped": inputs.skipped,
        "subset": subset,
        "ignore_rule": ignore_rule,
        "tolerance": {k: list(v) for k, v in coefficients.items()},
        "num_samples": len(g.sample_tokens),
        "num_gt_boxes": len(g.boxes),
        "num_unobservable_gt_boxes": int(np.count_nonzero(~g.boxes.observable)),
        "num_pred_boxes": len(p),
        "untracked_boxes": _untracked(p) if "tracking" in inputs.steps else None,
        "gt_meta": inputs.gt_meta,
        "results_meta": inputs.results_meta,
    }


def _untracked(p: PredBoxes) -> int:
    """Predicted boxes of a tracking class without a ``tracking_id``: left out of the tracking
    metrics, so the number is reported rather than silently dropped."""
    missing = np.array([t is None for t in p.tracking_id], dtype=bool)
    return int(np.count_nonzero(missing & is_tracking_class(p.detection_class))) if len(missing) else 0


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
