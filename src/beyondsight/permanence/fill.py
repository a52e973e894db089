"""Filling one scene's gaps: CTRA interpolation of interior gaps, prior or kinematic extrapolation of
terminal gaps, plausibility filtering, and the provenance fields of every box (`fill_scene`)."""

from __future__ import annotations

import numpy as np

from ..core.classes import TOLERANCE_GROUP, motion_class
from ..core.geometry import NDArrayFloat, wrap_angle, yaw_to_quaternion
from ..nuscenes.schema import make_token
from . import forecast as F
from .ctra import interpolate
from .gaps import MAX_TERMINAL_S, KinematicState, backward_states, find_gaps, forward_states
from .map_context import MapContext
from .plausibility import DrivableFn, plausible_prefix
from .scenes import SceneWork, scene_drivable, scene_map_context

#: an actor last seen with one of these and no velocity estimate is not extrapolated
MOVING_ATTRIBUTES = frozenset({"vehicle.moving", "pedestrian.moving", "cycle.with_rider"})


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


def run_scene(args: tuple[SceneWork, F.ForecastPrior | None]) -> dict:
    return fill_scene(*args)
