"""Bird's-eye-view frames of a scene: the first picture a user looks at.

Each panel is one keyframe in the ego's frame (x forward, up the page): the drivable area and the
buildings of the map (when the data root has the simulator's vector map), the LiDAR sweep, the
released annotations coloured by observability (observable: green, zero-point: orange, and for a
permanence version interpolated: blue, extrapolated: purple), and, when ``sim_truth.json`` is
present, the true states of released instances that are *not* annotated at that keyframe, dashed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.errors import BeyondSightError
from ..core.geometry import box_corners_bev, global_to_ego, quaternion_to_yaw, se3_matrix, transform_points
from ..core.io import save_figure_atomic
from ..nuscenes.reader import load_nuscenes
from ..nuscenes.schema import PERMANENCE_SUFFIX

PROVENANCE_COLORS = {
    "observable": "#2ca02c",
    "zero-point": "#ff7f0e",
    "interpolated": "#1f77b4",
    "extrapolated": "#9467bd",
}
HIDDEN_COLOR = "#d62728"


def parse_frames(spec: str | None, n: int) -> list[int]:
    """``a:b`` or ``a:b:step`` (Python slice semantics) or ``k`` into keyframe indices of a scene."""
    if spec is None:
        return list(range(0, n, max(n // 4, 1)))[:4]
    try:
        parts = [int(p) if p else None for p in spec.split(":")]
    except ValueError:
        raise BeyondSightError(f"--frames must look like a:b or a:b:step, got {spec!r}") from None
    if len(parts) > 3 or (len(parts) == 3 and parts[2] == 0):
        raise BeyondSightError(f"--frames must look like a:b or a:b:step with step != 0, got {spec!r}")
    if len(parts) == 1:
        idx = [parts[0]] if parts[0] is not None and 0 <= parts[0] < n else []
    else:
        idx = list(range(n))[slice(*parts[:3])]
    if not idx:
        raise BeyondSightError(f"--frames {spec!r} selects no keyframe of a scene with {n}")
    return idx


def _boxes_ego(records: list[dict], ego_t: list[float], ego_r: list[float]) -> np.ndarray:
    if not records:
        return np.zeros((0, 7))
    t = np.array([r["translation"] for r in records], dtype=np.float64)
    size = np.array([r["size"] for r in records], dtype=np.float64)
    yaw = quaternion_to_yaw(np.array([r["rotation"] for r in records], dtype=np.float64))
    c = global_to_ego(t, ego_t, ego_r)
    return np.column_stack([c, size, yaw - quaternion_to_yaw(np.array(ego_r))])


def _draw_boxes(ax, boxes: np.ndarray, colors, linestyle="-", lw=1.2) -> None:
    for corners, color in zip(box_corners_bev(boxes), colors, strict=True):
        poly = np.vstack([corners, corners[:1]])
        ax.plot(poly[:, 0], poly[:, 1], color=color, lw=lw, ls=linestyle)
        front = corners[:2].mean(axis=0)
        center = corners.mean(axis=0)
        ax.plot([center[0], front[0]], [center[1], front[1]], color=color, lw=lw * 0.8, ls=linestyle)


def _load_map(dataroot: Path, nusc, scene: dict) -> dict | None:
    log = nusc.get("log", scene["log_token"])
    for m in nusc.map:
        if log["token"] in m["log_tokens"]:
            path = dataroot / Path(m["filename"]).with_suffix(".json")
            if path.exists():
                return json.loads(path.read_text())
    return None


def plot_scene(
    dataroot: str | os.PathLike[str],
    version: str,
    scene: str,
    out: str | os.PathLike[str],
    frames: str | None = None,
    radius: float = 60.0,
) -> Path:
    """Draw keyframes of ``scene`` to ``out`` (PNG); returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    from nuscenes.utils.data_classes import LidarPointCloud

    dataroot = Path(dataroot)
    nusc = load_nuscenes(dataroot, version)
    by_name = {s["name"]: s for s in nusc.scene}
    if scene not in by_name:
        raise BeyondSightError(
            f"scene {scene!r} not in {version} (it has {len(by_name)} scenes, e.g. {next(iter(by_name))})"
        )
    sc = by_name[scene]
    tokens = []
    tok = sc["first_sample_token"]
    while tok:
        tokens.append(tok)
        tok = nusc.get("sample", tok)["next"]
    idx = parse_frames(frames, len(tokens))
    # the truth lies beside the simulated version; a permanence version made from it is shown with it
    truth_path = dataroot / version.removesuffix(PERMANENCE_SUFFIX) / "sim_truth.json"
    truth: dict[str, list[dict]] = {}
    if truth_path.exists():
        from ..nuscenes.sim_truth import read_sim_truth

        for r in read_sim_truth(truth_path):
            if not r["released"] and r["in_scene"]:
                truth.setdefault(r["sample_token"], []).append(r)
    town = _load_map(dataroot, nusc, sc)

    cols = min(len(idx), 4)
    rows = int(np.ceil(len(idx) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.6 * rows), squeeze=False)
    for ax in axes.ravel()[len(idx) :]:
        ax.axis("off")
    for ax, k in zip(axes.ravel(), idx, strict=False):
        sample = nusc.get("sample", tokens[k])
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego_inv = np.linalg.inv(se3_matrix(pose["translation"], pose["rotation"]))
        if town is not None:
            for x0, y0, x1, y1 in town["drivable"]:
                c = transform_points(ego_inv, [[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])[:, :2]
                ax.fill(c[:, 0], c[:, 1], color="#e8e8e8", zorder=0)
            b = np.array(town["buildings"]).reshape(-1, 7)
            if len(b):
                bb = _boxes_ego([{"translation": r[:3], "size": r[3:6], "rotation": [1, 0, 0, 0]} for r in b],
                                pose["translation"], pose["rotation"])  # fmt: skip
                for corners in box_corners_bev(bb):
                    ax.fill(corners[:, 0], corners[:, 1], color="#9e9e9e", zorder=1)
        pc = LidarPointCloud.from_file(str(dataroot / sd["filename"]))
        pts = transform_points(se3_matrix(calib["translation"], calib["rotation"]), pc.points[:3].T)
        ax.scatter(pts[:, 0], pts[:, 1], s=0.15, c=np.clip(pts[:, 2], -0.5, 3.0), cmap="viridis", zorder=2)
        anns = [nusc.get("sample_annotation", a) for a in sample["anns"]]
        boxes = _boxes_ego(anns, pose["translation"], pose["rotation"])
        prov = [
            a.get("provenance", "observable" if a["num_lidar_pts"] + a["num_radar_pts"] > 0 else "zero-point")
            for a in anns
        ]
        _draw_boxes(ax, boxes, [PROVENANCE_COLORS.get(p, "k") for p in prov])
        hidden = _boxes_ego(truth.get(sample["token"], []), pose["translation"], pose["rotation"])
        _draw_boxes(ax, hidden, [HIDDEN_COLOR] * len(hidden), linestyle="--", lw=1.0)
        ax.add_patch(Rectangle((-2.042, -0.925), 4.084, 1.85, color="#1f3fff", zorder=5))
        ax.set_xlim(-radius, radius)
        ax.set_ylim(-radius, radius)
        ax.set_aspect("equal")
        n_zero = sum(p == "zero-point" for p in prov)
        ax.set_title(
            f"{scene} keyframe {k}: {len(anns)} boxes, {n_zero} zero-point, {len(hidden)} hidden", fontsize=8
        )
        ax.tick_params(labelsize=7)
    handles = [plt.Line2D([], [], color=c, label=p) for p, c in PROVENANCE_COLORS.items()]
    handles.append(plt.Line2D([], [], color=HIDDEN_COLOR, ls="--", label="hidden truth (not annotated)"))
    # the legend gets its own strip below the axes and their tick labels
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, 0.0))  # fmt: skip
    out = save_figure_atomic(fig, out)
    return out
