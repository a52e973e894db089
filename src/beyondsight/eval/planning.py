"""Open-loop planning metrics: L2 and collision rate at 1 / 2 / 3 s (VAD protocol), and a
high-occlusion sample subset.

The protocol is VAD's (Jiang et al., "VAD", ICCV 2023) as SparseDrive reports it (Sun et al.,
"SparseDrive", 2024). A plan is ``results["plans"][sample_token]``: 6 ego-frame positions (x
forward, y left, metres) at 0.5 .. 3 s; the GT is the sample's ``ego_future`` (same frame) with its
``ego_future_mask``.

Samples. A sample is evaluated iff its ego future is complete (all 6 steps valid) and the 6 samples
that follow it in its scene (by timestamp) are in gt.json; others are skipped (VAD's
``fut_valid_flag``). Every GT sample must have a plan (`EvalInputError` otherwise).

L2. ``d[s, t] = ||plan[s, t] - ego_future[s, t]||``; the value at T in (1, 2, 3) s is the mean over
samples of the mean of ``d[s, :2T]`` (VAD: the value at t averages the steps up to t), ``avg`` the
mean of the three.

Collision. At step t the ego box, 4.084 x 1.85 m (`core.constants`) with its length along the
heading and its centre shifted 0.5 m forward along it, collides when its BEV footprint intersects
(shapely) that of a GT box of the future frame t: the boxes of the sample t steps later in the
scene, transformed into the current ego frame (BEV: the ego yaw of the current sample). The
heading is SparseDrive's `get_yaw`: with ``p_0`` the origin (the ego now) and ``p_1 .. p_6`` the
trajectory, step t < 6 takes ``atan2(p_{t+1} - p_{t-1})`` (central difference), step 6
``atan2(p_6 - p_5)``; a trajectory whose end lies less than 0.5 m from its first point is standing
and heads forward (yaw 0) throughout. As in VAD / SparseDrive, a collision at step t only counts
when the GT ego trajectory's own box does not collide at that step. The rate at T is the mean over
steps up to 2T of the per-step fraction of samples that collide. Two columns:

* ``collision_obs``: against observable GT boxes only (the published protocol, which keeps boxes
  with LiDAR points; here ``observable``);
* ``collision_all``: against all GT boxes, observable and unobservable (the permanence GT).

High-occlusion subset (`high_occlusion_samples`): samples holding an unobservable *dynamic* actor
(a box with ``observable`` false, of a non-static class, speed ``|velocity|`` >= 0.5 m/s, or
``last_obs_speed`` where the velocity is NaN) whose position comes within 12 m of the ego's at the
same time, for some time 0 .. 4 s: the box's ``translation`` at 0 s, its ``future`` (valid steps) at
0.5 .. 4 s, against the ``ego_translation`` of the samples 0 .. 8 steps later in the scene. With no
evaluated sample every metric is NaN (null in metrics.json).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import numpy as np
import shapely

from beyondsight.core.classes import DETECTION_NAMES, TOLERANCE_GROUP
from beyondsight.core.constants import EGO_HEIGHT, EGO_LENGTH, EGO_WIDTH, KEYFRAME_INTERVAL_S
from beyondsight.core.geometry import box_corners_bev
from beyondsight.core.types import NDArrayBool, NDArrayFloat, NDArrayInt
from beyondsight.eval.inputs import BoxFutures, EgoFutures, GroundTruth, load_gt
from beyondsight.eval.optional_inputs import PLAN_STEPS, load_plans
from beyondsight.eval.timeline import Timeline

#: reported horizons (s) and their step counts.
HORIZONS: Final[dict[str, int]] = {"1s": 2, "2s": 4, "3s": 6}
#: ego box centre offset along the heading (m), SparseDrive.
EGO_CENTER_OFFSET: Final[float] = 0.5
#: a trajectory whose end is closer than this to its first point is standing (heading forward), m.
STANDING_DIST: Final[float] = 0.5
PLANNING_SUBSETS: Final[tuple[str, ...]] = ("all", "high-occlusion")
#: high-occlusion subset: actor-ego distance (m), look-ahead (s), minimum speed of a dynamic actor (m/s).
OCCLUSION_NEAR_DIST: Final[float] = 12.0
OCCLUSION_HORIZON_S: Final[float] = 4.0
DYNAMIC_SPEED: Final[float] = 0.5

_STATIC_CLASS = np.array([TOLERANCE_GROUP[n] == "static" for n in DETECTION_NAMES])


def ego_boxes(traj: NDArrayFloat) -> NDArrayFloat:
    """Ego boxes (..., 6, 7) ``(x, y, z, w, l, h, yaw)`` along trajectories (..., 6, 2) (see the
    module docstring: SparseDrive's central-difference heading, centre 0.5 m ahead)."""
    cat = np.concatenate([np.zeros_like(traj[..., :1, :]), traj], axis=-2)  # p_0 .. p_6
    yaw = np.zeros(traj.shape[:-1])
    d = cat[..., 2:, :] - cat[..., :-2, :]
    yaw[..., :-1] = np.arctan2(d[..., 1], d[..., 0])
    yaw[..., -1] = np.arctan2(cat[..., -1, 1] - cat[..., -2, 1], cat[..., -1, 0] - cat[..., -2, 0])
    span = traj[..., -1, :] - traj[..., 0, :]
    standing = np.hypot(span[..., 0], span[..., 1]) < STANDING_DIST
    yaw = np.where(standing[..., None], 0.0, yaw)
    cx = traj[..., 0] + EGO_CENTER_OFFSET * np.cos(yaw)
    cy = traj[..., 1] + EGO_CENTER_OFFSET * np.sin(yaw)
    const = np.ones_like(yaw)
    return np.stack(
        [cx, cy, 0 * const, EGO_WIDTH * const, EGO_LENGTH * const, EGO_HEIGHT * const, yaw], axis=-1
    )


def _future_box_pairs(gt: GroundTruth, timeline: Timeline, samples: NDArrayInt) -> tuple[NDArrayInt, ...]:
    """All (sample, step, box) with the box in the frame ``step + 1`` later than the sample."""
    b = gt.boxes
    order = np.argsort(b.sample, kind="stable")
    bs = b.sample[order]
    ps, pt, pb = [], [], []
    for k in range(PLAN_STEPS):
        later = timeline.later(k + 1)[samples]
        lo = np.searchsorted(bs, later, side="left")
        hi = np.searchsorted(bs, later, side="right")
        n = hi - lo
        rep = np.repeat(np.arange(len(samples)), n)
        within = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        ps.append(samples[rep])
        pt.append(np.full(len(rep), k, dtype=np.int64))
        pb.append(order[np.repeat(lo, n) + within])
    return np.concatenate(ps), np.concatenate(pt), np.concatenate(pb)


def collisions(
    gt: GroundTruth,
    timeline: Timeline,
    ego_yaw: NDArrayFloat,
    samples: NDArrayInt,
    traj: NDArrayFloat,
) -> tuple[NDArrayBool, NDArrayBool]:
    """(len(samples), 6) collisions of the ego box along ``traj`` (len(samples), 6, 2) with the
    observable GT boxes and with all GT boxes of each future frame."""
    b = gt.boxes
    coll_obs = np.zeros((len(samples), PLAN_STEPS), dtype=bool)
    coll_all = np.zeros_like(coll_obs)
    if len(samples) == 0:
        return coll_obs, coll_all
    ps, pt, pb = _future_box_pairs(gt, timeline, samples)
    local = np.empty(len(gt.sample_tokens), dtype=np.int64)
    local[samples] = np.arange(len(samples))
    ls = local[ps]
    c, s = np.cos(ego_yaw[ps]), np.sin(ego_yaw[ps])
    d = b.translation[pb, :2] - gt.ego_translation[ps, :2]
    box = np.zeros((len(pb), 7))
    box[:, 0] = c * d[:, 0] + s * d[:, 1]
    box[:, 1] = -s * d[:, 0] + c * d[:, 1]
    box[:, 3:6] = b.size[pb]
    box[:, 6] = b.yaw[pb] - ego_yaw[ps]
    ego = ego_boxes(traj)[ls, pt]
    reach = 0.5 * np.hypot(box[:, 3], box[:, 4]) + 0.5 * np.hypot(EGO_WIDTH, EGO_LENGTH)
    near = np.hypot(box[:, 0] - ego[:, 0], box[:, 1] - ego[:, 1]) <= reach
    hit = np.zeros(len(pb), dtype=bool)
    if near.any():
        hit[near] = shapely.intersects(
            shapely.polygons(box_corners_bev(ego[near])), shapely.polygons(box_corners_bev(box[near]))
        )
    np.logical_or.at(coll_all, (ls[hit], pt[hit]), True)
    obs = hit & b.observable[pb]
    np.logical_or.at(coll_obs, (ls[obs], pt[obs]), True)
    return coll_obs, coll_all


def high_occlusion_samples(gt: GroundTruth) -> NDArrayBool:
    """(S,) samples of the high-occlusion subset (see the module docstring); ``gt`` needs its
    `Timeline` and `BoxFutures`."""
    timeline: Timeline = gt.require("timeline", "the high-occlusion subset")
    futures: BoxFutures = gt.require("futures", "the high-occlusion subset")
    b = gt.boxes
    speed = np.hypot(b.velocity[:, 0], b.velocity[:, 1])
    speed = np.where(np.isfinite(speed), speed, np.abs(b.last_obs_speed))
    cand = np.flatnonzero(~b.observable & ~_STATIC_CLASS[b.detection_class] & (speed >= DYNAMIC_SPEED))
    out = np.zeros(len(gt.sample_tokens), dtype=bool)
    if cand.size == 0:
        return out
    future, valid = futures.xy, futures.valid
    s = b.sample[cand]
    near = np.zeros(len(cand), dtype=bool)
    for k in range(round(OCCLUSION_HORIZON_S / KEYFRAME_INTERVAL_S) + 1):
        later = timeline.later(k)[s]
        if k == 0:
            pos, ok = b.translation[cand, :2], np.ones(len(cand), dtype=bool)
        else:
            pos, ok = future[cand, k - 1], valid[cand, k - 1]
        ok = ok & (later >= 0)
        ego = gt.ego_translation[np.maximum(later, 0), :2]
        near |= ok & (np.hypot(pos[:, 0] - ego[:, 0], pos[:, 1] - ego[:, 1]) < OCCLUSION_NEAR_DIST)
    out[s[near]] = True
    return out


def by_horizon(per_step: NDArrayFloat) -> dict[str, float]:
    """VAD convention: the value at T is the mean of the per-step values up to step 2T; plus avg."""
    out = {h: float(np.mean(per_step[:k])) for h, k in HORIZONS.items()}
    out["avg"] = float(np.mean([out[h] for h in HORIZONS]))
    return out


def evaluate_planning(
    gt: GroundTruth, plans: NDArrayFloat, subsets: tuple[str, ...] = ("all",)
) -> dict[str, dict[str, Any]]:
    """Planning metrics ``{subset: {"num_samples", "L2": {"1s", "2s", "3s", "avg"} (m),
    "collision_obs": {...}, "collision_all": {...}} (fractions of samples)}`` of ``plans`` (S, 6, 2)
    in ``gt.sample_tokens`` order; subsets from `PLANNING_SUBSETS`. ``gt`` needs its `Timeline` and
    `EgoFutures` (and `BoxFutures` for the high-occlusion subset)."""
    unknown = [s for s in subsets if s not in PLANNING_SUBSETS]
    if unknown:
        raise ValueError(f"unknown planning subset {unknown[0]!r}; known: {', '.join(PLANNING_SUBSETS)}")
    complete = complete_samples(gt)
    out: dict[str, dict[str, Any]] = {}
    for name in subsets:
        sel = complete if name == "all" else complete & high_occlusion_samples(gt)
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            nan = {h: np.nan for h in (*HORIZONS, "avg")}
            out[name] = {"num_samples": 0, "L2": nan, "collision_obs": dict(nan), "collision_all": dict(nan)}
            continue
        l2, c_obs, c_all = plan_errors(gt, plans, idx)
        out[name] = {
            "num_samples": len(idx),
            "L2": by_horizon(l2.mean(axis=0)),
            "collision_obs": by_horizon(c_obs.mean(axis=0)),
            "collision_all": by_horizon(c_all.mean(axis=0)),
        }
    return out


def complete_samples(gt: GroundTruth) -> NDArrayBool:
    """(S,) the samples planning is scored on: a whole 3 s ego future, within the scene."""
    timeline: Timeline = gt.require("timeline", "planning")
    complete = gt.require("ego_futures", "planning").valid.all(axis=1)
    for k in range(1, PLAN_STEPS + 1):
        complete &= timeline.later(k) >= 0
    return complete


def plan_errors(
    gt: GroundTruth, plans: NDArrayFloat, idx: NDArrayInt
) -> tuple[NDArrayFloat, NDArrayBool, NDArrayBool]:
    """Per sample of ``idx`` and step: the plan's L2 error (n, 6) and its collisions with the
    observable and with all GT boxes that the logged ego path does not have (n, 6)."""
    timeline: Timeline = gt.require("timeline", "planning")
    ego: EgoFutures = gt.require("ego_futures", "planning")
    fut, ego_yaw = ego.xy, ego.yaw
    l2 = np.hypot(*(plans[idx] - fut[idx]).transpose(2, 0, 1))
    p_obs, p_all = collisions(gt, timeline, ego_yaw, idx, plans[idx])
    g_obs, g_all = collisions(gt, timeline, ego_yaw, idx, fut[idx])
    return l2, p_obs & ~g_obs, p_all & ~g_all


def constant_velocity_plans(gt: GroundTruth) -> dict[str, Any]:
    """A reference planner that needs no model: results ``{"plans": {token: 6 x [x, y]}}`` that go on
    at the ego's velocity over the last frame (its odometry: ``ego_translation`` of the previous sample
    of the scene, in the current ego frame), standing still on a scene's first sample. ``gt`` needs
    its `Timeline` and `EgoFutures` (for the ego yaw).

    It is the "ego status alone" check of open-loop planning (Zhai et al., "AD-MLP", 2023; Li et al.,
    "Is Ego Status All You Need", CVPR 2024): a learned planner should beat it."""
    timeline: Timeline = gt.require("timeline", "constant_velocity_plans")
    yaw = gt.require("ego_futures", "constant_velocity_plans").yaw
    pos = gt.ego_translation[:, :2]
    nxt = timeline.later(1)
    prev = np.full(len(nxt), -1)
    prev[nxt[nxt >= 0]] = np.flatnonzero(nxt >= 0)
    has = prev >= 0
    dt = np.where(has, (timeline.timestamp - timeline.timestamp[prev]) * 1e-6, 1.0)
    world = np.where(has[:, None], pos - pos[prev], 0.0) / np.maximum(dt, 1e-6)[:, None]
    c, s = np.cos(yaw), np.sin(yaw)
    vel = np.stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]], axis=1)
    steps = KEYFRAME_INTERVAL_S * np.arange(1, PLAN_STEPS + 1)
    plans = vel[:, None, :] * steps[None, :, None]
    return {"plans": {t: plans[i].tolist() for i, t in enumerate(gt.sample_tokens)}}


def evaluate_constant_velocity(gt_raw: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """`evaluate_planning` (subset "all") of `constant_velocity_plans` on a loaded gt.json."""
    gt = load_gt(gt_raw, need=("timeline", "ego_futures"))
    plans = load_plans(constant_velocity_plans(gt)["plans"], gt.sample_tokens)
    return evaluate_planning(gt, plans)
