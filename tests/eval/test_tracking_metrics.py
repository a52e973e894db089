"""The vectorised per-track metrics equal nuscenes-devkit's own (frag, TID, LGD and all others)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nuscenes.eval.tracking.constants import MOT_METRIC_MAP
from nuscenes.eval.tracking.mot import MOTAccumulatorCustom
from nuscenes.eval.tracking.utils import create_motmetrics as devkit_create

from beyondsight.eval.tracking_metrics import create_motmetrics


def _accumulator(seed: int) -> object:
    """Random scenes of objects that appear, vanish, reappear, get matched, missed and switched."""
    rng = np.random.default_rng(seed)
    accs = []
    for _scene in range(int(rng.integers(1, 4))):
        acc = MOTAccumulatorCustom()
        n_obj = int(rng.integers(1, 7))
        frame = 0
        for _t in range(int(rng.integers(3, 15))):
            gt = [f"o{k}" for k in range(n_obj) if rng.random() < 0.8]
            hyp = [f"h{k}" for k in range(int(rng.integers(0, n_obj + 2)))]
            if not gt and not hyp:
                continue
            d = rng.uniform(0, 3, (len(gt), len(hyp)))
            d[d >= 2.0] = np.nan
            acc.update(gt, hyp, d if len(gt) and len(hyp) else np.ones((0, 0)), frameid=frame)
            frame += 1
        accs.append(acc)
    return MOTAccumulatorCustom.merge_event_dataframes(accs)


@pytest.mark.parametrize("seed", range(40))
def test_all_metrics_equal_the_devkits(seed: int) -> None:
    acc = _accumulator(seed)
    names = list(MOT_METRIC_MAP.keys())
    ours = create_motmetrics().compute(acc, metrics=names, name="t")
    ref = devkit_create().compute(acc, metrics=names, name="t")
    for name in names:
        a, b = float(ours[name].iloc[0]), float(ref[name].iloc[0])
        assert (math.isnan(a) and math.isnan(b)) or a == b, (name, a, b)


def test_the_cases_exercise_gaps_fragments_and_unmatched_tracks() -> None:
    names = ["num_fragmentations_custom", "tid", "lgd"]
    seen = {n: set() for n in names}
    for seed in range(40):
        out = devkit_create().compute(_accumulator(seed), metrics=names, name="t")
        for n in names:
            v = float(out[n].iloc[0])
            seen[n].add("nan" if math.isnan(v) else ("zero" if v == 0 else "positive"))
    assert seen["num_fragmentations_custom"] >= {"zero", "positive"}
    assert seen["tid"] >= {"zero", "positive"} and "positive" in seen["lgd"]


def test_tracks_never_matched_give_nan_as_the_devkit() -> None:
    acc = MOTAccumulatorCustom()
    for frame in range(4):
        acc.update(["a", "b"], ["x"], np.full((2, 1), np.nan), frameid=frame)
    acc = MOTAccumulatorCustom.merge_event_dataframes([acc])
    names = ["num_fragmentations_custom", "tid", "lgd"]
    ours = create_motmetrics().compute(acc, metrics=names, name="t")
    ref = devkit_create().compute(acc, metrics=names, name="t")
    assert float(ref["tid"].iloc[0]) != float(ref["tid"].iloc[0])  # NaN
    for n in names:
        a, b = float(ours[n].iloc[0]), float(ref[n].iloc[0])
        assert (math.isnan(a) and math.isnan(b)) or a == b, n
