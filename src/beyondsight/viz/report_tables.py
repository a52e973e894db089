"""The tables of the demo report, each an HTML fragment: the paper's tables with our numbers.

Planning (L2 / collision, with the extra column against all GT); perception, tracking and
prediction; observability-conditioned detection and prediction; ablation; object permanence by
occlusion duration; the persistence upper bound of each model's detector (ours, not the paper's);
label quality (holdout, and against the simulator's truth); adaptive matching coefficients; the
annotation statistics. The summary on top sets each headline number beside the paper's and says
which of the paper's claims hold on this data.
"""

from __future__ import annotations

import html
from typing import Final

from .html_table import fmt, get, pct, table

#: row labels, in the paper's ablation order (cumulative additions from the baseline to the full model)
NAMES: Final[dict[str, str]] = {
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
PAPER: Final[dict[str, tuple[float, float, float, float, float]]] = {
    "baseline-standard": (0.415, 0.000, 0.389, 0.61, 0.08),
    "baseline-permanence": (0.403, 0.021, 0.388, 0.61, 0.08),
    "beyondsight": (0.421, 0.249, 0.413, 0.54, 0.07),
}

#: the claims' thresholds: BeyondSight's mAP_unobs must be at least this multiple of the better
#: baseline's and this much above it; its mAP_obs at most this much below SparseDrive's.
UNOBS_GAIN_FACTOR: Final[float] = 2.0
UNOBS_GAIN_MIN: Final[float] = 0.02
OBS_MAP_SLACK: Final[float] = 0.02
#: the occlusion-duration buckets (s) of the permanence table.
OCCLUSION_BUCKETS: Final[tuple[str, ...]] = ("0-2", "2-4", "4-6")
#: the planning horizons of the L2 and collision columns.
HORIZONS: Final[tuple[str, ...]] = ("1s", "2s", "3s", "avg")


def headline(m: dict) -> tuple[float | None, ...]:
    """(mAP_obs, mAP_unobs, mAP_all, L2 avg, CR avg) of a model's metrics.json (None where missing)."""
    return (get(m, "detection", "obs", "mAP"), get(m, "detection", "unobs", "mAP"), get(m, "detection", "all", "mAP"),
            get(m, "planning", "all", "L2", "avg"), get(m, "planning", "all", "collision_obs", "avg"))  # fmt: skip


def claims(metrics: dict[str, dict], references: dict[str, dict] | None) -> list[tuple[str, bool, str]]:
    """The paper's headline claims, each with whether it holds here and the numbers that decide."""
    bs, std, perm = (headline(metrics[n]) if n in metrics else None for n in ("beyondsight", "baseline-standard",
                                                                               "baseline-permanence"))  # fmt: skip
    if bs is None or std is None or None in bs[:2] or None in std[:2]:
        return []
    out = []
    base_unobs = max(std[1], perm[1] if perm and perm[1] is not None else 0.0)
    out.append(("BeyondSight keeps hidden actors: mAP_unobs well above both baselines (paper: 0.249 vs 0.021 and 0.000)",
                bs[1] >= UNOBS_GAIN_FACTOR * base_unobs and bs[1] - base_unobs >= UNOBS_GAIN_MIN,
                f"{bs[1]:.4f} vs {base_unobs:.4f} (the better baseline)"))  # fmt: skip
    out.append(("Observable detection is not degraded: mAP_obs at most 0.02 below SparseDrive's (paper: 0.421 vs 0.415)",
                bs[0] >= std[0] - OBS_MAP_SLACK, f"{bs[0]:.3f} vs {std[0]:.3f}"))  # fmt: skip
    if None not in (bs[3], std[3], bs[4], std[4]):
        out.append(("Planning improves: L2 avg below SparseDrive's (paper: 0.54 vs 0.61 m)", bs[3] < std[3],
                    f"{bs[3]:.3f} vs {std[3]:.3f} m"))  # fmt: skip
        out.append(("Collision rate no higher than SparseDrive's (paper: 0.07 vs 0.08 %)", bs[4] <= std[4],
                    f"{100 * bs[4]:.2f} vs {100 * std[4]:.2f} %"))  # fmt: skip
    cv = get(references or {}, "constant-velocity", "planning", "all", "L2", "avg")
    if cv is not None and bs[3] is not None:
        out.append(("The learned planner beats going on at the ego's odometry (no model); the paper does not report it",
                    bs[3] < cv, f"L2 avg {bs[3]:.3f} vs {cv:.3f} m"))  # fmt: skip
    return out


def summary_section(metrics: dict[str, dict], references: dict[str, dict] | None, data: str) -> str:
    """The headline numbers beside the paper's, and which of the paper's claims hold (`claims`)."""
    rows = []
    for name in PAPER:
        if name not in metrics:
            continue
        ours, paper = headline(metrics[name]), PAPER[name]
        cells = [f"{fmt(o)} ({p:.3f})" for o, p in zip(ours[:3], paper[:3], strict=True)]
        cells += [f"{fmt(ours[3], 2)} ({paper[3]:.2f})", f"{pct(ours[4])} ({paper[4]:.2f})"]
        rows.append([NAMES.get(name, name), *cells])
    summary = table("Summary: ours (the paper's)", ["Method", "mAP_obs", "mAP_unobs", "mAP_all", "L2 avg (m)", "CR avg %"],
                   rows, f"Ours: {data}. The paper's: nuScenes-Permanence val, camera-only SparseDrive-S scale models. "
                   + rule_note(metrics))  # fmt: skip
    found = claims(metrics, references)
    items = "".join(f"<li><b>{'holds' if ok else 'does not hold'}</b>: {html.escape(text)} &mdash; {html.escape(num)}</li>"
                    for text, ok, num in found)  # fmt: skip
    return summary + (f"<p>The paper's claims on this data:</p><ul>{items}</ul>" if items else "")


def planning_table(metrics: dict[str, dict], references: dict[str, dict] | None = None) -> str:
    """Open-loop planning: L2 and collision rates per horizon, for the models and the ``references``."""
    rows = []
    for name, m in (metrics | (references or {})).items():
        p = get(m, "planning", "all", default={})
        l2 = p.get("L2", {})
        co, ca = p.get("collision_obs", {}), p.get("collision_all", {})
        rows.append([NAMES.get(name, name)] + [fmt(l2.get(k), 2) for k in HORIZONS]
                    + [pct(co.get(k)) for k in HORIZONS] + [pct(ca.get("avg"))])  # fmt: skip
    return table("Open-loop planning (val)", ["Method", "L2 1s", "L2 2s", "L2 3s", "L2 avg", "CR 1s %",
                  "CR 2s %", "CR 3s %", "CR avg %", "CR avg % (all GT)"], rows,
                  "CR: collisions against observable GT (published protocol); last column: against all GT incl. unobservable actors."
                  + (" Constant velocity: no model, the ego goes on at its odometry (an ego-status-only check)." if references else ""))  # fmt: skip


def _motion_cells(m: dict, subset: str) -> list[str]:
    """The car minADE and EPA of a model's motion metrics on one observability subset."""
    return [fmt(get(m, "motion", subset, "car", "minADE")), fmt(get(m, "motion", subset, "car", "EPA"))]


def perception_table(metrics: dict[str, dict]) -> str:
    """Detection, tracking and motion prediction under the standard nuScenes protocol."""
    rows = []
    for name, m in metrics.items():
        d = get(m, "detection", "nuscenes", default={})
        t = get(m, "tracking", "nuscenes", default={})
        ids = t.get("ids")
        rows.append([NAMES.get(name, name), fmt(d.get("mAP")), fmt(d.get("NDS")), fmt(t.get("amota")), fmt(t.get("amotp")),
                     fmt(t.get("recall")), "-" if ids is None else f"{ids:.0f}", *_motion_cells(m, "obs")])  # fmt: skip
    return table(
        "Perception, tracking and prediction (standard protocol)",
        ["Method", "mAP", "NDS", "AMOTA", "AMOTP (m)", "recall", "IDS", "minADE", "EPA"],
        rows,
        "Tracking: the devkit's tracking_nips_2019 evaluation; AMOTP, recall and IDS as the paper's supplementary lists them.",
    )


def rule_note(metrics: dict[str, dict]) -> str:
    """Which ignore rule produced the obs / unobs figures (metrics.json ``meta.ignore_rule``)."""
    rules = sorted({str(get(m, "meta", "ignore_rule", default="one-to-one")) for m in metrics.values()})
    what = {
        "any": "the paper's ignore rule (a prediction near any box of the ignore set is dropped)",
        "one-to-one": "the stricter one-to-one ignore rule of earlier releases (each ignored box absorbs one prediction)",
    }
    return "mAP_obs / mAP_unobs under " + "; ".join(what.get(r, r) for r in rules) + "."


def observability_tables(metrics: dict[str, dict]) -> str:
    """Detection and motion prediction on all, observable and unobservable boxes (three tables)."""
    out = []
    for subset in ("all", "obs", "unobs"):
        rows = []
        for name, m in metrics.items():
            d = get(m, "detection", subset, default={})
            rows.append(
                [NAMES.get(name, name), fmt(d.get("mAP")), fmt(d.get("NDS")), *_motion_cells(m, subset)]
            )
        out.append(table(f"Observability-conditioned ({subset})", ["Method", f"mAP_{subset}", f"NDS_{subset}",
                          f"minADE_{subset}", f"EPA_{subset}"], rows,
                          "all: the plain devkit metric on every box, no tolerance." if subset == "all" else rule_note(metrics)))  # fmt: skip
    return "".join(out)


def ablation_table(metrics: dict[str, dict]) -> str:
    """The headline numbers of every model run, in the paper's ablation order."""
    rows = []
    rank = {n: i for i, n in enumerate(NAMES)}
    for name in sorted(metrics, key=lambda n: rank.get(n, len(rank))):
        h = headline(metrics[name])
        rows.append([NAMES.get(name, name), fmt(h[0]), fmt(h[1]), fmt(h[2]), fmt(h[3], 2), pct(h[4])])
    return table(
        "Ablation (rows run in this demo)",
        ["Configuration", "mAP_obs", "mAP_unobs", "mAP_all", "L2 avg", "CR avg %"],
        rows,
        rule_note(metrics),
    )


def bound_table(bounds: dict[str, dict]) -> str:
    """The persistence upper bound on mAP_unobs of each model's detector (`eval.persistence_bound`)."""
    rows = []
    for name, b in bounds.items():
        aps = b.get("bound_one_class_aps", {})
        seen = f"{b['seen']} ({100 * b['seen'] / max(b['hidden'], 1):.0f} %)"
        rows.append([NAMES.get(name, name), str(b["hidden"]), seen, fmt(b["mAP_unobs"], 4), fmt(b["bound_last_sight"], 4),
                     fmt(b["bound_one"], 4), f"{fmt(aps.get('car'))} / {fmt(aps.get('pedestrian'))}"])  # fmt: skip
    return table(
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


#: the figures of the spread table, as `eval.bootstrap.METRICS` names them, with their digits
SPREAD_FIGURES: Final[tuple[tuple[str, str, int], ...]] = (
    ("mAP", "mAP", 3), ("mAP_obs", "mAP_obs", 3), ("mAP_unobs", "mAP_unobs", 4), ("L2_avg", "L2 avg (m)", 2),
)  # fmt: skip


def spread_table(boot: dict) -> str:
    """The scene bootstrap (`eval.bootstrap`, ``WORK/bootstrap.json``): each model's figures with
    their percentile intervals, then BeyondSight against each baseline, paired over the same draws."""
    pct_level = f"{100 * boot['level']:g} %"
    rows = [[NAMES.get(name, name), *(f"{fmt(m[k]['value'], d)} [{fmt(m[k]['lo'], d)}, {fmt(m[k]['hi'], d)}]"
                                      for k, _, d in SPREAD_FIGURES)] for name, m in boot["models"].items()]  # fmt: skip
    for pair, diff in boot["differences"].items():
        a, _, b = pair.partition(" - ")
        if a != "beyondsight":  # the demo puts BeyondSight first: its pairs are "beyondsight - X"
            continue
        cells = []
        for k, _, d in SPREAD_FIGURES:
            v, lo, hi, share = (diff[k][f] for f in ("value", "lo", "hi", "share_higher"))
            known = None not in (v, lo, hi, share)
            cells.append(
                f"{v:+.{d}f} [{lo:+.{d}f}, {hi:+.{d}f}], higher in {100 * share:.0f} %" if known else "–"
            )
        rows.append([f"{NAMES['beyondsight']} minus {NAMES.get(b, b)}", *cells])
    return table(
        f"Spread over val scenes ({pct_level} intervals, {boot['n']} draws)",
        ["Method", *(label for _, label, _ in SPREAD_FIGURES)],
        rows,
        "The val scenes drawn with replacement, every model on the same draws (beyondsight.eval.bootstrap): how "
        "far a figure could move on another val split of this size; a difference whose interval holds 0 is not "
        "a result of this split. A class with no box in a draw scores AP 0 there, as the devkit scores it, so "
        "on a small split with rare classes the draws score lower than the full split and the interval sits below "
        "its value; the paired differences are less affected. It does not measure the spread between training "
        "runs (another seed). "
        f"Ignore rule: {boot['ignore_rule']}.",
    )


def occlusion_table(metrics: dict[str, dict]) -> str:
    """Object permanence: detection of hidden boxes by time since the last observation."""
    rows = []
    for name, m in metrics.items():
        for b in OCCLUSION_BUCKETS:
            o = get(m, "occlusion", b, default={})
            head = o.get("observability_head", True)
            rows.append(
                [
                    NAMES.get(name, name),
                    f"{b} s",
                    "-" if o.get("num_gt") is None else str(o["num_gt"]),
                    fmt(o.get("mAP")),
                    fmt(o.get("NDS")),
                    fmt(o.get("TPR"), 2) if head else "no obs. head",
                    fmt(o.get("FDR"), 2) if head else "no obs. head",
                ]
            )
    return table(
        "Object permanence by occlusion duration",
        ["Method", "T_occ", "GT", "mAP_unobs", "NDS_unobs", "TPR_unobs", "FDR_unobs"],
        rows,
        "Hidden boxes by time since last observation; boxes never observed before in the scene or hidden for more "
        "than 6 s are in no bucket (they join every bucket's ignore set). TPR / FDR count the predictions a model "
        "maintains as hidden (score >= 0.2, observability score < 0.5): a model without an observability head makes "
        "no such claim. " + rule_note(metrics),
    )


def label_quality_table(quality: dict) -> str:
    """The label-quality table of `permanence.validate` (holdout, and the truth beside it)."""
    truth = {(r["section"], r["row"]): r for r in quality.get("truth", [])}

    def cells(mm: dict | None, row: str = "") -> list[str]:
        if row == "Zero-point":
            return ["as annotated"] * 3  # the dataset's own boxes: no reconstruction error
        if not mm:
            return ["–", "–", "–"]
        return [
            f"{mm[a]:.2f} / {mm[b]:.2f}"
            for a, b in (("l2_mean", "l2_p90"), ("iou_mean", "iou_p10"), ("hit_2m", "hit_1m"))
        ]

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
    return table("Label quality (holdout reconstruction; and the generated labels against the true hidden states)", header, rows,
                  f"{quality['n_experiments']} holdout experiments; prevalence weights cover {quality['coverage']:.1%} of the generated labels. "
                  "µ: weighted mean, P90 / P10: weighted percentiles; a mean above P90 is a heavy tail (turning actors).")  # fmt: skip


def coefficients_table(tol: dict) -> str:
    """The fitted adaptive matching coefficients per tolerance group (`permanence.tolerance_fit`)."""
    rows = []
    for g in ("vehicle", "cyclist", "pedestrian"):
        c = tol["coefficients"][g]
        rows.append([g.capitalize(), f"{c['alpha']:.4f}", f"{c['beta']:.4f}", f"{c['gamma']:.4f}", str(tol["n_pairs"][g]),
                     fmt(tol["fraction_under"].get(g), 3)])  # fmt: skip
    return table(
        "Adaptive matching coefficients (fitted)", ["Class", "α", "β", "γ", "pairs", "share under"], rows
    )


def annotation_stats_table(stats: dict) -> str:
    """Box counts by provenance of the permanence version (`permanence.extend` stats.json)."""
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
    return table(
        "nuScenes-Permanence statistics (simulator)", ["Annotation type", "Boxes", "Fraction"], rows, note
    )
