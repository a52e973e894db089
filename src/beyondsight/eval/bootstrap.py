"""Scene bootstrap: how far a figure could move on another val split of the same size.

A second training seed measures the training's spread and costs a training; this measures the
evaluation's, from the files already written. The val scenes are drawn with replacement (each copy
of a scene gets its own scene name and sample tokens, so that a drawn-twice scene is two scenes to
every metric, the planner's timeline included), and mAP, mAP_obs, mAP_unobs, L2 and the collision
rate are recomputed on each draw: Efron and Tibshirani's percentile interval (*An Introduction to
the Bootstrap*, 1993, ch. 13). Scenes, not samples, are the unit: the samples of one scene are
strongly correlated (the same actors, the same occlusions).

Every model is scored on the same draws, so the spread of a *difference* between two models is
paired: ``difference(a, b)`` says in what share of the draws ``a`` beats ``b``. No library does a
paired bootstrap over nuScenes scenes, hence this module; the metrics are `detection` and
`planning`'s own.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from beyondsight.core.constants import DEFAULT_IGNORE_RULE
from beyondsight.eval.detection import evaluate_subsets, subset_specs
from beyondsight.eval.inputs import EvalInputError, load_inputs
from beyondsight.eval.json_fields import read_json_object
from beyondsight.eval.planning import evaluate_planning
from beyondsight.eval.tolerance_apply import gt_tolerance, normalize_tolerance

#: (name, reader of one evaluation): detection subsets by their mAP, planning by L2 and collisions
METRICS: dict[str, Callable[[dict[str, Any]], float]] = {
    "mAP": lambda m: m["detection"]["nuscenes"]["mAP"],
    "mAP_obs": lambda m: m["detection"]["obs"]["mAP"],
    "mAP_unobs": lambda m: m["detection"]["unobs"]["mAP"],
    "L2_avg": lambda m: m["planning"]["all"]["L2"]["avg"],
    "collision_all_avg": lambda m: m["planning"]["all"]["collision_all"]["avg"],
}
#: separates a scene's name (and a sample's token) from the number of its copy in a draw
COPY_MARK = "~"


@dataclass(frozen=True)
class Bootstrap:
    """The metrics of every model on the full split (``value``) and on each draw (``draws``,
    (n, metrics)); ``metrics`` names the columns."""

    metrics: tuple[str, ...]
    value: dict[str, np.ndarray]
    draws: dict[str, np.ndarray]

    def summary(self, level: float = 0.95) -> dict[str, dict[str, dict[str, float]]]:
        """``{model: {metric: {"value", "std", "lo", "hi"}}}``: the percentile interval at ``level``."""
        q = 50 * (1 - level), 50 * (1 + level)
        out: dict[str, dict[str, dict[str, float]]] = {}
        for model, draws in self.draws.items():
            lo, hi = np.nanpercentile(draws, q, axis=0)
            std = np.nanstd(draws, axis=0, ddof=1)
            out[model] = {m: {"value": float(self.value[model][i]), "std": float(std[i]), "lo": float(lo[i]),
                              "hi": float(hi[i])} for i, m in enumerate(self.metrics)}  # fmt: skip
        return out

    def difference(self, a: str, b: str, level: float = 0.95) -> dict[str, dict[str, float]]:
        """``a`` minus ``b`` per metric, paired over the same draws: the full-split difference, its
        percentile interval and the share of draws where ``a`` is higher."""
        q = 50 * (1 - level), 50 * (1 + level)
        d = self.draws[a] - self.draws[b]
        lo, hi = np.nanpercentile(d, q, axis=0)
        share = np.nanmean(d > 0, axis=0)
        full = self.value[a] - self.value[b]
        return {m: {"value": float(full[i]), "lo": float(lo[i]), "hi": float(hi[i]), "share_higher": float(share[i])}
                for i, m in enumerate(self.metrics)}  # fmt: skip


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


def _score(
    gt: Mapping[str, Any], results: Mapping[str, Any], coefficients: Any, ignore_rule: str
) -> np.ndarray:
    """`METRICS` of one split: detection on nuscenes / obs / unobs, planning where there are plans
    (NaN otherwise)."""
    inputs = load_inputs(gt, results)
    g = inputs.gt
    specs = subset_specs(g, gt_tolerance(g.boxes, coefficients), ("nuscenes", "obs", "unobs"), ignore_rule)
    m: dict[str, Any] = {"detection": evaluate_subsets(g, inputs.preds, specs, ignore_rule)}
    if inputs.plans is not None:
        m["planning"] = evaluate_planning(g, inputs.plans)
    out = []
    for read in METRICS.values():
        try:
            value = read(m)
        except KeyError:
            value = None
        out.append(np.nan if value is None else float(value))
    return np.asarray(out)


#: what the forked workers of `scene_bootstrap` read: (gt, results by name, coefficients, rule)
_SHARED: tuple[Any, ...] = ()


def _score_draw(drawn: list[str]) -> list[np.ndarray]:
    """Every model on one draw (in a forked worker: the inputs come from `_SHARED`)."""
    g, res, coefficients, ignore_rule = _SHARED
    return [_score(*resample_scenes(g, r, drawn), coefficients, ignore_rule) for r in res.values()]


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
    if n < 2:
        raise EvalInputError(f"bootstrap: n = {n}; at least 2 draws are needed for a spread")
    g = read_json_object(gt, os.fspath(gt) if not isinstance(gt, Mapping) else "gt")
    res = {
        name: read_json_object(r, os.fspath(r) if not isinstance(r, Mapping) else name)
        for name, r in results.items()
    }
    coefficients = normalize_tolerance(tolerance)
    scenes = list(dict.fromkeys(rec.get("scene") for rec in g["samples"].values()))
    if None in scenes:
        raise EvalInputError("gt: field 'scene': every sample needs its scene for a scene bootstrap")
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(scenes), size=(n, len(scenes)))
    drawn = [[scenes[j] for j in row] for row in picks]
    value = {name: _score(g, r, coefficients, ignore_rule) for name, r in res.items()}
    _SHARED = (g, res, coefficients, ignore_rule)
    try:
        bar = tqdm(total=n, desc="bootstrap", unit="draw", disable=not progress)
        if workers > 1:
            with worker_pool(workers) as pool:
                rows = []
                for row in pool.map(_score_draw, drawn, chunksize=4):
                    rows.append(row)
                    bar.update()
        else:
            rows = []
            for d in drawn:
                rows.append(_score_draw(d))
                bar.update()
        bar.close()
    finally:
        _SHARED = ()
    draws = {name: np.stack([row[k] for row in rows]) for k, name in enumerate(res)}
    return Bootstrap(tuple(METRICS), value, draws)
