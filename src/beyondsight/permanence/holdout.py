"""Holdout reconstruction: observable intervals are masked and reconstructed like generated labels.

Paper, supplementary "Validation of New Annotations": observable intervals of real trajectories
are masked "as the generator would meet them", reconstructed "using the same interpolation or
extrapolation procedure", and compared with the masked annotations. Here:

* interior experiments: a run of 1-11 consecutive observable keyframes between two observable
  ones is removed and interpolated with `fill.interpolate_gaps` (gap up to 6 s);
* terminal experiments: from an observable anchor with a velocity estimate, the next 12 keyframes
  are extrapolated with `fill.extrapolate_gaps` and compared wherever the instance was observed.

Every masked state becomes a row (its strata, centre error, BEV IoU, and the constant-velocity
error beside it). `tolerance_pairs` builds the (horizon, speed, accel, error) pairs of `tolerance`
from the extrapolation rows of every anchor of every scene.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Final

import numpy as np

from ..core.classes import LABEL_GROUP, TOLERANCE_GROUP
from ..core.geometry import bev_iou
from ..nuscenes.reader import load_nuscenes, load_splits, load_tracks
from . import forecast as F
from .fill import extrapolate_gaps, heading_from_motion, interpolate_gaps, stack_states
from .gaps import backward_states, forward_states
from .prior_training import prior_for
from .scenes import SceneWork, scene_drivable, scene_works
from .strata import Rows, motion_stratum
from .tolerance_fit import Pairs, fit_tolerance_pairs

#: the longest run (keyframes) of observable states removed by an interior experiment.
MAX_INTERIOR: Final[int] = 11
#: a run must hold an observable state before and after the removed ones.
_MIN_RUN: Final[int] = 3
#: terminal anchors drawn per track (unless every anchor is asked for).
ANCHORS_PER_TRACK: Final[int] = 3


def _experiments_scene(
    work: SceneWork, prior: F.ForecastPrior | None, rng: np.random.Generator, rows: Rows, all_anchors: bool
) -> None:
    drivable = scene_drivable(work)
    inter = []  # (track, s, L)
    term = []  # (track, anchor)
    for ti, tr in enumerate(work.tracks):
        if tr.detection_name is None:
            continue
        obs = tr.observable
        kf = tr.keyframe_index
        # runs of consecutive observable keyframes
        good = obs & np.r_[True, np.diff(kf) == 1]
        run_id = np.cumsum(~good)
        for rid in np.unique(run_id[obs]):
            idx = np.flatnonzero((run_id == rid) & obs)
            if len(idx) < _MIN_RUN:
                continue
            for length in range(1, min(MAX_INTERIOR, len(idx) - 2) + 1):
                starts = idx[1 : len(idx) - length]
                if len(starts):
                    inter.append((ti, int(rng.choice(starts)), length))
        anchors = np.flatnonzero(obs)
        if not all_anchors and len(anchors) > ANCHORS_PER_TRACK:
            anchors = np.sort(rng.choice(anchors, size=ANCHORS_PER_TRACK, replace=False))
        term += [(ti, int(j)) for j in anchors]

    states = {}
    for ti, tr in enumerate(work.tracks):
        if tr.detection_name is None:
            continue
        motion = heading_from_motion(tr.detection_name)
        t = tr.seconds(work.t0_us)
        states[ti] = (
            t,
            backward_states(t, tr.translation[:, :2], tr.yaw, motion),
            forward_states(t, tr.translation[:, :2], tr.yaw, motion),
        )

    if inter:
        names = [work.tracks[ti].detection_name for ti, _, _ in inter]
        a = stack_states([states[ti][1].take(np.array([s - 1])) for ti, s, _ in inter])
        b = stack_states([states[ti][2].take(np.array([s + n])) for ti, s, n in inter])
        ta = np.array([states[ti][0][s - 1] for ti, s, _ in inter])
        T = np.array([states[ti][0][s + n] for ti, s, n in inter]) - ta
        q = max(n for _, _, n in inter)
        tq = np.zeros((len(inter), q))
        qmask = np.zeros((len(inter), q), dtype=bool)
        for i, (ti, s, n) in enumerate(inter):
            tt = states[ti][0][s : s + n] - ta[i]
            tq[i, :n], tq[i, n:] = tt, tt[-1]
            qmask[i, :n] = True
        motion = np.array([heading_from_motion(nm) for nm in names])
        mclass = motion_stratum(a.speed, a.yaw_rate)
        x, y, yaw, ok, _ = interpolate_gaps(names, a, b, T, tq, qmask, motion, drivable)
        for i, (ti, s, n) in enumerate(inter):
            if not ok[i]:
                continue
            tr = work.tracks[ti]
            sl = slice(s, s + n)
            _add(
                rows,
                "interpolated",
                tr,
                sl,
                x[i, :n],
                y[i, :n],
                yaw[i, :n],
                tq[i, :n],
                x[i, :n],
                y[i, :n],
                mclass[i],
            )
    if term:
        names, sel = [], []
        for ti, j in term:
            if states[ti][1].known[j]:
                names.append(work.tracks[ti].detection_name)
                sel.append((ti, j))
        if sel:
            st = stack_states([states[ti][1].take(np.array([j])) for ti, j in sel])
            hist = np.zeros((len(sel), F.HISTORY, 2))
            hmask = np.zeros((len(sel), F.HISTORY), dtype=bool)
            steps = np.tile(np.arange(1, F.HORIZON + 1), (len(sel), 1))
            times = steps * F.STEP_S
            for i, (ti, j) in enumerate(sel):
                tr = work.tracks[ti]
                h, m = F.history(
                    np.array([j]), tr.keyframe_index, tr.translation[:, :2], st.take(np.array([i]))
                )
                hist[i], hmask[i] = h[0], m[0]
            ex, keep = extrapolate_gaps(prior, names, st, hist, hmask, steps, times, drivable)
            cvx, cvy = F.constant_velocity(st, times)
            mclass = motion_stratum(st.speed, st.yaw_rate)
            for i, (ti, j) in enumerate(sel):
                tr = work.tracks[ti]
                idx_of_kf = {int(k): r for r, k in enumerate(tr.keyframe_index)}
                hits = [(h, idx_of_kf.get(int(tr.keyframe_index[j]) + h)) for h in range(1, int(keep[i]) + 1)]
                hits = [(h, r) for h, r in hits if r is not None and tr.observable[r]]
                if not hits:
                    continue
                hs = np.array([h for h, _ in hits]) - 1
                rs = np.array([r for _, r in hits])
                tt = states[ti][0][rs] - states[ti][0][j]
                _add(rows, "extrapolated", tr, rs, ex.x[i, hs], ex.y[i, hs], ex.yaw[i, hs], tt, cvx[i, hs], cvy[i, hs],
                     mclass[i], speed=abs(st.speed[i]), accel=abs(st.accel[i]), method=ex.method[i])  # fmt: skip


def _add(
    rows: Rows, prov, tr, sel, x, y, yaw, horizon, cvx, cvy, mclass, speed=0.0, accel=0.0, method=""
) -> None:
    truth = np.column_stack([tr.translation[sel], tr.size[sel], tr.yaw[sel]])
    pred = truth.copy()
    pred[:, 0], pred[:, 1], pred[:, 6] = x, y, yaw
    n = len(truth)
    rows.add(
        provenance=np.full(n, prov, dtype=object),
        group=np.full(n, LABEL_GROUP[tr.detection_name], dtype=object),
        tol_group=np.full(n, TOLERANCE_GROUP[tr.detection_name], dtype=object),
        duration=np.asarray(horizon, dtype=np.float64),
        motion=np.full(n, mclass, dtype=object),
        error=np.hypot(x - truth[:, 0], y - truth[:, 1]),
        cv_error=np.hypot(cvx - truth[:, 0], cvy - truth[:, 1]),
        iou=bev_iou(truth, pred),
        speed=np.full(n, speed),
        accel=np.full(n, accel),
        method=np.full(n, method, dtype=object),
    )


def holdout(
    dataroot: str | os.PathLike[str],
    version: str,
    scenes: set[str] | None = None,
    all_anchors: bool = False,
    seed: int = 0,
    progress: bool = False,
) -> tuple[dict[str, np.ndarray], list[SceneWork], F.ForecastPrior | None]:
    """Run the masking experiments; returns their rows, the scene works and the prior.
    ``progress``: a progress bar (or periodic lines in a log) over the scenes."""
    from ..core.progress import progress_bar

    dataroot = Path(dataroot)
    nusc = load_nuscenes(dataroot, version)
    tracks = load_tracks(nusc)
    works = scene_works(nusc, tracks, dataroot)
    splits = load_splits(dataroot, version)
    train = set(splits.get("train", splits.get("mini_train", [])))
    prior = prior_for(dataroot, version, works, train)[0] if train else None
    if scenes is None:
        val = set(splits.get("val", splits.get("mini_val", [])))
        scenes = val or {w.name for w in works}
    rng = np.random.default_rng(seed)
    rows = Rows()
    chosen = [w for w in works if w.name in scenes]
    bar = progress_bar(len(chosen), "masking experiments", "scene", progress)
    for w in chosen:
        _experiments_scene(w, prior, rng, rows, all_anchors)
        bar.update()
    bar.close()
    return rows.arrays(), works, prior


def tolerance_pairs(dataroot: str | os.PathLike[str], version: str, progress: bool = False) -> Pairs:
    """Extrapolated box-horizon pairs from every observable anchor of every scene (see `tolerance`)."""
    scenes = _all_scene_names(dataroot, version)
    rows, _, _ = holdout(dataroot, version, scenes=scenes, all_anchors=True, progress=progress)
    if not len(rows.get("error", [])):
        return Pairs(*(np.zeros(0),) * 3, np.zeros(0, dtype=object), np.zeros(0))
    ex = rows["provenance"] == "extrapolated"
    return Pairs(
        rows["duration"][ex], rows["speed"][ex], rows["accel"][ex], rows["tol_group"][ex], rows["error"][ex]
    )


def fit_tolerance(dataroot: str | os.PathLike[str], version: str) -> dict:
    """Fit the adaptive tolerance on the version's masked pairs (docs/design.md §6); tolerance.json content."""
    pairs = tolerance_pairs(dataroot, version)
    result = fit_tolerance_pairs(pairs)
    result["version"] = version
    return result


def _all_scene_names(dataroot: str | os.PathLike[str], version: str) -> set[str]:
    return {s["name"] for s in json.loads((Path(dataroot) / version / "scene.json").read_text())}
