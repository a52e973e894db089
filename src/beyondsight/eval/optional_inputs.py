"""The fields of gt.json and results.json that only some metrics read (docs/design.md §3.3, §3.4).

Predicted boxes: ``tracking_id`` / ``tracking_score`` (tracking), ``trajs`` / ``traj_scores``
(motion), ``observability_score`` (occlusion); always read when present, so a malformed one is
refused whichever metric runs. The results' ``plans`` (planning) and the GT's ``future`` of every
box (motion, the high-occlusion planning subset) and ``ego_future`` / ``ego_rotation`` of every
sample (planning) are required only by the metrics that read them, so `inputs.load_inputs` reads
them only then: a detection-only gt.json stays valid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.geometry import quaternion_to_yaw
from beyondsight.core.io import is_json_real
from beyondsight.core.types import NDArrayBool, NDArrayFloat
from beyondsight.eval.json_fields import BoxFields, EvalInputError

#: number of future steps of a predicted trajectory and of a GT box's future (6 s at 2 Hz).
TRAJ_STEPS: Final[int] = 12
#: planning horizon: 6 steps of 0.5 s.
PLAN_STEPS: Final[int] = 6


@dataclass(frozen=True)
class BoxFutures:
    """``future`` of every GT box: xy (N, 12, 2) in the global frame, valid (N, 12) where
    ``future_mask`` (default all true) says so and both coordinates are finite."""

    xy: NDArrayFloat
    valid: NDArrayBool


@dataclass(frozen=True)
class EgoFutures:
    """Per sample: ``ego_future`` xy (S, 6, 2) in the ego frame, valid (S, 6) (``ego_future_mask``
    and finite), and the ego yaw (S,) from ``ego_rotation``."""

    xy: NDArrayFloat
    valid: NDArrayBool
    yaw: NDArrayFloat


def load_box_futures(samples: Mapping[str, Any], sample_tokens: Sequence[str], n_boxes: int) -> BoxFutures:
    """The `BoxFutures` of gt.json's boxes in `load_gt` order; a box without ``future`` or with a
    malformed one raises `EvalInputError` naming it."""
    fut = np.full((n_boxes, TRAJ_STEPS, 2), np.nan)
    mask = np.zeros((n_boxes, TRAJ_STEPS), dtype=bool)
    i = 0
    for tok in sample_tokens:
        for j, b in enumerate(samples[tok].get("boxes", [])):
            where = f"gt: sample {tok!r} box {j}"
            if "future" not in b:
                raise EvalInputError(f"{where}: field 'future': missing (needed for motion)")
            try:
                f = np.array(b["future"], dtype=np.float64)
                m = np.array(b.get("future_mask", [True] * TRAJ_STEPS), dtype=bool)
            except (TypeError, ValueError):
                raise EvalInputError(f"{where}: field 'future': must be {TRAJ_STEPS} [x, y] pairs") from None
            if f.shape != (TRAJ_STEPS, 2):
                raise EvalInputError(
                    f"{where}: field 'future': must have shape ({TRAJ_STEPS}, 2), got {f.shape}"
                )
            if m.shape != (TRAJ_STEPS,):
                raise EvalInputError(
                    f"{where}: field 'future_mask': must have shape ({TRAJ_STEPS},), got {m.shape}"
                )
            if np.isinf(f).any():
                raise EvalInputError(f"{where}: field 'future': infinite value")
            fut[i] = f
            mask[i] = m & np.isfinite(f).all(axis=1)
            i += 1
    return BoxFutures(fut, mask)


def _xy_steps(value: Any, where: str, field: str) -> NDArrayFloat:
    try:
        arr = np.array([[np.nan if x is None else x for x in p] for p in value], dtype=np.float64)
    except (TypeError, ValueError):
        raise EvalInputError(f"{where}: field {field!r}: must be {PLAN_STEPS} [x, y] pairs") from None
    if arr.shape != (PLAN_STEPS, 2):
        raise EvalInputError(f"{where}: field {field!r}: must have shape ({PLAN_STEPS}, 2), got {arr.shape}")
    return arr


def load_ego_futures(samples: Mapping[str, Any], sample_tokens: Sequence[str]) -> EgoFutures:
    """The `EgoFutures` of gt.json's samples in ``sample_tokens`` order."""
    n = len(sample_tokens)
    fut = np.zeros((n, PLAN_STEPS, 2))
    mask = np.zeros((n, PLAN_STEPS), dtype=bool)
    rot = np.zeros((n, 4))
    for s, tok in enumerate(sample_tokens):
        rec = samples[tok]
        where = f"gt: sample {tok!r}"
        if "ego_future" not in rec:
            raise EvalInputError(f"{where}: field 'ego_future': missing (needed for planning)")
        fut[s] = _xy_steps(rec["ego_future"], where, "ego_future")
        m = np.array(rec.get("ego_future_mask", [True] * PLAN_STEPS), dtype=bool)
        if m.shape != (PLAN_STEPS,):
            raise EvalInputError(f"{where}: field 'ego_future_mask': must have shape ({PLAN_STEPS},)")
        mask[s] = m & np.isfinite(fut[s]).all(axis=1)
        try:
            rot[s] = np.asarray(rec["ego_rotation"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise EvalInputError(f"{where}: field 'ego_rotation': must be 4 numbers [w, x, y, z]") from None
        if not np.isfinite(rot[s]).all() or not (rot[s] @ rot[s] > 0):
            raise EvalInputError(f"{where}: field 'ego_rotation': not a rotation: {rot[s].tolist()}")
    return EgoFutures(fut, mask, quaternion_to_yaw(rot))


def load_plans(plans: Any, sample_tokens: Sequence[str]) -> NDArrayFloat:
    """results.json's ``plans`` as (S, 6, 2) in ``sample_tokens`` order; `EvalInputError` for a
    missing or extra sample, a wrong shape or a non-finite value."""
    if not isinstance(plans, Mapping):
        raise EvalInputError("results: field 'plans': must be an object keyed by sample token")
    out = np.zeros((len(sample_tokens), PLAN_STEPS, 2))
    for s, tok in enumerate(sample_tokens):
        if tok not in plans:
            raise EvalInputError(f"results: sample {tok!r}: field 'plans': missing")
        out[s] = _xy_steps(plans[tok], f"results: sample {tok!r}", "plans")
        if not np.isfinite(out[s]).all():
            raise EvalInputError(f"results: sample {tok!r}: field 'plans': NaN or infinite value")
    known = set(sample_tokens)
    extra = [t for t in plans if t not in known]
    if extra:
        raise EvalInputError(f"results: sample {extra[0]!r}: field 'plans': not a sample of the ground truth")
    return out


def prediction_fields(
    bx: BoxFields, detection_score: NDArrayFloat, trajectories: bool = True
) -> dict[str, Any]:
    """The optional per-box fields of results.json, in file order: ``tracking_id`` (P,) str or None
    (an integer id ``3`` becomes ``"3"``), ``tracking_score`` (P,) (``detection_score`` where
    absent), ``observability_score`` (P,) (NaN where absent), ``trajs`` (P,) of (K, 12, 2) arrays or
    None, ``traj_scores`` (P,) of (K,) arrays or None (all None without ``trajectories``)."""
    n = len(bx.boxes)
    tracking_id = np.full(n, None, dtype=object)
    tracking_score = detection_score.copy()
    observability = np.full(n, np.nan)
    for i, b in enumerate(bx.boxes):
        if "tracking_id" in b and b["tracking_id"] is not None:
            t = b["tracking_id"]
            if isinstance(t, bool) or not isinstance(t, (str, int)):
                raise bx.fail(i, "tracking_id", f"must be a string or integer, got {t!r}")
            tracking_id[i] = str(t)
        if "tracking_score" in b:
            x = b["tracking_score"]
            if not is_json_real(x) or not math.isfinite(x):
                raise bx.fail(i, "tracking_score", f"must be a finite number, got {x!r}")
            tracking_score[i] = float(x)
        if "observability_score" in b:
            x = b["observability_score"]
            if not is_json_real(x) or not math.isfinite(x):
                raise bx.fail(i, "observability_score", f"must be a finite number, got {x!r}")
            observability[i] = float(x)
    if trajectories:
        trajs, traj_scores = _trajectories(bx)
    else:
        trajs, traj_scores = np.full(n, None, dtype=object), np.full(n, None, dtype=object)
    return {
        "tracking_id": tracking_id,
        "tracking_score": tracking_score,
        "observability_score": observability,
        "trajs": trajs,
        "traj_scores": traj_scores,
    }


def _trajectories(bx: BoxFields) -> tuple[npt.NDArray[np.object_], npt.NDArray[np.object_]]:
    """``trajs`` (K, 12, 2) finite and ``traj_scores`` (K,) finite of every box that has them."""
    n = len(bx.boxes)
    trajs = np.full(n, None, dtype=object)
    scores = np.full(n, None, dtype=object)
    has_traj = [i for i, b in enumerate(bx.boxes) if "trajs" in b or "traj_scores" in b]
    if not has_traj:
        return trajs, scores
    try:
        arr = np.asarray([bx.boxes[i].get("trajs") for i in has_traj], dtype=np.float64)
        fast = arr.ndim == 4 and arr.shape[2:] == (TRAJ_STEPS, 2) and bool(np.isfinite(arr).all())
    except (ValueError, TypeError):
        fast = False
    for r, i in enumerate(has_traj):
        b = bx.boxes[i]
        if fast:
            t = arr[r]
        else:
            try:
                t = np.asarray(b.get("trajs"), dtype=np.float64)
            except (ValueError, TypeError):
                t = np.zeros(0)
            if t.ndim != 3 or t.shape[1:] != (TRAJ_STEPS, 2):
                raise bx.fail(i, "trajs", f"must have shape (K, {TRAJ_STEPS}, 2), got {np.shape(t)}")
            if not np.isfinite(t).all():
                raise bx.fail(i, "trajs", "NaN or infinite value")
        if "traj_scores" in b:
            k = t.shape[0]
            try:
                s = np.asarray(b["traj_scores"], dtype=np.float64)
            except (ValueError, TypeError):
                s = np.zeros((0, 0))
            if s.shape != (k,):
                raise bx.fail(i, "traj_scores", f"must have shape ({k},), got {np.shape(s)}")
            if not np.isfinite(s).all():
                raise bx.fail(i, "traj_scores", "NaN or infinite value")
            scores[i] = s
        trajs[i] = t
    return trajs, scores
