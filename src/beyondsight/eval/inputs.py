"""Load and validate ``gt.json`` and ``results.json`` into struct-of-arrays (docs/design.md §3.3, §3.4).

Every metric in `beyondsight.eval` works on the arrays built here, never on per-box dicts.

What is checked, and why (nuscenes-devkit 1.2.0 asserts most of it, with less helpful messages):

* ``results`` must hold exactly the samples of ``gt`` (the devkit asserts "Samples in split doesn't
  match samples in predictions"); an empty list is a valid entry.
* at most `MAX_BOXES_PER_SAMPLE` (500) predictions per sample (devkit `load_prediction`).
* ``translation`` (3), ``size`` (3), ``rotation`` (4, ``[w, x, y, z]``) finite; sizes > 0 (the
  devkit's `scale_iou` asserts it at match time); ``velocity`` (2) finite or NaN (NaN means "no
  velocity estimate" and is allowed as in the devkit; ``null`` is read as NaN), never infinite.
* ``detection_name`` one of the 10 classes; ``attribute_name`` one of the 8 attributes or ``''``;
  ``detection_score`` a finite number; a box's own ``sample_token``, when given, equals its key.
* optional prediction fields: ``trajs`` ``(K, 12, 2)`` finite with ``traj_scores`` ``(K,)``,
  ``observability_score`` finite.
* GT: ``num_pts`` a non-negative integer, ``unobs_duration`` >= 0, ``last_obs_speed`` and
  ``last_obs_accel`` finite; missing permanence fields default to an observable box
  (``observable = num_pts > 0``, duration/speed/acceleration 0).

A violation raises `EvalInputError` (a `ValueError`) with one line naming the sample token, the box
index within the sample and the field. Validation is vectorized; the per-box walk only runs to name
the first offender once a vectorized check has failed.

The ego distance of a box is the devkit's `add_center_dist` + `EvalBox.ego_dist`: the BEV norm of
``box.translation - ego_translation`` of its sample. Yaw is the devkit's ``atan2(R[1,0], R[0,0])``,
computed with its own floating-point operations (`devkit_yaw`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import ATTRIBUTE_NAMES, DETECTION_NAMES
from beyondsight.core.constants import MAX_BOXES_PER_SAMPLE
from beyondsight.core.types import NDArrayBool, NDArrayFloat, NDArrayInt
from beyondsight.eval.box_geometry import devkit_yaw, ego_dist
from beyondsight.eval.json_fields import (
    BoxFields,
    EvalInputError,
    input_name,
    read_json_object,
    samples_mapping,
)
from beyondsight.eval.optional_inputs import (
    TRAJ_STEPS,
    BoxFutures,
    EgoFutures,
    load_box_futures,
    load_ego_futures,
    load_plans,
    prediction_fields,
)
from beyondsight.eval.timeline import Timeline, scene_timeline
from beyondsight.nuscenes.schema import PROVENANCES

__all__ = [
    "TRAJ_STEPS",
    "BikeRacks",
    "BoxArrays",
    "BoxFutures",
    "EgoFutures",
    "EvalInputError",
    "EvalInputs",
    "GTBoxes",
    "GroundTruth",
    "PredBoxes",
    "devkit_yaw",
    "load_gt",
    "load_inputs",
    "load_results",
    "read_json_object",
]

_CLASS_INDEX = {name: i for i, name in enumerate(DETECTION_NAMES)}
#: attribute index; '' (no attribute) is -1.
_ATTR_INDEX = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}
_ATTR_INDEX[""] = -1


@dataclass(frozen=True)
class BoxArrays:
    """Boxes of a split as struct-of-arrays; N boxes, in file order (sample by sample, list order).

    sample: (N,) index into the split's ``sample_tokens``; index_in_sample: (N,) position in the
    sample's list; detection_class: (N,) index into `DETECTION_NAMES`; translation (N, 3), size
    (N, 3) as w, l, h, rotation (N, 4) ``[w, x, y, z]``, yaw (N,), velocity (N, 2) (NaN allowed);
    attribute: (N,) index into `ATTRIBUTE_NAMES`, -1 for ''; ego_dist: (N,) BEV distance to the ego.
    """

    sample: NDArrayInt
    index_in_sample: NDArrayInt
    detection_class: NDArrayInt
    translation: NDArrayFloat
    size: NDArrayFloat
    rotation: NDArrayFloat
    yaw: NDArrayFloat
    velocity: NDArrayFloat
    attribute: NDArrayInt
    ego_dist: NDArrayFloat

    def __len__(self) -> int:
        return int(self.sample.shape[0])


@dataclass(frozen=True)
class GTBoxes(BoxArrays):
    """Ground-truth boxes: `BoxArrays` plus num_pts (N,) int, observable (N,) bool, unobs_duration,
    last_obs_speed, last_obs_accel (N,) float, instance_token (N,) str (object array)."""

    num_pts: NDArrayInt
    observable: NDArrayBool
    unobs_duration: NDArrayFloat
    last_obs_speed: NDArrayFloat
    last_obs_accel: NDArrayFloat
    instance_token: npt.NDArray[np.object_]


@dataclass(frozen=True)
class PredBoxes(BoxArrays):
    """Predicted boxes: `BoxArrays` plus score (N,) float (``detection_score``) and the optional
    fields of `optional_inputs.prediction_fields`: tracking_id (N,) str or None, tracking_score (N,),
    observability_score (N,) NaN where absent, trajs (N,) (K, 12, 2) arrays or None, traj_scores
    (N,) (K,) arrays or None."""

    score: NDArrayFloat
    tracking_id: npt.NDArray[np.object_]
    tracking_score: NDArrayFloat
    observability_score: NDArrayFloat
    trajs: npt.NDArray[np.object_]
    traj_scores: npt.NDArray[np.object_]

    def has_tracking(self) -> bool:
        """Whether some box carries a ``tracking_id`` (else tracking is skipped)."""
        return any(t is not None for t in self.tracking_id)

    def has_trajectories(self) -> bool:
        """Whether some box carries ``trajs`` (else motion is skipped)."""
        return any(t is not None for t in self.trajs)


@dataclass(frozen=True)
class BikeRacks:
    """Bike racks of the split: sample (R,), translation (R, 3), size (R, 3), rotation (R, 4)."""

    sample: NDArrayInt
    translation: NDArrayFloat
    size: NDArrayFloat
    rotation: NDArrayFloat


#: the parts of gt.json only some metrics need, as `load_gt` ``need`` names them.
GT_PARTS: Final[tuple[str, ...]] = ("timeline", "futures", "ego_futures")


@dataclass(frozen=True)
class GroundTruth:
    """A loaded ``gt.json``: sample tokens in file order, their ego translations (S, 3), the boxes,
    the bike racks, and the parts of `GT_PARTS` that were asked for (None otherwise): the samples'
    `Timeline` (tracking, planning), the boxes' `BoxFutures` (motion) and the samples'
    `EgoFutures` (planning)."""

    sample_tokens: tuple[str, ...]
    ego_translation: NDArrayFloat
    boxes: GTBoxes
    bike_racks: BikeRacks
    timeline: Timeline | None = None
    futures: BoxFutures | None = None
    ego_futures: EgoFutures | None = None

    def require(self, part: str, metric: str) -> Any:
        """The part ``part`` of `GT_PARTS`, or a `ValueError` saying how to load it."""
        value = getattr(self, part)
        if value is None:
            raise ValueError(f"{metric} needs the ground truth loaded with load_gt(..., need=({part!r},))")
        return value

    @property
    def sample_index(self) -> dict[str, int]:
        return {tok: i for i, tok in enumerate(self.sample_tokens)}


# --------------------------------------------------------------------------------------------------
# reading


def _common(bx: BoxFields, ego: NDArrayFloat) -> dict[str, Any]:
    translation = bx.vectors("translation", 3)
    size = bx.vectors("size", 3, positive=True)
    rotation = bx.vectors("rotation", 4)
    zero = ~(np.abs(rotation).max(axis=1, initial=0.0) > 0)
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise bx.fail(i, "rotation", "the zero quaternion is not a rotation")
    # null velocity components read as NaN ("no estimate"), as JSON has no NaN literal
    vel_col = [
        [math.nan if x is None else x for x in v] if isinstance(v, list) and None in v else v
        for v in bx.column("velocity")
    ]
    velocity = bx.vectors("velocity", 2, allow_nan=True, col=vel_col)
    return {
        "sample": bx.sample,
        "index_in_sample": bx.index_in_sample,
        "detection_class": bx.names("detection_name", _CLASS_INDEX),
        "translation": translation,
        "size": size,
        "rotation": rotation,
        "yaw": devkit_yaw(rotation),
        "velocity": velocity,
        "attribute": bx.names("attribute_name", _ATTR_INDEX, default=""),
        "ego_dist": ego_dist(translation, ego, bx.sample),
    }


#: the values gt.json may hold in ``provenance`` (docs/design.md §3.2) and ``command`` (0 right, 1 left, 2 straight).
COMMANDS = frozenset({0, 1, 2})


def load_gt(
    gt: GroundTruth | Mapping[str, Any] | str | os.PathLike[str],
    name: str | None = None,
    need: Collection[str] = (),
) -> GroundTruth:
    """Read and validate ``gt.json`` (a path or the loaded dict) into a `GroundTruth` with the
    parts ``need`` of `GT_PARTS`; messages name ``name`` (default: the path, or "gt")."""
    unknown = [p for p in need if p not in GT_PARTS]
    if unknown:
        raise ValueError(f"unknown ground-truth part {unknown[0]!r}; known: {', '.join(GT_PARTS)}")
    if isinstance(gt, GroundTruth):
        for part in need:
            gt.require(part, "load_gt")
        return gt
    what = input_name(gt, "gt", name)
    data = read_json_object(gt, what)
    samples = samples_mapping(data, "samples", what)
    tokens = tuple(samples.keys())
    ego = np.zeros((len(tokens), 3))
    per_sample: list[Sequence[Any]] = []
    racks: list[Any] = []
    rack_sample: list[int] = []
    for s, tok in enumerate(tokens):
        rec = samples[tok]
        if not isinstance(rec, Mapping):
            raise EvalInputError(f"{what}: sample {tok!r}: must be an object")
        e = rec.get("ego_translation")
        try:
            ego[s] = np.asarray(e, dtype=np.float64)
        except (ValueError, TypeError):
            raise EvalInputError(
                f"{what}: sample {tok!r}: field 'ego_translation': must be 3 numbers, got {e!r}"
            ) from None
        if not np.isfinite(ego[s]).all():
            raise EvalInputError(f"{what}: sample {tok!r}: field 'ego_translation': not finite: {e!r}")
        cmd = rec.get("command", 0)
        if type(cmd) is not int or cmd not in COMMANDS:
            raise EvalInputError(f"{what}: sample {tok!r}: field 'command': must be 0, 1 or 2, got {cmd!r}")
        boxes = rec.get("boxes", [])
        if not isinstance(boxes, list):
            raise EvalInputError(f"{what}: sample {tok!r}: field 'boxes': must be a list")
        per_sample.append(boxes)
        br = rec.get("bike_racks", [])
        if not isinstance(br, list):
            raise EvalInputError(f"{what}: sample {tok!r}: field 'bike_racks': must be a list")
        racks.extend(br)
        rack_sample.extend([s] * len(br))

    bx = BoxFields(what, tokens, per_sample)
    bx.check_dicts()
    common = _common(bx, ego)
    num_pts_col = bx.column("num_pts")
    for i, x in enumerate(num_pts_col):
        if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < 2**63:
            if not (isinstance(x, float) and x.is_integer() and 0 <= x < 2**63):
                raise bx.fail(i, "num_pts", f"must be a non-negative integer, got {x!r}")
    num_pts = np.array(num_pts_col, dtype=np.int64).reshape(-1)
    obs_col = bx.column("observable", None, required=False)
    if any(o is not None and not isinstance(o, bool) for o in obs_col):
        i = next(i for i, o in enumerate(obs_col) if o is not None and not isinstance(o, bool))
        raise bx.fail(i, "observable", f"must be true or false, got {obs_col[i]!r}")
    observable = np.array(
        [(n > 0) if o is None else o for o, n in zip(obs_col, num_pts_col, strict=True)], dtype=bool
    ).reshape(-1)
    prov_col = bx.column("provenance", "observable", required=False)
    bad = next((i for i, v in enumerate(prov_col) if type(v) is not str or v not in PROVENANCES), None)
    if bad is not None:
        known = ", ".join(sorted(PROVENANCES))
        raise bx.fail(bad, "provenance", f"must be one of {known}, got {prov_col[bad]!r}")
    instance = np.empty(len(bx.boxes), dtype=object)
    instance[:] = bx.column("instance_token", "", required=False)
    boxes = GTBoxes(
        **common,
        num_pts=num_pts,
        observable=observable,
        unobs_duration=bx.scalars("unobs_duration", default=0.0, nonneg=True),
        last_obs_speed=bx.scalars("last_obs_speed", default=0.0),
        last_obs_accel=bx.scalars("last_obs_accel", default=0.0),
        instance_token=instance,
    )

    rk = BoxFields(what + " bike_racks", tokens, [])
    rk.boxes = racks
    rk.sample = np.array(rack_sample, dtype=np.int64)
    rk.index_in_sample = np.zeros(len(racks), dtype=np.int64)
    if racks:
        rk.check_dicts()
        rk_rot = rk.vectors("rotation", 4)
        if (np.sum(rk_rot * rk_rot, axis=1) == 0).any():
            i = int(np.flatnonzero(np.sum(rk_rot * rk_rot, axis=1) == 0)[0])
            raise rk.fail(i, "rotation", "the zero quaternion is not a rotation")
        bike = BikeRacks(rk.sample, rk.vectors("translation", 3), rk.vectors("size", 3), rk_rot)
    else:
        bike = BikeRacks(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))
    return with_parts(GroundTruth(tokens, ego, boxes, bike), data, need)


def load_results(
    results: PredBoxes | Mapping[str, Any] | str | os.PathLike[str],
    gt: GroundTruth,
    name: str | None = None,
    trajectories: bool = True,
) -> PredBoxes:
    """Read and validate ``results.json`` (a path or the loaded dict) against the samples of ``gt``;
    messages name ``name`` (default: the path, or "results"). ``trajectories=False`` neither reads
    nor checks the boxes' ``trajs`` / ``traj_scores`` (the slowest fields to read: 12 x 2 x K
    numbers a box), for a caller that scores no forecast.

    Boxes keep the file's order (samples in the order of ``results``, boxes in list order): the
    devkit breaks score ties by that order.
    """
    if isinstance(results, PredBoxes):
        return results
    what = input_name(results, "results", name)
    data = read_json_object(results, what)
    res = samples_mapping(data, "results", what)
    index = gt.sample_index
    for tok in gt.sample_tokens:
        if tok not in res:
            raise EvalInputError(
                f"{what}: sample {tok!r}: field 'results': missing (every GT sample needs an entry, "
                "an empty list is fine)"
            )
    if len(res) != len(index):
        extra = next(t for t in res if t not in index)
        raise EvalInputError(f"{what}: sample {extra!r}: field 'results': not a sample of the ground truth")
    tokens = tuple(res.keys())
    per_sample: list[Sequence[Any]] = []
    for tok in tokens:
        lst = res[tok]
        if not isinstance(lst, list):
            raise EvalInputError(f"{what}: sample {tok!r}: field 'results': must be a list of boxes")
        if len(lst) > MAX_BOXES_PER_SAMPLE:
            raise EvalInputError(
                f"{what}: sample {tok!r} box {MAX_BOXES_PER_SAMPLE}: field 'results': at most "
                f"{MAX_BOXES_PER_SAMPLE} boxes per sample allowed, got {len(lst)}"
            )
        per_sample.append(lst)
    bx = BoxFields(what, tokens, per_sample)
    bx.check_dicts()
    # the sample of a box is its key in `results`; a box's own sample_token must agree.
    own = bx.column("sample_token", None, required=False)
    for i, t in enumerate(own):
        if t is not None and t != tokens[int(bx.sample[i])]:
            raise bx.fail(i, "sample_token", f"{t!r} differs from its key in results")
    remap = np.array([index[t] for t in tokens], dtype=np.int64)
    ego_by_file = gt.ego_translation[remap] if len(tokens) else np.zeros((0, 3))
    common = _common(bx, ego_by_file)
    score = bx.scalars("detection_score")
    optional = prediction_fields(bx, score, trajectories)
    common["sample"] = remap[bx.sample] if len(bx.sample) else bx.sample
    return PredBoxes(**common, score=score, **optional)


# --------------------------------------------------------------------------------------------------
# both files, with what the metrics that will run need


@dataclass(frozen=True)
class EvalInputs:
    """gt.json and results.json loaded for `evaluate`: the ground truth with the parts the metrics
    need, the predictions, the plans (S, 6, 2) or None, the metrics that will run (``steps``) and
    those skipped with the reason, and both files' ``meta``."""

    gt: GroundTruth
    preds: PredBoxes
    plans: NDArrayFloat | None
    steps: tuple[str, ...]
    skipped: dict[str, str]
    gt_meta: Any
    results_meta: Any


def with_parts(gt: GroundTruth, data: Mapping[str, Any], need: Collection[str]) -> GroundTruth:
    """``gt`` with the parts ``need`` of `GT_PARTS` read from its raw ``data`` (the boxes are not read again)."""
    samples = data["samples"]
    tokens = gt.sample_tokens
    parts: dict[str, Any] = {}
    if "timeline" in need:
        parts["timeline"] = scene_timeline(data, tokens)
    if "futures" in need:
        parts["futures"] = load_box_futures(samples, tokens, len(gt.boxes))
    if "ego_futures" in need:
        parts["ego_futures"] = load_ego_futures(samples, tokens)
    return replace(gt, **parts)


def load_inputs(
    gt: Mapping[str, Any] | str | os.PathLike[str],
    results: Mapping[str, Any] | str | os.PathLike[str],
    subset: str | None = None,
) -> EvalInputs:
    """Read and validate both files (paths or loaded dicts) for `evaluate`: detection and occlusion
    always run; tracking when some predicted box has a ``tracking_id`` (the GT then needs ``scene``
    and ``timestamp`` on every sample), motion when some has ``trajs`` (every GT box needs
    ``future``), planning when results.json has ``plans`` (every GT sample needs ``scene``,
    ``timestamp``, ``ego_future``, ``ego_rotation``; with ``subset="high-occlusion"`` the boxes'
    ``future`` too). Everything a metric will read is checked here, before any metric runs."""
    gt_raw = read_json_object(gt, input_name(gt, "gt", None))
    res_raw = read_json_object(results, input_name(results, "results", None))
    g = load_gt(gt_raw, None if isinstance(gt, Mapping) else os.fspath(gt))
    p = load_results(res_raw, g, None if isinstance(results, Mapping) else os.fspath(results))
    steps = ["detection", "occlusion"]
    skipped: dict[str, str] = {}
    for step, present, why in (
        ("tracking", p.has_tracking(), "no predicted box has a tracking_id"),
        ("motion", p.has_trajectories(), "no predicted box has trajs"),
        ("planning", "plans" in res_raw, "results have no plans"),
    ):
        if present:
            steps.append(step)
        else:
            skipped[step] = why
    need = set()
    if "tracking" in steps or "planning" in steps:
        need.add("timeline")
    if "motion" in steps or ("planning" in steps and subset == "high-occlusion"):
        need.add("futures")
    plans = None
    g = with_parts(g, gt_raw, need)
    if "planning" in steps:
        plans = load_plans(res_raw["plans"], g.sample_tokens)
        g = with_parts(g, gt_raw, ("ego_futures",))
    return EvalInputs(g, p, plans, tuple(steps), skipped, gt_raw.get("meta", {}), res_raw.get("meta", {}))
