"""The devkit's three per-track tracking metrics (fragmentations, TID, LGD), vectorised: same numbers.

Why: nuscenes-devkit 1.2.0 computes ``num_fragmentations_custom``, ``track_initialization_duration``
(``tid``) and ``longest_gap_duration`` (``lgd``) with a pandas filter per ground-truth track, for each
of the ~40 recall thresholds of every class; on the demo's val split that is more than half of the
tracking evaluation. These functions compute the same quantities from the same motmetrics event
table in one pass of NumPy operations, and `create_motmetrics` is the devkit's metrics host with
them swapped in. Definitions, per ground-truth id ``o`` over the non-RAW events of ``o`` in table
order (frames ascending), "matched" meaning an event type other than MISS:

- fragmentations: the number of MISS events directly after a matched event, between ``o``'s
  first and last matched event;
- TID: frames from ``o``'s first event to its first matched event, x 0.5 s, averaged over the ids
  with a match (NaN if none);
- LGD: the longest run of frames between ``o``'s first and last event without a matched event
  (frames where ``o`` has no event count as unmatched), x 0.5 s, averaged likewise (NaN without ids).

The sums are of multiples of 0.5 (exact in floating point in any order), so the results equal the
devkit's bit for bit (`tests/eval/test_tracking.py` checks it against the devkit's own functions).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from beyondsight.core.types import NDArrayInt


def _tracks(df: Any) -> tuple[int, NDArrayInt, NDArrayInt, npt.NDArray[np.bool_], NDArrayInt]:
    """(number of ids, id of each event, frame of each event, is-MISS, first event of each id),
    events of every id grouped together and in table order within an id."""
    raw = df.noraw
    oid = raw["OId"].to_numpy(dtype=object)
    has = ~pd.isna(oid)
    frame = np.asarray(raw.index.get_level_values(0), dtype=np.int64)[has]
    miss = (raw["Type"].astype(str).to_numpy() == "MISS")[has]
    _, inv = np.unique(oid[has].astype(str), return_inverse=True)
    order = np.argsort(inv, kind="stable")
    inv, frame, miss = inv[order], frame[order], miss[order]
    n = int(inv.max()) + 1 if len(inv) else 0
    start = np.searchsorted(inv, np.arange(n))
    return n, inv, frame, miss, start


def _first_last_matched(
    n: int, inv: NDArrayInt, miss: npt.NDArray[np.bool_], start: NDArrayInt
) -> tuple[NDArrayInt, NDArrayInt, npt.NDArray[np.bool_]]:
    pos = np.arange(len(inv))
    big = len(inv)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0, dtype=bool)
    first = np.minimum.reduceat(np.where(miss, big, pos), start)
    last = np.maximum.reduceat(np.where(miss, -1, pos), start)
    return first, last, first < big


def num_fragmentations_custom(df: Any, obj_frequencies: Any) -> int:
    """devkit `num_fragmentations_custom`, vectorised (module docstring)."""
    n, inv, _, miss, start = _tracks(df)
    if n == 0:
        return 0
    first, last, matched = _first_last_matched(n, inv, miss, start)
    j = np.arange(1, len(inv))
    step = miss[1:] & ~miss[:-1] & (inv[1:] == inv[:-1])
    o = inv[1:]
    inside = matched[o] & (j > first[o]) & (j <= last[o])
    return int(np.count_nonzero(step & inside))


def track_initialization_duration(df: Any, obj_frequencies: Any) -> float:
    """devkit `track_initialization_duration` (``tid``), vectorised (module docstring)."""
    n, inv, frame, miss, start = _tracks(df)
    first, _, matched = _first_last_matched(n, inv, miss, start)
    if not matched.any():
        return np.nan
    diff = frame[first[matched]] - frame[start[matched]]
    return float(np.sum(diff * 0.5)) / int(matched.sum())


def longest_gap_duration(df: Any, obj_frequencies: Any) -> float:
    """devkit `longest_gap_duration` (``lgd``), vectorised (module docstring)."""
    n, inv, frame, miss, start = _tracks(df)
    if n == 0:
        return np.nan
    _, _, matched = _first_last_matched(n, inv, miss, start)
    if not matched.any():
        return np.nan
    end = np.append(start[1:], len(inv)) - 1
    # matched frames of each id, once per frame, in order
    m = ~miss
    mi, mf = inv[m], frame[m]
    keep = np.ones(len(mi), dtype=bool)
    keep[1:] = (mi[1:] != mi[:-1]) | (mf[1:] != mf[:-1])
    mi, mf = mi[keep], mf[keep]
    gap = np.zeros(n, dtype=np.int64)
    seg = np.searchsorted(mi, np.arange(n))
    has = matched
    lead = mf[seg[has]] - frame[start[has]]
    last_m = np.append(seg[1:], len(mi)) - 1
    trail = frame[end[has]] - mf[last_m[has]]
    gap[has] = np.maximum(lead, trail)
    inner = mi[1:] == mi[:-1]
    if inner.any():
        np.maximum.at(gap, mi[1:][inner], (mf[1:] - mf[:-1] - 1)[inner])
    return float(np.sum(gap[has] * 0.5)) / int(has.sum())


def create_motmetrics() -> Any:
    """The devkit's `create_motmetrics` metrics host, with the three functions above in place of
    its per-track pandas loops (same names, same dependencies)."""
    from nuscenes.eval.tracking.utils import create_motmetrics as devkit_create

    mh = devkit_create()
    for name, fnc in (
        ("num_fragmentations_custom", num_fragmentations_custom),
        ("tid", track_initialization_duration),
        ("lgd", longest_gap_duration),
    ):
        mh.metrics[name]["fnc"] = fnc
    return mh
