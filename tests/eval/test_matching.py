"""The vectorized greedy matcher equals a literal per-prediction loop (docs/design.md §4 rule)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from beyondsight.eval.matching import candidate_pairs, greedy_match, norm2d


def loop_match(
    rank: np.ndarray,
    p_group: np.ndarray,
    p_xy: np.ndarray,
    g_group: np.ndarray,
    g_xy: np.ndarray,
    thr: np.ndarray,
) -> np.ndarray:
    """Predictions in rank order; each takes the nearest free box of its group within the box's own
    threshold (strict), distance ties to the lower box index."""
    match = np.full(len(rank), -1)
    taken = np.zeros(len(g_group), dtype=bool)
    for p in np.argsort(rank):
        best, best_d = -1, np.inf
        for g in range(len(g_group)):
            if g_group[g] != p_group[p] or taken[g]:
                continue
            d = float(np.linalg.norm(p_xy[p] - g_xy[g]))
            if d < thr[g] and d < best_d:
                best, best_d = g, d
        if best >= 0:
            taken[best] = True
            match[p] = best
    return match


def run_vectorized(rank, p_group, p_xy, g_group, g_xy, thr) -> np.ndarray:
    pp, pg, pd = candidate_pairs(p_group, p_xy, g_group, g_xy, thr)
    return greedy_match(rank, p_group, pp, pg, pd, len(g_group), presorted=True)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_pred=st.integers(0, 60),
    n_gt=st.integers(0, 40),
    n_groups=st.integers(1, 6),
    spread=st.sampled_from([0.5, 2.0, 8.0]),
    grid=st.booleans(),
)
def test_vectorized_matcher_equals_the_loop(
    seed: int, n_pred: int, n_gt: int, n_groups: int, spread: float, grid: bool
) -> None:
    rng = np.random.default_rng(seed)
    g_xy = rng.uniform(0, spread, (n_gt, 2))
    p_xy = rng.uniform(0, spread, (n_pred, 2))
    if grid:  # exact distance ties and duplicate boxes
        g_xy, p_xy = np.round(g_xy), np.round(p_xy)
    g_group = rng.integers(0, n_groups, n_gt)
    p_group = rng.integers(0, n_groups, n_pred)
    thr = rng.choice([0.5, 1.0, 2.0], n_gt) + rng.choice([0.0, 0.0, 0.7, 3.0], n_gt)
    rank = rng.permutation(n_pred)
    expected = loop_match(rank, p_group, p_xy, g_group, g_xy, thr)
    np.testing.assert_array_equal(run_vectorized(rank, p_group, p_xy, g_group, g_xy, thr), expected)
    # unsorted pairs give the same answer
    pp, pg, pd = candidate_pairs(p_group, p_xy, g_group, g_xy, thr)
    perm = rng.permutation(len(pp))
    got = greedy_match(rank, p_group, pp[perm], pg[perm], pd[perm], n_gt)
    np.testing.assert_array_equal(got, expected)


def test_a_later_prediction_takes_the_next_box_when_the_nearest_is_taken() -> None:
    g_xy = np.array([[0.0, 0.0], [1.5, 0.0]])
    p_xy = np.array([[0.1, 0.0], [0.2, 0.0]])
    m = run_vectorized(np.array([0, 1]), np.zeros(2, int), p_xy, np.zeros(2, int), g_xy, np.full(2, 2.0))
    np.testing.assert_array_equal(m, [0, 1])


def test_box_with_its_own_larger_threshold_is_matched_beyond_a_nearer_one() -> None:
    # nearest box at 1.5 m has threshold 1; the one at 2.5 m has threshold 1 + 2 (tolerance)
    g_xy = np.array([[1.5, 0.0], [-2.5, 0.0]])
    m = run_vectorized(
        np.array([0]), np.zeros(1, int), np.zeros((1, 2)), np.zeros(2, int), g_xy, np.array([1.0, 3.0])
    )
    np.testing.assert_array_equal(m, [1])


def test_threshold_is_strict_and_distance_ties_go_to_the_first_box() -> None:
    g_xy = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    thr = np.array([1.0, 1.0 + 1e-12, 1.0 + 1e-12])
    m = run_vectorized(np.array([0]), np.zeros(1, int), np.zeros((1, 2)), np.zeros(3, int), g_xy, thr)
    np.testing.assert_array_equal(m, [1])


def test_groups_are_independent() -> None:
    g_xy = np.zeros((2, 2))
    p_xy = np.zeros((2, 2))
    m = run_vectorized(np.array([0, 1]), np.array([0, 1]), p_xy, np.array([1, 0]), g_xy, np.ones(2))
    np.testing.assert_array_equal(m, [1, 0])


def test_no_pairs_means_no_match() -> None:
    m = greedy_match(np.arange(3), np.zeros(3, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0), 0)
    np.testing.assert_array_equal(m, [-1, -1, -1])


def test_norm2d_is_bit_identical_to_numpy_linalg_norm() -> None:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 2)) * rng.choice([1e-3, 1.0, 100.0], (5000, 1))
    d[:3] = [[np.nan, 1.0], [0.0, 0.0], [3.0, 4.0]]
    ref = np.array([np.linalg.norm(v) for v in d])
    np.testing.assert_array_equal(norm2d(d), ref)
    assert norm2d(np.zeros((0, 2))).shape == (0,)


def test_candidate_pairs_lists_every_same_group_pair_sorted() -> None:
    rng = np.random.default_rng(1)
    pg_, gg_ = rng.integers(0, 3, 20), rng.integers(0, 3, 15)
    pxy, gxy = rng.uniform(0, 5, (20, 2)), rng.uniform(0, 5, (15, 2))
    pp, pg, pd = candidate_pairs(pg_, pxy, gg_, gxy)
    expected = sorted(
        (p, float(np.linalg.norm(pxy[p] - gxy[g])), g)
        for p in range(20)
        for g in range(15)
        if pg_[p] == gg_[g]
    )
    assert list(zip(pp.tolist(), pd.tolist(), pg.tolist(), strict=True)) == expected
