"""Read a nuScenes-format version: the devkit's `NuScenes`, Tracks per scene, samples with ego poses.

Why: the real dataset and our own versions must be read by the same code, so loading goes through
nuscenes-devkit's `NuScenes` (whatever it accepts, we accept). What the devkit does one record at a
time is redone here vectorized: `load_tracks` builds every instance's states at once, with the
velocity rule of `NuScenes.box_velocity` replicated bit for bit (same float operations):

    first = prev annotation (or this one if none); last = next annotation (or this one if none)
    v = (last.translation - first.translation) / (1e-6 * t_last - 1e-6 * t_first)    [t in us]
    NaN when the annotation has neither prev nor next, or when the time difference exceeds
    max_time_diff = 1.5 s (3.0 s for a centred difference, having both prev and next).

Errors on loading are one-line `VersionError`s naming the folder or file, never a devkit traceback.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.splits import create_splits_scenes

from ..core.classes import category_to_detection_name
from ..core.gc_pause import no_cycle_collection
from ..core.geometry import quaternion_to_yaw
from ..core.tracks import Track
from . import validator
from .schema import DEVKIT_ADDED_FIELDS, REQUIRED_FIELDS, TABLE_NAMES, VersionError
from .validated import file_digest, is_validated, record_validated, version_digest

#: the devkit's `box_velocity` default.
MAX_TIME_DIFF_S = 1.5

_STANDARD_ANN_FIELDS = frozenset(REQUIRED_FIELDS["sample_annotation"]) | frozenset(
    DEVKIT_ADDED_FIELDS["sample_annotation"]
)


class _CheckedNuScenes(NuScenes):
    """`NuScenes` whose table loading names the file on malformed JSON instead of a deep traceback,
    and keeps each file's digest (`validated.file_digest`) in ``table_digests``."""

    def __init__(self, *args, **kwargs) -> None:
        self.table_digests: dict[str, str] = {}
        super().__init__(*args, **kwargs)

    def __load_table__(self, table_name: str) -> list:
        path = os.path.join(self.table_root, f"{table_name}.json")
        try:
            with open(path, "rb") as f:
                raw = f.read()
            digest, text = file_digest(raw), raw.decode("utf-8")
            del raw  # the bytes and the text of a large table are not both kept while parsing
            table = json.loads(text)
        except FileNotFoundError:
            raise VersionError(f"missing nuScenes table file {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise VersionError(f"malformed JSON in {path}: {e}".replace("\n", " ")) from None
        if not isinstance(table, list) or not all(isinstance(r, dict) for r in table):
            raise VersionError(f"malformed nuScenes table {path}: expected a list of records")
        self.table_digests[table_name] = digest
        return table


def _found_versions(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    return sorted(
        d.name
        for d in root.iterdir()
        if d.is_dir() and not d.name.startswith(".") and (d / "sample.json").is_file()
    )


def tables_of(nusc: NuScenes) -> dict[str, list[dict]]:
    """The loaded tables as plain records, without the fields the devkit adds on loading."""
    out = {}
    for name in TABLE_NAMES:
        drop = set(DEVKIT_ADDED_FIELDS.get(name, ()))
        out[name] = [{k: v for k, v in r.items() if k not in drop} for r in getattr(nusc, name)]
    return out


def load_nuscenes(
    dataroot: str | os.PathLike[str], version: str, verbose: bool = False, check: bool = True
) -> NuScenes:
    """Load ``DATAROOT/VERSION`` with nuscenes-devkit; silent unless ``verbose``.

    Raises `VersionError` (one line) for a missing version folder (listing the versions found), a
    missing table file, malformed JSON, or records the devkit cannot index (e.g. a missing map file);
    with ``check`` (every command that reads tables) also for every problem `validator.validate_tables`
    finds (NaN coordinates, non-unit quaternions, broken prev/next chains, ...), unless the same
    table files passed the same checks before (`validated`).
    """
    root = Path(dataroot)
    folder = root / version
    if not version or not folder.is_dir():
        found = ", ".join(_found_versions(root)) or "none"
        raise VersionError(f"no nuScenes version {version!r} under {root} (found: {found})")
    for table in TABLE_NAMES:
        if not (folder / f"{table}.json").is_file():
            raise VersionError(f"missing nuScenes table file {folder / f'{table}.json'}")
    sink = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO())
    try:
        # the devkit builds millions of acyclic dicts here: the cycle collector would rescan them
        with sink, no_cycle_collection():
            nusc = _CheckedNuScenes(version=version, dataroot=str(root), verbose=verbose)
    except VersionError:
        raise
    except (KeyError, IndexError, AssertionError, TypeError, ValueError) as e:
        _explain_unindexable(folder)  # a one-line record error where the tables show one
        detail = f"{type(e).__name__}: {e}".replace("\n", " ")
        raise VersionError(f"cannot index nuScenes version {version!r} under {root}: {detail}") from None
    if check:
        digest = version_digest(nusc.table_digests)
        if not is_validated(root, version, digest):
            try:
                # the devkit's own records: the checks ignore the fields it adds, so no copy is needed
                validator.validate_tables({name: getattr(nusc, name) for name in TABLE_NAMES})
            except VersionError as e:
                raise VersionError(f"{folder}: {e}") from None
            record_validated(root, version, digest)
    return nusc


def _explain_unindexable(folder: Path) -> None:
    """When the devkit cannot index a version, the table check on its raw records names the file,
    record and field at fault (raises `VersionError`); returns if it finds nothing."""
    from ..core.errors import BeyondSightError
    from ..core.io import read_json

    try:
        tables = {t: read_json(folder / f"{t}.json") for t in TABLE_NAMES}
    except BeyondSightError:
        return
    if not all(isinstance(v, list) and all(isinstance(r, dict) for r in v) for v in tables.values()):
        return
    try:
        validator.validate_tables(tables)
    except VersionError as e:
        raise VersionError(f"{folder}: {e}") from None


def _float_rows(records: list[dict], field: str, width: int) -> np.ndarray:
    if not records:
        return np.zeros((0, width), dtype=np.float64)
    return np.array([r[field] for r in records], dtype=np.float64).reshape(len(records), width)


def _extra_arrays(records: list[dict]) -> dict[str, np.ndarray]:
    """Non-standard annotation fields (e.g. provenance, unobs_duration) as arrays over all records."""
    shapes = {tuple(r) for r in records}
    keys = list(dict.fromkeys(k for shape in shapes for k in shape if k not in _STANDARD_ANN_FIELDS))
    keys.sort(key=lambda k: min((shape.index(k) for shape in shapes if k in shape), default=0))
    out: dict[str, np.ndarray] = {}
    for key in keys:
        values = [r.get(key) for r in records]
        try:
            arr = np.asarray(values)
            if arr.shape[:1] != (len(records),):
                raise ValueError
        except ValueError:  # ragged lists
            arr = np.empty(len(records), dtype=object)
            for i, v in enumerate(values):
                arr[i] = v
        out[key] = arr
    return out


def annotation_velocities(nusc: NuScenes, max_time_diff: float = MAX_TIME_DIFF_S) -> np.ndarray:
    """``(N, 3)`` velocities of all of ``nusc.sample_annotation``, as `NuScenes.box_velocity` each."""
    anns = nusc.sample_annotation
    n = len(anns)
    ann_index = {r["token"]: i for i, r in enumerate(anns)}
    sample_ts = {r["token"]: r["timestamp"] for r in nusc.sample}
    ts = np.fromiter((sample_ts[r["sample_token"]] for r in anns), dtype=np.int64, count=n)
    prev = np.fromiter((ann_index[r["prev"]] if r["prev"] else -1 for r in anns), dtype=np.int64, count=n)
    nxt = np.fromiter((ann_index[r["next"]] if r["next"] else -1 for r in anns), dtype=np.int64, count=n)
    return _velocities(_float_rows(anns, "translation", 3), ts, prev, nxt, max_time_diff)


def _velocities(
    translation: np.ndarray, ts: np.ndarray, prev: np.ndarray, nxt: np.ndarray, max_time_diff: float
) -> np.ndarray:
    me = np.arange(len(ts))
    has_prev, has_next = prev >= 0, nxt >= 0
    first = np.where(has_prev, prev, me)
    last = np.where(has_next, nxt, me)
    pos_diff = translation[last] - translation[first]
    time_diff = 1e-6 * ts[last].astype(np.float64) - 1e-6 * ts[first].astype(np.float64)
    limit = np.where(has_prev & has_next, max_time_diff * 2, max_time_diff)
    with np.errstate(divide="ignore", invalid="ignore"):
        vel = pos_diff / time_diff[:, None]
    vel[(~has_prev & ~has_next) | (time_diff > limit)] = np.nan
    return vel


def load_tracks(nusc: NuScenes) -> dict[str, list[Track]]:
    """Scene name -> Tracks of the instances annotated in it (every scene present, possibly empty).

    A track holds one instance's annotations within one scene, sorted by time; tracks are ordered by
    their first timestamp, then by instance token (whatever the table order). ``velocity`` is
    `NuScenes.box_velocity(token)[:2]`; ``keyframe_index`` the index of the sample in its scene (time
    order); ``attribute_names`` the name of each annotation's first attribute (``""`` if none).
    Annotation fields beyond the nuScenes ones (``provenance``, ``unobs_duration``, ...) become
    ``Track.extra`` arrays (``None`` where a record lacks the field).
    """
    scenes, samples, anns = nusc.scene, nusc.sample, nusc.sample_annotation
    scene_index = {r["token"]: i for i, r in enumerate(scenes)}

    # samples: scene, time, index within the scene (by time)
    n_s = len(samples)
    sample_index = {r["token"]: i for i, r in enumerate(samples)}
    s_scene = np.fromiter((scene_index[r["scene_token"]] for r in samples), dtype=np.int64, count=n_s)
    s_ts = np.fromiter((r["timestamp"] for r in samples), dtype=np.int64, count=n_s)
    order = np.lexsort((s_ts, s_scene))
    starts = np.r_[0, np.flatnonzero(np.diff(s_scene[order])) + 1] if n_s else np.zeros(0, dtype=np.int64)
    rank = np.arange(n_s) - np.repeat(starts, np.diff(np.r_[starts, n_s]))
    s_kf = np.empty(n_s, dtype=np.int64)
    s_kf[order] = rank

    # annotations, all at once
    n = len(anns)
    ann_index = {r["token"]: i for i, r in enumerate(anns)}
    inst_index = {r["token"]: i for i, r in enumerate(nusc.instance)}
    a_sample = np.fromiter((sample_index[r["sample_token"]] for r in anns), dtype=np.int64, count=n)
    a_inst = np.fromiter((inst_index[r["instance_token"]] for r in anns), dtype=np.int64, count=n)
    prev = np.fromiter((ann_index[r["prev"]] if r["prev"] else -1 for r in anns), dtype=np.int64, count=n)
    nxt = np.fromiter((ann_index[r["next"]] if r["next"] else -1 for r in anns), dtype=np.int64, count=n)
    a_ts = s_ts[a_sample] if n else np.zeros(0, dtype=np.int64)
    a_scene = s_scene[a_sample] if n else np.zeros(0, dtype=np.int64)
    translation = _float_rows(anns, "translation", 3)
    size = _float_rows(anns, "size", 3)
    yaw = quaternion_to_yaw(_float_rows(anns, "rotation", 4))
    velocity = _velocities(translation, a_ts, prev, nxt, MAX_TIME_DIFF_S)[:, :2]
    lidar = np.fromiter((r["num_lidar_pts"] for r in anns), dtype=np.int64, count=n)
    radar = np.fromiter((r["num_radar_pts"] for r in anns), dtype=np.int64, count=n)
    attr_name = {r["token"]: r["name"] for r in nusc.attribute}
    attrs = [attr_name[r["attribute_tokens"][0]] if r["attribute_tokens"] else "" for r in anns]
    extra = _extra_arrays(anns)

    cat_name = {r["token"]: r["name"] for r in nusc.category}
    inst_cat = [cat_name[r["category_token"]] for r in nusc.instance]

    # group by (scene, instance), time-sorted within a group
    key = a_scene * max(len(nusc.instance), 1) + a_inst
    order = np.lexsort((a_ts, key))
    bounds = np.r_[0, np.flatnonzero(np.diff(key[order])) + 1, n] if n else np.zeros(1, dtype=np.int64)
    groups = [order[bounds[g] : bounds[g + 1]] for g in range(len(bounds) - 1)]
    inst_tokens = [r["token"] for r in nusc.instance]
    groups.sort(key=lambda idx: (int(a_scene[idx[0]]), int(a_ts[idx[0]]), inst_tokens[a_inst[idx[0]]]))

    out: dict[str, list[Track]] = {r["name"]: [] for r in scenes}
    for idx in groups:
        inst = int(a_inst[idx[0]])
        category = inst_cat[inst]
        il = idx.tolist()
        out[scenes[int(a_scene[idx[0]])]["name"]].append(
            Track(
                instance_token=nusc.instance[inst]["token"],
                category_name=category,
                detection_name=category_to_detection_name(category),
                scene_name=scenes[int(a_scene[idx[0]])]["name"],
                sample_tokens=[anns[i]["sample_token"] for i in il],
                annotation_tokens=[anns[i]["token"] for i in il],
                attribute_names=[attrs[i] for i in il],
                timestamps=a_ts[idx],
                keyframe_index=s_kf[a_sample[idx]],
                translation=translation[idx],
                size=size[idx],
                yaw=yaw[idx],
                velocity=velocity[idx],
                num_lidar_pts=lidar[idx],
                num_radar_pts=radar[idx],
                extra={k: v[idx] for k, v in extra.items()},
            )
        )
    return out


def scene_samples(nusc: NuScenes, scene_name: str) -> list[dict]:
    """The scene's sample records in chain order, copied, with the ego pose of their LIDAR_TOP keyframe.

    Each dict is the devkit's sample record (``token``, ``timestamp``, ``prev``, ``next``,
    ``scene_token``, ``data``, ``anns``) plus ``ego_translation`` [x, y, z] and ``ego_rotation``
    [w, x, y, z]. KeyError for an unknown scene name.
    """
    scene = next((s for s in nusc.scene if s["name"] == scene_name), None)
    if scene is None:
        raise KeyError(f"no scene named {scene_name!r} in {nusc.version}")
    out = []
    token = scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        rec = dict(sample)
        rec["ego_translation"] = list(pose["translation"])
        rec["ego_rotation"] = list(pose["rotation"])
        out.append(rec)
        token = sample["next"]
    return out


def load_splits(dataroot: str | os.PathLike[str], version: str) -> dict[str, list[str]]:
    """Split name -> scene names: the version's ``splits.json``, else the devkit's official splits.

    Without ``splits.json``: ``v1.0-mini`` -> mini_train / mini_val, also under the names train /
    val so that every default works on the mini copy (note: mini_train holds two scenes of the
    official val split); ``v1.0-trainval`` -> train / val; ``v1.0-test`` -> test.
    Anything else is a `VersionError`.
    """
    folder = Path(dataroot) / version
    path = folder / "splits.json"
    if path.is_file():
        try:
            with open(path, encoding="utf-8") as f:
                splits = json.load(f)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise VersionError(f"malformed JSON in {path}: {e}".replace("\n", " ")) from None
        if not isinstance(splits, dict) or not all(
            isinstance(v, list) and all(isinstance(s, str) for s in v) for v in splits.values()
        ):
            raise VersionError(f"malformed splits file {path}: expected {{split: [scene names]}}")
        return splits
    official = create_splits_scenes()
    if "mini" in version:
        names = ("mini_train", "mini_val")
    elif "trainval" in version:
        names = ("train", "val")
    elif "test" in version:
        names = ("test",)
    else:
        raise VersionError(f"no splits.json in {folder}, and {version!r} is not a real nuScenes version")
    splits = {name: list(official[name]) for name in names}
    if "mini" in version:
        splits |= {"train": splits["mini_train"], "val": splits["mini_val"]}
    return splits
