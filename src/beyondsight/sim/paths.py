"""Route geometry of the simulator's moving actors: dense polylines along lanes and sidewalks.

A vehicle route follows lane centres through the road grid with circular-arc turns (right turns
from the outer lane, left turns from the inner one, lane changes mid-block); a pedestrian route
follows sidewalk lines and crosses at crosswalks or mid-block. Each route carries the arclength of
its stop lines so that signals can stop the actor there. All routes of a scene are concatenated
into one `PathSet` so that every actor's pose comes from one ``np.interp`` call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from ..core.geometry import NDArrayFloat, wrap_angle
from . import world as W

#: direction unit vectors: 0 +x, 1 +y, 2 -x, 3 -y (counter-clockwise order: left turn = +1).
DIRS: Final[np.ndarray] = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])

#: turn at an intersection (0 straight, +1 left, -1 right) and how often each is drawn.
TURN_OPTIONS: Final[tuple[int, ...]] = (0, 1, -1)
TURN_PROBS: Final[tuple[float, ...]] = (0.6, 0.2, 0.2)
#: probability that a drawn turn which would leave the grid sideways becomes straight on.
OFF_GRID_TURN_VETO: Final[float] = 0.7
#: radii (m) of the turning arcs: right turns are tight, left turns cross the intersection.
RIGHT_TURN_RADIUS: Final[float] = 7.0
LEFT_TURN_RADIUS: Final[float] = 11.0
#: length (m) assumed for the road beyond the last node when a route starts at the grid edge.
OFF_GRID_SEGMENT_M: Final[float] = 90.0
#: a route that reaches the grid edge drives on this far (m) and leaves the town.
EXIT_LENGTH_M: Final[float] = 80.0
#: a route longer than its minimum length ends this far (m) along its current segment.
FINISH_LENGTH_M: Final[float] = 40.0
#: spacing (m) of the straight lane samples.
LANE_SAMPLE_M: Final[float] = 1.0
#: a lane change blends from this fraction of the block over this span of it (smoothstep).
LANE_CHANGE_START: Final[float] = 0.3
LANE_CHANGE_SPAN: Final[float] = 0.4
#: spacing (m) of the samples along a turning arc, and the fewest segments of an arc.
ARC_SAMPLE_M: Final[float] = 0.5
ARC_MIN_SEGMENTS: Final[int] = 4
#: tolerance (m) when comparing positions along a road axis.
ALONG_EPS: Final[float] = 1e-9
#: consecutive route points closer than this (m) are merged.
DUPLICATE_POINT_M: Final[float] = 1e-6

#: probability that a pedestrian walks along an x road (else along a y road).
WALK_ALONG_X_PROB: Final[float] = 0.5
#: pedestrian start positions reach this far (m) beyond the first and last road.
WALK_START_MARGIN_M: Final[float] = 20.0
#: probability that a pedestrian crosses mid-block (between parked cars) once, and the least
#: distance (m) walked before that crossing.
MID_BLOCK_CROSS_PROB: Final[float] = 0.15
MID_BLOCK_MIN_WALK_M: Final[float] = 3.0
#: a pedestrian waits this far (m) back from the curb of the road ahead.
CURB_CLEARANCE_M: Final[float] = 0.5
#: with no road ahead, a pedestrian walks on this far (m).
WALK_OFF_M: Final[float] = 60.0
#: probability of crossing at a crosswalk (else turning the corner).
CROSSWALK_PROB: Final[float] = 0.5
#: spacing (m) of a pedestrian route's samples.
WALK_SAMPLE_M: Final[float] = 0.5

#: gap (m) between consecutive paths in `PathSet`'s global arclength (no interpolation across).
PATH_GAP_M: Final[float] = 1000.0
#: half the arclength baseline (m) over which `PathSet.pose` measures the heading.
HEADING_HALF_BASELINE_M: Final[float] = 0.6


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
    n = max(int(abs(da) * radius / ARC_SAMPLE_M), ARC_MIN_SEGMENTS)
    ang = a0 + da * np.linspace(0, 1, n + 1)
    return np.stack([center[0] + radius * np.cos(ang), center[1] + radius * np.sin(ang)], -1)


def _node_xy(town: W.Town, i: int, j: int) -> NDArrayFloat:
    return np.array([town.xs[i], town.ys[j]])


def _step_node(i: int, j: int, d: int) -> tuple[int, int]:
    di, dj = DIRS[d].astype(int)
    return i + di, j + dj


def _samples(length: float) -> int:
    """Number of `LANE_SAMPLE_M`-spaced samples over ``length``, both ends included."""
    return round(length / LANE_SAMPLE_M) + 1


def _to_path(xy: NDArrayFloat, stops: list[tuple[float, int, int]]) -> Path:
    """A `Path` of the points ``xy`` (near-duplicates merged) and its (s, node, axis) stops."""
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > DUPLICATE_POINT_M])
    st = np.array(stops, dtype=np.float64).reshape(-1, 3)
    return Path(
        xy=xy[keep], stops_s=st[:, 0], stops_node=st[:, 1].astype(int), stops_axis=st[:, 2].astype(int)
    )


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
        a_end = a_start + DIRS[d][axis_idx] * OFF_GRID_SEGMENT_M
    seg_from = a_start + (a_end - a_start) * start_frac
    cur_lane = lane
    cur_i, cur_j, cur_d = i, j, d
    while True:
        ni, nj = _step_node(cur_i, cur_j, cur_d)
        inside = 0 <= ni < n_x and 0 <= nj < n_y
        sign = DIRS[cur_d][axis_idx]
        if not inside:  # drive off the grid and leave the town
            a_exit = seg_from + sign * EXIT_LENGTH_M
            a = np.linspace(seg_from, a_exit, _samples(EXIT_LENGTH_M))
            seg = np.array([_lane_point(town, road, cur_d, W.LANE_OFFSETS[cur_lane], x) for x in a])
            pts.append(seg)
            break
        node_a = _node_xy(town, ni, nj)[axis_idx]
        turn = rng.choice(TURN_OPTIONS, p=TURN_PROBS)
        new_d = (cur_d + turn) % 4
        ti, tj = _step_node(ni, nj, new_d)
        if stay_inside:  # the ego keeps to the grid so that its route outlasts the scene
            options = [
                tr for tr in TURN_OPTIONS
                if 0 <= _step_node(ni, nj, (cur_d + tr) % 4)[0] < n_x
                and 0 <= _step_node(ni, nj, (cur_d + tr) % 4)[1] < n_y
            ]  # fmt: skip
            if turn not in options:
                turn = options[int(rng.integers(0, len(options)))]
                new_d = (cur_d + turn) % 4
        elif not (0 <= ti < n_x and 0 <= tj < n_y) and turn != 0 and rng.random() < OFF_GRID_TURN_VETO:
            turn, new_d = 0, cur_d  # rarely turn off the grid sideways
        want_lane = cur_lane if turn == 0 else (0 if turn == 1 else 1)
        radius = RIGHT_TURN_RADIUS if turn == -1 else LEFT_TURN_RADIUS
        # straight part up to the turn start (or through the node when straight)
        o_in = W.LANE_OFFSETS
        if turn == 0:
            seg_to = node_a  # continue through the node
        else:
            # the corner of the incoming and outgoing lane lines: where the outgoing lane's line
            # crosses the incoming axis
            out_pt = _lane_point(
                town, town.ys[nj] if new_d in (0, 2) else town.xs[ni], new_d, W.LANE_OFFSETS[want_lane], 0.0
            )
            corner_along = out_pt[axis_idx]
            seg_to = corner_along - sign * radius
        a_vals = np.arange(seg_from, seg_to, sign * LANE_SAMPLE_M)
        if len(a_vals) == 0 or abs(a_vals[-1] - seg_to) > ALONG_EPS:
            a_vals = np.append(a_vals, seg_to)
        # lateral offset: lane change in the middle of the block when needed
        frac = (a_vals - seg_from) / (seg_to - seg_from + ALONG_EPS)
        blend = np.clip((frac - LANE_CHANGE_START) / LANE_CHANGE_SPAN, 0.0, 1.0)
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
            a_end = seg_from + DIRS[cur_d][axis_idx] * FINISH_LENGTH_M
            a = np.linspace(seg_from, a_end, _samples(FINISH_LENGTH_M))[1:]
            seg = np.array([_lane_point(town, road, cur_d, W.LANE_OFFSETS[cur_lane], x) for x in a])
            pts.append(seg)
            break
    return _to_path(np.concatenate(pts), stops)


def pedestrian_path(town: W.Town, rng: np.random.Generator, min_length: float) -> Path:
    """A walk along sidewalk lines, crossing at crosswalks (waiting for the signal) or mid-block."""
    n_x, n_y = len(town.xs), len(town.ys)
    along_x = rng.random() < WALK_ALONG_X_PROB
    side = rng.choice([-1.0, 1.0])
    d = int(rng.choice([0, 2])) if along_x else int(rng.choice([1, 3]))
    if along_x:
        j = int(rng.integers(0, n_y))
        y = town.ys[j] + side * W.SIDEWALK_CENTER
        x = rng.uniform(town.xs[0] - WALK_START_MARGIN_M, town.xs[-1] + WALK_START_MARGIN_M)
    else:
        i = int(rng.integers(0, n_x))
        x = town.xs[i] + side * W.SIDEWALK_CENTER
        y = rng.uniform(town.ys[0] - WALK_START_MARGIN_M, town.ys[-1] + WALK_START_MARGIN_M)
    pts = [np.array([x, y])]
    stops: list[tuple[float, int, int]] = []
    length = 0.0
    wait = W.CURB_OFFSET + CURB_CLEARANCE_M  # from a crossing road's centre line to where one waits
    mid_block_cross = rng.random() < MID_BLOCK_CROSS_PROB
    while length < min_length:
        p = pts[-1]
        axis_idx = 0 if d in (0, 2) else 1
        sign = DIRS[d][axis_idx]
        if mid_block_cross and length > MID_BLOCK_MIN_WALK_M:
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
        ahead = crossing[(crossing - p[axis_idx]) * sign > wait]
        if len(ahead) == 0:
            q = p.copy()
            q[axis_idx] += sign * WALK_OFF_M
            pts.append(q)
            break
        c = ahead[np.argmin(np.abs(ahead - p[axis_idx]))]
        curb = c - sign * wait
        q = p.copy()
        q[axis_idx] = curb
        length += abs(curb - p[axis_idx])
        pts.append(q)
        if rng.random() < CROSSWALK_PROB:  # cross on the crosswalk, with the parallel traffic's green
            ii = int(np.argmin(np.abs(town.xs - (c if axis_idx == 0 else p[0]))))
            jj = int(np.argmin(np.abs(town.ys - (p[1] if axis_idx == 0 else c))))
            stops.append((length, town.node_index(ii, jj), axis_idx))
            q2 = q.copy()
            q2[axis_idx] = c + sign * wait
            length += 2 * wait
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
    # densify to WALK_SAMPLE_M
    poly = np.array(pts)
    seg = np.hypot(*np.diff(poly, axis=0).T)
    dense = [poly[:1]]
    for k in range(len(seg)):
        n = max(int(np.ceil(seg[k] / WALK_SAMPLE_M)), 1)
        t = np.linspace(0, 1, n + 1)[1:, None]
        dense.append(poly[k] + t * (poly[k + 1] - poly[k]))
    return _to_path(np.concatenate(dense), stops)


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
            base += s[-1] + PATH_GAP_M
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
        ga = np.clip(s - HEADING_HALF_BASELINE_M, 0.0, self.length[path]) + self.offset[path]
        gb = np.clip(s + HEADING_HALF_BASELINE_M, 0.0, self.length[path]) + self.offset[path]
        dx = np.interp(gb, self.s_global, self.xy[:, 0]) - np.interp(ga, self.s_global, self.xy[:, 0])
        dy = np.interp(gb, self.s_global, self.xy[:, 1]) - np.interp(ga, self.s_global, self.xy[:, 1])
        return np.stack([x, y], -1), np.arctan2(dy, dx)
