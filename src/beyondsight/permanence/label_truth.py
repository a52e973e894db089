"""The generated labels of ``VERSION-permanence`` as rows of the label-quality table.

Each label the extension added gets the strata of the holdout experiments (`strata`), so that the
experiments can be weighted to the labels' prevalence. With the simulator's ``sim_truth.json`` each
label also gets its error against the true hidden state: the truth beside the holdout, which shows
how well the holdout predicts the real error of the labels.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.classes import LABEL_GROUP
from ..core.errors import BeyondSightError
from ..core.geometry import bev_iou, quaternion_to_yaw
from ..nuscenes.reader import load_nuscenes, load_tracks
from ..nuscenes.schema import PERMANENCE_SUFFIX
from ..nuscenes.sim_truth import read_sim_truth
from .fill import heading_from_motion
from .gaps import backward_states
from .strata import Rows, motion_stratum


def generated_labels(
    dataroot: str | os.PathLike[str], version: str, truth: bool = True
) -> dict[str, np.ndarray]:
    """Strata (and, with the simulator's truth, errors) of every added label of ``VERSION-permanence``."""
    perm = version + PERMANENCE_SUFFIX
    if not (Path(dataroot) / perm).exists():
        raise BeyondSightError(f"no {perm} under {dataroot}: run `beyondsight extend` first")
    nusc = load_nuscenes(dataroot, perm)
    tracks = load_tracks(nusc)
    truth_path = Path(dataroot) / version / "sim_truth.json"
    tmap = {}
    if truth and truth_path.exists():
        tmap = {(r["sample_token"], r["instance_token"]): r for r in read_sim_truth(truth_path)}
    rows = Rows()
    for trs in tracks.values():
        for tr in trs:
            if tr.detection_name is None or "provenance" not in tr.extra:
                continue
            prov = tr.extra["provenance"].astype(object)
            added = prov != "observable"
            if not added.any():
                continue
            obs = tr.observable
            t = tr.seconds(int(tr.timestamps[0]))
            motion = heading_from_motion(tr.detection_name)
            bwd = backward_states(t[obs], tr.translation[obs, :2], tr.yaw[obs], motion) if obs.any() else None
            obs_idx = np.flatnonzero(obs)
            last = np.searchsorted(obs_idx, np.arange(len(t)), side="right") - 1  # last obs at or before
            idx = np.flatnonzero(added)
            has = last[idx] >= 0
            speed = np.where(has, bwd.speed[np.maximum(last[idx], 0)] if bwd else 0.0, 0.0)
            wrate = np.where(has, bwd.yaw_rate[np.maximum(last[idx], 0)] if bwd else 0.0, 0.0)
            err = np.full(len(idx), np.nan)
            iou = np.full(len(idx), np.nan)
            if tmap:
                boxes, tboxes, rows_ok = [], [], []
                for r, i in enumerate(idx):
                    tr_ = tmap.get((tr.sample_tokens[i], tr.instance_token))
                    if tr_ is None or not tr_["in_scene"]:
                        continue
                    rows_ok.append(r)
                    boxes.append(np.r_[tr.translation[i], tr.size[i], tr.yaw[i]])
                    tboxes.append(np.r_[tr_["translation"], tr_["size"], quaternion_to_yaw(tr_["rotation"])])
                if rows_ok:
                    b, tb = np.array(boxes), np.array(tboxes)
                    err[rows_ok] = np.hypot(b[:, 0] - tb[:, 0], b[:, 1] - tb[:, 1])
                    iou[rows_ok] = bev_iou(b, tb)
            rows.add(
                provenance=prov[idx],
                group=np.full(len(idx), LABEL_GROUP[tr.detection_name], dtype=object),
                duration=tr.extra["unobs_duration"][idx].astype(np.float64),
                motion=motion_stratum(speed, wrate),
                error=err,
                iou=iou,
            )
    return rows.arrays()
