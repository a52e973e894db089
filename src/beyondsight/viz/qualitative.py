"""The report's qualitative figure: a hidden actor that the baseline drops and BeyondSight keeps.

Over the validation samples, the hidden GT box near the ego with the largest gain of BeyondSight's
best same-class prediction score over the baseline's is drawn in the ego frame, both models side by
side, with a zoom on the actor. When no sample has a positive gain the closest case is shown.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Final

import numpy as np

from ..core.geometry import box_corners_bev, quaternion_to_yaw
from ..core.io import save_figure_atomic

#: hidden GT boxes considered: time since the last observation (s), and the most distance (m) to
#: the ego.
CASE_HIDDEN_S: Final[tuple[float, float]] = (0.5, 4.0)
CASE_MAX_RANGE_M: Final[float] = 35.0
#: a prediction of the same class within this distance (m) keeps the hidden actor.
MATCH_RADIUS_M: Final[float] = 2.0
#: the two rows of the figure: (half width of the view (m), least score of the predictions drawn),
#: overview then zoom, and the radius (m) of the circle around the hidden actor in each.
VIEWS: Final[tuple[tuple[float, float], ...]] = ((40.0, 0.3), (8.0, 0.05))
TARGET_CIRCLE_M: Final[tuple[float, ...]] = (3.5, 2.0)
#: the ego's footprint in its own frame: lower-left corner (m), length, width.
EGO_RECT: Final[tuple[tuple[float, float], float, float]] = ((-2.04, -0.93), 4.08, 1.85)
#: colours of observable GT, hidden GT, predictions and the circle.
GREEN: Final[str] = "#2ca02c"
RED: Final[str] = "#d62728"
BLUE: Final[str] = "#1f77b4"
ORANGE: Final[str] = "#ff7f0e"


def _best_score(preds: list[dict], b: dict) -> float:
    """The highest score of the predictions of ``b``'s class within `MATCH_RADIUS_M` of it (0 if none)."""
    return max([p["detection_score"] for p in preds if p["detection_name"] == b["detection_name"]
                and np.hypot(p["translation"][0] - b["translation"][0], p["translation"][1] - b["translation"][1]) < MATCH_RADIUS_M]
               + [0.0])  # fmt: skip


def _find_case(gt: dict, res: dict[str, dict]) -> tuple[tuple[str, dict] | None, float]:
    """((sample token, hidden GT box), gain) of the largest gain of BeyondSight over the baseline."""
    best, best_score = None, -1.0
    for tok, s in gt["samples"].items():
        hidden = [b for b in s["boxes"] if not b["observable"] and CASE_HIDDEN_S[0] <= b["unobs_duration"] <= CASE_HIDDEN_S[1]]  # fmt: skip
        for b in hidden:
            ex, ey = s["ego_translation"][:2]
            if np.hypot(b["translation"][0] - ex, b["translation"][1] - ey) > CASE_MAX_RANGE_M:
                continue
            score = _best_score(res["beyondsight"].get(tok, []), b) - _best_score(
                res["baseline-permanence"].get(tok, []), b
            )
            if score > best_score:
                best, best_score = (tok, b), score
    return best, best_score


def _ego_frame(recs: list[dict], sample: dict) -> np.ndarray:
    """(N, 7) boxes of ``recs`` in the ego frame of ``sample``."""
    if not recs:
        return np.zeros((0, 7))
    ex, ey = sample["ego_translation"][:2]
    eyaw = float(quaternion_to_yaw(np.array(sample["ego_rotation"])))
    c, sn = np.cos(-eyaw), np.sin(-eyaw)
    t = np.array([r["translation"] for r in recs], dtype=np.float64)
    dx, dy = t[:, 0] - ex, t[:, 1] - ey
    yaw = quaternion_to_yaw(np.array([r["rotation"] for r in recs], dtype=np.float64)) - eyaw
    sz = np.array([r["size"] for r in recs], dtype=np.float64)
    return np.column_stack([c * dx - sn * dy, sn * dx + c * dy, t[:, 2], sz, yaw])


def _outline(ax, corners: np.ndarray, **style) -> None:
    """Draw a closed BEV box outline."""
    poly = np.vstack([corners, corners[:1]])
    ax.plot(poly[:, 0], poly[:, 1], **style)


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
    best, best_score = _find_case(gt, res)
    if best is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tok, target = best
    s = gt["samples"][tok]
    titles = {"baseline-permanence": "SparseDrive " + ("(standard annotations)" if base_std.exists() else "(permanence annotations)"),
              "beyondsight": "BeyondSight"}  # fmt: skip
    target_xy = _ego_frame([target], s)[0, :2]
    gt_boxes = _ego_frame(s["boxes"], s)
    fig, axes = plt.subplots(2, 2, figsize=(10, 10), gridspec_kw={"height_ratios": [1, 1]})
    for col, name in enumerate(("baseline-permanence", "beyondsight")):
        preds = res[name].get(tok, [])
        for row, (half, min_score) in enumerate(VIEWS):
            ax = axes[row, col]
            for corners, b in zip(box_corners_bev(gt_boxes), s["boxes"], strict=True):
                _outline(ax, corners, color=GREEN if b["observable"] else RED,
                         ls="-" if b["observable"] else "--", lw=1.2 if b is not target else 2.5)  # fmt: skip
            shown = [p for p in preds if p["detection_score"] >= min_score]
            pb = _ego_frame(shown, s)
            for corners, p, xy in zip(box_corners_bev(pb), shown, pb[:, :2], strict=True):
                _outline(ax, corners, color=BLUE, lw=1.0)
                if row == 1 and abs(xy[0] - target_xy[0]) < half and abs(xy[1] - target_xy[1]) < half:
                    ax.annotate(f"{p['detection_score']:.2f}", xy, fontsize=7, color=BLUE)
            ax.add_patch(plt.Rectangle(*EGO_RECT, color="k"))
            ax.add_patch(plt.Circle(tuple(target_xy), TARGET_CIRCLE_M[row], fill=False, color=ORANGE, lw=2))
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
