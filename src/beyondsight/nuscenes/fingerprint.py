"""A fingerprint of a version's annotations that tells other data from float noise between CPUs.

Why: the same simulator seed gives the same annotations on every x86 CPU except in the last bits of
some floats (vectorised transcendental functions and BLAS kernels differ by CPU: with NumPy's AVX paths and
OpenBLAS's CPU-specific kernels turned off, a few percent of the demo's permanence boxes move by
about 1e-12 m), so a SHA-1 of ``sample_annotation.json`` rejects data that
is the same for every purpose. The fingerprint splits a record into what must be equal and what may
differ by a tolerance:

- ``exact``: SHA-1 over every record, sorted by token, of every field that is not a float (tokens,
  links, point counts, provenance, ...) and of the layout of the float fields (names, lengths);
- ``blocks``: the floats, in that order, multiplied by fixed pseudo-random signs and summed in blocks
  of `BLOCK` values. If every float differs by at most ``atol``, every block sum differs by at most
  ``BLOCK * atol`` (plus float rounding of the sums), and a change of one value by more than that is
  seen in its block.

`matches` compares two fingerprints under that rule. Nothing here is specific to the simulator: a
real nuScenes copy has a fingerprint too. No library fingerprints JSON tables with a tolerance, so
this is written here.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np

#: floats per block sum.
BLOCK: Final[int] = 1024
#: the default tolerance on every float (metres for positions), and the slack for the float rounding
#: of a block sum (1,024 values below 1e6 in magnitude round to well under this).
ATOL: Final[float] = 1e-6
SUM_SLACK: Final[float] = 1e-6
_SIGN_SEED: Final[int] = 20261216


def _split(record: Mapping[str, Any], floats: list[float]) -> str:
    """The record's non-float part as canonical JSON (floats replaced by their layout), its finite
    floats appended to ``floats``."""
    shape: dict[str, Any] = {}
    for key, value in record.items():
        if type(value) is float and math.isfinite(value):
            floats.append(value)
            shape[key] = "<f>"
        elif type(value) is list and value and all(type(v) is float and math.isfinite(v) for v in value):
            floats.extend(value)
            shape[key] = f"<f{len(value)}>"
        else:
            shape[key] = value
    return json.dumps(shape, sort_keys=True, allow_nan=True)


def fingerprint_records(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``{"records", "floats", "exact", "blocks"}`` of annotation records (module docstring)."""
    exact = hashlib.sha1()
    floats: list[float] = []
    for r in sorted(records, key=lambda r: str(r.get("token", ""))):
        exact.update(_split(r, floats).encode())
        exact.update(b"\n")
    x = np.asarray(floats, dtype=np.float64)
    signs = np.random.default_rng(_SIGN_SEED).choice(np.array([-1.0, 1.0]), len(x))
    n_blocks = -(-len(x) // BLOCK)
    padded = np.zeros(n_blocks * BLOCK)
    padded[: len(x)] = x * signs
    return {
        "records": len(records),
        "floats": len(x),
        "exact": exact.hexdigest(),
        "blocks": padded.reshape(n_blocks, BLOCK).sum(axis=1).tolist(),
    }


def fingerprint_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """`fingerprint_records` of a table file (``sample_annotation.json``)."""
    with open(path, encoding="utf-8") as f:
        return fingerprint_records(json.load(f))


_WHAT = {"records": "the number of records", "floats": "the number of floats", "exact": "a non-float field"}


def mismatch(ours: Mapping[str, Any], reference: Mapping[str, Any], atol: float = ATOL) -> str | None:
    """None when ``ours`` is the data of ``reference`` up to ``atol`` per float; else what differs."""
    for key, what in _WHAT.items():
        if ours.get(key) != reference.get(key):
            return f"{what} differs"
    a = np.asarray(ours["blocks"], dtype=np.float64)
    b = np.asarray(reference["blocks"], dtype=np.float64)
    if a.shape != b.shape:
        return "the float fields differ"
    worst = np.abs(a - b) - (BLOCK * atol + SUM_SLACK)
    if len(worst) and worst.max() > 0:
        k = int(np.argmax(worst))
        return f"floats differ by more than {atol:g} (block {k}: sums {a[k]!r} vs {b[k]!r})"
    return None


def matches(ours: Mapping[str, Any], reference: Mapping[str, Any], atol: float = ATOL) -> bool:
    """Whether ``ours`` is the data of ``reference`` up to ``atol`` per float (`mismatch` is None)."""
    return mismatch(ours, reference, atol) is None
