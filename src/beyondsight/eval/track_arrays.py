"""The devkit's tracking inputs on arrays: `create_tracks` and `interpolate_tracks` of
nuscenes-devkit 1.2.0 (nuscenes.eval.tracking.loaders) without `TrackingBox` objects, which were
over half of the fast engine's time.

A prediction's score is the ``np.mean`` of its track's scores (per scene and tracking id, all
classes together, in frame order), then every track is filled in at the scene's timestamps missing between its first and last box, as the
devkit's `interpolate_tracks` does: ``(1 - r) * left + r * right`` with ``r = (t_right - t) /
(t_right - t_left)`` (sic: the weights are swapped, so a box is placed nearer the farther
neighbour), score likewise, class and id of the right box; filled-in boxes follow a frame's own
boxes, in the order of their track's first appearance in the scene.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from beyondsight.core.types import NDArrayFloat, NDArrayInt


@dataclass(frozen=True)
class Tracks:
    """One side's boxes (GT or predictions) in the devkit's order: by frame, and within a frame in
    the order of the devkit's per-timestamp list. Frames are numbered over all scenes, scene by
    scene in time order: scene ``s`` has frames ``scene_start[s]:scene_start[s + 1]``.

    ``frame`` (N,) ascending; ``xy`` (N, 2) centre; ``label`` (N,) class index (-1: none);
    ``track`` (N,) tracking-id code (equal codes for equal ids, also across scenes); ``score`` (N,)."""

    scene_start: NDArrayInt
    frame: NDArrayInt
    xy: NDArrayFloat
    label: NDArrayInt
    track: NDArrayInt
    score: NDArrayFloat

    @property
    def n_frames(self) -> int:
        return int(self.scene_start[-1])


def make_tracks(
    scene_start: NDArrayInt,
    timestamp: NDArrayInt,
    frame: NDArrayInt,
    xy: NDArrayFloat,
    label: NDArrayInt,
    track: NDArrayInt,
    score: NDArrayFloat | None = None,
) -> Tracks:
    """The devkit's `create_tracks` on arrays (module docstring): boxes given in the order the
    devkit appends them to their timestamp's list; ``frame`` (N,) their frame, ``timestamp`` (F,)
    the frames' times (ascending within a scene); ``score`` None for GT (no score averaging)."""
    n = len(frame)
    scene_start = np.asarray(scene_start, dtype=np.int64)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return Tracks(scene_start, empty, np.zeros((0, 2)), empty, empty, np.zeros(0))
    frame = np.asarray(frame, dtype=np.int64)
    track = np.asarray(track, dtype=np.int64)
    label = np.asarray(label, dtype=np.int64)
    xy = np.asarray(xy, dtype=np.float64).reshape(n, 2)
    scene_of_frame = np.repeat(np.arange(len(scene_start) - 1), np.diff(scene_start))
    order = np.argsort(frame, kind="stable")
    f, t, lab, pos = frame[order], track[order], label[order], xy[order]
    sc = np.full(n, -1.0) if score is None else np.asarray(score, dtype=np.float64)[order].copy()
    # tracks: per scene and id, boxes in the devkit's iteration order (time, then list order)
    _, key = np.unique(np.stack([scene_of_frame[f], t]), axis=1, return_inverse=True)
    key = key.reshape(-1)
    by_key = np.argsort(key, kind="stable")
    ks = key[by_key]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    ends = np.r_[starts[1:], n]
    if score is not None:
        # `np.mean` of each track's scores in that order (one call each: bit-equal to the devkit)
        ordered = sc[by_key]
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            if b - a > 1:
                sc[by_key[a:b]] = np.mean(ordered[a:b])
    # interpolation: consecutive boxes of a track more than one frame apart
    fk = f[by_key]
    same = np.r_[ks[1:] == ks[:-1], False]
    gap = np.r_[fk[1:] - fk[:-1], 0]
    left = np.flatnonzero(same & (gap > 1))
    count = gap[left] - 1
    li = np.repeat(by_key[left], count)
    ri = np.repeat(by_key[left + 1], count)
    step = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count) + 1
    nf = f[li] + step
    ts = np.asarray(timestamp, dtype=np.int64)
    t_l, t_r, t_n = ts[f[li]], ts[f[ri]], ts[nf]
    r = (t_r - t_n).astype(np.float64) / (t_r - t_l).astype(np.float64)
    new_xy = (1.0 - r)[:, None] * pos[li] + r[:, None] * pos[ri]
    new_sc = (1.0 - r) * sc[li] + r * sc[ri]
    # the filled-in boxes of a frame follow its own ones, by their track's first appearance
    first = by_key[starts]  # each track's first box
    rank = np.r_[np.arange(n), first[key[ri]]]
    kind = np.r_[np.zeros(n, dtype=np.int64), np.ones(len(li), dtype=np.int64)]
    all_f = np.r_[f, nf]
    o = np.lexsort((rank, kind, all_f))
    return Tracks(
        scene_start=scene_start,
        frame=all_f[o],
        xy=np.concatenate([pos, new_xy])[o],
        label=np.r_[lab, lab[ri]][o],
        track=np.r_[t, t[ri]][o],
        score=np.r_[sc, new_sc][o],
    )


def tracks_from_devkit(
    tracks_gt: Mapping[str, Mapping[int, Sequence[Any]]],
    tracks_pred: Mapping[str, Mapping[int, Sequence[Any]]],
    class_names: Sequence[str],
) -> tuple[Tracks, Tracks]:
    """(GT, predictions) of the devkit's ready-made tracks (``{scene: {timestamp: [TrackingBox]}}``,
    as `TrackingEvaluation` takes them; the frames are the GT's timestamps, in its order)."""
    names = {c: i for i, c in enumerate(class_names)}
    ids: dict[str, int] = {}
    out = []
    for side in (tracks_gt, tracks_pred):
        frame: list[int] = []
        xy: list[Any] = []
        label: list[int] = []
        track: list[int] = []
        score: list[float] = []
        g = 0
        start = [0]
        for scene, frames in tracks_gt.items():
            boxes_of = side.get(scene, {})
            for ts in frames:
                for b in boxes_of.get(ts, ()):
                    frame.append(g)
                    xy.append(b.translation[:2])
                    label.append(names.get(b.tracking_name, -1))
                    track.append(ids.setdefault(b.tracking_id, len(ids)))
                    score.append(b.tracking_score)
                g += 1
            start.append(g)
        out.append(
            Tracks(
                scene_start=np.array(start, dtype=np.int64),
                frame=np.array(frame, dtype=np.int64),
                xy=np.array(xy, dtype=np.float64).reshape(len(frame), 2),
                label=np.array(label, dtype=np.int64),
                track=np.array(track, dtype=np.int64),
                score=np.array(score, dtype=np.float64),
            )
        )
    return out[0], out[1]
