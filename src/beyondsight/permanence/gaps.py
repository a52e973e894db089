"""Observability gaps of a track, and the kinematic states that bracket them.

The paper (supplementary, "Annotation Generation Process") completes each actor track through its
unobservable intervals. For one instance in one scene, with its annotated keyframes in order:

* an annotation is *observable* when ``num_lidar_pts + num_radar_pts > 0``, else a *zero-point box*
  (kept as it is: it is a human label);
* an *interior gap* is a run of keyframes without an annotation between two annotated ones; it is
  filled by interpolation (`ctra`);
* the *terminal gap* is the run of keyframes after the last annotation until the scene ends, at most
  ``max_terminal_s`` (6 s); it is filled by extrapolation (`forecast`);
* nothing is generated before the first annotation.

`boundary_states` estimates the kinematic state (x, y, heading, speed, acceleration, yaw rate)
at the annotated state next to a gap from the annotations on the same side of the gap only: the
velocity is the derivative of a quadratic through the last (up to) three positions — the devkit's
`box_velocity` difference when only two are available — because the annotation across the gap is
exactly what the state is used to reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.geometry import NDArrayFloat, wrap_angle

#: the paper's horizon for terminal extrapolation (s).
MAX_TERMINAL_S = 6.0
#: speed (m/s) below which an actor is treated as stationary (the paper: "near-stationary").
STATIONARY_SPEED = 0.5


@dataclass(frozen=True)
class Gap:
    """A run of missing keyframes of one track.

    ``before`` / ``after`` are indices into the track's states (``after`` is -1 for a terminal
    gap); ``keyframes`` are the scene keyframe indices to fill, ``times`` their seconds.
    """

    track: int
    before: int
    after: int
    keyframes: np.ndarray
    times: NDArrayFloat

    @property
    def terminal(self) -> bool:
        return self.after < 0


def find_gaps(
    track_id: int,
    keyframe_index: np.ndarray,
    scene_times: NDArrayFloat,
    max_terminal_s: float = MAX_TERMINAL_S,
) -> list[Gap]:
    """Interior gaps and the terminal gap of one track (annotated keyframes sorted ascending)."""
    kf = np.asarray(keyframe_index)
    gaps: list[Gap] = []
    if len(kf) == 0:
        return gaps
    jumps = np.flatnonzero(np.diff(kf) > 1)
    for j in jumps:
        missing = np.arange(kf[j] + 1, kf[j + 1])
        gaps.append(Gap(track_id, int(j), int(j + 1), missing, scene_times[missing]))
    last = kf[-1]
    t_last = scene_times[last]
    after = np.arange(last + 1, len(scene_times))
    after = after[scene_times[after] - t_last <= max_terminal_s + 1e-6]
    if len(after):
        gaps.append(Gap(track_id, len(kf) - 1, -1, after, scene_times[after]))
    return gaps


@dataclass
class KinematicState:
    """Batched SE(2) kinematic states (G,) each: position, box yaw, motion heading, speed, ..."""

    x: NDArrayFloat
    y: NDArrayFloat
    yaw: NDArrayFloat  # box yaw
    heading: NDArrayFloat  # direction of motion used by the motion model
    speed: NDArrayFloat  # >= 0 along ``heading``
    accel: NDArrayFloat  # longitudinal, m/s^2
    yaw_rate: NDArrayFloat  # rad/s
    known: np.ndarray  # bool: velocity could be estimated from this side of the gap

    def take(self, idx: np.ndarray) -> KinematicState:
        return KinematicState(**{k: v[idx] for k, v in self.__dict__.items()})


def backward_states(
    t: NDArrayFloat, xy: NDArrayFloat, yaw: NDArrayFloat, heading_from_motion: bool, max_step_s: float = 1.5
) -> KinematicState:
    """Kinematic state at every state of a track from itself and its (up to two) predecessors.

    ``t`` (K,) seconds ascending, ``xy`` (K, 2), ``yaw`` (K,). Neighbours more than ``max_step_s``
    apart are not used (the devkit's `box_velocity` limit). With three states the velocity and the
    acceleration are the derivatives at the newest point of the quadratic through them; with two,
    the difference quotient (as the devkit); with one, unknown (speed 0, ``known`` False).
    """
    k = len(t)
    t = np.asarray(t, dtype=np.float64)
    dt1 = np.full(k, np.inf)
    dt1[1:] = t[1:] - t[:-1]
    c1 = dt1 <= max_step_s + 1e-9
    c2 = np.zeros(k, dtype=bool)
    c2[2:] = c1[2:] & c1[1:-1]
    p0 = np.roll(xy, 2, axis=0)  # j-2
    p1 = np.roll(xy, 1, axis=0)  # j-1
    t0, t1, t2 = np.roll(t, 2), np.roll(t, 1), t
    with np.errstate(divide="ignore", invalid="ignore"):
        lin = (xy - p1) / (t2 - t1)[:, None]
        d0 = (t2 - t1) / ((t0 - t1) * (t0 - t2))
        d1 = (t2 - t0) / ((t1 - t0) * (t1 - t2))
        d2 = (2 * t2 - t0 - t1) / ((t2 - t0) * (t2 - t1))
        quad = d0[:, None] * p0 + d1[:, None] * p1 + d2[:, None] * xy
        s0 = 2.0 / ((t0 - t1) * (t0 - t2))
        s1 = 2.0 / ((t1 - t0) * (t1 - t2))
        s2 = 2.0 / ((t2 - t0) * (t2 - t1))
        acc2 = s0[:, None] * p0 + s1[:, None] * p1 + s2[:, None] * xy
        yaw_rate = np.where(c1, wrap_angle(yaw - np.roll(yaw, 1)) / (t2 - t1), 0.0)
    vel = np.where(c2[:, None], quad, np.where(c1[:, None], lin, np.nan))
    acc = np.where(c2[:, None], acc2, 0.0)
    known = c1
    speed_abs = np.where(known, np.hypot(vel[:, 0], vel[:, 1]), 0.0)
    motion_heading = np.arctan2(np.nan_to_num(vel[:, 1]), np.nan_to_num(vel[:, 0]))
    use_motion = heading_from_motion & known & (speed_abs > STATIONARY_SPEED)
    heading = np.where(use_motion, motion_heading, yaw)
    c, s_ = np.cos(heading), np.sin(heading)
    speed = np.where(known, np.nan_to_num(vel[:, 0]) * c + np.nan_to_num(vel[:, 1]) * s_, 0.0)
    accel = (acc[:, 0] * c + acc[:, 1] * s_) * np.sign(speed)
    return KinematicState(
        x=xy[:, 0].astype(np.float64),
        y=xy[:, 1].astype(np.float64),
        yaw=np.asarray(yaw, dtype=np.float64),
        heading=heading,
        speed=speed,
        accel=np.where(known, accel, 0.0),
        yaw_rate=np.where(use_motion | ~heading_from_motion, yaw_rate, 0.0),
        known=known,
    )


def forward_states(
    t: NDArrayFloat, xy: NDArrayFloat, yaw: NDArrayFloat, heading_from_motion: bool, max_step_s: float = 1.5
) -> KinematicState:
    """Like `backward_states` but from each state's successors: the state an actor *arrives* in.

    Computed on the time-reversed track; speed and heading are those of forward motion.
    """
    rev = backward_states(-t[::-1], xy[::-1], yaw[::-1], heading_from_motion, max_step_s)
    out = rev.take(np.arange(len(t))[::-1])
    # reversed time: the velocity flips; for a heading taken from the box yaw that flips the speed,
    # for a heading taken from the motion it flips the heading
    from_motion = heading_from_motion & out.known & (np.abs(out.speed) > STATIONARY_SPEED)
    out.heading = np.where(from_motion, wrap_angle(out.heading + np.pi), out.heading)
    out.speed = np.where(from_motion, out.speed, -out.speed)
    # d/d(-t) flips first-order rates; the longitudinal acceleration flips through the speed sign
    out.yaw_rate = -out.yaw_rate
    out.accel = -out.accel
    return out
