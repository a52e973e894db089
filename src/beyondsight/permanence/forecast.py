"""Terminal-gap extrapolation: a learned forecasting prior with a kinematic fallback.

The paper extrapolates terminal gaps "using a pretrained trajectory forecasting prior" that
"predicts short-horizon future motion from the last observable history", and falls back to
"analytic kinematic propagation" for stationary or near-stationary actors and low-confidence
forecasts (supplementary, "Terminal gaps: extrapolation" and "Forecasting Model").

Our prior is deliberately small and NumPy-only (the permanence pipeline must not need torch, and
it must train in seconds on the training split's observable trajectories): per class group
(vehicle, cyclist, pedestrian), a ridge regression from the agent-frame history (up to 2 s: four
past positions and their validity), speed, longitudinal acceleration and yaw rate, plus their
products, to the 12 future positions at 2 Hz (6 s), expressed as a *residual over constant
velocity*; so a prior with no signal degrades to constant velocity, and what it learns is how
actors in the data deviate from it (braking, stopping at signals, pulling away, curving).
The features also carry the map context of the anchor (`map_context`: how near the next
intersection is along the direction of motion, whether the anchor is inside one, the angle to and
lateral offset of the road's reference line) with their products with speed and yaw rate: where
actors stop and turn is decided by the map, and a history alone cannot see it coming. Without a
map those features are neutral constants and the prior is the map-free one.
Its confidence is the chi-square tail probability of the Mahalanobis distance of the features from
the training distribution: a forecast far outside what the prior has seen is not trusted.

Static classes (cones, barriers) and actors slower than 0.5 m/s stay where they were last seen.
Kinematic fallback: CTRA with the estimated acceleration (speed clamped at zero) and a turn rate
that decays with a 2 s time constant.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ..core.classes import TOLERANCE_GROUP
from ..core.geometry import NDArrayFloat, wrap_angle
from . import map_context as MC
from .ctra import propagate
from .gaps import STATIONARY_SPEED, KinematicState

HISTORY = 4  # past keyframes (2 s)
HORIZON = 12  # future keyframes (6 s)
STEP_S = 0.5
LEARNED_GROUPS = ("vehicle", "cyclist", "pedestrian")
RIDGE_LAMBDA = 1.0
HUBER_DELTA_M = 1.0
MIN_CONFIDENCE = 1e-4
YAW_RATE_DECAY_S = 2.0
FORMAT_VERSION = 3
#: horizons (s) at which the features say how far constant velocity would carry past the intersection
PAST_TIMES_S = (2.0, 4.0, 6.0)

FEATURE_NAMES = (
    ["bias", "v", "a", "w", "v2", "va", "vw", "aw", "a2", "w2", "v_w2"]
    + [f"hx{k}" for k in range(1, HISTORY + 1)]
    + [f"hy{k}" for k in range(1, HISTORY + 1)]
    + [f"hm{k}" for k in range(1, HISTORY + 1)]
    + ["near", "v_near", "v2_near", "inside", "v_inside", "w_inside"]
    + ["sin_rel", "v_sin_rel", "lat", "lat_near", "v_lat_near"]
    + [f"past{int(t)}" for t in PAST_TIMES_S]
    + [f"lat_past{int(t)}" for t in PAST_TIMES_S]
)


def anchor_map_features(context: MC.MapContext | None, state: KinematicState) -> NDArrayFloat:
    """(N, len(map_context.CONTEXT_NAMES)) map features at each anchor, along its direction of motion."""
    motion = np.where(state.speed < 0, state.heading + np.pi, state.heading)
    return MC.context_features(context, state.x, state.y, motion)


def features(
    state: KinematicState,
    hist_xy: NDArrayFloat,
    hist_mask: np.ndarray,
    map_feats: NDArrayFloat | None = None,
) -> NDArrayFloat:
    """(N, F) features: kinematics at the anchor, the agent-frame history and the map context.

    ``hist_xy`` (N, HISTORY, 2) are the past positions k = 1..HISTORY keyframes back, in the agent
    frame (origin at the anchor, x along ``state.heading``); missing ones (mask False) are replaced
    by their constant-velocity back-extrapolation so that they carry no information.
    ``map_feats`` (N, 4) are `anchor_map_features` (None: no map, the neutral ones).
    """
    v, a, w = state.speed, state.accel, state.yaw_rate
    k = np.arange(1, HISTORY + 1)[None, :] * STEP_S
    hx = np.where(hist_mask, hist_xy[..., 0] + v[:, None] * k, 0.0)  # deviation from CV back in time
    hy = np.where(hist_mask, hist_xy[..., 1], 0.0)
    cols = [np.ones_like(v), v, a, w, v * v, v * a, v * w, a * w, a * a, w * w, v * w * w]
    if map_feats is None:
        map_feats = MC.neutral(len(v))
    dist, inside, sin_rel, lat = np.asarray(map_feats, dtype=np.float64).T
    near = MC.nearness(dist)
    mcols = [near, v * near, v * v * near, inside, v * inside, w * inside]
    mcols += [sin_rel, v * sin_rel, lat, lat * near, v * lat * near]
    # how far constant velocity would carry the actor past the next intersection's entry: what a
    # stop before it takes back (linearly), and where a turn in it starts bending the path (with
    # the lane, ``lat``, telling which way); zero where no intersection is ahead (or no map)
    ahead = dist < MC.DIST_CAP_M
    past = [
        np.where(ahead, np.clip(np.maximum(v, 0.0) * t - dist, 0.0, MC.DIST_CAP_M), 0.0) for t in PAST_TIMES_S
    ]
    mcols += past + [lat * p for p in past]
    return np.column_stack([*cols, hx, hy, hist_mask.astype(np.float64), *mcols])


def constant_velocity(state: KinematicState, t: NDArrayFloat) -> tuple[NDArrayFloat, NDArrayFloat]:
    """Constant-velocity positions (G, Q) at times t after each state (the baseline the prior beats)."""
    c, s = np.cos(state.heading), np.sin(state.heading)
    d = state.speed[:, None] * t
    return state.x[:, None] + c[:, None] * d, state.y[:, None] + s[:, None] * d


def _huber_ridge(z: NDArrayFloat, y: NDArrayFloat, reg: NDArrayFloat, iters: int = 6) -> NDArrayFloat:
    """Ridge regression of 2-D targets (N, 2) under a Huber loss on the residual norm (IRLS).

    Forecast errors are heavy-tailed (an actor that turns or stops where most go straight);
    squared loss lets those few pull every forecast, the Huber loss does not.
    """
    weights = np.ones(len(z))
    coef = np.zeros((z.shape[1], 2))
    for _ in range(iters):
        zw = z * weights[:, None]
        coef = np.linalg.solve(zw.T @ z + reg, zw.T @ y)
        r = np.hypot(*(y - z @ coef).T)
        weights = np.minimum(1.0, HUBER_DELTA_M / np.maximum(r, 1e-9))
    return coef


@dataclass
class GroupModel:
    """One class group's ridge model and feature statistics."""

    mean: NDArrayFloat
    std: NDArrayFloat
    weights: NDArrayFloat  # (F, HORIZON * 2), on standardised features
    cov_inv: NDArrayFloat  # (F', F') over the non-constant features (``active``)
    n_train: int
    active: np.ndarray  # (F,) bool: the features that vary in the training data (never the bias)


@dataclass
class ForecastPrior:
    """The learned prior: one `GroupModel` per learned group, and how it was trained."""

    groups: dict[str, GroupModel] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @classmethod
    def fit(
        cls, data: dict[str, tuple[NDArrayFloat, NDArrayFloat, np.ndarray]], meta: dict | None = None
    ) -> ForecastPrior:
        """Fit from per-group (X (N, F), Y (N, HORIZON, 2) residuals over CV, M (N, HORIZON) masks)."""
        prior = cls(meta=dict(meta or {}))
        for group, (x, y, m) in data.items():
            if len(x) < 2 * x.shape[1]:
                continue  # too little data: this group uses the kinematic fallback
            mean = x.mean(axis=0)
            std = x.std(axis=0)
            active = std > 1e-9
            active[0] = False
            std = np.where(active, std, 1.0)
            mean[0] = 0.0  # keep the bias column
            std[0] = 1.0
            z = (x - mean) / std
            w = np.zeros((x.shape[1], HORIZON * 2))
            reg = RIDGE_LAMBDA * np.eye(x.shape[1])
            reg[0, 0] = 0.0
            for k in range(HORIZON):
                rows = m[:, k]
                if rows.sum() < x.shape[1]:
                    continue
                w[:, 2 * k : 2 * k + 2] = _huber_ridge(z[rows], y[rows, k], reg)
            # confidence over the features that vary (e.g. not the map's without a map)
            zc = z[:, active]
            cov = np.atleast_2d(np.cov(zc, rowvar=False)) + 1e-6 * np.eye(zc.shape[1])
            prior.groups[group] = GroupModel(mean, std, w, np.linalg.inv(cov), len(x), active)
        return prior

    def predict(self, group: str, x: NDArrayFloat) -> tuple[NDArrayFloat, NDArrayFloat]:
        """Residuals over CV (N, HORIZON, 2) in the agent frame, and confidences (N,) in [0, 1]."""
        gm = self.groups.get(group)
        if gm is None:
            return np.zeros((len(x), HORIZON, 2)), np.zeros(len(x))
        z = (x - gm.mean) / gm.std
        res = (z @ gm.weights).reshape(len(x), HORIZON, 2)
        zc = z[:, gm.active]
        if not zc.shape[1]:
            return res, np.ones(len(x))
        d2 = np.einsum("ni,ij,nj->n", zc, gm.cov_inv, zc)
        return res, chi2.sf(d2, df=zc.shape[1])

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write atomically as .npz (arrays) with the training metadata as JSON inside."""
        arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(self.meta | {"format": FORMAT_VERSION}))}
        for g, gm in self.groups.items():
            for name in ("mean", "std", "weights", "cov_inv"):
                arrays[f"{g}.{name}"] = getattr(gm, name)
            arrays[f"{g}.n_train"] = np.array(gm.n_train)
            arrays[f"{g}.active"] = gm.active
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ForecastPrior:
        with np.load(path) as f:
            meta = json.loads(str(f["meta"]))
            groups = {}
            for g in LEARNED_GROUPS:
                if f"{g}.mean" in f:
                    groups[g] = GroupModel(
                        f[f"{g}.mean"],
                        f[f"{g}.std"],
                        f[f"{g}.weights"],
                        f[f"{g}.cov_inv"],
                        int(f[f"{g}.n_train"]),
                        f[f"{g}.active"].astype(bool),
                    )
        return cls(groups=groups, meta=meta)


def training_key(items: list[str]) -> str:
    """A stable key of the training data (e.g. the training annotation tokens) for the cache."""
    h = hashlib.sha1()
    for it in items:
        h.update(it.encode())
        h.update(b"\0")
    h.update(f"format={FORMAT_VERSION};lambda={RIDGE_LAMBDA};huber={HUBER_DELTA_M}".encode())
    h.update(";".join(FEATURE_NAMES).encode())  # a changed feature set never reuses a cached prior
    return h.hexdigest()


def to_agent_frame(
    state: KinematicState, px: NDArrayFloat, py: NDArrayFloat
) -> tuple[NDArrayFloat, NDArrayFloat]:
    """Global positions (N, K) into each anchor's frame (origin at the state, x along its heading)."""
    c, s = np.cos(state.heading)[:, None], np.sin(state.heading)[:, None]
    dx, dy = px - state.x[:, None], py - state.y[:, None]
    return c * dx + s * dy, -s * dx + c * dy


def from_agent_frame(
    state: KinematicState, ax: NDArrayFloat, ay: NDArrayFloat
) -> tuple[NDArrayFloat, NDArrayFloat]:
    c, s = np.cos(state.heading)[:, None], np.sin(state.heading)[:, None]
    return state.x[:, None] + c * ax - s * ay, state.y[:, None] + s * ax + c * ay


@dataclass
class Extrapolation:
    """Extrapolated states (N, Q) and the method used per actor."""

    x: NDArrayFloat
    y: NDArrayFloat
    yaw: NDArrayFloat
    method: np.ndarray  # (N,) str: "prior" | "kinematic" | "stationary"


def kinematic(state: KinematicState, t: NDArrayFloat) -> tuple[NDArrayFloat, NDArrayFloat, NDArrayFloat]:
    """The analytic fallback: CTRA with a decaying turn rate; (x, y, heading) at times t (N, Q)."""
    x, y, th, _ = propagate(state, t, damp_yaw_rate=1.0 / YAW_RATE_DECAY_S)
    return x, y, th


def extrapolate(
    prior: ForecastPrior | None,
    state: KinematicState,
    hist_xy: NDArrayFloat,
    hist_mask: np.ndarray,
    detection_names: list[str],
    steps: np.ndarray,
    times: NDArrayFloat,
    context: MC.MapContext | None = None,
) -> Extrapolation:
    """Extrapolate N actors from their last state to future keyframe ``steps`` (N, Q) at ``times`` (N, Q).

    ``steps`` are keyframe offsets 1..HORIZON (beyond HORIZON the kinematic model is used);
    ``context`` is the scene's map context (None: no map).
    """
    n = len(state.x)
    groups = np.array([TOLERANCE_GROUP.get(d, "static") for d in detection_names]) if n else np.zeros(0, str)
    kx, ky, kth = kinematic(state, times) if n else (np.zeros((0, times.shape[1])),) * 3
    x, y, th = kx.copy(), ky.copy(), kth.copy()
    method = np.full(n, "kinematic", dtype=object)
    stationary = (np.abs(state.speed) < STATIONARY_SPEED) | (groups == "static")
    x[stationary] = state.x[stationary, None]
    y[stationary] = state.y[stationary, None]
    th[stationary] = state.heading[stationary, None]
    method[stationary] = "stationary"
    if prior is not None and n:
        feats = features(state, hist_xy, hist_mask, anchor_map_features(context, state))
        cvx, cvy = constant_velocity(state, times)
        for g in LEARNED_GROUPS:
            idx = np.flatnonzero((groups == g) & ~stationary & state.known)
            if not len(idx):
                continue
            res, conf = prior.predict(g, feats[idx])
            ok = conf >= MIN_CONFIDENCE
            idx, res = idx[ok], res[ok]
            if not len(idx):
                continue
            st = np.clip(steps[idx], 1, HORIZON) - 1
            rx = np.take_along_axis(res[..., 0], st, axis=1)
            ry = np.take_along_axis(res[..., 1], st, axis=1)
            sub = state.take(idx)
            ax, ay = to_agent_frame(sub, cvx[idx], cvy[idx])
            gx, gy = from_agent_frame(sub, ax + rx, ay + ry)
            within = steps[idx] <= HORIZON
            x[idx] = np.where(within, gx, kx[idx])
            y[idx] = np.where(within, gy, ky[idx])
            # heading along the forecast: differences of consecutive positions, from the anchor
            px = np.concatenate([sub.x[:, None], x[idx]], axis=1)
            py = np.concatenate([sub.y[:, None], y[idx]], axis=1)
            dx, dy = np.diff(px, axis=1), np.diff(py, axis=1)
            moving = np.hypot(dx, dy) > STATIONARY_SPEED * STEP_S * 0.5
            hd = np.arctan2(dy, dx)
            reverse = sub.speed < 0
            hd = np.where(reverse[:, None], wrap_angle(hd + np.pi), hd)
            hd = np.where(moving, hd, np.nan)
            hd = _ffill(hd, sub.heading)
            th[idx] = hd
            method[idx] = "prior"
    yaw = state.yaw[:, None] + wrap_angle(th - state.heading[:, None])
    return Extrapolation(x=x, y=y, yaw=wrap_angle(yaw), method=method)


def _ffill(a: NDArrayFloat, first: NDArrayFloat) -> NDArrayFloat:
    """Forward-fill NaNs along axis 1, starting from ``first`` (N,)."""
    out = np.concatenate([first[:, None], a], axis=1)
    mask = np.isnan(out)
    idx = np.where(~mask, np.arange(out.shape[1])[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    return np.take_along_axis(out, idx, axis=1)[:, 1:]


def history(
    state_idx: np.ndarray, keyframes: np.ndarray, xy: NDArrayFloat, anchor: KinematicState
) -> tuple[NDArrayFloat, np.ndarray]:
    """Agent-frame history (N, HISTORY, 2) and mask of anchors ``state_idx`` of one track.

    A past state counts when it sits exactly k keyframes before the anchor (annotated, contiguous).
    """
    state_idx = np.asarray(state_idx, dtype=np.int64)
    keyframes = np.asarray(keyframes, dtype=np.int64)
    idx_of_kf = np.full(int(keyframes.max()) + 1 if len(keyframes) else 1, -1)
    idx_of_kf[keyframes] = np.arange(len(keyframes))
    want = keyframes[state_idx][:, None] - np.arange(1, HISTORY + 1)[None, :]
    found = np.where(want >= 0, idx_of_kf[np.clip(want, 0, None)], -1)
    # a history stops at its first missing keyframe
    mask = np.cumprod(found >= 0, axis=1).astype(bool)
    hist = np.where(mask[..., None], xy[np.clip(found, 0, None)], 0.0)
    hx, hy = to_agent_frame(anchor, hist[..., 0], hist[..., 1])
    return np.stack([hx, hy], -1), mask


def training_windows(
    keyframes: np.ndarray,
    t: NDArrayFloat,
    xy: NDArrayFloat,
    states: KinematicState,
    context: MC.MapContext | None = None,
) -> tuple[NDArrayFloat, NDArrayFloat, np.ndarray]:
    """Training examples of one track: every moving anchor (known velocity) with a future keyframe.

    ``xy`` and ``states`` are in the global frame of the scene's map ``context`` (None: no map).

    Returns features (N, F), targets (N, HORIZON, 2) = agent-frame future positions minus
    constant velocity, and their masks (N, HORIZON) (a future keyframe counts when annotated).
    """
    # the prior is only ever asked about moving actors: train it on those
    anchors = np.flatnonzero(states.known & (np.abs(states.speed) >= STATIONARY_SPEED))
    if not len(anchors):
        f = len(FEATURE_NAMES)
        return np.zeros((0, f)), np.zeros((0, HORIZON, 2)), np.zeros((0, HORIZON), dtype=bool)
    idx_of_kf = np.full(int(keyframes.max()) + HORIZON + 2, -1)
    idx_of_kf[keyframes] = np.arange(len(keyframes))
    fut_kf = keyframes[anchors, None] + np.arange(1, HORIZON + 1)[None, :]
    fut_idx = idx_of_kf[fut_kf]
    mask = fut_idx >= 0
    has_future = mask.any(axis=1)
    anchors, fut_idx, mask = anchors[has_future], fut_idx[has_future], mask[has_future]
    anchor = states.take(anchors)
    safe = np.where(mask, fut_idx, 0)
    ax, ay = to_agent_frame(anchor, xy[safe, 0], xy[safe, 1])
    dt = t[safe] - t[anchors][:, None]
    target = np.stack([ax - anchor.speed[:, None] * dt, ay], -1)
    hist, hmask = history(anchors, keyframes, xy, anchor)
    feats = features(anchor, hist, hmask, anchor_map_features(context, anchor))
    return feats, np.where(mask[..., None], target, 0.0), mask
