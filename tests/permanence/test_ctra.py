"""CTRA: exact on its own family, stationary ends, fallbacks, forward propagation."""

from __future__ import annotations

import numpy as np

from beyondsight.permanence.ctra import interpolate, propagate
from beyondsight.permanence.gaps import KinematicState


def ks(**kw) -> KinematicState:
    n = len(next(iter(kw.values()))) if kw else 1
    d = {k: np.zeros(n) for k in ("x", "y", "yaw", "heading", "speed", "accel", "yaw_rate")}
    d.update({k: np.asarray(v, dtype=np.float64) for k, v in kw.items()})
    return KinematicState(**d, known=np.ones(n, dtype=bool))


def test_straight_constant_speed_is_exact() -> None:
    r = interpolate(
        ks(speed=[10.0]), ks(x=[30.0], speed=[10.0]), np.array([3.0]), np.array([[0.5, 1.5, 2.5]])
    )
    assert np.allclose(r.x, [[5.0, 15.0, 25.0]]) and np.allclose(r.y, 0.0) and r.converged.all()


def test_constant_turn_recovers_the_circle() -> None:
    radius, v = 12.0, 6.0
    T = np.pi / 2 * radius / v
    b = ks(x=[radius], y=[radius], heading=[np.pi / 2], yaw=[np.pi / 2], speed=[v])
    t = np.linspace(0, T, 9)[1:-1][None]
    r = interpolate(ks(speed=[v]), b, np.array([T]), t)
    ang = v * t / radius
    assert r.converged.all()
    assert np.hypot(r.x - radius * np.sin(ang), r.y - radius * (1 - np.cos(ang))).max() < 0.01
    assert np.allclose(r.heading, ang, atol=1e-3)


def test_braking_matches_constant_deceleration() -> None:
    # 10 m/s to 4 m/s over 3 s at -2 m/s^2: x(t) = 10 t - t^2
    b = ks(x=[21.0], speed=[4.0])
    t = np.array([[1.0, 2.0]])
    r = interpolate(ks(speed=[10.0]), b, np.array([3.0]), t)
    assert np.allclose(r.x, [[9.0, 16.0]], atol=0.01)


def test_stationary_ends_interpolate_linearly() -> None:
    r = interpolate(ks(x=[0.0]), ks(x=[0.2]), np.array([2.0]), np.array([[1.0]]))
    assert not r.converged.any() and np.allclose(r.x, 0.1)


def test_inconsistent_ends_fall_back_to_hermite_through_the_end_points() -> None:
    # moving forward but arriving behind the start: no forward CTRA solution
    a, b = ks(speed=[8.0]), ks(x=[-5.0], speed=[8.0])
    t = np.linspace(0.0, 2.0, 5)[None]
    r = interpolate(a, b, np.array([2.0]), t)
    assert not r.converged[0]
    assert np.allclose([r.x[0, 0], r.x[0, -1]], [0.0, -5.0])


def test_batched_gaps_are_independent() -> None:
    a = ks(speed=[10.0, 5.0])
    b = ks(x=[30.0, 10.0], speed=[10.0, 5.0])
    T = np.array([3.0, 2.0])
    t = np.array([[1.5, 1.5], [1.0, 1.0]])
    r = interpolate(a, b, T, t)
    assert np.allclose(r.x[:, 0], [15.0, 5.0])


def test_propagate_stops_a_braking_actor() -> None:
    x, _, _, v = propagate(ks(speed=[10.0], accel=[-4.0]), np.array([[1.0, 2.0, 3.0, 4.0]]))
    assert np.allclose(x, [[8.0, 12.0, 12.5, 12.5]]) and np.allclose(v[0, 2:], 0.0)


def test_propagate_turns_at_the_yaw_rate() -> None:
    x, y, th, _ = propagate(ks(speed=[5.0], yaw_rate=[0.5]), np.array([[np.pi]]))
    assert np.allclose(th, np.pi / 2, atol=1e-9)
    assert np.allclose([x[0, 0], y[0, 0]], [10.0, 10.0], atol=0.02)  # quarter circle of radius 10
