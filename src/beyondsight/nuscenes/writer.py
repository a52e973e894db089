"""Write a nuScenes-format version atomically, after checking that it is one (`validator`).

`write_version` validates first (`validator.validate_tables`), writes into a hidden temp folder
beside the target (``DATAROOT/.VERSION.tmp-<pid>-<random>``; a rerun removes those of dead
processes) and renames it into place; a previous version is deleted only once the new one is in
place. `link_chain` and `finalize_instances` edit tables in place before they are written.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.workers import make_temp_dir
from .schema import DEVKIT_ADDED_FIELDS, TABLE_NAMES, VersionError
from .validator import Tables, validate_tables

#: JSON records written per encoder call (bounded memory on a 1.2 M-record table)
_CHUNK = 20_000

__all__ = ["finalize_instances", "link_chain", "validate_tables", "write_version"]

# ---------------------------------------------------------------------------------------- editing


def link_chain(records: Sequence[dict], key: Callable[[dict], Any] | None = None) -> list[dict]:
    """Set ``prev``/``next`` of ``records`` (in place) to link them in order; ``""`` at both ends.

    With ``key`` the records are first sorted by it (stably), e.g. by their sample's timestamp.
    Returns the records in chain order.
    """
    ordered = sorted(records, key=key) if key is not None else list(records)
    for i, r in enumerate(ordered):
        r["prev"] = ordered[i - 1]["token"] if i > 0 else ""
        r["next"] = ordered[i + 1]["token"] if i + 1 < len(ordered) else ""
    return ordered


def _chain_summary(
    records: list[dict], owner_field: str, time_of: Callable[[dict], int]
) -> dict[str, tuple[int, str, str]]:
    """owner token -> (count, earliest chain head, latest chain tail) from prev/next fields."""
    out: dict[str, list] = {}
    for r in records:
        owner = r[owner_field]
        s = out.get(owner)
        if s is None:
            s = out[owner] = [0, None, None, None, None]  # count, head, head time, tail, tail time
        s[0] += 1
        if not r["prev"]:
            t = time_of(r)
            if s[1] is None or t < s[2]:
                s[1], s[2] = r["token"], t
        if not r["next"]:
            t = time_of(r)
            if s[3] is None or t > s[4]:
                s[3], s[4] = r["token"], t
    return {k: (v[0], v[1] or "", v[3] or "") for k, v in out.items()}


def finalize_instances(tables: Tables) -> None:
    """Recompute instance and scene summaries from the prev/next chains, in place.

    instance: ``nbr_annotations``, ``first_annotation_token``, ``last_annotation_token``;
    scene: ``nbr_samples``, ``first_sample_token``, ``last_sample_token``. The first (last) token is
    the chain start (end) with no ``prev`` (``next``). Instances left without any annotation are removed
    from ``tables["instance"]`` (nuScenes has none); a scene without samples is left for
    `validate_tables` to reject.
    """
    sample_ts = {r["token"]: r["timestamp"] for r in tables["sample"]}
    ann = _chain_summary(
        tables["sample_annotation"], "instance_token", lambda r: sample_ts.get(r["sample_token"], 0)
    )
    kept = []
    for inst in tables["instance"]:
        s = ann.get(inst["token"])
        if s is None:
            continue
        inst["nbr_annotations"], inst["first_annotation_token"], inst["last_annotation_token"] = s
        kept.append(inst)
    tables["instance"][:] = kept

    smp = _chain_summary(tables["sample"], "scene_token", lambda r: r["timestamp"])
    for scene in tables["scene"]:
        n, first, last = smp.get(scene["token"], (0, "", ""))
        scene["nbr_samples"], scene["first_sample_token"], scene["last_sample_token"] = n, first, last


# ---------------------------------------------------------------------------------------- writing


def _json_default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


_ENCODER = json.JSONEncoder(check_circular=False, default=_json_default)


def _dump_json(obj: object, path: Path) -> None:
    """Write ``obj`` as JSON; a list gets one element per line (greppable, and the C encoder's speed).

    Records are encoded one by one by the stdlib's C encoder (``json.dump`` itself would take the
    pure-Python path), in chunks so that memory stays near one chunk of text.
    """
    with open(path, "w", encoding="utf-8") as f:
        try:
            if isinstance(obj, list):
                f.write("[")
                encode = _ENCODER.encode
                for start in range(0, len(obj), _CHUNK):
                    if start:
                        f.write(",")
                    f.write("\n")
                    f.write(",\n".join(map(encode, obj[start : start + _CHUNK])))
                f.write("\n]\n")
            else:
                f.write(_ENCODER.encode(obj))
                f.write("\n")
        except (TypeError, ValueError, RecursionError) as e:
            raise VersionError(f"{path.name}: cannot write as JSON: {e}".replace("\n", " ")) from None


def _without_devkit_fields(table: str, records: list[dict]) -> list[dict]:
    added = [f for f in DEVKIT_ADDED_FIELDS.get(table, ()) if any(f in r for r in records)]
    if not added:
        return records
    return [{k: v for k, v in r.items() if k not in added} for r in records]


def _check_version_name(version: str) -> None:
    if not version or version.startswith(".") or "/" in version or "\\" in version:
        raise VersionError(f"invalid version name {version!r}: a plain folder name is needed")


def write_version(
    dataroot: str | os.PathLike[str],
    version: str,
    tables: Tables,
    extra: dict[str, object] | None = None,
    overwrite: bool = False,
) -> Path:
    """Validate ``tables`` and write them as ``DATAROOT/VERSION/<table>.json``, atomically.

    ``extra`` maps further file names in the version folder (``splits.json``, ``sim_truth.json``,
    ``stats.json``) to JSON-serializable content. Fields the devkit adds while indexing
    (``category_name``, ``data``, ``anns``, ``mask``, ...; `schema.DEVKIT_ADDED_FIELDS`) are not written,
    so tables taken from a loaded `NuScenes` can be written back. NumPy scalars and arrays are written
    as numbers and lists. An existing version is an error unless ``overwrite``; with it, the old folder
    is renamed aside, the new one renamed into place, and only then the old one deleted (so VERSION is
    never half-written, though it is absent between the two renames). Returns the version folder.
    """
    root = Path(dataroot)
    _check_version_name(version)
    extra = dict(extra or {})
    unknown = sorted(set(tables) - set(TABLE_NAMES))
    if unknown:
        raise VersionError(f"unknown table(s) {', '.join(unknown)} for {version}: pass other files in extra")
    table_files = {f"{t}.json" for t in TABLE_NAMES}
    for name in extra:
        if not name or "/" in name or "\\" in name or name.startswith(".") or name in table_files:
            raise VersionError(f"invalid extra file name {name!r} for {version}")
    final = root / version
    if final.is_symlink():  # replacing it would leave the link's target and a `.old-*` link behind
        raise VersionError(f"version folder {final} is a symbolic link: give the data root it points into")
    if final.exists() and not overwrite:
        raise VersionError(f"version folder {final} exists (pass overwrite=True to replace it)")
    validate_tables(tables)

    root.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(root, version)
    done = False
    try:
        for table in TABLE_NAMES:
            _dump_json(_without_devkit_fields(table, tables[table]), tmp / f"{table}.json")
        for name, obj in extra.items():
            _dump_json(obj, tmp / name)
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0o700
        if final.exists():
            if not overwrite:
                raise VersionError(f"version folder {final} exists (pass overwrite=True to replace it)")
            old = root / f".{version}.old-{secrets.token_hex(4)}"
            os.replace(final, old)
            try:
                os.replace(tmp, final)
            except OSError:
                os.replace(old, final)
                raise
            done = True
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
            done = True
    finally:
        if not done:
            shutil.rmtree(tmp, ignore_errors=True)
    return final
