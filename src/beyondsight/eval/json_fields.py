"""Reading the evaluation's JSON inputs: one-line errors that name the file, the sample, the box and
the field, and fast vectorised column reads for the valid case.

`BoxFields` flattens the per-sample box lists of gt.json or results.json and reads one field of
every box at once; only when a vectorised check fails does it walk the boxes, to name the first
offender.
"""

from __future__ import annotations

import array
import math
import os
from collections.abc import Mapping, Sequence
from itertools import chain
from typing import Any

import numpy as np

from beyondsight.core.errors import BeyondSightError
from beyondsight.core.io import is_json_real, read_json
from beyondsight.core.types import NDArrayFloat, NDArrayInt


class EvalInputError(BeyondSightError):
    """A ground-truth or results file that the evaluation cannot score; the message is one line."""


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


def fast_matrix(col: list[Any], width: int) -> NDArrayFloat | None:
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


class BoxFields:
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
        arr = fast_matrix(col, width)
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


def samples_mapping(data: Mapping[str, Any], key: str, what: str) -> Mapping[str, Any]:
    if key not in data:
        raise EvalInputError(f"{what}: missing top-level field {key!r}")
    samples = data[key]
    if not isinstance(samples, Mapping):
        raise EvalInputError(f"{what}: field {key!r} must be an object keyed by sample token")
    return samples


def input_name(obj: Any, default: str, name: str | None) -> str:
    """What error messages call an input: ``name``, else the file's path, else ``default``."""
    if name is not None:
        return name
    return os.fspath(obj) if isinstance(obj, (str, os.PathLike)) else default
