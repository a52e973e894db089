"""The label-quality table: weighted error metrics per label subset, and its text layout.

Metrics per masked (or generated) state: centre L2 (mean, P90), BEV IoU with the annotated size
(mean, P10), hit rates (< 2 m, < 1 m), all weighted (`strata.prevalence_weights`). Rows: all labels,
zero-point, each provenance, then the generated labels by group, duration and motion.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat
from .strata import DURATION_BINS, GROUP_ROWS, MOTION_ROWS, duration_bin

#: the upper percentile of the centre error and the lower percentile of the IoU.
L2_QUANTILE: Final[float] = 0.9
IOU_QUANTILE: Final[float] = 0.1
#: centre error thresholds (m) of the two hit rates (the keys ``hit_2m`` and ``hit_1m`` name them).
HIT_LOOSE_M: Final[float] = 2.0
HIT_TIGHT_M: Final[float] = 1.0


def _weighted_quantile(v: NDArrayFloat, w: NDArrayFloat, q: float) -> float:
    order = np.argsort(v)
    cw = np.cumsum(w[order])
    return float(v[order][np.searchsorted(cw, q * cw[-1])])


def _metrics(err: NDArrayFloat, iou: NDArrayFloat, w: NDArrayFloat) -> dict | None:
    ok = np.isfinite(err) & (w > 0)
    if not ok.any():
        return None
    err, iou, w = err[ok], iou[ok], w[ok]
    return {
        "l2_mean": float(np.average(err, weights=w)),
        "l2_p90": _weighted_quantile(err, w, L2_QUANTILE),
        "iou_mean": float(np.average(iou, weights=w)),
        "iou_p10": _weighted_quantile(iou, w, IOU_QUANTILE),
        "hit_2m": float(np.average(err < HIT_LOOSE_M, weights=w)),
        "hit_1m": float(np.average(err < HIT_TIGHT_M, weights=w)),
        "n": int(ok.sum()),
    }


def quality_table(
    rows: dict[str, np.ndarray], labels: dict[str, np.ndarray], weights: NDArrayFloat | None
) -> list[dict]:
    """The rows of the label-quality table: label shares and (weighted) metrics."""
    n_added = len(labels["provenance"])
    gen = labels["provenance"] != "zero-point"
    n_gen = int(gen.sum())
    w = weights if weights is not None else np.ones(len(rows.get("error", [])))
    # "All": every label the extension added, measured over every holdout reconstruction (zero-point
    # labels are the dataset's own boxes, kept as annotated: nothing to reconstruct)
    out = [{"section": "all", "row": "All", "labels": 1.0 if n_added else 0.0,
            "metrics": _metrics(rows["error"], rows["iou"], w) if len(w) else None}]  # fmt: skip
    out.append(
        {
            "section": "all",
            "row": "Zero-point",
            "labels": float(np.mean(~gen)) if n_added else 0.0,
            "metrics": None,
        }
    )
    for prov in ("extrapolated", "interpolated"):
        m = rows["provenance"] == prov if len(w) else np.zeros(0, bool)
        out.append({"section": "all", "row": prov.capitalize(), "labels": float(np.mean(labels["provenance"] == prov)) if n_added else 0.0,
                    "metrics": _metrics(rows["error"][m], rows["iou"][m], w[m]) if len(w) else None})  # fmt: skip
    dur = duration_bin(rows["duration"]) if len(w) else np.zeros(0, dtype=object)
    ldur = duration_bin(labels["duration"][gen])
    lg = {k: v[gen] for k, v in labels.items()}
    gen_rows = rows["provenance"] != "zero-point" if len(w) else np.zeros(0, bool)
    out.append({"section": "generated", "row": "Generated", "labels": 1.0 if n_gen else 0.0,
                "metrics": _metrics(rows["error"][gen_rows], rows["iou"][gen_rows], w[gen_rows]) if len(w) else None})  # fmt: skip
    for key, values, lvalues, names in (
        ("group", rows.get("group"), lg["group"], GROUP_ROWS),
        ("duration", dur, ldur, [b[2] for b in DURATION_BINS]),
        ("motion", rows.get("motion"), lg["motion"], MOTION_ROWS),
    ):
        for name in names:
            m = (values == name) if len(w) else np.zeros(0, bool)
            share = float(np.mean(lvalues == name)) if n_gen else 0.0
            out.append({"section": key, "row": name.capitalize(), "labels": share,
                        "metrics": _metrics(rows["error"][m], rows["iou"][m], w[m]) if len(w) else None})  # fmt: skip
    return out


def format_quality(result: dict) -> str:
    """The label-quality table in the paper's layout; the truth column beside it when present."""
    truth = {(r["section"], r["row"]): r for r in result.get("truth", [])}

    def cells(m):
        if m is None:
            return f"{'--':>13}{'--':>13}{'--':>13}"
        return f"{m['l2_mean']:6.2f} / {m['l2_p90']:4.2f}{m['iou_mean']:7.2f} / {m['iou_p10']:4.2f}{m['hit_2m']:7.2f} / {m['hit_1m']:4.2f}"

    head = f"{'Label subset':<14}{'Labels':>7}{'L2 (m) mu/P90':>16}{'IoU mu/P10':>13}{'Hit <2/<1m':>13}"
    if truth:
        head += f"  | truth: {'L2 mu/P90':>13}{'IoU mu/P10':>13}{'Hit <2/<1m':>13}"
    lines = [head, "=" * len(head)]
    section = None
    for r in result["holdout"]:
        if r["section"] != section and section is not None:
            lines.append("-" * len(head))
        section = r["section"]
        line = f"{r['row']:<14}{r['labels']:7.2f}  {cells(r['metrics'])}"
        if truth:
            t = truth.get((r["section"], r["row"]))
            line += f"  |        {cells(t['metrics'] if t else None)}"
        lines.append(line)
    lines.append("")
    lines.append(
        f"holdout experiments: {result['n_experiments']}; generated labels covered by a stratum: {result['coverage']:.1%}"
    )
    pv = result["prior_vs_cv"]
    lines.append("extrapolation holdout, ours vs constant velocity (mean L2, m): " + ", ".join(
        f"{b} {v['ours_m']:.2f} vs {v['cv_m']:.2f}" for b, v in pv.items() if v["n"]))  # fmt: skip
    return "\n".join(lines)
