"""Gaps and the boundary states around them."""

from __future__ import annotations

import numpy as np

from beyondsight.permanence.gaps import backward_states, find_gaps, forward_states

TIMES = np.arange(40) * 0.5


def test_interior_and_terminal_gaps() -> None:
    gaps = find_gaps(0, np.array([0, 1, 2, 5, 6]), TIMES)
    assert len(gaps) == 2
    inner, term = gaps
    assert (inner.before, inner.after, inner.keyframes.tolist()) == (2, 3, [3, 4])
    assert term.terminal and term.keyframes.tolist() == list(range(7, 19))  # at most 6 s


def test_terminal_gap_ends_with_the_scene() -> None:
    gaps = find_gaps(0, np.array([30, 35]), TIMES)
    assert gaps[-1].keyframes.tolist() == list(range(36, 40))


def test_no_gap_for_a_full_track_and_none_before_the_first_annotation() -> None:
    assert find_gaps(0, np.arange(5, 40), TIMES) == []
    assert find_gaps(0, np.array([], dtype=int), TIMES) == []


def test_quadratic_estimates_are_exact_on_constant_acceleration() -> None:
    t = np.arange(6) * 0.5
    x = 2 + 3 * t + 0.5 * t**2  # v = 3 + t, a = 1
    xy = np.stack([x, np.zeros(6)], 1)
    for motion in (False, True):
        b = backward_states(t, xy, np.zeros(6), motion)
        f = forward_states(t, xy, np.zeros(6), motion)
        assert np.allclose(b.speed[2:], 3 + t[2:]) and np.allclose(b.accel[2:], 1.0)
        assert np.allclose(f.speed[:4], 3 + t[:4]) and np.allclose(f.accel[:4], 1.0)
        assert not b.known[0] and not f.known[-1]


def test_yaw_rate_and_devkit_like_two_point_difference() -> None:
    t = np.array([0.0, 0.5])
    xy = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = backward_states(t, xy, np.array([0.0, 0.1]), False)
    assert np.isclose(b.speed[1], 2.0 * np.cos(0.1)) and np.isclose(b.yaw_rate[1], 0.2)
    f = forward_states(t, xy, np.array([0.0, 0.1]), False)
    assert np.isclose(f.speed[0], 2.0) and np.isclose(f.yaw_rate[0], 0.2)


def test_neighbours_beyond_the_devkit_limit_are_not_used() -> None:
    t = np.array([0.0, 2.0])
    b = backward_states(t, np.array([[0.0, 0.0], [4.0, 0.0]]), np.zeros(2), False)
    assert not b.known.any()


def test_pedestrian_heading_follows_motion_not_the_box() -> None:
    t = np.arange(3) * 0.5
    xy = np.stack([np.zeros(3), 0.7 * t], 1)  # walking sideways relative to the box
    b = backward_states(t, xy, np.zeros(3), True)
    assert np.isclose(b.heading[-1], np.pi / 2) and np.isclose(b.speed[-1], 0.7)
