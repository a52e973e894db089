"""The statistics of a permanence version (boxes per provenance and category) and, for the
simulator, the error of the generated labels against its privileged truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..nuscenes.schema import PERMANENCE_SUFFIX, PROVENANCES
from ..nuscenes.sim_truth import read_sim_truth


def statistics(anns: list[dict], tables: dict[str, list[dict]], version: str) -> dict:
    """Boxes per provenance (the paper's Table "Statistics of the nuScenes-Permanence extension")."""
    cat = {c["token"]: c["name"] for c in tables["category"]}
    inst_cat = {i["token"]: cat[i["category_token"]] for i in tables["instance"]}
    counts = {p: 0 for p in PROVENANCES}
    per_class: dict[str, dict[str, int]] = {}
    for r in anns:
        counts[r["provenance"]] += 1
        c = per_class.setdefault(inst_cat[r["instance_token"]], {p: 0 for p in PROVENANCES})
        c[r["provenance"]] += 1
    total = sum(counts.values())
    return {
        "version": version + PERMANENCE_SUFFIX,
        "boxes": counts,
        "total": total,
        "fractions": {p: (counts[p] / total if total else 0.0) for p in PROVENANCES},
        "per_category": per_class,
    }


def truth_report(path: Path, rows: list[tuple]) -> dict | None:
    """Error of the generated labels against the simulator's privileged truth (when present)."""
    if not path.exists():
        return None
    truth = {}
    for r in read_sim_truth(path):
        truth[(r["sample_token"], r["instance_token"])] = r
    errs: dict[str, list[float]] = {"interpolated": [], "extrapolated": []}
    far = {"ours": [], "cv": [], "ours_prior": [], "cv_prior": []}
    left = 0
    for sample, inst, prov, horizon, x, y, cvx, cvy, method, _name in rows:
        tr = truth.get((sample, inst))
        if tr is None:
            continue
        if not tr["in_scene"]:
            left += 1
            continue
        tx, ty = tr["translation"][:2]
        e = float(np.hypot(x - tx, y - ty))
        errs[prov].append(e)
        if prov == "extrapolated" and 4.0 - 1e-6 <= horizon <= 6.0 + 1e-6:
            ecv = float(np.hypot(cvx - tx, cvy - ty))
            far["ours"].append(e)
            far["cv"].append(ecv)
            if method == "prior":
                far["ours_prior"].append(e)
                far["cv_prior"].append(ecv)

    def mean(v):
        return float(np.mean(v)) if v else float("nan")

    n_ex = len(errs["extrapolated"]) + left
    return {
        "interpolated_mean_error_m": mean(errs["interpolated"]),
        "interpolated_n": len(errs["interpolated"]),
        "extrapolated_mean_error_m": mean(errs["extrapolated"]),
        "extrapolated_n": len(errs["extrapolated"]),
        "extrapolated_after_actor_left": left,
        "extrapolated_after_actor_left_fraction": left / n_ex if n_ex else 0.0,
        "horizon_4_6s_mean_error_m": mean(far["ours"]),
        "horizon_4_6s_cv_mean_error_m": mean(far["cv"]),
        "horizon_4_6s_prior_only_mean_error_m": mean(far["ours_prior"]),
        "horizon_4_6s_prior_only_cv_mean_error_m": mean(far["cv_prior"]),
        "horizon_4_6s_n": len(far["ours"]),
        "horizon_4_6s_prior_only_n": len(far["ours_prior"]),
    }


def format_stats(stats: dict) -> str:
    """The statistics table in the paper's layout, and the truth comparison when there is one."""
    b, fr = stats["boxes"], stats["fractions"]
    rows = [
        ("Original annotations (observable)", "observable"),
        ("Zero-point (sensor-free) boxes", "zero-point"),
        ("Interpolated trajectory states", "interpolated"),
        ("Extrapolated terminal states", "extrapolated"),
    ]
    lines = [f"{'Annotation type':<38}{'Boxes':>10}{'Fraction':>10}", "-" * 58]
    lines += [f"{label:<38}{b[key]:>10d}{fr[key]:>10.1%}" for label, key in rows]
    lines += ["-" * 58, f"{'Total (' + stats['version'] + ')':<38}{stats['total']:>10d}{1.0:>10.0%}"]
    t = stats.get("truth")
    if t:
        gain = 1 - t["horizon_4_6s_mean_error_m"] / t["horizon_4_6s_cv_mean_error_m"]
        gain_p = 1 - t["horizon_4_6s_prior_only_mean_error_m"] / t["horizon_4_6s_prior_only_cv_mean_error_m"]
        lines += [
            "",
            "Against the simulator's privileged truth (sim_truth.json):",
            f"  interpolated boxes: mean centre error {t['interpolated_mean_error_m']:.3f} m "
            f"(n={t['interpolated_n']}; target <= 0.30 m)",
            f"  extrapolated boxes: mean centre error {t['extrapolated_mean_error_m']:.3f} m "
            f"(n={t['extrapolated_n']}; target <= 0.60 m); "
            f"{t['extrapolated_after_actor_left']} more boxes extrapolated after the actor had left the area",
            f"  4-6 s horizons: ours {t['horizon_4_6s_mean_error_m']:.3f} m vs constant velocity "
            f"{t['horizon_4_6s_cv_mean_error_m']:.3f} m ({gain:+.1%} better; target >= 10 %)",
            f"  4-6 s, where the learned prior was used: {t['horizon_4_6s_prior_only_mean_error_m']:.3f} m vs "
            f"{t['horizon_4_6s_prior_only_cv_mean_error_m']:.3f} m ({gain_p:+.1%}; n={t['horizon_4_6s_prior_only_n']})",
        ]
    return "\n".join(lines)
