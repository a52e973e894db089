"""The annotator model: zero-point boxes near sightings, long gaps and the tail left unlabelled."""

from __future__ import annotations

import numpy as np

from beyondsight.sim.release import ReleaseConfig, release_mask

CFG = ReleaseConfig(zero_point_span_s=1.5, zero_point_max_dist=50.0, max_range=75.0)


def _one(pts: list[int], dist: float = 20.0) -> np.ndarray:
    p = np.array(pts)[:, None]
    k = len(pts)
    return release_mask(p, np.full((k, 1), dist), np.ones((k, 1), bool), np.arange(k) * 0.5, CFG)[:, 0]


def test_observed_states_are_released() -> None:
    assert _one([3, 5, 1]).all()


def test_short_gap_becomes_zero_point_boxes() -> None:
    # gap of 4 keyframes (2 s) between sightings: every hidden keyframe is within 1.5 s of one
    assert _one([2, 0, 0, 0, 0, 2]).all()


def test_middle_of_a_long_gap_stays_unlabelled() -> None:
    got = _one([2, 0, 0, 0, 0, 0, 0, 0, 0, 2])
    # hidden keyframes 1..3 and 6..8 are within 1.5 s of a sighting; 4 and 5 are not
    assert got.tolist() == [True, True, True, True, False, False, True, True, True, True]


def test_nothing_after_the_last_observation() -> None:
    assert _one([1, 1, 0, 0, 0]).tolist() == [True, True, False, False, False]


def test_zero_point_boxes_before_the_first_sighting_are_released_within_the_span() -> None:
    assert _one([0, 0, 0, 0, 1]).tolist() == [False, True, True, True, True]


def test_far_zero_point_boxes_are_not_released() -> None:
    assert _one([2, 0, 2], dist=60.0).tolist() == [True, False, True]


def test_beyond_annotation_range_nothing_is_released() -> None:
    assert not _one([2, 2, 2], dist=80.0).any()


def test_actors_that_left_are_never_released() -> None:
    p = np.array([[1], [1], [1]])
    in_scene = np.array([[True], [True], [False]])
    got = release_mask(p, np.full((3, 1), 10.0), in_scene, np.arange(3) * 0.5, CFG)[:, 0]
    assert got.tolist() == [True, True, False]


def test_span_is_configurable() -> None:
    cfg = ReleaseConfig(zero_point_span_s=0.5)
    p = np.array([2, 0, 0, 0, 2])[:, None]
    got = release_mask(p, np.full((5, 1), 10.0), np.ones((5, 1), bool), np.arange(5) * 0.5, cfg)[:, 0]
    assert got.tolist() == [True, True, False, True, True]
