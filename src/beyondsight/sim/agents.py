"""Actors of the simulator: the ego, traffic, cyclists, pedestrians and static objects.

Every moving actor follows a dense polyline *path* (lanes with circular-arc turns for vehicles,
sidewalks and crosswalks for pedestrians) with a longitudinal state (s, v). Acceleration comes from
the Intelligent Driver Model (Treiber et al. 2000)::

    a = a_max * (1 - (v / v0)^4 - (s*(v, dv) / gap)^2),   s* = s0 + v T + v dv / (2 sqrt(a_max b))

where the leader is the nearest obstacle ahead: another road user in the actor's corridor, or a
virtual stopped car at the stop line of a red signal. Pedestrians only obey signals (and cross
mid-block now and then, behind parked cars: the classic occlusion). All actors are stepped at once
as arrays; the only Python loops are over the few paths at construction time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.geometry import NDArrayFloat, wrap_angle
from . import world as W

#: mean (w, l, h) per nuScenes category, from the nuScenes statistics.
MEAN_SIZE: dict[str, tuple[float, float, float]] = {
    "vehicle.car": (1.95, 4.61, 1.70),
    "vehicle.truck": (2.32, 6.23, 2.40),
    "vehicle.bus.rigid": (2.98, 11.1, 3.75),
    "vehicle.trailer": (2.90, 12.3, 3.90),
    "vehicle.construction": (2.80, 6.40, 3.20),
    "vehicle.motorcycle": (0.75, 2.04, 1.50),
    "vehicle.bicycle": (0.59, 1.78, 1.30),
    "human.pedestrian.adult": (0.67, 0.73, 1.77),
    "movable_object.trafficcone": (0.46, 0.45, 0.80),
    "movable_object.barrier": (2.22, 0.62, 1.08),
}

#: how strongly a category returns radar energy (probability scale of a radar hit).
REFLECTIVITY: dict[str, float] = {
    "vehicle.car": 0.7,
    "vehicle.truck": 0.9,
    "vehicle.bus.rigid": 0.9,
    "vehicle.trailer": 0.9,
    "vehicle.construction": 0.9,
    "vehicle.motorcycle": 0.4,
    "vehicle.bicycle": 0.2,
    "human.pedestrian.adult": 0.1,
    "movable_object.trafficcone": 0.1,
    "movable_object.barrier": 0.3,
}

#: direction unit vectors: 0 +x, 1 +y, 2 -x, 3 -y (counter-clockwise order: left turn = +1).
DIRS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])

KIND_STATIC, KIND_VEHICLE, KIND_PEDESTRIAN = 0, 1, 2


@dataclass
class Path:
    """A dense polyline with arclength and the stop points (signals) along it."""

    xy: NDArrayFloat  # (K, 2)
    stops_s: NDArrayFloat  # (S,) arclength of each stop line
    stops_node: np.ndarray  # (S,) intersection index
    stops_axis: np.ndarray  # (S,) 0: moving along x, 1: along y

    @property
    def s(self) -> NDArrayFloat:
        return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.xy, axis=0).T))])


def _lane_point(town: W.Town, road_coord: float, d: int, offset: float, along: float) -> NDArrayFloat:
    """A point on the lane of direction d at lateral ``offset`` (right of the road centre line)."""
    if d in (0, 2):  # along x, road at y = road_coord; right of +x is -y
        return np.array([along, road_coord - offset if d == 0 else road_coord + offset])
    return np.array([road_coord + offset if d == 1 else road_coord - offset, along])


def _arc(
    p0: NDArrayFloat, d_in: np.ndarray, d_out: np.ndarray, corner: NDArrayFloat, radius: float
) -> NDArrayFloat:
    """Quarter circle tangent to the incoming and outgoing lane lines meeting at ``corner``."""
    t1 = corner - radius * d_in
    center = t1 + radius * d_out
    a0 = np.arctan2(t1[1] - center[1], t1[0] - center[0])
    t2 = corner + radius * d_out
    a1 = np.arctan2(t2[1] - center[1], t2[0] - center[0])
    da = wrap_angle(a1 - a0)
    n = max(int(abs(da) * radius / 0.5), 4)
    ang = a0 + da * np.linspace(0, 1, n + 1)
    return np.stack([center[0] + radius * np.cos(ang), center[1] + radius * np.sin(ang)], -1)


def _node_xy(town: W.Town, i: int, j: int) -> NDArrayFloat:
    return np.array([town.xs[i], town.ys[j]])


def _step_node(i: int, j: int, d: int) -> tuple[int, int]:
    di, dj = DIRS[d].astype(int)
    return i + di, j + dj


def vehicle_path(
    town: W.Town,
    rng: np.random.Generator,
    i: int,
    j: int,
    d: int,
    lane: int,
    start_frac: float,
    min_length: float,
    stay_inside: bool = False,
) -> Path:
    """A lane-following route from the segment leaving node (i, j) in direction d.

    At each intersection the route goes straight (60 %), left or right; right turns are taken from
    the outer lane, left turns from the inner one, with a lane change mid-block when needed. A route
    that reaches the edge of the grid leaves the town (the actor's path ends there).
    """
    n_x, n_y = len(town.xs), len(town.ys)
    pts: list[NDArrayFloat] = []
    stops: list[tuple[float, int, int]] = []
    length = 0.0
    # start point: start_frac along the segment from node (i, j)
    ni, nj = _step_node(i, j, d)
    road = town.ys[j] if d in (0, 2) else town.xs[i]
    axis_idx = 0 if d in (0, 2) else 1
    a_start = _node_xy(town, i, j)[axis_idx]
    if 0 <= ni < n_x and 0 <= nj < n_y:
        a_end = _node_xy(town, ni, nj)[axis_idx]
    else:
        a_end = a_start + DIRS[d][axis_idx] * 90.0
    seg_from = a_start + (a_end - a_start) * start_frac
    cur_lane = lane
    cur_i, cur_j, cur_d = i, j, d
    while True:
        ni, nj = _step_node(cur_i, cur_j, cur_d)
        inside = 0 <= ni < n_x and 0 <= nj < n_y
        sign = DIRS[cur_d][axis_idx]
        if not inside:  # drive off the grid and leave the town
            a_exit = seg_from + sign * 80.0
            a = np.linspace(seg_from, a_exit, 81)
            seg = np.array([_lane_point(town, road, cur_d, W.LANE_OFFSETS[cur_lane], x) for x in a])
            pts.append(seg)
            break
        node_a = _node_xy(town, ni, nj)[axis_idx]
        turn = rng.choice([0, 1, -1], p=[0.6, 0.2, 0.2])  # straight, left, right
        new_d = (cur_d + turn) % 4
        ti, tj = _step_node(ni, nj, new_d)
        if stay_inside:  # the ego keeps to the grid so that its route outlasts the scene
            options = [
                tr for tr in (0, 1, -1)
                if 0 <= _step_node(ni, nj, (cur_d + tr) % 4)[0] < n_x
                and 0 <= _step_node(ni, nj, (cur_d + tr) % 4)[1] < n_y
            ]  # fmt: skip
            if turn not in options:
                turn = options[int(rng.integers(0, len(options)))]
                new_d = (cur_d + turn) % 4
        elif not (0 <= ti < n_x and 0 <= tj < n_y) and turn != 0 and rng.random() < 0.7:
            turn, new_d = 0, cur_d  # rarely turn off the grid sideways
        want_lane = cur_lane if turn == 0 else (0 if turn == 1 else 1)
        radius = 7.0 if turn == -1 else 11.0
        # straight part up to the turn start (or through the node when straight)
        o_in = W.LANE_OFFSETS
        if turn == 0:
            seg_to = node_a  # continue through the node
        else:
            # corner of the incoming and outgoing lane lines, measured along the incoming axis
            out_road_offset = W.LANE_OFFSETS[want_lane]
            # the outgoing lane's line crosses the incoming axis at node +/- offset
            corner_along = node_a + (-sign if turn == -1 else sign) * 0.0
            # exact corner: outgoing lane line position along incoming axis
            out_d = new_d
            out_pt = _lane_point(
                town, town.ys[nj] if out_d in (0, 2) else town.xs[ni], out_d, out_road_offset, 0.0
            )
            corner_along = out_pt[axis_idx]
            seg_to = corner_along - sign * radius
        a_vals = np.arange(seg_from, seg_to, sign * 1.0)
        if len(a_vals) == 0 or abs(a_vals[-1] - seg_to) > 1e-9:
            a_vals = np.append(a_vals, seg_to)
        # lateral offset: lane change in the middle of the block when needed
        frac = (a_vals - seg_from) / (seg_to - seg_from + 1e-9)
        blend = np.clip((frac - 0.3) / 0.4, 0.0, 1.0)
        blend = blend * blend * (3 - 2 * blend)
        offs = o_in[cur_lane] + (o_in[want_lane] - o_in[cur_lane]) * blend
        seg = np.array([_lane_point(town, road, cur_d, o, x) for o, x in zip(offs, a_vals, strict=True)])
        if pts:
            length += float(np.hypot(*(seg[0] - pts[-1][-1])))
        seg_len = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(seg, axis=0).T))])
        stop_a = node_a - sign * W.STOP_LINE_OFFSET
        if (stop_a - seg_from) * sign > 0:
            k = np.searchsorted(np.abs(a_vals - seg_from), abs(stop_a - seg_from))
            stops.append((length + seg_len[min(k, len(seg_len) - 1)], town.node_index(ni, nj), axis_idx))
        pts.append(seg)
        length += seg_len[-1]
        cur_lane = want_lane
        if turn != 0:
            corner = np.zeros(2)
            corner[axis_idx] = corner_along
            corner[1 - axis_idx] = seg[-1][1 - axis_idx]
            arc = _arc(seg[-1], DIRS[cur_d], DIRS[new_d], corner, radius)
            length += float(np.sum(np.hypot(*np.diff(arc, axis=0).T)))
            pts.append(arc[1:])
            cur_d = new_d
            axis_idx = 0 if cur_d in (0, 2) else 1
            road = town.ys[nj] if cur_d in (0, 2) else town.xs[ni]
            seg_from = arc[-1][axis_idx]
        else:
            seg_from = node_a
        cur_i, cur_j = ni, nj
        if length > min_length:
            # finish on the current segment
            a_end = seg_from + DIRS[cur_d][axis_idx] * 40.0
            a = np.linspace(seg_from, a_end, 41)[1:]
            seg = np.array([_lane_point(town, road, cur_d, W.LANE_OFFSETS[cur_lane], x) for x in a])
            pts.append(seg)
            break
    xy = np.concatenate(pts)
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
    xy = xy[keep]
    st = np.array(stops, dtype=np.float64).reshape(-1, 3)
    return Path(xy=xy, stops_s=st[:, 0], stops_node=st[:, 1].astype(int), stops_axis=st[:, 2].astype(int))


def pedestrian_path(town: W.Town, rng: np.random.Generator, min_length: float) -> Path:
    """A walk along sidewalk lines, crossing at crosswalks (waiting for the signal) or mid-block."""
    n_x, n_y = len(town.xs), len(town.ys)
    along_x = rng.random() < 0.5
    side = rng.choice([-1.0, 1.0])
    d = int(rng.choice([0, 2])) if along_x else int(rng.choice([1, 3]))
    if along_x:
        j = int(rng.integers(0, n_y))
        y = town.ys[j] + side * W.SIDEWALK_CENTER
        x = rng.uniform(town.xs[0] - 20, town.xs[-1] + 20)
    else:
        i = int(rng.integers(0, n_x))
        x = town.xs[i] + side * W.SIDEWALK_CENTER
        y = rng.uniform(town.ys[0] - 20, town.ys[-1] + 20)
    pts = [np.array([x, y])]
    stops: list[tuple[float, int, int]] = []
    length = 0.0
    mid_block_cross = rng.random() < 0.15
    while length < min_length:
        p = pts[-1]
        axis_idx = 0 if d in (0, 2) else 1
        sign = DIRS[d][axis_idx]
        if mid_block_cross and length > 3.0:
            # step off the curb between parked cars and cross the road perpendicular to the walk
            other = 1 - axis_idx
            roads = town.ys if axis_idx == 0 else town.xs
            r = roads[np.argmin(np.abs(roads - p[other]))]
            target = 2 * r - p[other]
            q = p.copy()
            q[other] = target
            pts.append(q)
            length += abs(target - p[other])
            mid_block_cross = False
            continue
        # next crossing road ahead along the walk
        crossing = town.xs if axis_idx == 0 else town.ys
        ahead = crossing[(crossing - p[axis_idx]) * sign > W.CURB_OFFSET + 0.5]
        if len(ahead) == 0:
            q = p.copy()
            q[axis_idx] += sign * 60.0
            pts.append(q)
            break
        c = ahead[np.argmin(np.abs(ahead - p[axis_idx]))]
        curb = c - sign * (W.CURB_OFFSET + 0.5)
        q = p.copy()
        q[axis_idx] = curb
        length += abs(curb - p[axis_idx])
        pts.append(q)
        if rng.random() < 0.5:  # cross on the crosswalk, with the parallel traffic's green
            ii = int(np.argmin(np.abs(town.xs - (c if axis_idx == 0 else p[0]))))
            jj = int(np.argmin(np.abs(town.ys - (p[1] if axis_idx == 0 else c))))
            stops.append((length, town.node_index(ii, jj), axis_idx))
            q2 = q.copy()
            q2[axis_idx] = c + sign * (W.CURB_OFFSET + 0.5)
            length += 2 * (W.CURB_OFFSET + 0.5)
            pts.append(q2)
        else:  # turn the corner onto the perpendicular sidewalk
            other = 1 - axis_idx
            roads = town.ys if axis_idx == 0 else town.xs
            r = roads[np.argmin(np.abs(roads - p[other]))]
            away = np.sign(p[other] - r) or 1.0
            corner = q.copy()
            corner[axis_idx] = c - sign * W.SIDEWALK_CENTER
            length += abs(corner[axis_idx] - q[axis_idx])
            pts.append(corner)
            d = (1 if away > 0 else 3) if axis_idx == 0 else (0 if away > 0 else 2)
    # densify to 0.5 m
    poly = np.array(pts)
    seg = np.hypot(*np.diff(poly, axis=0).T)
    dense = [poly[:1]]
    for k in range(len(seg)):
        n = max(int(np.ceil(seg[k] / 0.5)), 1)
        t = np.linspace(0, 1, n + 1)[1:, None]
        dense.append(poly[k] + t * (poly[k + 1] - poly[k]))
    xy = np.concatenate(dense)
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
    st = np.array(stops, dtype=np.float64).reshape(-1, 3)
    return Path(
        xy=xy[keep], stops_s=st[:, 0], stops_node=st[:, 1].astype(int), stops_axis=st[:, 2].astype(int)
    )


@dataclass
class PathSet:
    """All paths concatenated, so positions of every actor come from one ``np.interp`` call."""

    xy: NDArrayFloat  # (K, 2)
    s_global: NDArrayFloat  # (K,) arclength with per-path offsets and gaps
    offset: NDArrayFloat  # (P,)
    length: NDArrayFloat  # (P,)
    stops_s: NDArrayFloat  # (P, S) padded with inf
    stops_node: np.ndarray  # (P, S)
    stops_axis: np.ndarray  # (P, S)

    @classmethod
    def build(cls, paths: list[Path]) -> PathSet:
        offsets, xy, sg, lengths = [], [], [], []
        base = 0.0
        for p in paths:
            s = p.s
            offsets.append(base)
            xy.append(p.xy)
            sg.append(s + base)
            lengths.append(s[-1])
            base += s[-1] + 1000.0
        n_stop = max([len(p.stops_s) for p in paths] + [1])
        ss = np.full((len(paths), n_stop), np.inf)
        sn = np.zeros((len(paths), n_stop), dtype=int)
        sa = np.zeros((len(paths), n_stop), dtype=int)
        for k, p in enumerate(paths):
            ss[k, : len(p.stops_s)] = p.stops_s
            sn[k, : len(p.stops_s)] = p.stops_node
            sa[k, : len(p.stops_s)] = p.stops_axis
        return cls(
            xy=np.concatenate(xy),
            s_global=np.concatenate(sg),
            offset=np.array(offsets),
            length=np.array(lengths),
            stops_s=ss,
            stops_node=sn,
            stops_axis=sa,
        )

    def pose(self, path: np.ndarray, s: NDArrayFloat) -> tuple[NDArrayFloat, NDArrayFloat]:
        """(N, 2) positions and (N,) headings at arclength s along the given paths."""
        s = np.clip(s, 0.0, self.length[path])
        g = s + self.offset[path]
        x = np.interp(g, self.s_global, self.xy[:, 0])
        y = np.interp(g, self.s_global, self.xy[:, 1])
        ga = np.clip(s - 0.6, 0.0, self.length[path]) + self.offset[path]
        gb = np.clip(s + 0.6, 0.0, self.length[path]) + self.offset[path]
        dx = np.interp(gb, self.s_global, self.xy[:, 0]) - np.interp(ga, self.s_global, self.xy[:, 0])
        dy = np.interp(gb, self.s_global, self.xy[:, 1]) - np.interp(ga, self.s_global, self.xy[:, 1])
        return np.stack([x, y], -1), np.arctan2(dy, dx)


@dataclass
class Actors:
    """Struct-of-arrays state of all actors of a scene. Row 0 is the ego (never annotated)."""

    category: list[str]
    size: NDArrayFloat  # (N, 3) w, l, h
    kind: np.ndarray  # (N,) KIND_*
    parked: np.ndarray  # (N,) bool: a vehicle that never moves (attribute vehicle.parked)
    path: np.ndarray  # (N,) path index, -1 for static actors
    s: NDArrayFloat
    v: NDArrayFloat
    v0: NDArrayFloat  # desired speed
    a_max: NDArrayFloat
    b: NDArrayFloat
    headway: NDArrayFloat
    s0: NDArrayFloat
    xy: NDArrayFloat  # (N, 2) current position
    yaw: NDArrayFloat  # (N,)
    accel: NDArrayFloat  # (N,)
    in_scene: np.ndarray  # (N,) bool

    @property
    def n(self) -> int:
        return len(self.category)

    @property
    def velocity(self) -> NDArrayFloat:
        return self.v[:, None] * np.stack([np.cos(self.yaw), np.sin(self.yaw)], -1)

    def boxes(self) -> NDArrayFloat:
        """(N, 7) boxes standing on the ground."""
        return np.column_stack([self.xy, self.size[:, 2] / 2, self.size, self.yaw])


def _idm_leader_gap(a: Actors, town: W.Town, paths: PathSet, t: float) -> tuple[NDArrayFloat, NDArrayFloat]:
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
        corridor = np.abs(dy) < a.size[fol, 0:1] / 2 + a.size[None, cand, 0] / 2 + 0.5
        # vehicles do not follow oncoming vehicles (other lanes, or turning across their path)
        not_oncoming = ~is_vehicle[None, cand] | (cos_rel > -0.2)
        relevant = (dx > 0) & (dx < 60.0) & corridor & not_oncoming & (fol[:, None] != cand[None, :])
        g = np.where(relevant, dx - half_l[fol, None] - half_l[None, cand], np.inf)
        k = np.argmin(g, axis=1)
        rows = np.arange(len(fol))
        gap[fol] = g[rows, k]
        v_lead[fol] = np.where(np.isfinite(gap[fol]), a.v[cand[k]] * np.clip(cos_rel[rows, k], 0.0, 1.0), 0.0)
    # signals: a red light ahead is a stopped leader at the stop line, unless too close to stop
    p = np.where(a.path >= 0, a.path, 0)
    front = a.s + np.where(is_vehicle, half_l, 0.0)
    st = paths.stops_s[p]
    nxt = np.argmax(st > front[:, None] - 0.5, axis=1)
    rows = np.arange(n)
    s_stop = st[rows, nxt]
    red = ~town.lights.is_green(paths.stops_node[p, nxt], paths.stops_axis[p, nxt], t)
    dist = s_stop - front
    can_stop = dist > a.v**2 / (2 * 6.0)
    use = moving & np.isfinite(s_stop) & red & can_stop & (dist > -0.5)
    stop_gap = np.where(use, np.maximum(dist, 0.0) + np.where(is_vehicle, 0.5, 0.1), np.inf)
    closer = stop_gap < gap
    gap = np.where(closer, stop_gap, gap)
    v_lead = np.where(closer, 0.0, v_lead)
    return gap, v_lead


def step(a: Actors, town: W.Town, paths: PathSet, t: float, dt: float) -> None:
    """Advance all actors by dt (IDM longitudinal control along their paths), in place."""
    gap, v_lead = _idm_leader_gap(a, town, paths, t)
    moving = (a.path >= 0) & a.in_scene
    dv = a.v - v_lead
    s_star = a.s0 + np.maximum(0.0, a.v * a.headway + a.v * dv / (2 * np.sqrt(a.a_max * a.b)))
    with np.errstate(divide="ignore", invalid="ignore"):
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    free = (a.v / np.maximum(a.v0, 0.1)) ** 4
    acc = a.a_max * (1 - free - inter)
    acc = np.clip(acc, -8.0, a.a_max)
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
        left = a.s[idx] >= paths.length[a.path[idx]] - 0.05
        a.in_scene[idx[left]] = False
        a.v[idx[left]] = 0.0


@dataclass(frozen=True)
class TrafficConfig:
    """How busy a town is. Counts are for the whole town; about a third is within sensor range."""

    n_vehicles: int = 140
    n_pedestrians: int = 220
    standing_fraction: float = 0.25
    parking_occupancy: tuple[float, float] = (0.25, 0.7)
    work_zone_prob: float = 0.6
    n_parked_bicycles: int = 12


_MOVING_MIX = {
    "vehicle.car": 0.76,
    "vehicle.truck": 0.08,
    "vehicle.bus.rigid": 0.04,
    "vehicle.construction": 0.01,
    "vehicle.motorcycle": 0.04,
    "vehicle.bicycle": 0.07,
}
_DESIRED_SPEED = {
    "vehicle.car": (8.0, 14.0),
    "vehicle.truck": (7.0, 11.0),
    "vehicle.bus.rigid": (6.0, 10.0),
    "vehicle.construction": (3.0, 6.0),
    "vehicle.motorcycle": (9.0, 15.0),
    "vehicle.bicycle": (3.5, 6.0),
}
_PARKED_MIX = {
    "vehicle.car": 0.9,
    "vehicle.truck": 0.06,
    "vehicle.trailer": 0.025,
    "vehicle.construction": 0.015,
}


def _size(category: str, rng: np.random.Generator) -> list[float]:
    mean = MEAN_SIZE[category]
    f = rng.normal(1.0, 0.05, 3).clip(0.85, 1.15)
    return [mean[0] * f[0], mean[1] * f[1], mean[2] * f[2]]


class _Builder:
    """Collects actor rows and paths, then freezes them into `Actors` and a `PathSet`."""

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.paths: list[Path] = []

    def add_moving(
        self, category: str, size: list[float], path: Path, kind: int, v0: float, v: float
    ) -> None:
        self.paths.append(path)
        self.rows.append(
            dict(category=category, size=size, kind=kind, parked=False, path=len(self.paths) - 1, v0=v0, v=v)
        )

    def add_static(
        self, category: str, size: list[float], xy: tuple[float, float], yaw: float, parked: bool
    ) -> None:
        self.rows.append(
            dict(
                category=category,
                size=size,
                kind=KIND_STATIC,
                parked=parked,
                path=-1,
                v0=0.0,
                v=0.0,
                xy=xy,
                yaw=yaw,
            )
        )

    def freeze(self, rng: np.random.Generator) -> tuple[Actors, PathSet]:
        n = len(self.rows)
        kind = np.array([r["kind"] for r in self.rows])
        veh = kind == KIND_VEHICLE
        a = Actors(
            category=[r["category"] for r in self.rows],
            size=np.array([r["size"] for r in self.rows], dtype=np.float64),
            kind=kind,
            parked=np.array([r["parked"] for r in self.rows]),
            path=np.array([r["path"] for r in self.rows]),
            s=np.zeros(n),
            v=np.array([r["v"] for r in self.rows], dtype=np.float64),
            v0=np.array([r["v0"] for r in self.rows], dtype=np.float64),
            a_max=np.where(veh, rng.uniform(1.0, 2.0, n), 1.0),
            b=np.where(veh, rng.uniform(1.5, 2.5, n), 1.5),
            headway=np.where(veh, rng.uniform(1.0, 1.8, n), 0.5),
            s0=np.where(veh, rng.uniform(1.5, 3.0, n), 0.3),
            xy=np.array([r.get("xy", (0.0, 0.0)) for r in self.rows], dtype=np.float64),
            yaw=np.array([r.get("yaw", 0.0) for r in self.rows], dtype=np.float64),
            accel=np.zeros(n),
            in_scene=np.ones(n, dtype=bool),
        )
        paths = PathSet.build(self.paths)
        idx = np.flatnonzero(a.path >= 0)
        a.xy[idx], a.yaw[idx] = paths.pose(a.path[idx], a.s[idx])
        return a, paths


def populate(
    town: W.Town, rng: np.random.Generator, cfg: TrafficConfig = TrafficConfig()
) -> tuple[Actors, PathSet]:
    """The ego (row 0) and the town's traffic, pedestrians, parked and static objects."""
    b = _Builder()
    n_x, n_y = len(town.xs), len(town.ys)
    starts: list[NDArrayFloat] = []

    # the ego: a long route starting near the centre of the town
    ego_path = vehicle_path(
        town, rng, n_x // 2 - 1 + int(rng.integers(0, 2)), n_y // 2 - 1 + int(rng.integers(0, 2)),
        int(rng.integers(0, 4)), int(rng.integers(0, 2)), 0.35, 340.0, stay_inside=True,
    )  # fmt: skip
    v0 = rng.uniform(8.0, 11.0)
    b.add_moving("vehicle.car", [1.85, 4.084, 1.56], ego_path, KIND_VEHICLE, v0, 0.8 * v0)
    starts.append(ego_path.xy[0])

    cats = list(_MOVING_MIX)
    probs = np.array(list(_MOVING_MIX.values()))
    tries = 0
    while len(b.rows) < 1 + cfg.n_vehicles and tries < 20 * cfg.n_vehicles:
        tries += 1
        cat = cats[rng.choice(len(cats), p=probs / probs.sum())]
        lane = 1 if cat == "vehicle.bicycle" else int(rng.integers(0, 2))
        i, j, d = int(rng.integers(0, n_x)), int(rng.integers(0, n_y)), int(rng.integers(0, 4))
        path = vehicle_path(town, rng, i, j, d, lane, rng.uniform(0.05, 0.9), 320.0)
        p0 = path.xy[0]
        if min(np.hypot(*(p0 - q)) for q in starts) < 10.0:
            continue
        starts.append(p0)
        lo, hi = _DESIRED_SPEED[cat]
        v0 = rng.uniform(lo, hi)
        b.add_moving(cat, _size(cat, rng), path, KIND_VEHICLE, v0, v0 * rng.uniform(0.4, 1.0))

    for _ in range(cfg.n_pedestrians):
        path = pedestrian_path(town, rng, 40.0)
        standing = rng.random() < cfg.standing_fraction
        v0 = 0.0 if standing else rng.uniform(1.0, 1.6)
        b.add_moving(
            "human.pedestrian.adult", _size("human.pedestrian.adult", rng), path, KIND_PEDESTRIAN, v0, v0
        )

    _place_parked(town, rng, cfg, b)
    return b.freeze(rng)


def _place_parked(town: W.Town, rng: np.random.Generator, cfg: TrafficConfig, b: _Builder) -> None:
    """Parked vehicles along the curbs, work zones of cones and barriers, parked bicycles."""
    lat = W.ROAD_HALF_WIDTH + W.PARKING_WIDTH / 2
    cats = list(_PARKED_MIX)
    probs = np.array(list(_PARKED_MIX.values()))
    sides = list(W.curb_sides(town))
    zones = set()
    if rng.random() < cfg.work_zone_prob:
        zones = set(rng.choice(len(sides), size=int(rng.integers(1, 4)), replace=False).tolist())
    for k, (axis, r, side, a0, a1) in enumerate(sides):
        # traffic on this side drives in the direction whose right-hand side it is
        heading = (0.0 if side < 0 else np.pi) if axis == 0 else (np.pi / 2 if side > 0 else -np.pi / 2)

        def at(
            a: float, offset: float, axis: int = axis, r: float = r, side: float = side
        ) -> tuple[float, float]:
            return (a, r + side * offset) if axis == 0 else (r + side * offset, a)

        if k in zones:
            a = a0 + rng.uniform(0, 10)
            end = min(a + rng.uniform(20, 40), a1)
            while a < end:  # cones along the lane edge of the parking strip
                b.add_static("movable_object.trafficcone", _size("movable_object.trafficcone", rng),
                             at(a, W.ROAD_HALF_WIDTH + 0.4), heading + rng.normal(0, 0.3), False)  # fmt: skip
                a += rng.uniform(2.5, 4.0)
            a = a0 + rng.uniform(2, 8)
            while a < end:  # barriers on the outer edge of the strip
                b.add_static("movable_object.barrier", _size("movable_object.barrier", rng),
                             at(a, W.CURB_OFFSET - 0.5), heading + np.pi / 2 + rng.normal(0, 0.05), False)  # fmt: skip
                a += rng.uniform(2.5, 3.5)
            if rng.random() < 0.5:
                size = _size("vehicle.construction", rng)
                b.add_static("vehicle.construction", size, at(end + size[1] / 2 + 1.0, lat), heading, True)
            continue
        occ = rng.uniform(*cfg.parking_occupancy)
        a = a0 + rng.uniform(0, 3)
        while a < a1 - 5:
            cat = cats[rng.choice(len(cats), p=probs / probs.sum())]
            size = _size(cat, rng)
            if a + size[1] > a1:
                break
            if rng.random() < occ:
                c = a + size[1] / 2
                b.add_static(cat, size, at(c, lat + rng.normal(0, 0.12)), heading + rng.normal(0, 0.02), True)
            a += size[1] + rng.uniform(0.8, 2.5)
    for x0, y0, x1, y1 in town.lots:  # rows of perpendicular parking, aisles between them
        occ = rng.uniform(0.4, 0.9)
        y = y0 + 3.5
        n_rows = 0
        while y < y1 - 3.0 and n_rows < 3:
            n_rows += 1
            x = x0 + 2.0
            while x < x1 - 2.0:
                if rng.random() < occ:
                    cat = "vehicle.car" if rng.random() < 0.93 else "vehicle.truck"
                    size = _size(cat, rng)
                    heading = (np.pi / 2 if rng.random() < 0.5 else -np.pi / 2) + rng.normal(0, 0.04)
                    b.add_static(cat, size, (x + rng.normal(0, 0.1), y), heading, True)
                x += rng.uniform(2.5, 2.9)
            y += 6.0 if (round((y - y0) / 6.0) % 2 == 0) else 7.0
    for _ in range(cfg.n_parked_bicycles):
        axis, r, side, a0, a1 = sides[int(rng.integers(0, len(sides)))]
        a = rng.uniform(a0, a1)
        off = W.CURB_OFFSET + W.SIDEWALK_WIDTH - 0.6
        xy = (a, r + side * off) if axis == 0 else (r + side * off, a)
        yaw = (np.pi / 2 if axis == 0 else 0.0) + rng.normal(0, 0.1)
        b.add_static("vehicle.bicycle", _size("vehicle.bicycle", rng), xy, yaw, True)
