"""The learned prior: it learns what constant velocity misses, persists, and knows its limits."""

from __future__ import annotations

import numpy as np

from beyondsight.permanence import forecast as F
from beyondsight.permanence.gaps import backward_states


def _braking_tracks(rng: np.random.Generator, n: int):
    """Vehicles braking at 1.5 m/s^2 from random speeds: constant velocity overshoots."""
    out = []
    for _ in range(n):
        v0 = rng.uniform(6, 14)
        t = np.arange(20) * 0.5
        x = np.where(t < v0 / 1.5, v0 * t - 0.75 * t**2, v0**2 / 3.0)
        xy = np.stack([x, np.zeros_like(x)], 1) + rng.normal(0, 0.02, (20, 2))
        out.append((np.arange(20), t, xy, backward_states(t, xy, np.zeros(20), False)))
    return out


def _data(tracks):
    parts = [F.training_windows(*tr) for tr in tracks]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def test_prior_beats_constant_velocity_on_held_out_braking() -> None:
    rng = np.random.default_rng(0)
    prior = F.ForecastPrior.fit({"vehicle": _data(_braking_tracks(rng, 80))})
    x, y, m = _data(_braking_tracks(rng, 30))
    res, conf = prior.predict("vehicle", x)
    far = m[:, 8:]
    e_cv = np.hypot(*y.transpose(2, 0, 1))[:, 8:][far].mean()
    e_p = np.hypot(*(y - res).transpose(2, 0, 1))[:, 8:][far].mean()
    assert e_p < 0.5 * e_cv
    assert np.median(conf) > 0.01


def test_save_and_load_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(1)
    prior = F.ForecastPrior.fit({"vehicle": _data(_braking_tracks(rng, 40))}, meta={"key": "k"})
    prior.save(tmp_path / "p.npz")
    back = F.ForecastPrior.load(tmp_path / "p.npz")
    x, _, _ = _data(_braking_tracks(rng, 3))
    assert np.array_equal(prior.predict("vehicle", x)[0], back.predict("vehicle", x)[0])
    assert back.meta["key"] == "k" and "pedestrian" not in back.groups


def test_out_of_distribution_features_get_low_confidence() -> None:
    rng = np.random.default_rng(2)
    prior = F.ForecastPrior.fit({"vehicle": _data(_braking_tracks(rng, 40))})
    x, _, _ = _data(_braking_tracks(rng, 2))
    odd = x[:1].copy()
    odd[0, 1:] *= 50.0
    assert prior.predict("vehicle", odd)[1][0] < F.MIN_CONFIDENCE


def test_unknown_group_has_no_prior() -> None:
    res, conf = F.ForecastPrior().predict("vehicle", np.zeros((3, len(F.FEATURE_NAMES))))
    assert np.all(res == 0) and np.all(conf == 0)


def test_stationary_and_static_actors_stay() -> None:
    t = np.arange(4) * 0.5
    xy = np.stack([0.1 * t, np.zeros(4)], 1)
    st = backward_states(t, xy, np.zeros(4), False).take(np.array([3]))
    hist, mask = F.history(np.array([3]), np.arange(4), xy, st)
    steps = np.arange(1, 5)[None]
    ex = F.extrapolate(None, st, hist, mask, ["car"], steps, steps * 0.5)
    assert ex.method[0] == "stationary" and np.allclose(ex.x, xy[3, 0])


def test_kinematic_fallback_without_a_prior_is_constant_velocity_when_steady() -> None:
    t = np.arange(4) * 0.5
    xy = np.stack([5.0 * t, np.zeros(4)], 1)
    st = backward_states(t, xy, np.zeros(4), False).take(np.array([3]))
    hist, mask = F.history(np.array([3]), np.arange(4), xy, st)
    steps = np.arange(1, 13)[None]
    ex = F.extrapolate(None, st, hist, mask, ["car"], steps, steps * 0.5)
    assert ex.method[0] == "kinematic"
    assert np.allclose(ex.x[0], 7.5 + 2.5 * np.arange(1, 13), atol=1e-6)
