"""The constant turn-rate and acceleration (CTRA) motion model in SE(2), and gap interpolation.

State ``(x, y, theta, v)``; controls turn rate ``omega`` and acceleration ``a``::

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega(t),  v' = a(t)

Forward propagation (`propagate`) holds omega and a constant (the classic CTRA), with the speed
clamped at zero: a braking actor stops and stays.

Interpolation (paper, supplementary: "fitting a motion prior between the last observable state
and the first subsequent observable state ... constrained by the endpoint positions, headings and
velocities") is a boundary-value problem over the gap ``[0, T]``. We let both controls vary
linearly in time, ``omega(t) = w0 + w1 t`` and ``a(t) = a0 + a1 t``: the smallest CTRA family
with four free parameters for the four end conditions. Heading and speed at T are linear in the
parameters, so ``w1`` and ``a1`` follow from ``(w0, a0)`` in closed form; the two position
conditions are solved for ``(w0, a0)`` by a batched Newton iteration (finite-difference
Jacobian, all gaps at once, trapezoidal integration on 64 sub-steps), started from pure CTRA
(``w1 = a1 = 0``).

Fallback: a gap whose solve does not reach 1 cm within 25 iterations, or whose solution drives
backwards (``v < -0.2`` m/s anywhere), or whose ends are (near-)stationary, is filled by a cubic
Hermite curve through the end positions with the end velocities as tangents (for stationary ends:
the straight line), heading along its tangent when moving. `interpolate` says which gaps fell
back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.geometry import NDArrayFloat, wrap_angle
from .gaps import STATIONARY_SPEED, KinematicState

N_SUBSTEPS = 64
MAX_ITER = 25
TOL_M = 0.01


@dataclass
class Interpolation:
    """Interpolated states at the query times: (G, Q) arrays, and per-gap solver flags."""

    x: NDArrayFloat
    y: NDArrayFloat
    heading: NDArrayFloat
    speed: NDArrayFloat
    converged: np.ndarray  # (G,) the CTRA boundary-value solve was used
    residual: NDArrayFloat  # (G,) final position residual of the solve (m)


def _sample_uniform(values: NDArrayFloat, t: NDArrayFloat, T: NDArrayFloat) -> NDArrayFloat:
    """Linear interpolation of rows sampled uniformly on [0, T] (G, n+1) at times t (G, Q)."""
    n = values.shape[1] - 1
    pos = np.clip(t / np.where(T > 0, T, 1.0)[:, None], 0.0, 1.0) * n
    i0 = np.minimum(np.floor(pos).astype(int), n - 1)
    frac = pos - i0
    v0 = np.take_along_axis(values, i0, axis=1)
    v1 = np.take_along_axis(values, i0 + 1, axis=1)
    return v0 + frac * (v1 - v0)


def _controls(w0, a0, T, dtheta, dv):
    w1 = 2.0 * (dtheta - w0 * T) / T**2
    a1 = 2.0 * (dv - a0 * T) / T**2
    return w1, a1


def _integrate(x0, y0, th0, v0, w0, w1, a0, a1, T, n=N_SUBSTEPS):
    """Positions, headings and speeds on ``n + 1`` uniform times over [0, T], batched over gaps."""
    tau = np.linspace(0.0, 1.0, n + 1)[None, :] * T[:, None]
    th = th0[:, None] + w0[:, None] * tau + 0.5 * w1[:, None] * tau**2
    v = v0[:, None] + a0[:, None] * tau + 0.5 * a1[:, None] * tau**2
    vx, vy = v * np.cos(th), v * np.sin(th)
    dt = (T / n)[:, None]
    x = x0[:, None] + np.concatenate(
        [np.zeros_like(T)[:, None], np.cumsum(0.5 * (vx[:, 1:] + vx[:, :-1]) * dt, 1)], 1
    )
    y = y0[:, None] + np.concatenate(
        [np.zeros_like(T)[:, None], np.cumsum(0.5 * (vy[:, 1:] + vy[:, :-1]) * dt, 1)], 1
    )
    return tau, x, y, th, v


def propagate(state: KinematicState, t: NDArrayFloat, damp_yaw_rate: float = 0.0) -> tuple[NDArrayFloat, ...]:
    """CTRA forward propagation of each state to times ``t`` (G, Q) seconds after it.

    Returns (x, y, heading, speed), each (G, Q). Speed is clamped at zero (and then stays zero);
    ``damp_yaw_rate`` (1/s) lets the turn rate decay exponentially, which keeps long extrapolations
    from spiralling.
    """
    t = np.atleast_2d(t)
    g = t.shape[0]
    t_max = t.max(axis=1) if t.size else np.zeros(g)
    n = N_SUBSTEPS
    tau = np.linspace(0.0, 1.0, n + 1)[None, :] * t_max[:, None]
    v = state.speed[:, None] + state.accel[:, None] * tau
    stop = (state.speed[:, None] >= 0) & (v < 0)
    v = np.where(stop, 0.0, v)
    if damp_yaw_rate > 0:
        th = (
            state.heading[:, None]
            + state.yaw_rate[:, None] * (1 - np.exp(-damp_yaw_rate * tau)) / damp_yaw_rate
        )
    else:
        th = state.heading[:, None] + state.yaw_rate[:, None] * tau
    vx, vy = v * np.cos(th), v * np.sin(th)
    dt = (t_max / n)[:, None]
    zeros = np.zeros((g, 1))
    xs = state.x[:, None] + np.concatenate([zeros, np.cumsum(0.5 * (vx[:, 1:] + vx[:, :-1]) * dt, 1)], 1)
    ys = state.y[:, None] + np.concatenate([zeros, np.cumsum(0.5 * (vy[:, 1:] + vy[:, :-1]) * dt, 1)], 1)
    return tuple(_sample_uniform(arr, t, t_max) for arr in (xs, ys, th, v))


def _hermite(a: KinematicState, b: KinematicState, T: NDArrayFloat, s: NDArrayFloat):
    """Cubic Hermite positions and tangent headings at normalised times s (G, Q) in [0, 1]."""
    va = np.stack([a.speed * np.cos(a.heading), a.speed * np.sin(a.heading)], -1) * T[:, None]
    vb = np.stack([b.speed * np.cos(b.heading), b.speed * np.sin(b.heading)], -1) * T[:, None]
    pa = np.stack([a.x, a.y], -1)
    pb = np.stack([b.x, b.y], -1)
    s = s[..., None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    p = h00 * pa[:, None] + h10 * va[:, None] + h01 * pb[:, None] + h11 * vb[:, None]
    d00 = 6 * s**2 - 6 * s
    d10 = 3 * s**2 - 4 * s + 1
    d01 = -6 * s**2 + 6 * s
    d11 = 3 * s**2 - 2 * s
    dp = d00 * pa[:, None] + d10 * va[:, None] + d01 * pb[:, None] + d11 * vb[:, None]
    dp = dp / T[:, None, None]
    return p[..., 0], p[..., 1], np.arctan2(dp[..., 1], dp[..., 0]), np.hypot(dp[..., 0], dp[..., 1])


def interpolate(a: KinematicState, b: KinematicState, T: NDArrayFloat, t: NDArrayFloat) -> Interpolation:
    """States at times ``t`` (G, Q) into gaps of length ``T`` (G,) from state a (t=0) to b (t=T)."""
    T = np.asarray(T, dtype=np.float64)
    t = np.atleast_2d(np.asarray(t, dtype=np.float64))
    dtheta = wrap_angle(b.heading - a.heading)
    dv = b.speed - a.speed
    moving = (np.abs(a.speed) > STATIONARY_SPEED) | (np.abs(b.speed) > STATIONARY_SPEED)
    w0 = dtheta / T
    a0 = dv / T
    eps_w, eps_a = 1e-4, 1e-3

    def residual(w0_, a0_):
        w1, a1 = _controls(w0_, a0_, T, dtheta, dv)
        _, x, y, _, v = _integrate(a.x, a.y, a.heading, a.speed, w0_, w1, a0_, a1, T)
        return np.stack([x[:, -1] - b.x, y[:, -1] - b.y], -1), v

    active = moving.copy()
    res, _ = residual(w0, a0)
    for _ in range(MAX_ITER):
        norm = np.hypot(res[:, 0], res[:, 1])
        active &= norm > TOL_M
        if not active.any():
            break
        rw, _ = residual(w0 + eps_w, a0)
        ra, _ = residual(w0, a0 + eps_a)
        j = np.stack([(rw - res) / eps_w, (ra - res) / eps_a], -1)  # (G, 2, 2)
        det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
        ok = active & (np.abs(det) > 1e-12)
        safe = np.where(ok, det, 1.0)
        dw = (j[:, 1, 1] * res[:, 0] - j[:, 0, 1] * res[:, 1]) / safe
        da = (-j[:, 1, 0] * res[:, 0] + j[:, 0, 0] * res[:, 1]) / safe
        step = np.where(ok, 1.0, 0.0)
        w0 = w0 - step * np.clip(dw, -2.0, 2.0)
        a0 = a0 - step * np.clip(da, -10.0, 10.0)
        res, _ = residual(w0, a0)
        active &= ok
    res, v_profile = residual(w0, a0)
    norm = np.hypot(res[:, 0], res[:, 1])
    converged = moving & (norm <= TOL_M) & (v_profile.min(axis=1) > -0.2)

    w1, a1 = _controls(w0, a0, T, dtheta, dv)
    tau = t
    th = a.heading[:, None] + w0[:, None] * tau + 0.5 * w1[:, None] * tau**2
    v = a.speed[:, None] + a0[:, None] * tau + 0.5 * a1[:, None] * tau**2
    _, xs, ys, _, _ = _integrate(a.x, a.y, a.heading, a.speed, w0, w1, a0, a1, T)
    x = _sample_uniform(xs, t, T)
    y = _sample_uniform(ys, t, T)

    hx, hy, hth, hv = _hermite(a, b, T, t / T[:, None])
    stationary = ~moving
    lin = t / T[:, None]
    sx = a.x[:, None] + lin * (b.x - a.x)[:, None]
    sy = a.y[:, None] + lin * (b.y - a.y)[:, None]
    sth = a.heading[:, None] + lin * dtheta[:, None]
    x = np.where(converged[:, None], x, np.where(stationary[:, None], sx, hx))
    y = np.where(converged[:, None], y, np.where(stationary[:, None], sy, hy))
    moving_h = hv > STATIONARY_SPEED
    th = np.where(converged[:, None], th, np.where(stationary[:, None] | ~moving_h, sth, hth))
    v = np.where(converged[:, None], v, np.where(stationary[:, None], 0.0, hv))
    return Interpolation(x=x, y=y, heading=wrap_angle(th), speed=v, converged=converged, residual=norm)
