"""The adaptive matching tolerance of the observability-conditioned evaluation (docs/design.md §4).

Paper, supplementary "Adaptive Matching Threshold": a box of class l that has been unobservable for
``t`` seconds is matched within ``d_nuScenes + d_l(v, a, t)`` with

    d_l(v, a, t) = alpha_l * t + beta_l * v * t + gamma_l * a * t^2,

``v`` and ``a`` the speed and the acceleration *magnitude* at the last observable state
(``last_obs_speed``, ``last_obs_accel`` of gt.json; their absolute values are used, so a signed
acceleration cannot shrink the threshold), coefficients per tolerance group
(`core.classes.TOLERANCE_GROUP`: vehicle / cyclist / pedestrian / static). The default is the
paper's table, `core.constants.PAPER_TOLERANCE` (static classes 0). The tolerance applies to every
box with ``unobs_duration > 0``, in the target set G or the ignore set I; observable boxes
(``t = 0``) get 0, so it reduces to the devkit threshold. The `nuscenes` subset uses no tolerance.

A tolerance is given as a mapping ``group -> (alpha, beta, gamma)`` or ``group -> {"alpha", "beta",
"gamma"}``, optionally wrapped as ``{"coefficients": {...}}`` (or ``{"groups": {...}}``), or as the
path of such a JSON file (``tolerance.json``). A missing ``static`` group means zeros; any other
missing group, a negative or non-finite coefficient raises `EvalInputError`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import DETECTION_NAMES, TOLERANCE_GROUP, TOLERANCE_GROUPS
from beyondsight.core.constants import PAPER_TOLERANCE
from beyondsight.core.io import is_json_real
from beyondsight.core.types import NDArrayFloat
from beyondsight.eval.inputs import GTBoxes
from beyondsight.eval.json_fields import EvalInputError, read_json_object

Coefficients = dict[str, tuple[float, float, float]]


def normalize_tolerance(tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None) -> Coefficients:
    """The tolerance as ``{group: (alpha, beta, gamma)}`` for all four groups (see module doc)."""
    if tolerance is None:
        return {g: tuple(map(float, PAPER_TOLERANCE[g])) for g in TOLERANCE_GROUPS}  # type: ignore[misc]
    tolerance = read_json_object(tolerance, "tolerance")
    for wrapper in ("coefficients", "groups"):
        if wrapper in tolerance and isinstance(tolerance[wrapper], Mapping):
            tolerance = tolerance[wrapper]
            break
    out: Coefficients = {}
    for g in TOLERANCE_GROUPS:
        if g not in tolerance:
            if g == "static":
                out[g] = (0.0, 0.0, 0.0)
                continue
            raise EvalInputError(f"tolerance: group {g!r}: missing")
        v = tolerance[g]
        if isinstance(v, Mapping):
            try:
                v = (v["alpha"], v["beta"], v["gamma"])
            except KeyError as e:
                raise EvalInputError(f"tolerance: group {g!r}: field {e.args[0]!r}: missing") from None
        if (
            isinstance(v, (str, bytes))
            or not isinstance(v, Sequence)
            or len(v) != 3
            or any(not is_json_real(x) for x in v)
        ):
            raise EvalInputError(f"tolerance: group {g!r}: must be 3 numbers (alpha, beta, gamma), got {v!r}")
        if any(not math.isfinite(x) or x < 0 for x in v):
            raise EvalInputError(f"tolerance: group {g!r}: coefficients must be finite and >= 0, got {v!r}")
        out[g] = (float(v[0]), float(v[1]), float(v[2]))
    return out


def class_coefficients(coefficients: Coefficients) -> NDArrayFloat:
    """(10, 3) alpha, beta, gamma per class in `DETECTION_NAMES` order."""
    return np.array([coefficients[TOLERANCE_GROUP[n]] for n in DETECTION_NAMES], dtype=np.float64)


def box_tolerance(
    detection_class: npt.ArrayLike,
    unobs_duration: npt.ArrayLike,
    last_obs_speed: npt.ArrayLike,
    last_obs_accel: npt.ArrayLike,
    tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None,
) -> NDArrayFloat:
    """Per-box tolerance (m), ``alpha*t + beta*|v|*t + gamma*|a|*t^2``; 0 where ``t <= 0``."""
    coef = class_coefficients(normalize_tolerance(tolerance))[np.asarray(detection_class, dtype=np.int64)]
    t = np.asarray(unobs_duration, dtype=np.float64)
    v = np.abs(np.asarray(last_obs_speed, dtype=np.float64))
    a = np.abs(np.asarray(last_obs_accel, dtype=np.float64))
    tol = coef[:, 0] * t + coef[:, 1] * v * t + coef[:, 2] * a * t * t
    return np.where(t > 0, tol, 0.0)


def gt_tolerance(
    boxes: GTBoxes, tolerance: Mapping[str, Any] | str | os.PathLike[str] | None = None
) -> NDArrayFloat:
    """(N,) `box_tolerance` of every GT box, computed once per evaluation and shared by the
    detection, motion and occlusion subsets."""
    return box_tolerance(
        boxes.detection_class, boxes.unobs_duration, boxes.last_obs_speed, boxes.last_obs_accel, tolerance
    )
