"""The adaptive tolerance fit: exact quantile LP, non-negative, recovers known coefficients."""

from __future__ import annotations

import json

import numpy as np
from scipy.optimize import linprog

from beyondsight.core.constants import PAPER_TOLERANCE
from beyondsight.permanence.tolerance_fit import (
    Pairs,
    _dual_lp,
    fit_quantile,
    fit_tolerance_pairs,
    write_tolerance,
)


def _pairs(n: int, beta: tuple[float, float, float], group: str = "vehicle", seed: int = 0) -> Pairs:
    """Errors whose conditional 90 % quantile is exactly x . beta (uniform on [0, x.beta / 0.9])."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.5, 6.0, n)
    v = rng.exponential(4.0, n)
    a = rng.exponential(0.6, n)
    q = beta[0] * t + beta[1] * v * t + beta[2] * a * t**2
    return Pairs(t, v, a, np.full(n, group, dtype=object), q * rng.uniform(0.0, 1.0 / 0.9, n))


def test_fit_recovers_known_coefficients_within_5_percent() -> None:
    truth = (0.0568, 0.1962, 0.2133)  # the paper's vehicle coefficients
    res = fit_tolerance_pairs(_pairs(40_000, truth))
    c = res["coefficients"]["vehicle"]
    for got, want in zip((c["alpha"], c["beta"], c["gamma"]), truth, strict=True):
        assert abs(got - want) <= 0.05 * want


def test_about_ninety_percent_of_pairs_lie_under_the_fit() -> None:
    res = fit_tolerance_pairs(_pairs(20_000, (0.1, 0.2, 0.2)))
    assert abs(res["fraction_under"]["vehicle"] - 0.9) < 0.01
    assert abs(res["fraction_above"]["vehicle"] - 0.1) < 0.01


def test_coefficients_are_never_negative() -> None:
    p = _pairs(5_000, (0.3, 0.1, 0.1))
    p.error = np.maximum(p.error - 0.2 * p.t, 0.0)  # error that shrinks with t: alpha would go negative
    c = fit_tolerance_pairs(p)["coefficients"]["vehicle"]
    assert min(c.values()) >= 0.0


def test_dual_equals_the_primal_lp() -> None:
    p = _pairs(600, (0.1, 0.2, 0.3), seed=3)
    x, y = p.design(), p.error
    n = len(y)
    primal = linprog(
        np.r_[np.zeros(3), 0.9 * np.ones(n), 0.1 * np.ones(n)],
        A_eq=np.hstack([x, np.eye(n), -np.eye(n)]),
        b_eq=y,
        bounds=[(0, None)] * (3 + 2 * n),
        method="highs",
    )
    assert np.allclose(_dual_lp(x, y, 0.9), primal.x[:3], atol=1e-7)


def test_preprocessed_fit_equals_the_full_lp() -> None:
    p = _pairs(90_000, (0.05, 0.2, 0.2), seed=4)
    x, y = p.design(), p.error + np.random.default_rng(5).normal(0, 0.05, len(p.error))
    assert np.allclose(fit_quantile(x, y), _dual_lp(x, y, 0.9), atol=1e-7)


def test_groups_without_pairs_keep_the_paper_coefficients_and_json_has_no_nan(tmp_path) -> None:
    res = fit_tolerance_pairs(_pairs(2_000, (0.1, 0.2, 0.2), group="vehicle"))
    for g in ("cyclist", "pedestrian"):
        c = res["coefficients"][g]
        assert (c["alpha"], c["beta"], c["gamma"]) == PAPER_TOLERANCE[g]
        assert "paper" in res["notes"][g]
    path = write_tolerance(res, tmp_path / "tolerance.json")
    json.loads(path.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_no_pairs_at_all() -> None:
    empty = Pairs(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=object), np.zeros(0))
    res = fit_tolerance_pairs(empty)
    assert all(res["n_pairs"][g] == 0 for g in ("vehicle", "cyclist", "pedestrian"))
    assert res["coefficients"]["vehicle"]["beta"] == PAPER_TOLERANCE["vehicle"][1]
