"""Check that tables form a nuScenes-format version: every problem a one-line record error.

Why: every producer of a version (the simulator, the permanence extension) and every command that
reads one must agree on what a valid version is; a broken prev/next chain or a NaN coordinate fails
far from its cause otherwise.

`validate_tables` stops at the first problem, in this order, raising `VersionError` with one line
``<table>.json token=<token> field=<field>: <problem>``:

1. every table present; every record an object with its table's `REQUIRED_FIELDS`; tokens unique;
2. every reference resolves (``*_token`` fields, ``prev``/``next`` unless ``""``, the token lists
   ``attribute_tokens`` and ``log_tokens``);
3. numbers: integer timestamps and counts, point counts >= 0; translation/size/rotation finite lists
   of 3/3/4 numbers; unit quaternions (``|norm - 1| <= 1e-6``); sizes > 0;
4. prev/next chains of sample, sample_data and sample_annotation: mutual (``a.next == b`` iff
   ``b.prev == a``), strictly increasing in time (an annotation's time is its sample's), and never
   crossing a scene / a sensor / an instance (a sample_data chain, keyframes and sweeps together,
   neither a sensor nor a scene); a non-key-frame sample_data (an intermediate sweep) lies strictly
   between the times of its sample's prev and next samples (nuScenes gives it the sample nearest in
   time; the schema text says the following one: both pass); at most one key-frame sample_data per
   sample and sensor;
5. one chain per instance and per scene, whose length, first and last token are what the instance
   (``nbr_annotations``, ``first_annotation_token``, ``last_annotation_token``) and the scene
   (``nbr_samples``, ``first_sample_token``, ``last_sample_token``) records say;
6. what the devkit's indexing needs: a key-frame LIDAR_TOP sample_data for every sample; at least one
   map record; every log listed by a map record.

Everything runs in a constant number of passes over the records (dict lookups and NumPy), so ~1.3 M
annotations validate in seconds. Map files (``map.filename``) are not checked here: the devkit asserts
that they exist under DATAROOT when it loads the version.
"""

from __future__ import annotations

import numpy as np

from ..core.io import is_json_real
from .chains import check_chain, check_owners, check_sample_data_samples, link_indices
from .schema import OPTIONAL_ON_READ, REQUIRED_FIELDS, TABLE_NAMES, VersionError, record_error

Tables = dict[str, list[dict]]

#: (table, field, target table, kind): "one" must resolve, "link" may be "", "many" is a token list.
_REFERENCES: tuple[tuple[str, str, str, str], ...] = (
    ("instance", "category_token", "category", "one"),
    ("instance", "first_annotation_token", "sample_annotation", "one"),
    ("instance", "last_annotation_token", "sample_annotation", "one"),
    ("calibrated_sensor", "sensor_token", "sensor", "one"),
    ("scene", "log_token", "log", "one"),
    ("scene", "first_sample_token", "sample", "one"),
    ("scene", "last_sample_token", "sample", "one"),
    ("sample", "scene_token", "scene", "one"),
    ("sample", "prev", "sample", "link"),
    ("sample", "next", "sample", "link"),
    ("sample_data", "sample_token", "sample", "one"),
    ("sample_data", "ego_pose_token", "ego_pose", "one"),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor", "one"),
    ("sample_data", "prev", "sample_data", "link"),
    ("sample_data", "next", "sample_data", "link"),
    ("sample_annotation", "sample_token", "sample", "one"),
    ("sample_annotation", "instance_token", "instance", "one"),
    ("sample_annotation", "visibility_token", "visibility", "one"),
    ("sample_annotation", "attribute_tokens", "attribute", "many"),
    ("sample_annotation", "prev", "sample_annotation", "link"),
    ("sample_annotation", "next", "sample_annotation", "link"),
    ("map", "log_tokens", "log", "many"),
)

#: (table, field, width, kind): "vec" finite, "unit" finite unit quaternion, "pos" finite and > 0.
_VECTORS: tuple[tuple[str, str, int, str], ...] = (
    ("calibrated_sensor", "translation", 3, "vec"),
    ("calibrated_sensor", "rotation", 4, "unit"),
    ("ego_pose", "translation", 3, "vec"),
    ("ego_pose", "rotation", 4, "unit"),
    ("sample_annotation", "translation", 3, "vec"),
    ("sample_annotation", "size", 3, "pos"),
    ("sample_annotation", "rotation", 4, "unit"),
)

#: (table, field, minimum or None).
_INTEGERS: tuple[tuple[str, str, int | None], ...] = (
    ("ego_pose", "timestamp", None),
    ("sample", "timestamp", None),
    ("sample_data", "timestamp", None),
    ("instance", "nbr_annotations", 0),
    ("scene", "nbr_samples", 0),
    ("sample_annotation", "num_lidar_pts", 0),
    ("sample_annotation", "num_radar_pts", 0),
)

#: (table, field) that hold text: the readers use them as names, keys and paths.
_STRINGS: tuple[tuple[str, str], ...] = (
    ("scene", "name"),
    ("category", "name"),
    ("attribute", "name"),
    ("sensor", "channel"),
    ("sensor", "modality"),
    ("sample_data", "filename"),
    ("log", "location"),
    ("map", "filename"),
)

QUATERNION_NORM_TOL = 1e-6


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _token_of(record: object, i: int) -> str:
    if isinstance(record, dict) and isinstance(record.get("token"), str):
        return record["token"]
    return f"#{i}"


# ----------------------------------------------------------------------------------------- checks


def _check_fields(tables: Tables) -> None:
    for table in TABLE_NAMES:
        if table not in tables:
            raise VersionError(f"{table}.json: table missing")
        records = tables[table]
        if not isinstance(records, list):
            raise VersionError(f"{table}.json: table must be a list of records, got {type(records).__name__}")
        required = tuple(f for f in REQUIRED_FIELDS[table] if f not in OPTIONAL_ON_READ.get(table, ()))
        need = frozenset(required)
        for i, r in enumerate(records):
            if isinstance(r, dict) and r.keys() >= need:
                continue
            if not isinstance(r, dict):
                raise record_error(table, f"#{i}", "token", f"record is not an object: {_short(r)}")
            missing = next(f for f in required if f not in r)
            raise record_error(table, _token_of(r, i), missing, "field missing")


def _index_tokens(tables: Tables) -> dict[str, dict[str, int]]:
    index: dict[str, dict[str, int]] = {}
    for table in TABLE_NAMES:
        records = tables[table]
        for i, r in enumerate(records):
            if not _is_str(r["token"]) or not r["token"]:
                raise record_error(
                    table, _token_of(r, i), "token", f"must be a non-empty string: {_short(r['token'])}"
                )
        idx = {r["token"]: i for i, r in enumerate(records)}
        if len(idx) != len(records):
            seen: set[str] = set()
            for r in records:
                if r["token"] in seen:
                    raise record_error(table, r["token"], "token", "duplicate token")
                seen.add(r["token"])
        index[table] = idx
    return index


def _is_str(v: object) -> bool:
    return type(v) is str or isinstance(v, str)


def _is_list(v: object) -> bool:
    return type(v) is list or isinstance(v, (list, tuple))


def _is_int(v: object) -> bool:
    """An integer that fits int64 (a bool is no integer here)."""
    return (type(v) is int and -(2**63) <= v < 2**63) or isinstance(v, np.integer)


def _check_references(tables: Tables, index: dict[str, dict[str, int]]) -> None:
    for table, field, target, kind in _REFERENCES:
        idx = index[target]
        records = tables[table]
        if kind == "one":
            bad = next((r for r in records if not (_is_str(r[field]) and r[field] in idx)), None)
        elif kind == "link":
            bad = next(
                (r for r in records if not (_is_str(r[field]) and (not r[field] or r[field] in idx))), None
            )
        else:
            bad = next(
                (
                    r
                    for r in records
                    if not _is_list(r[field]) or not all(_is_str(t) and t in idx for t in r[field])
                ),
                None,
            )
        if bad is None:
            continue
        value = bad[field]
        if kind == "many":
            if not _is_list(value):
                raise record_error(
                    table, bad["token"], field, f"must be a list of {target} tokens: {_short(value)}"
                )
            unknown = next(t for t in value if not (_is_str(t) and t in idx))
            raise record_error(table, bad["token"], field, f"lists unknown {target} token {_short(unknown)}")
        if not _is_str(value):
            raise record_error(
                table, bad["token"], field, f"must be a {target} token string: {_short(value)}"
            )
        raise record_error(table, bad["token"], field, f"points to unknown {target} token {_short(value)}")


def _is_real(v: object) -> bool:
    """A number (a JSON one, or NumPy's), not a boolean."""
    return is_json_real(v) or isinstance(v, (np.integer, np.floating))


def _int_column(tables: Tables, table: str, field: str, minimum: int | None = None) -> np.ndarray:
    records = tables[table]
    try:
        arr = np.array([r[field] for r in records]) if records else np.zeros(0, dtype=np.int64)
    except (ValueError, OverflowError):  # ragged lists, huge numbers: found one by one below
        arr = np.zeros((0, 0))
    if arr.ndim != 1 or arr.dtype.kind not in "iu":
        bad = next((r for r in records if not _is_int(r[field])), None)
        if bad is not None:
            raise record_error(table, bad["token"], field, f"must be an integer: {_short(bad[field])}")
        arr = np.array([int(r[field]) for r in records], dtype=np.int64)
    arr = arr.astype(np.int64, copy=False)
    if minimum is not None and len(arr) and arr.min() < minimum:
        k = int(np.flatnonzero(arr < minimum)[0])
        raise record_error(table, records[k]["token"], field, f"must be >= {minimum}, got {arr[k]}")
    return arr


def _vector_column(tables: Tables, table: str, field: str, width: int, kind: str) -> None:
    records = tables[table]
    if not records:
        return
    try:
        arr = np.array([r[field] for r in records])
    except (ValueError, OverflowError):  # ragged, or an integer too large for any dtype
        arr = None
    # NumPy reads a JSON true as 1.0: look for booleans (one pass, only over well-shaped rows)
    has_bool = arr is not None and any(type(x) is bool for r in records for x in r[field])
    if arr is None or has_bool or arr.shape != (len(records), width) or arr.dtype.kind not in "fiu":
        for r in records:
            v = r[field]
            if not (isinstance(v, (list, tuple)) and len(v) == width and all(_is_real(x) for x in v)):
                raise record_error(
                    table, r["token"], field, f"must be a list of {width} numbers: {_short(v)}"
                )
        arr = np.array([[float(x) for x in r[field]] for r in records], dtype=np.float64)
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise record_error(table, records[k]["token"], field, f"not finite: {_short(records[k][field])}")
    if kind == "unit":
        bad = np.abs(np.linalg.norm(arr, axis=1) - 1.0) > QUATERNION_NORM_TOL
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            norm = float(np.linalg.norm(arr[k]))
            raise record_error(
                table,
                records[k]["token"],
                field,
                f"not a unit quaternion (norm {norm!r}): {_short(records[k][field])}",
            )
    elif kind == "pos":
        bad = ~(arr > 0).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise record_error(
                table, records[k]["token"], field, f"sizes must be > 0: {_short(records[k][field])}"
            )


def validate_tables(tables: Tables) -> None:
    """Raise `VersionError` on the first problem that would make ``tables`` an invalid version.

    See the module docstring for the checks and their order. ``tables`` is not modified.
    """
    _check_fields(tables)
    index = _index_tokens(tables)
    _check_references(tables, index)

    for table, field in _STRINGS:
        bad = next((r for r in tables[table] if not _is_str(r.get(field, ""))), None)
        if bad is not None:
            raise record_error(table, bad["token"], field, f"must be a string: {_short(bad[field])}")
    bad = next((r for r in tables["sample_data"] if type(r.get("is_key_frame", True)) is not bool), None)
    if bad is not None:
        raise record_error(
            "sample_data",
            bad["token"],
            "is_key_frame",
            f"must be true or false: {_short(bad['is_key_frame'])}",
        )
    ints = {(t, f): _int_column(tables, t, f, m) for t, f, m in _INTEGERS}
    for table, field, width, kind in _VECTORS:
        _vector_column(tables, table, field, width, kind)

    samples, sds, anns = tables["sample"], tables["sample_data"], tables["sample_annotation"]
    scenes, instances = tables["scene"], tables["instance"]
    sample_ts = ints[("sample", "timestamp")]

    # sample chains: time-ordered within a scene, one per scene
    s_prev = link_indices(samples, index["sample"], "prev")
    s_next = link_indices(samples, index["sample"], "next")
    s_scene = np.fromiter((index["scene"][r["scene_token"]] for r in samples), np.int64, len(samples))
    scene_tokens = [r["token"] for r in scenes]
    check_chain("sample", samples, s_prev, s_next, sample_ts, s_scene, "scene", scene_tokens)

    # sample_data chains: time-ordered per sensor
    cs_index, sensor_index = index["calibrated_sensor"], index["sensor"]
    cs_sensor = np.fromiter(
        (sensor_index[r["sensor_token"]] for r in tables["calibrated_sensor"]),
        np.int64,
        len(tables["calibrated_sensor"]),
    )
    sd_sensor = (
        cs_sensor[np.fromiter((cs_index[r["calibrated_sensor_token"]] for r in sds), np.int64, len(sds))]
        if sds
        else np.zeros(0, dtype=np.int64)
    )
    sensor_tokens = [r["token"] for r in tables["sensor"]]
    sd_next = link_indices(sds, index["sample_data"], "next")
    check_chain(
        "sample_data",
        sds,
        link_indices(sds, index["sample_data"], "prev"),
        sd_next,
        ints[("sample_data", "timestamp")],
        sd_sensor,
        "sensor",
        sensor_tokens,
    )

    check_sample_data_samples(
        sds,
        sd_next,
        ints[("sample_data", "timestamp")],
        sd_sensor,
        index["sample"],
        s_prev,
        s_next,
        s_scene,
        sample_ts,
        [r["channel"] for r in tables["sensor"]],
    )

    # annotation chains: ordered by their sample's time, within one instance
    a_prev = link_indices(anns, index["sample_annotation"], "prev")
    a_next = link_indices(anns, index["sample_annotation"], "next")
    a_sample = np.fromiter((index["sample"][r["sample_token"]] for r in anns), np.int64, len(anns))
    a_time = sample_ts[a_sample] if len(anns) else np.zeros(0, dtype=np.int64)
    a_inst = np.fromiter((index["instance"][r["instance_token"]] for r in anns), np.int64, len(anns))
    instance_tokens = [r["token"] for r in instances]
    check_chain("sample_annotation", anns, a_prev, a_next, a_time, a_inst, "instance", instance_tokens)

    check_owners(
        "sample_annotation",
        anns,
        a_prev,
        a_next,
        a_inst,
        "instance",
        instances,
        index["sample_annotation"],
        ("nbr_annotations", "first_annotation_token", "last_annotation_token"),
        ints[("instance", "nbr_annotations")],
    )
    check_owners(
        "sample",
        samples,
        s_prev,
        s_next,
        s_scene,
        "scene",
        scenes,
        index["sample"],
        ("nbr_samples", "first_sample_token", "last_sample_token"),
        ints[("scene", "nbr_samples")],
    )

    # what NuScenes.__make_reverse_index__ and the loaders rely on
    lidar = {i for i, r in enumerate(tables["sensor"]) if r["channel"] == "LIDAR_TOP"}
    keyframed = {
        r["sample_token"]
        for r, s in zip(sds, sd_sensor.tolist(), strict=True)
        if s in lidar and r["is_key_frame"]
    }
    bad = next((r for r in samples if r["token"] not in keyframed), None)
    if bad is not None:
        raise record_error(
            "sample", bad["token"], "data", "no key-frame LIDAR_TOP sample_data for this sample"
        )
    if not tables["map"]:
        raise VersionError("map.json: table is empty (the devkit needs at least one map record)")
    mapped = {t for r in tables["map"] for t in r["log_tokens"]}
    bad = next((r for r in tables["log"] if r["token"] not in mapped), None)
    if bad is not None:
        raise record_error("log", bad["token"], "token", "no map record lists this log")
