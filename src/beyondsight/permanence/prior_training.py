"""Training the forecasting prior of terminal gaps on a version's training scenes, with a cache
beside the data root, and the check that it beats constant velocity where it is used."""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import numpy as np

from ..core.classes import TOLERANCE_GROUP
from ..nuscenes.validated import file_digest
from . import forecast as F
from .gaps import backward_states
from .map_context import map_file
from .scenes import SceneWork, scene_map_context


def _windows(works: list[SceneWork], scenes: set[str]) -> dict[str, tuple]:
    """Training windows per learned group from the observable states of the given scenes."""
    data: dict[str, list] = {g: [] for g in F.LEARNED_GROUPS}
    for w in works:
        if w.name not in scenes:
            continue
        context = scene_map_context(w)
        for tr in w.tracks:
            g = TOLERANCE_GROUP.get(tr.detection_name or "", "static")
            if g not in data:
                continue
            keep = tr.observable
            if keep.sum() < 2:
                continue
            t = tr.seconds(int(tr.timestamps[0]))[keep]
            xy = tr.translation[keep, :2]
            states = backward_states(t, xy, tr.yaw[keep], g == "pedestrian")
            data[g].append(F.training_windows(tr.keyframe_index[keep], t, xy, states, context))
    return {
        g: tuple(np.concatenate([p[i] for p in parts]) for i in range(3))
        for g, parts in data.items()
        if parts
    }


def _far_error(prior: F.ForecastPrior, group: str, x, y, m) -> tuple[float, float]:
    """Mean error at 4-6 s of the prior and of constant velocity on windows (x, y, m)."""
    res, _ = prior.predict(group, x)
    far = m[:, 2 * F.HORIZON // 3 :]
    e_cv = np.hypot(y[..., 0], y[..., 1])[:, 2 * F.HORIZON // 3 :][far]
    e_p = np.hypot(*(y - res).transpose(2, 0, 1))[:, 2 * F.HORIZON // 3 :][far]
    return (float(e_p.mean()), float(e_cv.mean())) if far.any() else (float("nan"), float("nan"))


def train_prior(works: list[SceneWork], train_scenes: set[str]) -> F.ForecastPrior:
    """Fit the forecasting prior on the observable trajectories of the training scenes.

    Model selection: fitted on four fifths of the training scenes, each group's prior is compared
    with constant velocity at 4-6 s on the remaining fifth; a group whose prior does not beat it is
    left to the kinematic model. The kept groups are then refitted on all training scenes.
    """
    names = sorted(train_scenes)
    hold = {n for i, n in enumerate(names) if i % 5 == 4}
    fit_part = _windows(works, train_scenes - hold)
    hold_part = _windows(works, hold)
    trial = F.ForecastPrior.fit(fit_part)
    report, keep = {}, set()
    for g in F.LEARNED_GROUPS:
        if g in trial.groups and g in hold_part:
            ep, ecv = _far_error(trial, g, *hold_part[g])
            report[g] = {"prior_4_6s_m": ep, "cv_4_6s_m": ecv, "n_holdout": len(hold_part[g][0])}
            if ep < ecv:
                keep.add(g)
    full = _windows(works, train_scenes)
    prior = F.ForecastPrior.fit({g: v for g, v in full.items() if g in keep or not hold})
    prior.meta.update({"train_scenes": len(train_scenes), "holdout": report, "groups": sorted(prior.groups)})
    return prior


def prior_for(
    dataroot: Path, version: str, works: list[SceneWork], train: set[str]
) -> tuple[F.ForecastPrior, str]:
    key = F.training_key([training_data_digest(works, train)])
    path = dataroot / ".beyondsight" / f"forecast-prior-{version}.npz"
    if path.exists():
        try:
            prior = F.ForecastPrior.load(path)
            if prior.meta.get("key") == key:
                return prior, f"reused {path}"
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # a stale or broken (e.g. truncated) cache is simply retrained
    prior = train_prior(works, train)
    prior.meta["key"] = key
    prior.save(path)
    return prior, f"trained on {len(train)} scenes, saved {path}"


def training_data_digest(works: list[SceneWork], train: set[str]) -> str:
    """A digest of everything the prior is fitted from: each training track's annotation tokens,
    class, times, poses and point counts, and the bytes of every map file those scenes use. Tokens
    alone are not enough: the simulator's tokens are deterministic, so a data root simulated again
    by other code keeps them, and a map file can change under the same tables."""
    h = hashlib.blake2b(digest_size=20)
    maps = set()
    for w in sorted((w for w in works if w.name in train), key=lambda w: w.name):
        if w.map_spec is not None:
            root, rec, location = w.map_spec
            maps.add(map_file(root, rec, location)[1])
        for tr in w.tracks:
            h.update("\0".join([w.name, str(tr.detection_name), *tr.annotation_tokens, ""]).encode())
            for a in (
                tr.timestamps,
                tr.keyframe_index,
                tr.translation,
                tr.yaw,
                tr.num_lidar_pts,
                tr.num_radar_pts,
            ):
                h.update(np.ascontiguousarray(a).tobytes())
    for path in sorted(maps):
        h.update(f"{path.name}\0".encode())
        h.update(file_digest(path.read_bytes()).encode() if path.is_file() else b"no file")
    return h.hexdigest()
