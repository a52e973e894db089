"""A record of the versions that passed `validator.validate_tables`, so that reading the same
tables again skips the check.

Why: every command that reads a version validates it (`reader.load_nuscenes`), and the check is a
pure function of the table files' bytes and of the checking code. On the ``--preset large`` tables
(344,000 annotations) it costs 7.6 s of a 2-core AMD EPYC idle and about 35 s under the demo's load,
once per command. The record is keyed by a digest of both: the BLAKE2b digest of every table file,
read as the devkit loads it (so the files are read once), and of the source of the modules that do
the checking. Any edit of a table file or of the checks validates again; no timestamp is trusted, so
this holds on a real nuScenes copy as on a simulated one. The record lives beside the forecasting
prior's cache, in ``DATAROOT/.beyondsight/validated-VERSION.txt``; where the data root cannot be
written (a read-only nuScenes copy) every command validates, as before.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from functools import cache
from pathlib import Path

from ..core import io as core_io
from . import chains, schema, validator
from .schema import TABLE_NAMES

#: the modules whose code decides what `validator.validate_tables` accepts.
_CHECKING_MODULES = (validator, chains, schema, core_io)


def file_digest(data: bytes) -> str:
    """The digest of one table file's bytes."""
    return hashlib.blake2b(data, digest_size=20).hexdigest()


@cache
def checks_digest() -> str:
    """The digest of the checking code's source files."""
    h = hashlib.blake2b(digest_size=20)
    for module in _CHECKING_MODULES:
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()


def version_digest(table_digests: Mapping[str, str]) -> str:
    """The key of a version: its table files' digests (`file_digest`, one per `TABLE_NAMES`) and
    the checks'."""
    h = hashlib.blake2b(digest_size=20)
    h.update(checks_digest().encode())
    for name in TABLE_NAMES:
        h.update(f"\n{name}={table_digests[name]}".encode())
    return h.hexdigest()


def record_path(dataroot: str | os.PathLike[str], version: str) -> Path:
    return Path(dataroot) / ".beyondsight" / f"validated-{version}.txt"


def is_validated(dataroot: str | os.PathLike[str], version: str, digest: str) -> bool:
    """Whether ``version``'s tables, with this `version_digest`, passed the checks before."""
    try:
        return record_path(dataroot, version).read_text(encoding="utf-8").strip() == digest
    except (OSError, UnicodeDecodeError):
        return False


def record_validated(dataroot: str | os.PathLike[str], version: str, digest: str) -> None:
    """Remember that tables with this digest passed (atomically); silently nothing where the data
    root is read-only."""
    try:
        core_io.write_text_atomic(record_path(dataroot, version), digest + "\n")
    except OSError:
        pass  # a read-only data root: the next command validates again
