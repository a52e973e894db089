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

import array
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np
import numpy.typing as npt

from beyondsight.core.classes import ATTRIBUTE_NAMES, CLASS_RANGE, DETECTION_NAMES
from beyondsight.core.constants import MAX_BOXES_PER_SAMPLE
from beyondsight.core.errors import BeyondSightError
from beyondsight.core.io import is_json_real, read_json
from beyondsight.core.types import NDArrayBool, NDArrayFloat, NDArrayInt
from beyondsight.nuscenes.schema import PROVENANCES

#: number of future steps of a predicted trajectory (6 s at 2 Hz), docs/design.md §3.4.
TRAJ_STEPS = 12

_CLASS_INDEX = {name: i for i, name in enumerate(DETECTION_NAMES)}
#: attribute index; '' (no attribute) is -1.
_ATTR_INDEX = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}
_ATTR_INDEX[""] = -1
#: class index -> range (m), in `DETECTION_NAMES` order.
CLASS_RANGE_ARRAY: NDArrayFloat = np.array([CLASS_RANGE[n] for n in DETECTION_NAMES], dtype=np.float64)
#: classes the bike-rack rule drops when their centre lies in a rack (devkit `filter_eval_boxes`).
BIKE_RACK_CLASSES: tuple[int, ...] = (_CLASS_INDEX["bicycle"], _CLASS_INDEX["motorcycle"])


class EvalInputError(BeyondSightError):
    """A ground-truth or results file that the evaluation cannot score; the message is one line."""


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
    """Predicted boxes: `BoxArrays` plus score (N,) float (``detection_score``)."""

    score: NDArrayFloat


@dataclass(frozen=True)
class BikeRacks:
    """Bike racks of the split: sample (R,), translation (R, 3), size (R, 3), rotation (R, 4)."""

    sample: NDArrayInt
    translation: NDArrayFloat
    size: NDArrayFloat
    rotation: NDArrayFloat


@dataclass(frozen=True)
class GroundTruth:
    """A loaded ``gt.json``: sample tokens in file order, their ego translations (S, 3), the boxes
    and the bike racks."""

    sample_tokens: tuple[str, ...]
    ego_translation: NDArrayFloat
    boxes: GTBoxes
    bike_racks: BikeRacks

    @property
    def sample_index(self) -> dict[str, int]:
        return {tok: i for i, tok in enumerate(self.sample_tokens)}


# --------------------------------------------------------------------------------------------------
# reading


def read_json_object(obj: Mapping[str, Any] | str | os.PathLike[str], what: str) -> Mapping[str, Any]:
    """A JSON object from a path (or ``obj`` itself when already loaded); any unreadable, invalid or
    hostile file (deep nesting, huge integers) is a one-line `EvalInputError` naming it."""
    if isinstance(obj, Mapping):
        return obj
    try:
        data = read_json(obj, what)
    except BeyondSightError as e:
        raise EvalInputError(str(e)) from None
    if not isinstance(data, Mapping):
        raise EvalInputError(f"{what}: top level must be an object")
    return data


def _fast_matrix(col: list[Any], width: int) -> NDArrayFloat | None:
    """(n, width) float array of a list of number lists, or None when it needs the careful path
    (wrong lengths, or anything but int/float: `array.array` rejects strings and None)."""
    n = len(col)
    try:
        if n == 0:
            return np.zeros((0, width))
        if not (np.fromiter(map(len, col), dtype=np.int64, count=n) == width).all():
            return None
        if bool in set(map(type, chain.from_iterable(col))):
            return None  # JSON true / false are ints to `array`: the careful path names them
        buf = array.array("d", chain.from_iterable(col))
    except (TypeError, ValueError, OverflowError):
        return None
    return np.frombuffer(buf, dtype=np.float64).reshape(n, width).copy()


class _Boxes:
    """Flattened box dicts with their sample token and index, for error messages."""

    def __init__(self, what: str, tokens: Sequence[str], per_sample: Sequence[Sequence[Any]]) -> None:
        self.what = what
        self.tokens = tokens
        counts = np.fromiter((len(b) for b in per_sample), dtype=np.int64, count=len(per_sample))
        self.sample = np.repeat(np.arange(len(per_sample), dtype=np.int64), counts)
        starts = np.cumsum(counts) - counts
        self.index_in_sample = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(starts, counts)
        self.boxes: list[Any] = [b for lst in per_sample for b in lst]

    def fail(self, i: int, field: str, problem: str) -> EvalInputError:
        tok = self.tokens[int(self.sample[i])]
        return EvalInputError(
            f"{self.what}: sample {tok!r} box {int(self.index_in_sample[i])}: field {field!r}: {problem}"
        )

    def check_dicts(self) -> None:
        for i, b in enumerate(self.boxes):
            if not isinstance(b, Mapping):
                raise self.fail(i, "<box>", f"a box must be an object, got {type(b).__name__}")

    def column(self, field: str, default: Any = None, required: bool = True) -> list[Any]:
        try:
            if required:
                return [b[field] for b in self.boxes]
            return [b.get(field, default) for b in self.boxes]
        except KeyError:
            for i, b in enumerate(self.boxes):
                if field not in b:
                    raise self.fail(i, field, "missing") from None
            raise

    def vectors(
        self,
        field: str,
        width: int,
        allow_nan: bool = False,
        positive: bool = False,
        col: list[Any] | None = None,
    ) -> NDArrayFloat:
        """The field as an (N, width) float array, checked for shape and finiteness."""
        if col is None:
            col = self.column(field)
        arr = _fast_matrix(col, width)
        if arr is None:
            for i, v in enumerate(col):
                if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence) or len(v) != width:
                    raise self.fail(i, field, f"must be a list of {width} numbers, got {v!r}")
                for x in v:
                    if not (x is None or is_json_real(x)):
                        raise self.fail(i, field, f"must be a list of {width} numbers, got {v!r}")
            arr = np.array([[math.nan if x is None else x for x in v] for v in col], dtype=np.float64)
        bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
        if bad.any():
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            kind = "infinite" if allow_nan else "NaN or infinite"
            raise self.fail(i, field, f"{kind} value in {col[i]!r}")
        if positive:
            nonpos = ~(arr > 0)
            if nonpos.any():
                i = int(np.flatnonzero(nonpos.any(axis=1))[0])
                raise self.fail(i, field, f"values must be > 0, got {col[i]!r}")
        return arr

    def scalars(self, field: str, default: float | None = None, nonneg: bool = False) -> NDArrayFloat:
        col = self.column(field, default, required=default is None)
        try:
            arr = np.frombuffer(array.array("d", col), dtype=np.float64).copy()
        except (TypeError, ValueError, OverflowError):
            arr = None
        if arr is None or any(type(x) is bool for x in col):
            for i, x in enumerate(col):
                if not is_json_real(x):
                    raise self.fail(i, field, f"must be a number, got {x!r}")
            arr = np.array(col, dtype=np.float64)
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise self.fail(i, field, f"must be finite, got {col[i]!r}")
        if nonneg and (arr < 0).any():
            i = int(np.flatnonzero(arr < 0)[0])
            raise self.fail(i, field, f"must be >= 0, got {col[i]!r}")
        return arr

    def names(self, field: str, index: Mapping[str, int], default: str | None = None) -> NDArrayInt:
        col = self.column(field, default, required=default is None)
        try:
            return np.fromiter((index[x] for x in col), dtype=np.int64, count=len(col))
        except (KeyError, TypeError):
            for i, x in enumerate(col):
                if not isinstance(x, str) or x not in index:
                    raise self.fail(i, field, f"unknown name {x!r}") from None
            raise


def _samples_mapping(data: Mapping[str, Any], key: str, what: str) -> Mapping[str, Any]:
    if key not in data:
        raise EvalInputError(f"{what}: missing top-level field {key!r}")
    samples = data[key]
    if not isinstance(samples, Mapping):
        raise EvalInputError(f"{what}: field {key!r} must be an object keyed by sample token")
    return samples


def devkit_yaw(q: NDArrayFloat) -> NDArrayFloat:
    """Yaw (N,) of quaternions (N, 4) with the devkit's floating-point operations, bit for bit.

    The devkit computes ``quaternion_yaw(Quaternion(q))``: pyquaternion normalises unless
    ``|1 - q.q| < 1e-14``, forms the rotation matrix as the 4x4 product ``Q(q) @ Qbar(q)^T`` and
    takes ``atan2`` of ``R @ [1, 0, 0]``. The same batched BLAS products are used here;
    `core.geometry.quaternion_to_yaw` (closed form) agrees to ~1e-16 but not in the last bit.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        return np.zeros(0)
    ss = np.matmul(q[:, None, :], q[:, :, None])[:, 0, 0]
    n = np.sqrt(ss)
    scale = ~(np.abs(1.0 - ss) < 1e-14) & (n > 0)
    q = np.where(scale[:, None], q / np.where(n > 0, n, 1.0)[:, None], q)
    a, b, c, d = q.T
    qm = np.stack(
        [
            np.stack([a, -b, -c, -d], -1),
            np.stack([b, a, -d, c], -1),
            np.stack([c, d, a, -b], -1),
            np.stack([d, -c, b, a], -1),
        ],
        -2,
    )
    qbar_t = np.stack(
        [
            np.stack([a, b, c, d], -1),
            np.stack([-b, a, -d, c], -1),
            np.stack([-c, d, a, -b], -1),
            np.stack([-d, -c, b, a], -1),
        ],
        -2,
    )
    r = np.ascontiguousarray(np.matmul(qm, qbar_t)[:, 1:, 1:])
    v = np.matmul(r, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(v[:, 1], v[:, 0])


def _ego_dist(translation: NDArrayFloat, ego: NDArrayFloat, sample: NDArrayInt) -> NDArrayFloat:
    # devkit add_center_dist + EvalBox.ego_dist: sqrt(sum(ego_translation[:2] ** 2)).
    d = translation[:, :2] - ego[sample, :2]
    return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)


def _common(bx: _Boxes, ego: NDArrayFloat) -> dict[str, Any]:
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
        "ego_dist": _ego_dist(translation, ego, bx.sample),
    }


def _name(obj: Any, default: str, name: str | None) -> str:
    """What error messages call an input: ``name``, else the file's path, else ``default``."""
    if name is not None:
        return name
    return os.fspath(obj) if isinstance(obj, (str, os.PathLike)) else default


#: the values gt.json may hold in ``provenance`` (docs/design.md §3.2) and ``command`` (0 right, 1 left, 2 straight).
COMMANDS = frozenset({0, 1, 2})


def load_gt(
    gt: GroundTruth | Mapping[str, Any] | str | os.PathLike[str], name: str | None = None
) -> GroundTruth:
    """Read and validate ``gt.json`` (a path or the loaded dict) into a `GroundTruth`; messages
    name ``name`` (default: the path, or "gt")."""
    if isinstance(gt, GroundTruth):
        return gt
    what = _name(gt, "gt", name)
    data = read_json_object(gt, what)
    samples = _samples_mapping(data, "samples", what)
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

    bx = _Boxes(what, tokens, per_sample)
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

    rk = _Boxes(what + " bike_racks", tokens, [])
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
    return GroundTruth(tokens, ego, boxes, bike)


def load_results(
    results: PredBoxes | Mapping[str, Any] | str | os.PathLike[str], gt: GroundTruth, name: str | None = None
) -> PredBoxes:
    """Read and validate ``results.json`` (a path or the loaded dict) against the samples of ``gt``;
    messages name ``name`` (default: the path, or "results").

    Boxes keep the file's order (samples in the order of ``results``, boxes in list order): the
    devkit breaks score ties by that order.
    """
    if isinstance(results, PredBoxes):
        return results
    what = _name(results, "results", name)
    data = read_json_object(results, what)
    res = _samples_mapping(data, "results", what)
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
    bx = _Boxes(what, tokens, per_sample)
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
    _check_optional(bx)
    common["sample"] = remap[bx.sample] if len(bx.sample) else bx.sample
    return PredBoxes(**common, score=score)


def _check_optional(bx: _Boxes) -> None:
    has_obs = [i for i, b in enumerate(bx.boxes) if "observability_score" in b]
    for i in has_obs:
        x = bx.boxes[i]["observability_score"]
        if not is_json_real(x) or not math.isfinite(x):
            raise bx.fail(i, "observability_score", f"must be a finite number, got {x!r}")
    has_traj = [i for i, b in enumerate(bx.boxes) if "trajs" in b or "traj_scores" in b]
    if not has_traj:
        return
    trajs = [bx.boxes[i].get("trajs") for i in has_traj]
    try:
        arr = np.asarray(trajs, dtype=np.float64)
        fast = arr.ndim == 4 and arr.shape[2:] == (TRAJ_STEPS, 2) and bool(np.isfinite(arr).all())
    except (ValueError, TypeError):
        fast = False
    for i in has_traj:
        b = bx.boxes[i]
        if not fast:
            try:
                t = np.asarray(b.get("trajs"), dtype=np.float64)
            except (ValueError, TypeError):
                t = np.zeros(0)
            if t.ndim != 3 or t.shape[1:] != (TRAJ_STEPS, 2):
                raise bx.fail(i, "trajs", f"must have shape (K, {TRAJ_STEPS}, 2), got {np.shape(t)}")
            if not np.isfinite(t).all():
                raise bx.fail(i, "trajs", "NaN or infinite value")
            k = t.shape[0]
        else:
            k = arr.shape[1]
        if "traj_scores" in b:
            try:
                s = np.asarray(b["traj_scores"], dtype=np.float64)
            except (ValueError, TypeError):
                s = np.zeros((0, 0))
            if s.shape != (k,):
                raise bx.fail(i, "traj_scores", f"must have shape ({k},), got {np.shape(s)}")
            if not np.isfinite(s).all():
                raise bx.fail(i, "traj_scores", "NaN or infinite value")


# --------------------------------------------------------------------------------------------------
# the devkit's filters


def in_class_range(boxes: BoxArrays) -> NDArrayBool:
    """devkit `filter_eval_boxes` step a: ``ego_dist < class_range[class]`` (strict)."""
    return boxes.ego_dist < CLASS_RANGE_ARRAY[boxes.detection_class]


def _rotation_matrices(q: NDArrayFloat) -> NDArrayFloat:
    q = q / np.sqrt(np.sum(q * q, axis=1, keepdims=True))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def in_bike_rack(boxes: BoxArrays, racks: BikeRacks) -> NDArrayBool:
    """devkit `filter_eval_boxes` step c: bicycle/motorcycle boxes whose centre lies in a bike rack
    of the same sample (the devkit's `points_in_box`: 3D, bounds inclusive, rack rotation honoured)."""
    out = np.zeros(len(boxes), dtype=bool)
    if len(racks.sample) == 0 or len(boxes) == 0:
        return out
    cand = np.flatnonzero(
        np.isin(boxes.detection_class, BIKE_RACK_CLASSES) & np.isin(boxes.sample, racks.sample)
    )
    if cand.size == 0:
        return out
    # pairs (candidate box, rack of the same sample)
    order = np.argsort(racks.sample, kind="stable")
    rs = racks.sample[order]
    lo = np.searchsorted(rs, boxes.sample[cand], side="left")
    hi = np.searchsorted(rs, boxes.sample[cand], side="right")
    n = hi - lo
    pb = np.repeat(cand, n)
    pr = order[np.repeat(lo, n) + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)]
    rot = _rotation_matrices(racks.rotation)[pr]  # (M, 3, 3)
    w, l_, h = racks.size[pr, 0], racks.size[pr, 1], racks.size[pr, 2]
    # corners 0 (front-left-top), 4 (rear-left-top), 1 (front-right-top), 3 (front-left-bottom)
    local = {
        0: np.stack([l_ / 2, w / 2, h / 2], -1),
        4: np.stack([-l_ / 2, w / 2, h / 2], -1),
        1: np.stack([l_ / 2, -w / 2, h / 2], -1),
        3: np.stack([l_ / 2, w / 2, -h / 2], -1),
    }
    c = {k: np.einsum("mij,mj->mi", rot, v) + racks.translation[pr] for k, v in local.items()}
    i_, j_, k_ = c[4] - c[0], c[1] - c[0], c[3] - c[0]
    v = boxes.translation[pb] - c[0]
    inside = np.ones(len(pb), dtype=bool)
    for axis in (i_, j_, k_):
        p = np.sum(axis * v, axis=1)
        inside &= (p >= 0) & (p <= np.sum(axis * axis, axis=1))
    np.logical_or.at(out, pb[inside], True)
    return out


def devkit_filter(boxes: BoxArrays, racks: BikeRacks) -> NDArrayBool:
    """Boxes kept by the devkit's range and bike-rack filters (the zero-point filter is per subset)."""
    return in_class_range(boxes) & ~in_bike_rack(boxes, racks)
