"""Scene bootstrap: how far a figure could move on another val split of the same size.

A second training seed measures the training's spread and costs a training; this measures the
evaluation's, from the files already written. The val scenes are drawn with replacement and mAP,
mAP_obs, mAP_unobs, L2 and the collision rate are recomputed on each draw: Efron and Tibshirani's
percentile interval (*An Introduction to the Bootstrap*, 1993, ch. 13). Scenes, not samples, are
the unit: the samples of one scene are strongly correlated (the same actors, the same occlusions).
A draw is scored on the arrays loaded and matched once: a prediction's match depends on its own
sample alone, so a draw only ranks the drawn predictions again and recomputes AP
(`resample_scenes` builds the same split as files, with a copy of a scene renamed, and `evaluate`
on it gives the same detection figures bit for bit; the tests hold the two together); the plan's
figures are means over samples, each sample's error its own.

A class with no GT box in a draw scores AP 0 there, as the devkit scores it (`ap.py`): on a small
split with rare classes, draws that miss a class score lower than the full split, so the interval
sits below the full split's value. That is what another split of this size would show; the paired
differences below cancel most of it.

Every model is scored on the same draws, so the spread of a *difference* between two models is
paired: ``difference(a, b)`` says in what share of the draws ``a`` beats ``b``. No library does a
paired bootstrap over nuScenes scenes, hence this module; the metrics are `detection` and
`planning`'s own.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from beyondsight.core.constants import DEFAULT_IGNORE_RULE
from beyondsight.core.types import NDArrayFloat, NDArrayInt
from beyondsight.eval.detection import SubsetMatches, check_ignore_rule, match_subsets, subset_specs
from beyondsight.eval.inputs import EvalInputError, load_gt, load_results, with_parts
from beyondsight.eval.json_fields import read_json_object
from beyondsight.eval.optional_inputs import PLAN_STEPS, load_plans
from beyondsight.eval.planning import by_horizon, complete_samples, plan_errors
from beyondsight.eval.tolerance_apply import gt_tolerance, normalize_tolerance

#: the figures each draw recomputes (`Bootstrap.metrics`): the devkit subset's mAP, the paper's
#: obs / unobs mAP, and the plan's L2 and collision rate against all GT boxes, each the "avg" column
METRICS: tuple[str, ...] = ("mAP", "mAP_obs", "mAP_unobs", "L2_avg", "collision_all_avg")
#: separates a scene's name (and a sample's token) from the number of its copy in a draw
COPY_MARK = "~"


@dataclass(frozen=True)
class Bootstrap:
    """The metrics of every model on the full split (``value``) and on each draw (``draws``,
    (n, metrics)); ``metrics`` names the columns."""

    metrics: tuple[str, ...]
    value: dict[str, np.ndarray]
    draws: dict[str, np.ndarray]
    seed: int = 0
    ignore_rule: str = DEFAULT_IGNORE_RULE

    def to_json(self, level: float = 0.95, pairs: Sequence[tuple[str, str]] | None = None) -> dict[str, Any]:
        """``bootstrap.json``: the draws' settings, `summary` and the `difference` of each of
        ``pairs`` (default: every pair, in the models' order) as ``"a - b"``; NaN as null."""
        from beyondsight.eval.evaluate import json_safe

        names = list(self.draws)
        pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]] if pairs is None else pairs
        n = len(next(iter(self.draws.values()))) if self.draws else 0
        return json_safe({"level": level, "n": n, "seed": self.seed, "ignore_rule": self.ignore_rule,
                          "models": self.summary(level),
                          "differences": {f"{a} - {b}": self.difference(a, b, level) for a, b in pairs}})  # fmt: skip

    def summary(self, level: float = 0.95) -> dict[str, dict[str, dict[str, float]]]:
        """``{model: {metric: {"value", "std", "lo", "hi"}}}``: the percentile interval at ``level``
        (NaN for a figure the model has not, e.g. L2 without plans)."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for model, draws in self.draws.items():
            lo, hi, std = _spread(draws, level)
            out[model] = {m: {"value": float(self.value[model][i]), "std": std[i], "lo": lo[i], "hi": hi[i]}
                          for i, m in enumerate(self.metrics)}  # fmt: skip
        return out

    def difference(self, a: str, b: str, level: float = 0.95) -> dict[str, dict[str, float]]:
        """``a`` minus ``b`` per metric, paired over the same draws: the full-split difference, its
        percentile interval and the share of draws where ``a`` is higher."""
        d = self.draws[a] - self.draws[b]
        lo, hi, _ = _spread(d, level)
        full = self.value[a] - self.value[b]
        return {m: {"value": float(full[i]), "lo": lo[i], "hi": hi[i],
                    "share_higher": float(np.mean(d[:, i] > 0)) if np.isfinite(d[:, i]).any() else np.nan}
                for i, m in enumerate(self.metrics)}  # fmt: skip


def _spread(draws: np.ndarray, level: float) -> tuple[list[float], list[float], list[float]]:
    """Per column of ``draws`` (n, metrics): the percentile interval at ``level`` and the standard
    deviation over the finite draws; NaN for a column with fewer than two."""
    rows = []
    for col in draws.T:
        x = col[np.isfinite(col)]
        if len(x) < 2:
            rows.append((np.nan, np.nan, np.nan))
        else:
            lo, hi = np.percentile(x, [50 * (1 - level), 50 * (1 + level)])
            rows.append((float(lo), float(hi), float(np.std(x, ddof=1))))
    lo, hi, std = (list(c) for c in zip(*rows, strict=True))
    return lo, hi, std


def resample_scenes(
    gt: Mapping[str, Any], results: Mapping[str, Any], scenes: Sequence[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """gt.json and results.json content of the split made of ``scenes`` (names may repeat): the
    k-th copy of a scene is renamed ``scene~k`` and its samples ``token~k``."""
    by_scene: dict[str, list[str]] = {}
    for tok, rec in gt["samples"].items():
        by_scene.setdefault(rec.get("scene"), []).append(tok)
    unknown = [s for s in scenes if s not in by_scene]
    if unknown:
        raise EvalInputError(f"gt: scene {unknown[0]!r}: field 'scene': no sample of the ground truth has it")
    copies: dict[str, int] = {}
    samples: dict[str, Any] = {}
    boxes: dict[str, Any] = {}
    plans: dict[str, Any] = {}
    res, res_plans = results["results"], results.get("plans")
    for scene in scenes:
        k = copies[scene] = copies.get(scene, -1) + 1
        for tok in by_scene[scene]:
            new = f"{tok}{COPY_MARK}{k}"
            samples[new] = dict(gt["samples"][tok], scene=f"{scene}{COPY_MARK}{k}")
            boxes[new] = res[tok]
            if res_plans is not None:
                plans[new] = res_plans[tok]
    out_res: dict[str, Any] = {"results": boxes}
    if res_plans is not None:
        out_res["plans"] = plans
    return {"samples": samples, "meta": gt.get("meta", {})}, out_res


class _SampleIndex:
    """Where each sample's records lie in a struct-of-arrays (`GTBoxes`, `PredBoxes`, `BikeRacks`),
    found once: the arrays do not change between draws."""

    def __init__(self, sample: NDArrayInt, n_samples: int) -> None:
        self.by_sample = np.argsort(sample, kind="stable")
        self.counts = np.bincount(sample, minlength=n_samples)
        self.starts = np.cumsum(self.counts) - self.counts

    def rows(self, order: NDArrayInt) -> tuple[NDArrayInt, NDArrayInt]:
        """Rows of the records of the samples ``order`` (old indices, repeats allowed), sample by
        sample and in their own order within a sample, and each row's new sample index."""
        lengths = self.counts[order]
        new_sample = np.repeat(np.arange(len(order)), lengths)
        offset = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
        return self.by_sample[np.repeat(self.starts[order], lengths) + offset], new_sample


@dataclass(frozen=True)
class _Model:
    """One model's detection matching on the full split, where each of its predictions lies, and
    its plan's errors per sample (None without plans)."""

    matches: SubsetMatches
    index: _SampleIndex
    plan_l2: NDArrayFloat | None  # (S, 6), NaN where the sample is not scored
    plan_collision: NDArrayFloat | None  # (S, 6) collisions with any GT box the logged path has not


@dataclass(frozen=True)
class _Inputs:
    """The ground truth and every model, read, checked and matched once."""

    sample_tokens: tuple[str, ...]
    boxes: _SampleIndex
    models: dict[str, _Model]
    ignore_rule: str

    def score(self, order: NDArrayInt) -> list[np.ndarray]:
        """`METRICS` of every model on the split made of the samples ``order`` (old indices,
        repeated for a scene drawn more than once), exactly as `evaluate` scores that split: a
        prediction's match depends on its own sample alone, so the full split's matching is kept
        and only the ranking and AP are redone (`SubsetMatches.split_mean_aps`); planning is the
        mean of the samples' own errors (a plan's error depends on its sample alone)."""
        box_rows, _ = self.boxes.rows(order)
        out = []
        for m in self.models.values():
            row = [*m.matches.split_mean_aps(box_rows, m.index.rows(order)[0]), np.nan, np.nan]
            if m.plan_l2 is not None and m.plan_collision is not None:
                scored = order[np.isfinite(m.plan_l2[order, 0])]
                if len(scored):
                    row[3] = by_horizon(m.plan_l2[scored].mean(axis=0))["avg"]
                    row[4] = by_horizon(m.plan_collision[scored].mean(axis=0))["avg"]
            out.append(np.asarray([np.nan if v is None else float(v) for v in row]))
        return out


def _load(
    gt: Mapping[str, Any],
    results: Mapping[str, Mapping[str, Any] | str | os.PathLike[str]],
    coefficients: Any,
    ignore_rule: str,
) -> _Inputs:
    """The ground truth and every model's inputs, read and checked once (as `evaluate` reads them,
    less the forecasts, which no figure here uses), and matched once. A results file given as a
    path is read only while its model is loaded: six parsed files of 300 boxes a sample would not
    fit in memory together, their arrays do."""
    g = load_gt(gt)
    n = len(g.sample_tokens)
    specs = subset_specs(g, gt_tolerance(g.boxes, coefficients), ("nuscenes", "obs", "unobs"), ignore_rule)
    models = {}
    for name, source in results.items():
        r = read_json_object(source, os.fspath(source) if not isinstance(source, Mapping) else name)
        preds = load_results(r, g, name, trajectories=False)
        l2 = coll = None
        if "plans" in r:
            if g.ego_futures is None:
                g = with_parts(g, gt, ("timeline", "ego_futures"))
            idx = np.flatnonzero(complete_samples(g))
            l2, coll = np.full((n, PLAN_STEPS), np.nan), np.full((n, PLAN_STEPS), np.nan)
            l2[idx], _, coll[idx] = plan_errors(g, load_plans(r["plans"], g.sample_tokens), idx)
        matches = match_subsets(g, preds, specs, ignore_rule)
        models[name] = _Model(matches, _SampleIndex(preds.sample, n), l2, coll)
        del r, preds
    return _Inputs(g.sample_tokens, _SampleIndex(g.boxes.sample, n), models, ignore_rule)


#: what the forked workers of `scene_bootstrap` read
_SHARED: _Inputs | None = None


def _score_draw(order: NDArrayInt) -> list[np.ndarray]:
    """Every model on one draw (in a forked worker: the inputs come from `_SHARED`)."""
    assert _SHARED is not None
    return _SHARED.score(order)


def scene_bootstrap(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Mapping[str, Any] | str | os.PathLike[str]],
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    n: int = 200,
    seed: int = 0,
    ignore_rule: str = DEFAULT_IGNORE_RULE,
    progress: bool = False,
    workers: int = 1,
) -> Bootstrap:
    """`METRICS` of each model of ``results`` (name -> results.json) on the full split of ``gt``
    and on ``n`` scene draws with replacement (the same draws for every model; ``seed``), in
    ``workers`` forked processes (the draws and their order do not depend on it)."""
    from tqdm import tqdm

    from beyondsight.core.workers import worker_pool

    global _SHARED
    check_ignore_rule(ignore_rule)
    if n < 2:
        raise EvalInputError(f"bootstrap: n = {n}; at least 2 draws are needed for a spread")
    g_raw = read_json_object(gt, os.fspath(gt) if not isinstance(gt, Mapping) else "gt")
    inputs = _load(g_raw, results, normalize_tolerance(tolerance), ignore_rule)
    scene_of = np.asarray([g_raw["samples"][t].get("scene") for t in inputs.sample_tokens], dtype=object)
    if any(sc is None for sc in scene_of):
        raise EvalInputError("gt: field 'scene': every sample needs its scene for a scene bootstrap")
    scenes = list(dict.fromkeys(scene_of))
    samples_of = [np.flatnonzero(scene_of == sc) for sc in scenes]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(scenes), size=(n, len(scenes)))
    orders = [np.concatenate([samples_of[j] for j in row]) for row in picks]
    value = dict(zip(inputs.models, inputs.score(np.arange(len(scene_of))), strict=True))
    _SHARED = inputs
    rows: list[list[np.ndarray]] = []
    try:
        with tqdm(total=n, desc="bootstrap", unit="draw", disable=not progress) as bar:
            if workers > 1:
                with worker_pool(workers) as pool:
                    for row in pool.map(_score_draw, orders, chunksize=4):
                        rows.append(row)
                        bar.update()
            else:
                for order in orders:
                    rows.append(inputs.score(order))
                    bar.update()
    finally:
        _SHARED = None
    draws = {name: np.stack([row[k] for row in rows]) for k, name in enumerate(inputs.models)}
    return Bootstrap(METRICS, value, draws, seed, ignore_rule)
