"""nuScenes-Permanence: complete every observed actor's trajectory through its unobservable intervals.

The paper (Sec. 5 and supplementary "nuScenes-Permanence Annotation Generation") keeps zero-point
boxes, interpolates interior gaps with a CTRA fit in SE(2), extrapolates terminal gaps with a
forecasting prior (kinematics for stationary actors and low-confidence forecasts), filters for
physical plausibility, and labels every box with its provenance. `extend` writes that as a new
version ``VERSION-permanence`` beside the input (docs/design.md §3.2): every record of the input kept,
with the fields ``provenance``, ``observable``, ``unobs_duration``, ``last_obs_speed``,
``last_obs_accel`` added; new records (deterministic tokens, sizes, class and attributes of the
nearest reliable annotated state, zero points) linked into each instance's prev/next chain;
instance counts updated; and ``stats.json``.

Definitions, per instance and keyframe t:
* ``observable``: ``num_lidar_pts + num_radar_pts > 0``;
* ``unobs_duration``: ``t - t_obs`` with ``t_obs`` the latest observable state at or before t
  (0 for observable boxes, and for zero-point boxes before any observation);
* ``last_obs_speed`` / ``last_obs_accel``: |speed| and |longitudinal acceleration| at ``t_obs``
  (for an observable box: its own), from the annotations before it (`gaps.backward_states`).

Categories the devkit does not evaluate (ambulance, stroller, animal, debris, bicycle rack, a dataset's
own ``vehicle.*`` / ``human.*`` category) are kept and filled too, moving as the detection class of
`core.classes.MOTION_STAND_IN`; a category under no known prefix is a one-line error.

The same code serves the simulator and real nuScenes (the devkit reads both); work is parallel over
scenes; the output folder appears atomically, and re-running replaces it.
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ..core.classes import MOTION_STAND_IN, TOLERANCE_GROUP, motion_class
from ..core.constants import US_PER_S
from ..core.errors import BeyondSightError
from ..core.geometry import NDArrayFloat, wrap_angle, yaw_to_quaternion
from ..core.tracks import Track
from ..nuscenes.reader import load_nuscenes, load_splits, load_tracks, tables_of
from ..nuscenes.schema import PERMANENCE_SUFFIX, PROVENANCES, make_token
from ..nuscenes.sim_truth import read_sim_truth
from ..nuscenes.writer import finalize_instances, validate_tables, write_version
from . import forecast as F
from .ctra import interpolate
from .gaps import MAX_TERMINAL_S, KinematicState, backward_states, find_gaps, forward_states
from .map_context import MapContext, map_context
from .plausibility import DrivableFn, drivable_area, plausible_prefix

#: an actor last seen with one of these and no velocity estimate is not extrapolated
MOVING_ATTRIBUTES = frozenset({"vehicle.moving", "pedestrian.moving", "cycle.with_rider"})
SUFFIX = PERMANENCE_SUFFIX


class ExtensionError(BeyondSightError):
    """Bad input to the extension (one line)."""


@dataclass
class SceneWork:
    """What one worker needs for a scene."""

    name: str
    sample_tokens: list[str]
    times: NDArrayFloat  # (S,) seconds since the first sample
    t0_us: int  # timestamp of the first sample
    tracks: list[Track]
    map_spec: tuple[str, dict, str] | None  # (dataroot, map record, location)


def heading_from_motion(detection_name: str | None) -> bool:
    return TOLERANCE_GROUP.get(detection_name or "", "static") == "pedestrian"


def _with_chord(
    s: KinematicState, other: KinematicState, T: NDArrayFloat, sign: float, motion: np.ndarray
) -> None:
    """Where a boundary state has no velocity of its own, take the chord across the gap (in place)."""
    unknown = ~s.known
    if not unknown.any():
        return
    cx = sign * (other.x - s.x) / T
    cy = sign * (other.y - s.y) / T
    speed = np.hypot(cx, cy)
    chord_heading = np.arctan2(cy, cx)
    use_motion = unknown & motion & (speed > 0.5)
    s.heading = np.where(use_motion, chord_heading, s.heading)
    along = cx * np.cos(s.heading) + cy * np.sin(s.heading)
    s.speed = np.where(unknown, np.where(use_motion, speed, along), s.speed)


def interpolate_gaps(
    names: list[str],
    a: KinematicState,
    b: KinematicState,
    T: NDArrayFloat,
    tq: NDArrayFloat,
    qmask: np.ndarray,
    motion: np.ndarray,
    drivable: DrivableFn | None,
) -> tuple[NDArrayFloat, NDArrayFloat, NDArrayFloat, np.ndarray, np.ndarray]:
    """Fill interior gaps: (x, y, yaw) at times ``tq`` (G, Q) (``qmask`` marks real queries).

    CTRA boundary-value fit first (`ctra.interpolate`); where it is implausible, the straight line
    at constant speed; where that is implausible too, the gap is dropped (``ok`` False). Returns
    x, y, yaw, ok (G,), method (G,) "ctra" | "hermite" | "linear" | "rejected".
    """
    _with_chord(a, b, T, 1.0, motion)
    _with_chord(b, a, T, -1.0, motion)
    r = interpolate(a, b, T, tq)
    lin = tq / T[:, None]
    dyaw = wrap_angle(b.yaw - a.yaw)
    yaw_lin = wrap_angle(a.yaw[:, None] + lin * dyaw[:, None])
    # box yaw: along the motion for vehicles and cyclists, turned smoothly for pedestrians
    yaw_ctra = np.where(motion[:, None], yaw_lin, wrap_angle(r.heading + (a.yaw - a.heading)[:, None]))
    lx = a.x[:, None] + lin * (b.x - a.x)[:, None]
    ly = a.y[:, None] + lin * (b.y - a.y)[:, None]

    def passes(x, y, yaw):
        tt = np.concatenate([np.zeros((len(T), 1)), np.where(qmask, tq, tq[:, :1]), T[:, None]], axis=1)
        xx = np.concatenate([a.x[:, None], np.where(qmask, x, x[:, :1]), b.x[:, None]], axis=1)
        yy = np.concatenate([a.y[:, None], np.where(qmask, y, y[:, :1]), b.y[:, None]], axis=1)
        ww = np.concatenate([a.yaw[:, None], np.where(qmask, yaw, yaw[:, :1]), b.yaw[:, None]], axis=1)
        order = np.argsort(tt, axis=1, kind="stable")
        take = [np.take_along_axis(v, order, axis=1) for v in (tt, xx, yy, ww)]
        return plausible_prefix(names, *take, drivable=drivable) == tt.shape[1] - 1

    ok_ctra = passes(r.x, r.y, yaw_ctra)
    ok_lin = passes(lx, ly, yaw_lin)
    x = np.where(ok_ctra[:, None], r.x, lx)
    y = np.where(ok_ctra[:, None], r.y, ly)
    yaw = np.where(ok_ctra[:, None], yaw_ctra, yaw_lin)
    ok = ok_ctra | ok_lin
    method = np.where(
        ok_ctra, np.where(r.converged, "ctra", "hermite"), np.where(ok_lin, "linear", "rejected")
    )
    return x, y, yaw, ok, method


def extrapolate_gaps(
    prior: F.ForecastPrior | None,
    names: list[str],
    state: KinematicState,
    hist: NDArrayFloat,
    hmask: np.ndarray,
    steps: np.ndarray,
    times: NDArrayFloat,
    drivable: DrivableFn | None,
    context: MapContext | None = None,
) -> tuple[F.Extrapolation, np.ndarray]:
    """Fill terminal gaps; returns the extrapolation and per gap the number of plausible states kept.

    ``context`` is the scene's map context for the prior's map features (None: no map).
    """
    ex = F.extrapolate(prior, state, hist, hmask, names, steps, times, context)
    tt = np.concatenate([np.zeros((len(times), 1)), times], axis=1)
    xx = np.concatenate([state.x[:, None], ex.x], axis=1)
    yy = np.concatenate([state.y[:, None], ex.y], axis=1)
    ww = np.concatenate([state.yaw[:, None], ex.yaw], axis=1)
    return ex, plausible_prefix(names, tt, xx, yy, ww, drivable=drivable)


@lru_cache(maxsize=16)
def _map_cached(kind: str, dataroot: str, map_json: str, location: str) -> DrivableFn | MapContext | None:
    load = drivable_area if kind == "drivable" else map_context
    return load(dataroot, json.loads(map_json), location)


def _scene_map(work: SceneWork, kind: str) -> DrivableFn | MapContext | None:
    """The scene's map as ``kind`` ("drivable" or "context"), loaded once per map; None without a map."""
    if work.map_spec is None:
        return None
    root, rec, location = work.map_spec
    return _map_cached(kind, root, json.dumps(rec, sort_keys=True), location)


def missing_map_expansions(works: list[SceneWork]) -> list[str]:
    """Locations whose scenes have a nuScenes map raster but no map expansion (the simulator writes
    its own map json instead): the labels are then made without map context, which is worth a
    warning, since real nuScenes users download the expansion separately."""
    missing = set()
    for w in works:
        if w.map_spec is None:
            continue
        root, rec, location = w.map_spec
        if (
            not (Path(root) / rec["filename"]).with_suffix(".json").exists()
            and not (Path(root) / "maps" / "expansion" / f"{location}.json").exists()
        ):
            missing.add(location)
    return sorted(missing)


def scene_drivable(work: SceneWork) -> DrivableFn | None:
    """The drivable-area test of the scene's map, or None without a map."""
    return _scene_map(work, "drivable")  # type: ignore[return-value]


def scene_map_context(work: SceneWork) -> MapContext | None:
    """The map context of the scene's map (intersections, reference lines), or None without a map."""
    return _scene_map(work, "context")  # type: ignore[return-value]


def fill_scene(work: SceneWork, prior: F.ForecastPrior | None) -> dict:
    """Generate the missing states of every track of one scene and the fields of every box."""
    drivable = scene_drivable(work)
    context = scene_map_context(work) if prior is not None else None
    per_track = []
    inter, term = [], []
    for ti, tr in enumerate(work.tracks):
        t = tr.seconds(work.t0_us)  # on the clock of work.times
        motion = heading_from_motion(motion_class(tr.category_name))
        xy = tr.translation[:, :2]
        bwd = backward_states(t, xy, tr.yaw, motion)
        fwd = forward_states(t, xy, tr.yaw, motion)
        per_track.append((t, bwd, fwd))
        for g in find_gaps(ti, tr.keyframe_index, work.times, MAX_TERMINAL_S):
            if g.terminal and not bwd.known[g.before] and tr.attribute_names[g.before] in MOVING_ATTRIBUTES:
                continue  # seen moving, but too briefly to know where to: no motion evidence
            (term if g.terminal else inter).append(g)

    gen_parts = []
    if inter:
        q = max(len(g.keyframes) for g in inter)
        names = [motion_class(work.tracks[g.track].category_name) for g in inter]
        a = stack_states([per_track[g.track][1].take(np.array([g.before])) for g in inter])
        b = stack_states([per_track[g.track][2].take(np.array([g.after])) for g in inter])
        ta = np.array([per_track[g.track][0][g.before] for g in inter])
        T = np.array([per_track[g.track][0][g.after] for g in inter]) - ta
        tq = np.zeros((len(inter), q))
        qmask = np.zeros((len(inter), q), dtype=bool)
        for i, g in enumerate(inter):
            tq[i, : len(g.times)] = g.times - ta[i]
            tq[i, len(g.times) :] = g.times[-1] - ta[i]
            qmask[i, : len(g.times)] = True
        motion = np.array([heading_from_motion(n) for n in names])
        x, y, yaw, ok, _ = interpolate_gaps(names, a, b, T, tq, qmask, motion, drivable)
        rows = []
        for i, g in enumerate(inter):
            if not ok[i]:
                continue
            tr = work.tracks[g.track]
            n = len(g.keyframes)
            frac = tq[i, :n] / T[i]
            za, zb = tr.translation[g.before, 2], tr.translation[g.after, 2]
            src = np.where(tq[i, :n] <= T[i] - tq[i, :n], g.before, g.after)
            rows.append(
                dict(
                    track=np.full(n, g.track), keyframe=g.keyframes, x=x[i, :n], y=y[i, :n],
                    z=za + frac * (zb - za), yaw=yaw[i, :n], source=src, horizon=tq[i, :n],
                    cv_x=x[i, :n], cv_y=y[i, :n], method=np.full(n, "interpolated", dtype=object),
                )
            )  # fmt: skip
        gen_parts.append(("interpolated", rows))
    if term:
        q = max(len(g.keyframes) for g in term)
        names = [motion_class(work.tracks[g.track].category_name) for g in term]
        state = stack_states([per_track[g.track][1].take(np.array([g.before])) for g in term])
        hist = np.zeros((len(term), F.HISTORY, 2))
        hmask = np.zeros((len(term), F.HISTORY), dtype=bool)
        steps = np.zeros((len(term), q), dtype=int)
        times = np.zeros((len(term), q))
        for i, g in enumerate(term):
            tr = work.tracks[g.track]
            h, m = F.history(
                np.array([g.before]), tr.keyframe_index, tr.translation[:, :2], state.take(np.array([i]))
            )
            hist[i], hmask[i] = h[0], m[0]
            kf0 = tr.keyframe_index[g.before]
            st = g.keyframes - kf0
            steps[i, : len(st)], steps[i, len(st) :] = st, st[-1]
            tt = g.times - per_track[g.track][0][g.before]
            times[i, : len(tt)], times[i, len(tt) :] = tt, tt[-1]
        ex, keep = extrapolate_gaps(prior, names, state, hist, hmask, steps, times, drivable, context)
        cvx, cvy = F.constant_velocity(state, times)
        rows = []
        for i, g in enumerate(term):
            n = min(len(g.keyframes), int(keep[i]))
            if n == 0:
                continue
            tr = work.tracks[g.track]
            rows.append(
                dict(
                    track=np.full(n, g.track), keyframe=g.keyframes[:n], x=ex.x[i, :n], y=ex.y[i, :n],
                    z=np.full(n, tr.translation[g.before, 2]), yaw=ex.yaw[i, :n], source=np.full(n, g.before),
                    horizon=times[i, :n], cv_x=cvx[i, :n], cv_y=cvy[i, :n],
                    method=np.full(n, ex.method[i], dtype=object),
                )
            )  # fmt: skip
        gen_parts.append(("extrapolated", rows))
    return _records(work, per_track, gen_parts)


def stack_states(states: list[KinematicState]) -> KinematicState:
    keys = states[0].__dict__.keys()
    return KinematicState(**{k: np.concatenate([s.__dict__[k] for s in states]) for k in keys})


def _records(work: SceneWork, per_track, gen_parts) -> dict:
    """New records and the added fields of existing ones, for one scene."""
    new_records: list[dict] = []
    fields: dict[str, dict] = {}
    truth_rows: list[tuple] = []
    generated: dict[int, list[tuple]] = {}
    for provenance, rows in gen_parts:
        for r in rows:
            for k in range(len(r["keyframe"])):
                generated.setdefault(int(r["track"][k]), []).append((int(r["keyframe"][k]), provenance, r, k))
    for ti, tr in enumerate(work.tracks):
        t, bwd, fwd = per_track[ti]
        obs = tr.observable
        speed = np.where(bwd.known, np.abs(bwd.speed), np.abs(fwd.speed))
        accel = np.where(bwd.known, np.abs(bwd.accel), np.abs(fwd.accel))
        # the merged sequence of this track: original states and generated ones, by keyframe
        seq = [(int(kf), "orig", j) for j, kf in enumerate(tr.keyframe_index)]
        seq += [(kf, prov, (r, k)) for kf, prov, r, k in generated.get(ti, [])]
        seq.sort(key=lambda e: e[0])
        last_obs = -1
        for kf, kind, ref in seq:
            if kind == "orig":
                j = ref
                if obs[j]:
                    last_obs = j
                    f = {"provenance": "observable", "observable": True, "unobs_duration": 0.0,
                         "last_obs_speed": float(speed[j]), "last_obs_accel": float(accel[j])}  # fmt: skip
                else:
                    f = {
                        "provenance": "zero-point",
                        "observable": False,
                        **_since(t[j], last_obs, t, speed, accel),
                    }
                fields[tr.annotation_tokens[j]] = f
                continue
            r, k = ref
            t_kf = work.times[kf]
            src = int(r["source"][k])
            sample_token = work.sample_tokens[kf]
            rec = {
                "token": make_token("permanence", tr.instance_token, sample_token),
                "sample_token": sample_token,
                "instance_token": tr.instance_token,
                "visibility_token": "1",
                "attribute_tokens": [],
                "translation": [float(r["x"][k]), float(r["y"][k]), float(r["z"][k])],
                "size": [float(v) for v in tr.size[src]],
                "rotation": yaw_to_quaternion(float(r["yaw"][k])).tolist(),
                "prev": "",
                "next": "",
                "num_lidar_pts": 0,
                "num_radar_pts": 0,
                "provenance": kind,
                "observable": False,
                **_since(t_kf, last_obs, t, speed, accel),
                "_source": tr.annotation_tokens[src],
            }
            new_records.append(rec)
            truth_rows.append(
                (sample_token, tr.instance_token, kind, float(r["horizon"][k]), float(r["x"][k]), float(r["y"][k]),
                 float(r["cv_x"][k]), float(r["cv_y"][k]), str(r["method"][k]), tr.detection_name)
            )  # fmt: skip
    return {"new": new_records, "fields": fields, "truth_rows": truth_rows}


def _since(t_now: float, last_obs: int, t: NDArrayFloat, speed: NDArrayFloat, accel: NDArrayFloat) -> dict:
    if last_obs < 0:
        return {"unobs_duration": 0.0, "last_obs_speed": 0.0, "last_obs_accel": 0.0}
    return {
        "unobs_duration": round(float(t_now - t[last_obs]), 6),
        "last_obs_speed": float(speed[last_obs]),
        "last_obs_accel": float(accel[last_obs]),
    }


def _run_scene(args: tuple[SceneWork, F.ForecastPrior | None]) -> dict:
    return fill_scene(*args)


# ------------------------------------------------------------------------------------------ driver


def scene_works(nusc, tracks: dict[str, list[Track]], dataroot: Path) -> list[SceneWork]:
    maps_by_log = {}
    for m in nusc.map:
        for lt in m["log_tokens"]:
            maps_by_log[lt] = {k: m[k] for k in ("token", "filename", "category", "log_tokens")}
    works = []
    for scene in nusc.scene:
        tokens, ts = [], []
        tok = scene["first_sample_token"]
        while tok:
            s = nusc.get("sample", tok)
            tokens.append(tok)
            ts.append(s["timestamp"])
            tok = s["next"]
        log = nusc.get("log", scene["log_token"])
        rec = maps_by_log.get(log["token"])
        spec = (str(dataroot), rec, log["location"]) if rec is not None else None
        ts_arr = np.array(ts, dtype=np.int64)
        t0 = int(ts_arr[0]) if len(ts_arr) else 0
        times = (ts_arr - t0).astype(np.float64) / US_PER_S
        works.append(SceneWork(scene["name"], tokens, times, t0, tracks[scene["name"]], spec))
    return works


def _windows(works: list[SceneWork], scenes: set[str]) -> dict[str, tuple]:
    """Training windows per learned group from the observable states of the given scenes."""
    data: dict[str, list] = {g: [] for g in F.LEARNED_GROUPS}
    for w in works:
        if w.name not in scenes:
            continue
        context = scene_map_context(w)
        for tr in w.tracks:
            g = TOLERANCE_GROUP.get(tr.detection_name or "", "static")
            if g not in data:
                continue
            keep = tr.observable
            if keep.sum() < 2:
                continue
            t = tr.seconds(int(tr.timestamps[0]))[keep]
            xy = tr.translation[keep, :2]
            states = backward_states(t, xy, tr.yaw[keep], g == "pedestrian")
            data[g].append(F.training_windows(tr.keyframe_index[keep], t, xy, states, context))
    return {
        g: tuple(np.concatenate([p[i] for p in parts]) for i in range(3))
        for g, parts in data.items()
        if parts
    }


def _far_error(prior: F.ForecastPrior, group: str, x, y, m) -> tuple[float, float]:
    """Mean error at 4-6 s of the prior and of constant velocity on windows (x, y, m)."""
    res, _ = prior.predict(group, x)
    far = m[:, 2 * F.HORIZON // 3 :]
    e_cv = np.hypot(y[..., 0], y[..., 1])[:, 2 * F.HORIZON // 3 :][far]
    e_p = np.hypot(*(y - res).transpose(2, 0, 1))[:, 2 * F.HORIZON // 3 :][far]
    return (float(e_p.mean()), float(e_cv.mean())) if far.any() else (float("nan"), float("nan"))


def train_prior(works: list[SceneWork], train_scenes: set[str]) -> F.ForecastPrior:
    """Fit the forecasting prior on the observable trajectories of the training scenes.

    Model selection: fitted on four fifths of the training scenes, each group's prior is compared
    with constant velocity at 4-6 s on the remaining fifth; a group whose prior does not beat it is
    left to the kinematic model. The kept groups are then refitted on all training scenes.
    """
    names = sorted(train_scenes)
    hold = {n for i, n in enumerate(names) if i % 5 == 4}
    fit_part = _windows(works, train_scenes - hold)
    hold_part = _windows(works, hold)
    trial = F.ForecastPrior.fit(fit_part)
    report, keep = {}, set()
    for g in F.LEARNED_GROUPS:
        if g in trial.groups and g in hold_part:
            ep, ecv = _far_error(trial, g, *hold_part[g])
            report[g] = {"prior_4_6s_m": ep, "cv_4_6s_m": ecv, "n_holdout": len(hold_part[g][0])}
            if ep < ecv:
                keep.add(g)
    full = _windows(works, train_scenes)
    prior = F.ForecastPrior.fit({g: v for g, v in full.items() if g in keep or not hold})
    prior.meta.update({"train_scenes": len(train_scenes), "holdout": report, "groups": sorted(prior.groups)})
    return prior


def prior_for(
    dataroot: Path, version: str, works: list[SceneWork], train: set[str]
) -> tuple[F.ForecastPrior, str]:
    tokens = sorted(t for w in works if w.name in train for tr in w.tracks for t in tr.annotation_tokens)
    key = F.training_key(tokens)
    path = dataroot / ".beyondsight" / f"forecast-prior-{version}.npz"
    if path.exists():
        try:
            prior = F.ForecastPrior.load(path)
            if prior.meta.get("key") == key:
                return prior, f"reused {path}"
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # a stale or broken (e.g. truncated) cache is simply retrained
    prior = train_prior(works, train)
    prior.meta["key"] = key
    prior.save(path)
    return prior, f"trained on {len(train)} scenes, saved {path}"


def extend(
    dataroot: str | os.PathLike[str],
    version: str,
    workers: int | None = None,
    progress: bool = False,
    log=None,
) -> Path:
    """Write ``VERSION-permanence`` under ``dataroot``; returns its folder (docs/design.md §6)."""
    from ..core.progress import progress_bar
    from ..core.workers import worker_pool

    say = log or (lambda *_: None)
    dataroot = Path(dataroot)
    if version.endswith(SUFFIX):
        raise ExtensionError(f"{version} is already a permanence version")
    if (dataroot / (version + SUFFIX)).is_symlink():
        raise ExtensionError(
            f"{dataroot / (version + SUFFIX)} is a symbolic link: give the data root it points into"
        )
    t_start = time.perf_counter()
    nusc = load_nuscenes(dataroot, version, check=False)
    tables = tables_of(nusc)
    validate_tables(tables)
    tracks = load_tracks(nusc)
    _check_values(tracks)
    works = scene_works(nusc, tracks, dataroot)
    splits = load_splits(dataroot, version)
    train = set(splits.get("train", splits.get("mini_train", [])))
    missing_maps = missing_map_expansions(works)
    for location in missing_maps:
        say(
            f"warning: no map expansion {dataroot / 'maps' / 'expansion' / (location + '.json')}: scenes at "
            f"{location} get no map features in the forecasting prior and no drivable-area check (install "
            "the nuScenes map expansion into maps/expansion/)"
        )
    # one BLAS thread: a multithreaded matrix product sums in another order (last-digit differences,
    # seen as 1e-13 m), and the labels must be the same bytes on every machine, since the demo's
    # committed checkpoints are keyed by their SHA-1; the forked workers inherit the limit
    with threadpool_limits(limits=1):
        prior, how = (
            prior_for(dataroot, version, works, train)
            if train
            else (None, "no training split: kinematics only")
        )
        say(f"forecasting prior: {how}")

        n_workers = max(1, min(workers or os.cpu_count() or 1, len(works)))
        results: list[dict] = []
        bar = progress_bar(len(works), "extend", "scene", progress)
        if n_workers == 1:
            for w in works:
                results.append(fill_scene(w, prior))
                bar.update()
        else:
            with worker_pool(n_workers) as pool:
                for r in pool.map(
                    _run_scene, [(w, prior) for w in works], chunksize=max(1, len(works) // (8 * n_workers))
                ):
                    results.append(r)
                    bar.update()
        bar.close()

    anns = tables["sample_annotation"]
    by_token = {r["token"]: r for r in anns}
    for res in results:
        for tok, f in res["fields"].items():
            by_token[tok].update(f)
    new = [rec for res in results for rec in res["new"]]
    for rec in new:
        src = by_token[rec.pop("_source")]
        rec["attribute_tokens"] = list(src["attribute_tokens"])
    anns.extend(new)
    _relink(anns, {s["token"]: s["timestamp"] for s in tables["sample"]})
    finalize_instances(tables)
    truth_rows = [row for res in results for row in res["truth_rows"]]
    stats = statistics(anns, tables, version)
    truth = _truth_report(dataroot / version / "sim_truth.json", truth_rows)
    if truth is not None:
        stats["truth"] = truth
    stats["seconds"] = round(time.perf_counter() - t_start, 2)
    stats["prior"] = how
    stats["maps_missing"] = missing_maps
    extra: dict[str, object] = {"stats.json": stats}
    splits_file = dataroot / version / "splits.json"
    if splits_file.exists():  # the simulator's splits travel with the data (real nuScenes: the devkit's)
        extra["splits.json"] = json.loads(splits_file.read_text())
    out = write_version(dataroot, version + SUFFIX, tables, extra=extra, overwrite=True)
    return out


def _check_values(tracks: dict[str, list[Track]]) -> None:
    for trs in tracks.values():
        for tr in trs:
            if motion_class(tr.category_name) is None:
                prefixes = ", ".join(p for p, _ in MOTION_STAND_IN)
                raise ExtensionError(
                    f"category.json name={tr.category_name!r} (instance {tr.instance_token}): not a nuScenes "
                    f"category nor under a known prefix ({prefixes}), so extend cannot tell how it moves"
                )
            for name, arr in (("translation", tr.translation), ("size", tr.size)):
                bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
                if len(bad):
                    raise ExtensionError(
                        f"sample_annotation.json token={tr.annotation_tokens[bad[0]]} field={name}: not finite"
                    )


def _relink(anns: list[dict], sample_time: dict[str, int]) -> None:
    """Relink every instance's chain in time order (in place), vectorized by one sort."""
    inst = np.array([r["instance_token"] for r in anns])
    ts = np.array([sample_time[r["sample_token"]] for r in anns], dtype=np.int64)
    order = np.lexsort((ts, inst))
    same_prev = np.r_[False, inst[order][1:] == inst[order][:-1]]
    same_next = np.r_[inst[order][1:] == inst[order][:-1], False]
    for pos, i in enumerate(order):
        anns[i]["prev"] = anns[order[pos - 1]]["token"] if same_prev[pos] else ""
        anns[i]["next"] = anns[order[pos + 1]]["token"] if same_next[pos] else ""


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
        "version": version + SUFFIX,
        "boxes": counts,
        "total": total,
        "fractions": {p: (counts[p] / total if total else 0.0) for p in PROVENANCES},
        "per_category": per_class,
    }


def _truth_report(path: Path, rows: list[tuple]) -> dict | None:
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
