"""Plausibility filters clip at the first implausible state."""

from __future__ import annotations

import numpy as np

from beyondsight.permanence.plausibility import plausible_prefix


def _line(speeds: list[float]) -> tuple[np.ndarray, ...]:
    t = np.arange(len(speeds) + 1)[None] * 0.5
    x = np.concatenate([[0.0], np.cumsum(np.array(speeds) * 0.5)])[None]
    return t, x, np.zeros_like(x), np.zeros_like(x)


def test_plausible_trajectory_passes_whole() -> None:
    assert plausible_prefix(["car"], *_line([10, 10, 10])).tolist() == [3]


def test_speed_spike_clips_there() -> None:
    assert plausible_prefix(["car"], *_line([10, 10, 80, 10])).tolist() == [2]
    assert plausible_prefix(["pedestrian"], *_line([1.5, 6.0])).tolist() == [1]


def test_yaw_rate_limit_applies_to_vehicles_not_pedestrians() -> None:
    t, x, y, yaw = _line([2, 2, 2])
    yaw = np.array([[0.0, 0.0, 1.5, 1.5]])  # 3 rad/s
    assert plausible_prefix(["car"], t, x, y, yaw).tolist() == [1]
    assert plausible_prefix(["pedestrian"], t, x, y, yaw).tolist() == [3]


def test_off_road_clips_vehicles_that_started_on_the_road() -> None:
    def road(xy: np.ndarray, margin: float) -> np.ndarray:
        return np.abs(xy[:, 1]) <= 5.0 + margin

    t = np.arange(4)[None] * 0.5
    x = np.zeros((1, 4))
    y = np.array([[0.0, 3.0, 6.0, 9.0]])
    assert plausible_prefix(["car"], t, x, y, np.zeros((1, 4)), drivable=road).tolist() == [2]
    slow = np.arange(4)[None] * 1.0  # 3 m/s: a pedestrian may leave the road, a car may not
    assert plausible_prefix(["pedestrian"], slow, x, y, np.zeros((1, 4)), drivable=road).tolist() == [3]
    assert plausible_prefix(["car"], slow, x, y, np.zeros((1, 4)), drivable=road).tolist() == [2]
