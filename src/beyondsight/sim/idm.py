"""Car-following dynamics: the Intelligent Driver Model (Treiber et al. 2000) along each actor's path.

::

    a = a_max * (1 - (v / v0)^4 - (s*(v, dv) / gap)^2),   s* = s0 + v T + v dv / (2 sqrt(a_max b))

where the leader is the nearest obstacle ahead: another road user in the actor's corridor, or a
virtual stopped car at the stop line of a red signal. Pedestrians only obey signals. All actors are
stepped at once as arrays.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat
from . import world as W
from .actors import KIND_PEDESTRIAN, KIND_VEHICLE, Actors
from .paths import PathSet

#: how far ahead (m) a vehicle looks for a leader.
LEADER_LOOKAHEAD_M: Final[float] = 60.0
#: lateral slack (m) added to the two half-widths: a road user this close to the path is ahead.
CORRIDOR_MARGIN_M: Final[float] = 0.5
#: a vehicle whose heading differs by more than this (cosine) is oncoming and not followed.
ONCOMING_COS: Final[float] = -0.2
#: deceleration (m/s^2) a vehicle can brake with for a red light; closer than its stopping
#: distance it drives on.
SIGNAL_BRAKE_DECEL: Final[float] = 6.0
#: a stop line counts as ahead while the actor's front is less than this (m) past it.
STOP_LINE_SLACK_M: Final[float] = 0.5
#: where the virtual stopped car of a red signal stands (m) past the stop line: vehicles, pedestrians.
STOP_GAP_VEHICLE_M: Final[float] = 0.5
STOP_GAP_PEDESTRIAN_M: Final[float] = 0.1
#: the hardest braking (m/s^2, negative) of the model.
MAX_DECEL: Final[float] = -8.0
#: floors (m, m/s) of the gap and the desired speed in the IDM's ratios.
MIN_GAP_M: Final[float] = 0.1
MIN_DESIRED_SPEED: Final[float] = 0.1
#: an actor this close (m) to the end of its path has left the scene.
PATH_END_M: Final[float] = 0.05


def _leader_gap(a: Actors, town: W.Town, paths: PathSet, t: float) -> tuple[NDArrayFloat, NDArrayFloat]:
    """Gap to and speed of the nearest obstacle ahead of every actor (inf gap when none)."""
    n = a.n
    gap = np.full(n, np.inf)
    v_lead = np.zeros(n)
    moving = (a.path >= 0) & a.in_scene
    is_vehicle = a.kind == KIND_VEHICLE
    half_l = a.size[:, 1] / 2
    # leaders: moving vehicles (and the ego), and pedestrians while they are on the carriageway;
    # parked cars and sidewalk users are off the lanes and would only stall a turning car
    ped = np.flatnonzero((a.kind == KIND_PEDESTRIAN) & a.in_scene)
    on_road = ped[town.on_drivable(a.xy[ped], margin=-W.PARKING_WIDTH)] if len(ped) else ped
    fol = np.flatnonzero(moving & is_vehicle)
    cand = np.concatenate([fol, on_road])
    if len(fol) and len(cand):
        c, s = np.cos(a.yaw[fol]), np.sin(a.yaw[fol])
        d = a.xy[None, cand, :] - a.xy[fol, None, :]
        dx = c[:, None] * d[..., 0] + s[:, None] * d[..., 1]
        dy = -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]
        cos_rel = np.cos(a.yaw[None, cand] - a.yaw[fol, None])
        corridor = np.abs(dy) < a.size[fol, 0:1] / 2 + a.size[None, cand, 0] / 2 + CORRIDOR_MARGIN_M
        # vehicles do not follow oncoming vehicles (other lanes, or turning across their path)
        not_oncoming = ~is_vehicle[None, cand] | (cos_rel > ONCOMING_COS)
        relevant = (
            (dx > 0) & (dx < LEADER_LOOKAHEAD_M) & corridor & not_oncoming & (fol[:, None] != cand[None, :])
        )
        g = np.where(relevant, dx - half_l[fol, None] - half_l[None, cand], np.inf)
        k = np.argmin(g, axis=1)
        rows = np.arange(len(fol))
        gap[fol] = g[rows, k]
        v_lead[fol] = np.where(np.isfinite(gap[fol]), a.v[cand[k]] * np.clip(cos_rel[rows, k], 0.0, 1.0), 0.0)
    # signals: a red light ahead is a stopped leader at the stop line, unless too close to stop
    p = np.where(a.path >= 0, a.path, 0)
    front = a.s + np.where(is_vehicle, half_l, 0.0)
    st = paths.stops_s[p]
    nxt = np.argmax(st > front[:, None] - STOP_LINE_SLACK_M, axis=1)
    rows = np.arange(n)
    s_stop = st[rows, nxt]
    red = ~town.lights.is_green(paths.stops_node[p, nxt], paths.stops_axis[p, nxt], t)
    dist = s_stop - front
    can_stop = dist > a.v**2 / (2 * SIGNAL_BRAKE_DECEL)
    use = moving & np.isfinite(s_stop) & red & can_stop & (dist > -STOP_LINE_SLACK_M)
    stop_gap = np.where(
        use, np.maximum(dist, 0.0) + np.where(is_vehicle, STOP_GAP_VEHICLE_M, STOP_GAP_PEDESTRIAN_M), np.inf
    )
    closer = stop_gap < gap
    gap = np.where(closer, stop_gap, gap)
    v_lead = np.where(closer, 0.0, v_lead)
    return gap, v_lead


def step(a: Actors, town: W.Town, paths: PathSet, t: float, dt: float) -> None:
    """Advance all actors by dt (IDM longitudinal control along their paths), in place."""
    gap, v_lead = _leader_gap(a, town, paths, t)
    moving = (a.path >= 0) & a.in_scene
    dv = a.v - v_lead
    s_star = a.s0 + np.maximum(0.0, a.v * a.headway + a.v * dv / (2 * np.sqrt(a.a_max * a.b)))
    with np.errstate(divide="ignore", invalid="ignore"):
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, MIN_GAP_M)) ** 2, 0.0)
    free = (a.v / np.maximum(a.v0, MIN_DESIRED_SPEED)) ** 4
    acc = a.a_max * (1 - free - inter)
    acc = np.clip(acc, MAX_DECEL, a.a_max)
    acc = np.where(a.v0 <= 0.0, 0.0, acc)
    v_new = np.maximum(a.v + acc * dt, 0.0)
    acc = np.where(moving, (v_new - a.v) / dt, 0.0)
    a.s = np.where(moving, a.s + 0.5 * (a.v + v_new) * dt, a.s)
    a.v = np.where(moving, v_new, a.v)
    a.accel = acc
    idx = np.flatnonzero(a.path >= 0)
    if len(idx):
        xy, yaw = paths.pose(a.path[idx], a.s[idx])
        a.xy[idx] = xy
        a.yaw[idx] = yaw
        left = a.s[idx] >= paths.length[a.path[idx]] - PATH_END_M
        a.in_scene[idx[left]] = False
        a.v[idx[left]] = 0.0
