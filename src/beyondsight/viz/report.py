"""The demo's report: the paper's tables with our numbers, and the figures, as one HTML page.

Tables (paper): planning (L2 / collision, with the extra column against all GT); perception,
tracking and prediction; observability-conditioned detection and prediction; ablation; object
permanence by occlusion duration; the persistence upper bound of each model's detector (ours, not
the paper's); label quality (holdout, and against the simulator's truth);
adaptive matching coefficients; the annotation statistics. Figures: BEV frames where the baseline
drops an occluded actor and BeyondSight keeps it, retention of hidden actors against time since last
sight, occlusion statistics, error growth.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from ..core.geometry import box_corners_bev, quaternion_to_yaw
from ..core.io import save_figure_atomic, write_text_atomic

#: row labels, in the paper's ablation order (cumulative additions from the baseline to the full model)
NAMES = {
    "baseline-standard": "SparseDrive (standard annotations)",
    "baseline-permanence": "SparseDrive (permanence annotations)",
    "ablation-prior": "+ Temporal prior (permanence annotations)",
    "ablation-prior-fusion": "+ Posterior fusion",
    "ablation-prior-fusion-unobs": "+ Unobs. supervision",
    "beyondsight": "BeyondSight",
    "constant-velocity": "Constant velocity (odometry, no model)",
}


#: the paper's headline numbers (Table "Ablation study", nuScenes-Permanence val): mAP_obs, mAP_unobs,
#: mAP_all, L2 avg (m), CR avg (%)
PAPER = {
    "baseline-standard": (0.415, 0.000, 0.389, 0.61, 0.08),
    "baseline-permanence": (0.403, 0.021, 0.388, 0.61, 0.08),
    "beyondsight": (0.421, 0.249, 0.413, 0.54, 0.07),
}


def _f(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def _pct(v) -> str:
    return "–" if v is None else _f(100.0 * v, 2)


def _table(title: str, header: list[str], rows: list[list[str]], note: str = "") -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    n = f"<p class='note'>{html.escape(note)}</p>" if note else ""
    return f"<h2>{html.escape(title)}</h2><table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>{n}"


def _get(d: dict, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _headline(m: dict) -> tuple:
    return (_get(m, "detection", "obs", "mAP"), _get(m, "detection", "unobs", "mAP"), _get(m, "detection", "all", "mAP"),
            _get(m, "planning", "all", "L2", "avg"), _get(m, "planning", "all", "collision_obs", "avg"))  # fmt: skip


def _claims(metrics: dict[str, dict], references: dict[str, dict] | None) -> list[tuple[str, bool, str]]:
    """The paper's headline claims, each with whether it holds here and the numbers that decide."""
    bs, std, perm = (_headline(metrics[n]) if n in metrics else None for n in ("beyondsight", "baseline-standard",
                                                                               "baseline-permanence"))  # fmt: skip
    if bs is None or std is None or None in bs[:2] or None in std[:2]:
        return []
    out = []
    base_unobs = max(std[1], perm[1] if perm and perm[1] is not None else 0.0)
    out.append(("BeyondSight keeps hidden actors: mAP_unobs well above both baselines (paper: 0.249 vs 0.021 and 0.000)",
                bs[1] >= 2 * base_unobs and bs[1] - base_unobs >= 0.02,
                f"{bs[1]:.4f} vs {base_unobs:.4f} (the better baseline)"))  # fmt: skip
    out.append(("Observable detection is not degraded: mAP_obs at most 0.02 below SparseDrive's (paper: 0.421 vs 0.415)",
                bs[0] >= std[0] - 0.02, f"{bs[0]:.3f} vs {std[0]:.3f}"))  # fmt: skip
    if None not in (bs[3], std[3], bs[4], std[4]):
        out.append(("Planning improves: L2 avg below SparseDrive's (paper: 0.54 vs 0.61 m)", bs[3] < std[3],
                    f"{bs[3]:.3f} vs {std[3]:.3f} m"))  # fmt: skip
        out.append(("Collision rate no higher than SparseDrive's (paper: 0.07 vs 0.08 %)", bs[4] <= std[4],
                    f"{100 * bs[4]:.2f} vs {100 * std[4]:.2f} %"))  # fmt: skip
    cv = _get(references or {}, "constant-velocity", "planning", "all", "L2", "avg")
    if cv is not None and bs[3] is not None:
        out.append(("The learned planner beats going on at the ego's odometry (no model); the paper does not report it",
                    bs[3] < cv, f"L2 avg {bs[3]:.3f} vs {cv:.3f} m"))  # fmt: skip
    return out


def _summary(metrics: dict[str, dict], references: dict[str, dict] | None, data: str) -> str:
    rows = []
    for name in PAPER:
        if name not in metrics:
            continue
        ours, paper = _headline(metrics[name]), PAPER[name]
        cells = [f"{_f(o)} ({p:.3f})" for o, p in zip(ours[:3], paper[:3], strict=True)]
        cells += [f"{_f(ours[3], 2)} ({paper[3]:.2f})", f"{_pct(ours[4])} ({paper[4]:.2f})"]
        rows.append([NAMES.get(name, name), *cells])
    table = _table("Summary: ours (the paper's)", ["Method", "mAP_obs", "mAP_unobs", "mAP_all", "L2 avg (m)", "CR avg %"],
                   rows, f"Ours: {data}. The paper's: nuScenes-Permanence val, camera-only SparseDrive-S scale models. "
                   + _rule_note(metrics))  # fmt: skip
    claims = _claims(metrics, references)
    items = "".join(f"<li><b>{'holds' if ok else 'does not hold'}</b>: {html.escape(text)} &mdash; {html.escape(num)}</li>"
                    for text, ok, num in claims)  # fmt: skip
    return table + (f"<p>The paper's claims on this data:</p><ul>{items}</ul>" if items else "")


def _planning(metrics: dict[str, dict], references: dict[str, dict] | None = None) -> str:
    rows = []
    for name, m in (metrics | (references or {})).items():
        p = _get(m, "planning", "all", default={})
        l2 = p.get("L2", {})
        co, ca = p.get("collision_obs", {}), p.get("collision_all", {})
        rows.append([NAMES.get(name, name)] + [_f(l2.get(k), 2) for k in ("1s", "2s", "3s", "avg")]
                    + [_pct(co.get(k)) for k in ("1s", "2s", "3s", "avg")] + [_pct(ca.get("avg"))])  # fmt: skip
    return _table("Open-loop planning (val)", ["Method", "L2 1s", "L2 2s", "L2 3s", "L2 avg", "CR 1s %",
                  "CR 2s %", "CR 3s %", "CR avg %", "CR avg % (all GT)"], rows,
                  "CR: collisions against observable GT (published protocol); last column: against all GT incl. unobservable actors."
                  + (" Constant velocity: no model, the ego goes on at its odometry (an ego-status-only check)." if references else ""))  # fmt: skip


def _perception(metrics: dict[str, dict]) -> str:
    rows = []
    for name, m in metrics.items():
        d = _get(m, "detection", "nuscenes", default={})
        t = _get(m, "tracking", "nuscenes", default={})
        ids = t.get("ids")
        rows.append([NAMES.get(name, name), _f(d.get("mAP")), _f(d.get("NDS")), _f(t.get("amota")), _f(t.get("amotp")),
                     _f(t.get("recall")), "-" if ids is None else f"{ids:.0f}",
                     _f(_get(m, "motion", "obs", "car", "minADE")), _f(_get(m, "motion", "obs", "car", "EPA"))])  # fmt: skip
    return _table(
        "Perception, tracking and prediction (standard protocol)",
        ["Method", "mAP", "NDS", "AMOTA", "AMOTP (m)", "recall", "IDS", "minADE", "EPA"],
        rows,
        "Tracking: the devkit's tracking_nips_2019 evaluation; AMOTP, recall and IDS as the paper's supplementary lists them.",
    )


def _rule_note(metrics: dict[str, dict]) -> str:
    """Which ignore rule produced the obs / unobs figures (metrics.json ``meta.ignore_rule``)."""
    rules = sorted({str(_get(m, "meta", "ignore_rule", default="one-to-one")) for m in metrics.values()})
    what = {
        "any": "the paper's ignore rule (a prediction near any box of the ignore set is dropped)",
        "one-to-one": "the stricter one-to-one ignore rule of earlier releases (each ignored box absorbs one prediction)",
    }
    return "mAP_obs / mAP_unobs under " + "; ".join(what.get(r, r) for r in rules) + "."


def _observability(metrics: dict[str, dict]) -> str:
    out = []
    for subset in ("all", "obs", "unobs"):
        rows = []
        for name, m in metrics.items():
            d = _get(m, "detection", subset, default={})
            rows.append([NAMES.get(name, name), _f(d.get("mAP")), _f(d.get("NDS")),
                         _f(_get(m, "motion", subset, "car", "minADE")), _f(_get(m, "motion", subset, "car", "EPA"))])  # fmt: skip
        out.append(_table(f"Observability-conditioned ({subset})", ["Method", f"mAP_{subset}", f"NDS_{subset}",
                          f"minADE_{subset}", f"EPA_{subset}"], rows,
                          "all: the plain devkit metric on every box, no tolerance." if subset == "all" else _rule_note(metrics)))  # fmt: skip
    return "".join(out)


def _ablation(metrics: dict[str, dict]) -> str:
    rows = []
    rank = {n: i for i, n in enumerate(NAMES)}
    for name in sorted(metrics, key=lambda n: rank.get(n, len(rank))):
        m = metrics[name]
        rows.append([NAMES.get(name, name), _f(_get(m, "detection", "obs", "mAP")), _f(_get(m, "detection", "unobs", "mAP")),
                     _f(_get(m, "detection", "all", "mAP")), _f(_get(m, "planning", "all", "L2", "avg"), 2),
                     _pct(_get(m, "planning", "all", "collision_obs", "avg"))])  # fmt: skip
    return _table(
        "Ablation (rows run in this demo)",
        ["Configuration", "mAP_obs", "mAP_unobs", "mAP_all", "L2 avg", "CR avg %"],
        rows,
        _rule_note(metrics),
    )


def _bound(bounds: dict[str, dict]) -> str:
    rows = []
    for name, b in bounds.items():
        aps = b.get("bound_one_class_aps", {})
        seen = f"{b['seen']} ({100 * b['seen'] / max(b['hidden'], 1):.0f} %)"
        rows.append([NAMES.get(name, name), str(b["hidden"]), seen, _f(b["mAP_unobs"], 4), _f(b["bound_last_sight"], 4),
                     _f(b["bound_one"], 4), f"{_f(aps.get('car'))} / {_f(aps.get('pedestrian'))}"])  # fmt: skip
    return _table(
        "Upper bound on mAP_unobs from a perfect temporal path on each model's detections",
        ["Method", "hidden GT", "seen at last sight", "mAP_unobs", "bound (last-sight score)", "bound (score 1)",
         "car / ped. AP (score 1)"],
        rows,
        "Every hidden GT box whose actor the model detected (same class, within 2 m) at its last observable keyframe gets "
        "one more prediction at its true pose, scored as at that last sight, or 1.0; all other predictions stay. "
        "A temporal path that carries what this detector found at an actor's last sight, without removing its false "
        "positives, cannot exceed the score-1 bound (beyondsight.eval.persistence_bound). Ignore rule: "
        + ", ".join(sorted({str(b.get("ignore_rule", "one-to-one")) for b in bounds.values()})) + ".",
    )  # fmt: skip


def _occlusion(metrics: dict[str, dict]) -> str:
    rows = []
    for name, m in metrics.items():
        for b in ("0-2", "2-4", "4-6"):
            o = _get(m, "occlusion", b, default={})
            rows.append(
                [
                    NAMES.get(name, name),
                    f"{b} s",
                    "-" if o.get("num_gt") is None else str(o["num_gt"]),
                    _f(o.get("mAP")),
                    _f(o.get("NDS")),
                    _f(o.get("TPR"), 2) if o.get("observability_head", True) else "no obs. head",
                    _f(o.get("FDR"), 2) if o.get("observability_head", True) else "no obs. head",
                ]
            )
    return _table(
        "Object permanence by occlusion duration",
        ["Method", "T_occ", "GT", "mAP_unobs", "NDS_unobs", "TPR_unobs", "FDR_unobs"],
        rows,
        "Hidden boxes by time since last observation; boxes never observed before in the scene or hidden for more "
        "than 6 s are in no bucket (they join every bucket's ignore set). TPR / FDR count the predictions a model "
        "maintains as hidden (score >= 0.2, observability score < 0.5): a model without an observability head makes "
        "no such claim. " + _rule_note(metrics),
    )


def _quality(quality: dict) -> str:
    truth = {(r["section"], r["row"]): r for r in quality.get("truth", [])}

    def cells(mm, row=""):
        if row == "Zero-point":
            return ["as annotated"] * 3  # the dataset's own boxes: no reconstruction error
        if not mm:
            return ["–", "–", "–"]
        return [f"{mm['l2_mean']:.2f} / {mm['l2_p90']:.2f}", f"{mm['iou_mean']:.2f} / {mm['iou_p10']:.2f}",
                f"{mm['hit_2m']:.2f} / {mm['hit_1m']:.2f}"]  # fmt: skip

    rows = []
    for r in quality["holdout"]:
        t = truth.get((r["section"], r["row"]))
        rows.append(
            [r["row"], f"{r['labels']:.2f}"]
            + cells(r["metrics"], r["row"])
            + (cells(t["metrics"] if t else None, r["row"]) if truth else [])
        )
    header = ["Label subset", "Labels", "L2 (m) µ / P90", "BEV IoU µ / P10", "Hit <2m / <1m"]
    if truth:
        header += ["truth: L2 µ / P90", "truth: IoU µ / P10", "truth: Hit <2m / <1m"]
    return _table("Label quality (holdout reconstruction; and the generated labels against the true hidden states)", header, rows,
                  f"{quality['n_experiments']} holdout experiments; prevalence weights cover {quality['coverage']:.1%} of the generated labels. "
                  "µ: weighted mean, P90 / P10: weighted percentiles; a mean above P90 is a heavy tail (turning actors).")  # fmt: skip


def _coefficients(tol: dict) -> str:
    rows = []
    for g in ("vehicle", "cyclist", "pedestrian"):
        c = tol["coefficients"][g]
        rows.append([g.capitalize(), f"{c['alpha']:.4f}", f"{c['beta']:.4f}", f"{c['gamma']:.4f}", str(tol["n_pairs"][g]),
                     _f(tol["fraction_under"].get(g), 3)])  # fmt: skip
    return _table(
        "Adaptive matching coefficients (fitted)", ["Class", "α", "β", "γ", "pairs", "share under"], rows
    )


def _stats(stats: dict) -> str:
    b, fr = stats["boxes"], stats["fractions"]
    rows = [[label, str(b[k]), f"{fr[k]:.1%}"] for label, k in (
        ("Original annotations (observable)", "observable"), ("Zero-point boxes", "zero-point"),
        ("Interpolated states", "interpolated"), ("Extrapolated terminal states", "extrapolated"))]  # fmt: skip
    rows.append([f"Total ({stats['version']})", str(stats["total"]), "100%"])
    t = stats.get("truth") or {}
    note = ""
    if t:
        note = (f"Against the simulator's truth: interpolated {t['interpolated_mean_error_m']:.3f} m, extrapolated "
                f"{t['extrapolated_mean_error_m']:.3f} m mean centre error; at 4-6 s ours {t['horizon_4_6s_mean_error_m']:.2f} m vs "
                f"constant velocity {t['horizon_4_6s_cv_mean_error_m']:.2f} m.")  # fmt: skip
    return _table(
        "nuScenes-Permanence statistics (simulator)", ["Annotation type", "Boxes", "Fraction"], rows, note
    )


def qualitative(work: Path, gt: dict, out: Path) -> tuple[Path, bool] | None:
    """BEV frames where an unobservable actor is missed by the baseline and kept by BeyondSight.

    Returns the figure and whether such a case exists (else the figure shows the closest one).
    """
    paths = {n: work / n / "results.json" for n in ("baseline-permanence", "beyondsight")}
    base_std = work / "baseline-standard" / "results.json"
    if base_std.exists():
        paths["baseline-permanence"] = base_std
    if not all(p.exists() for p in paths.values()):
        return None
    res = {n: json.loads(p.read_text())["results"] for n, p in paths.items()}
    best, best_score = None, -1.0
    for tok, s in gt["samples"].items():
        hidden = [b for b in s["boxes"] if not b["observable"] and 0.5 <= b["unobs_duration"] <= 4.0]
        for b in hidden:
            ex, ey = s["ego_translation"][:2]
            if np.hypot(b["translation"][0] - ex, b["translation"][1] - ey) > 35:
                continue

            def near(preds, b=b):
                return max([p["detection_score"] for p in preds if p["detection_name"] == b["detection_name"]
                            and np.hypot(p["translation"][0] - b["translation"][0], p["translation"][1] - b["translation"][1]) < 2.0]
                           + [0.0])  # fmt: skip

            score = near(res["beyondsight"].get(tok, [])) - near(res["baseline-permanence"].get(tok, []))
            if score > best_score:
                best, best_score = (tok, b), score
    if best is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tok, target = best
    s = gt["samples"][tok]
    ex, ey = s["ego_translation"][:2]
    eyaw = float(quaternion_to_yaw(np.array(s["ego_rotation"])))
    c, sn = np.cos(-eyaw), np.sin(-eyaw)

    def boxes(recs):
        if not recs:
            return np.zeros((0, 7))
        t = np.array([r["translation"] for r in recs], dtype=np.float64)
        dx, dy = t[:, 0] - ex, t[:, 1] - ey
        yaw = quaternion_to_yaw(np.array([r["rotation"] for r in recs], dtype=np.float64)) - eyaw
        sz = np.array([r["size"] for r in recs], dtype=np.float64)
        return np.column_stack([c * dx - sn * dy, sn * dx + c * dy, t[:, 2], sz, yaw])

    titles = {"baseline-permanence": "SparseDrive " + ("(standard annotations)" if base_std.exists() else "(permanence annotations)"),
              "beyondsight": "BeyondSight"}  # fmt: skip
    target_xy = boxes([target])[0, :2]
    gt_boxes = boxes(s["boxes"])
    fig, axes = plt.subplots(2, 2, figsize=(10, 10), gridspec_kw={"height_ratios": [1, 1]})
    for col, name in enumerate(("baseline-permanence", "beyondsight")):
        preds = res[name].get(tok, [])
        for row, (half, min_score) in enumerate(((40.0, 0.3), (8.0, 0.05))):
            ax = axes[row, col]
            for corners, b in zip(box_corners_bev(gt_boxes), s["boxes"], strict=True):
                poly = np.vstack([corners, corners[:1]])
                ax.plot(poly[:, 0], poly[:, 1], color="#2ca02c" if b["observable"] else "#d62728",
                        ls="-" if b["observable"] else "--", lw=1.2 if b is not target else 2.5)  # fmt: skip
            shown = [p for p in preds if p["detection_score"] >= min_score]
            pb = boxes(shown)
            for corners, p, xy in zip(box_corners_bev(pb), shown, pb[:, :2], strict=True):
                poly = np.vstack([corners, corners[:1]])
                ax.plot(poly[:, 0], poly[:, 1], color="#1f77b4", lw=1.0)
                if row == 1 and abs(xy[0] - target_xy[0]) < half and abs(xy[1] - target_xy[1]) < half:
                    ax.annotate(f"{p['detection_score']:.2f}", xy, fontsize=7, color="#1f77b4")
            ax.add_patch(plt.Rectangle((-2.04, -0.93), 4.08, 1.85, color="k"))
            ax.add_patch(
                plt.Circle(tuple(target_xy), 3.5 if row == 0 else 2.0, fill=False, color="#ff7f0e", lw=2)
            )
            centre = (0.0, 0.0) if row == 0 else tuple(target_xy)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_aspect("equal")
            ax.set_title(f"{titles[name]}: predictions (score >= {min_score}) in blue" if row == 0 else
                         "zoom on the circled hidden actor; prediction scores in blue", fontsize=9)  # fmt: skip
    fig.suptitle(f"sample {tok[:8]}, ego frame (m): GT observable green, unobservable red dashed; the circled actor "
                 f"has been hidden for {target['unobs_duration']:.1f} s", fontsize=9)  # fmt: skip
    fig.tight_layout()
    save_figure_atomic(fig, out, dpi=100)
    return out, best_score > 0


def write_report(work: Path, stats: dict, quality: dict, tol: dict, metrics: dict[str, dict], sources: dict[str, str],
                 timings: dict[str, float], gt: dict, bounds: dict[str, dict] | None = None,
                 references: dict[str, dict] | None = None, data_note: str = "") -> Path:  # fmt: skip
    """Write ``WORK/report.html`` (atomically); figures are PNGs beside it. ``references``: planners
    that are no model (planning metrics only), as extra rows of the planning table."""
    figs = work / "figures"
    qual = qualitative(work, gt, figs / "qualitative.png")
    qual_caption = (
        "An occluded actor: the baseline drops it, BeyondSight keeps it"
        if qual and qual[1]
        else "No validation sample where BeyondSight keeps an occluded actor that the baseline drops; the closest case"
    )
    img = []
    for name, caption in (("qualitative.png", qual_caption),
                          ("scene.png", "A validation scene of nuScenes-Permanence (boxes by provenance)"),
                          ("retention.png", "Does each model keep the hidden actors it saw? Left: share of hidden GT boxes "
                           "whose actor the model detected at its last sight that still have a same-class prediction within 2 m; "
                           "right: median of the best such score over the score at the last sight"),
                          ("occlusion_stats.png", "Occlusion statistics"),
                          ("error_growth.png", "Reconstruction error growth with the fitted 90 % tolerance")):  # fmt: skip
        if (figs / name).exists() and (name != "qualitative.png" or qual):
            img.append(
                f"<figure><img src='figures/{name}'><figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    src = "".join(f"<li>{html.escape(NAMES.get(n, n))}: {html.escape(s)}</li>" for n, s in sources.items())
    tim = ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
    body = (
        "<h1>BeyondSight demo report</h1>"
        + _summary(metrics, references, data_note or "the embedded simulator")
        + f"<p>Models: <ul>{src}</ul></p><p class='note'>Timings: {html.escape(tim)}</p>"
        + _planning(metrics, references) + _perception(metrics) + _observability(metrics) + _ablation(metrics) + (_bound(bounds) if bounds else "") + _occlusion(metrics)
        + _quality(quality) + _coefficients(tol) + _stats(stats) + "".join(img)
    )  # fmt: skip
    style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
             "th{background:#f0f0f0}.note{color:#666;font-size:90%}img{max-width:100%}h2{margin-top:1.5em}")  # fmt: skip
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>BeyondSight report</title><style>{style}</style></head><body>{body}</body></html>"
    return write_text_atomic(work / "report.html", page)
