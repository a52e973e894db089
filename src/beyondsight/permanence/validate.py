"""Label validation: holdout reconstruction (the paper's label-quality table), and the truth beside it.

Paper, supplementary "Validation of New Annotations": observable intervals of real trajectories
are masked "as the generator would meet them", reconstructed "using the same interpolation or
extrapolation procedure", and compared with the masked annotations; errors are stratified by
provenance, class, occlusion duration and motion, and "prevalence-weighted ... according to the
distribution of generated unobservable labels".

Here, on the scenes of the validation split (the forecasting prior never saw them):
* interior experiments: a run of 1-11 consecutive observable keyframes between two observable
  ones is removed and interpolated with `fill.interpolate_gaps` (gap up to 6 s);
* terminal experiments: from an observable anchor with a velocity estimate, the next 12 keyframes
  are extrapolated with `fill.extrapolate_gaps` and compared wherever the instance was observed;
* metrics per masked state: centre L2 (mean, P90), BEV IoU with the annotated size (mean, P10),
  hit rates (< 2 m, < 1 m);
* strata: provenance; group (vehicle incl. cyclists, pedestrian, movable = cones and barriers);
  duration since the last observation (0-2, 2-4, 4-6 s); motion at the last observable state:
  *stationary* (speed < 0.5 m/s), *turning* (|yaw rate| >= 0.1 rad/s), else *straight*;
* weights: each experiment is weighted by (share of generated labels in its stratum) / (share of
  experiments in it), strata being provenance x group x duration x motion, so every row estimates
  the error of the labels actually generated. Label shares are those of ``VERSION-permanence``.

Beyond the paper: with ``sim_truth.json`` the same rows are computed for the generated labels
themselves against the true hidden states, so one sees how well the holdout predicts the real
error. `tolerance_pairs` builds the (horizon, speed, accel, error) pairs of `tolerance`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.classes import LABEL_GROUP, TOLERANCE_GROUP
from ..core.errors import BeyondSightError
from ..core.geometry import NDArrayFloat, bev_iou, quaternion_to_yaw
from ..nuscenes.reader import load_nuscenes, load_splits, load_tracks
from ..nuscenes.schema import PERMANENCE_SUFFIX
from ..nuscenes.sim_truth import read_sim_truth
from . import forecast as F
from .fill import extrapolate_gaps, heading_from_motion, interpolate_gaps, stack_states
from .gaps import STATIONARY_SPEED, backward_states, forward_states
from .prior_training import prior_for
from .scenes import SceneWork, scene_drivable, scene_works
from .tolerance import Pairs, fit_tolerance_pairs

TURNING_YAW_RATE = 0.1
DURATION_BINS = ((0.0, 2.0, "0-2s"), (2.0, 4.0, "2-4s"), (4.0, 6.0 + 1e-6, "4-6s"))
GROUP_ROWS = ("vehicle", "pedestrian", "movable")
MOTION_ROWS = ("stationary", "straight", "turning")
MAX_INTERIOR = 11


def duration_bin(t: NDArrayFloat) -> np.ndarray:
    out = np.full(len(t), "", dtype=object)
    for lo, hi, name in DURATION_BINS:
        out[(t > lo - 1e-9) & (t < hi)] = name
    out[t <= 0] = "0-2s"
    return out


def motion_class(speed: NDArrayFloat, yaw_rate: NDArrayFloat) -> np.ndarray:
    return np.where(
        np.abs(speed) < STATIONARY_SPEED,
        "stationary",
        np.where(np.abs(yaw_rate) >= TURNING_YAW_RATE, "turning", "straight"),
    ).astype(object)


class _Rows:
    """Columns of experiment (or label) rows, appended scene by scene."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {}

    def add(self, **cols) -> None:
        for k, v in cols.items():
            self.cols.setdefault(k, []).append(np.asarray(v))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) if v else np.zeros(0) for k, v in self.cols.items()}


def _observable_track(tr):
    keep = tr.observable
    return keep, tr.seconds(int(tr.timestamps[0]))


def _experiments_scene(
    work: SceneWork, prior, rng: np.random.Generator, rows: _Rows, all_anchors: bool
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
            if len(idx) < 3:
                continue
            for length in range(1, min(MAX_INTERIOR, len(idx) - 2) + 1):
                starts = idx[1 : len(idx) - length]
                if len(starts):
                    inter.append((ti, int(rng.choice(starts)), length))
        anchors = np.flatnonzero(obs)
        if not all_anchors and len(anchors) > 3:
            anchors = np.sort(rng.choice(anchors, size=3, replace=False))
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
        mclass = motion_class(a.speed, a.yaw_rate)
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
            mclass = motion_class(st.speed, st.yaw_rate)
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
    rows: _Rows, prov, tr, sel, x, y, yaw, horizon, cvx, cvy, mclass, speed=0.0, accel=0.0, method=""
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
):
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
    rows = _Rows()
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


def _all_scene_names(dataroot, version) -> set[str]:
    return {s["name"] for s in json.loads((Path(dataroot) / version / "scene.json").read_text())}


# ------------------------------------------------------------------------------------- label strata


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
    rows = _Rows()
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
                motion=motion_class(speed, wrate),
                error=err,
                iou=iou,
            )
    return rows.arrays()


# ------------------------------------------------------------------------------------------- tables


def _strata(d: dict[str, np.ndarray]) -> np.ndarray:
    return np.array([f"{p}|{g}|{u}|{m}" for p, g, u, m in zip(d["provenance"], d["group"], duration_bin(d["duration"]), d["motion"], strict=True)], dtype=object)  # fmt: skip


def prevalence_weights(
    exp: dict[str, np.ndarray], labels: dict[str, np.ndarray]
) -> tuple[NDArrayFloat, float]:
    """Per-experiment weights so that strata shares match the generated labels'; and label coverage."""
    gen = labels["provenance"] != "zero-point"
    ls = _strata({k: v[gen] for k, v in labels.items()})
    es = _strata(exp)
    lk, lc = np.unique(ls, return_counts=True)
    ek, ec = np.unique(es, return_counts=True)
    lshare = dict(zip(lk, lc / max(lc.sum(), 1), strict=True))
    eshare = dict(zip(ek, ec / max(ec.sum(), 1), strict=True))
    w = np.array([lshare.get(s, 0.0) / eshare[s] for s in es]) if len(es) else np.zeros(0)
    covered = sum(lshare[s] for s in lk if s in eshare)
    return w, float(covered)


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
        "l2_p90": _weighted_quantile(err, w, 0.9),
        "iou_mean": float(np.average(iou, weights=w)),
        "iou_p10": _weighted_quantile(iou, w, 0.1),
        "hit_2m": float(np.average(err < 2.0, weights=w)),
        "hit_1m": float(np.average(err < 1.0, weights=w)),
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


def validate(dataroot: str | os.PathLike[str], version: str) -> dict:
    """The label-quality study (docs/design.md §6): holdout table, truth table (simulator), prior vs CV."""
    rows, _works, prior = holdout(dataroot, version)
    labels = generated_labels(dataroot, version)
    if not len(rows.get("error", [])):
        raise BeyondSightError(
            f"{version}: no observable interval long enough to mask (need 3 consecutive observed keyframes)"
        )
    w, coverage = prevalence_weights(rows, labels)
    result = {
        "version": version,
        "holdout": quality_table(rows, labels, w),
        "coverage": coverage,
        "n_experiments": len(rows["error"]),
        "prior_groups": sorted(prior.groups) if prior else [],
    }
    if np.isfinite(labels["error"]).any():
        truth_rows = {k: labels[k] for k in ("provenance", "group", "duration", "motion", "error", "iou")}
        gen = labels["provenance"] != "zero-point"
        result["truth"] = quality_table({k: v[gen] for k, v in truth_rows.items()}, labels, None)
    ex = rows["provenance"] == "extrapolated"
    dur = duration_bin(rows["duration"])
    result["prior_vs_cv"] = {
        b: {
            "ours_m": float(rows["error"][ex & (dur == b)].mean()) if (ex & (dur == b)).any() else None,
            "cv_m": float(rows["cv_error"][ex & (dur == b)].mean()) if (ex & (dur == b)).any() else None,
            "n": int((ex & (dur == b)).sum()),
        }
        for b in [d[2] for d in DURATION_BINS]
    }
    return result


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
