"""The record of validated versions (beyondsight.nuscenes.validated), through `load_nuscenes`."""

from __future__ import annotations

import hashlib
import json
import os

import pytest
from test_writer import write_tiny

from beyondsight.nuscenes import validated, validator
from beyondsight.nuscenes.reader import load_nuscenes
from beyondsight.nuscenes.schema import TABLE_NAMES, VersionError

VERSION = "v1.0-tiny"


@pytest.fixture
def counted(monkeypatch):
    """Counts the calls of `validate_tables` (still checking)."""
    calls = []
    real = validator.validate_tables

    def counting(tables):
        calls.append(1)
        return real(tables)

    monkeypatch.setattr(validator, "validate_tables", counting)
    return calls


def test_the_digests_are_of_the_file_bytes_and_cover_every_table(tmp_path):
    folder = write_tiny(tmp_path)
    nusc = load_nuscenes(tmp_path, VERSION)
    assert sorted(nusc.table_digests) == sorted(TABLE_NAMES)
    for name in TABLE_NAMES:
        raw = (folder / f"{name}.json").read_bytes()
        assert nusc.table_digests[name] == hashlib.blake2b(raw, digest_size=20).hexdigest()
    record = validated.record_path(tmp_path, VERSION).read_text().strip()
    assert record == validated.version_digest(nusc.table_digests)


def test_a_second_load_of_the_same_tables_skips_the_checks(tmp_path, counted):
    write_tiny(tmp_path)
    load_nuscenes(tmp_path, VERSION)
    load_nuscenes(tmp_path, VERSION)
    assert len(counted) == 1
    load_nuscenes(tmp_path, VERSION, check=False)
    assert len(counted) == 1


def test_an_edited_table_is_checked_again_whatever_its_timestamps(tmp_path, counted):
    folder = write_tiny(tmp_path)
    load_nuscenes(tmp_path, VERSION)
    path = folder / "sample_annotation.json"
    stat = path.stat()
    anns = json.loads(path.read_text())
    anns[0]["size"] = [0.0, 1.0, 1.0]  # the devkit loads it; the checks do not pass it
    path.write_text(json.dumps(anns))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    with pytest.raises(VersionError, match=r"sample_annotation\.json token=.* field=size: sizes must be > 0"):
        load_nuscenes(tmp_path, VERSION)
    with pytest.raises(VersionError, match="sizes must be > 0"):  # a failed check is not recorded
        load_nuscenes(tmp_path, VERSION)
    assert len(counted) == 3


def test_changed_checks_validate_again(tmp_path, counted, monkeypatch):
    write_tiny(tmp_path)
    load_nuscenes(tmp_path, VERSION)
    monkeypatch.setattr(validated, "checks_digest", lambda: "other checking code")
    load_nuscenes(tmp_path, VERSION)
    load_nuscenes(tmp_path, VERSION)
    assert len(counted) == 2


def test_the_checks_digest_covers_the_validator_source():
    names = {os.path.basename(m.__file__) for m in validated._CHECKING_MODULES}
    assert {"validator.py", "chains.py", "schema.py", "io.py"} <= names


def test_a_read_only_data_root_validates_every_time(tmp_path, counted, monkeypatch):
    write_tiny(tmp_path)

    def refuse(path, text):
        raise PermissionError(f"read-only: {path}")

    monkeypatch.setattr(validated.core_io, "write_text_atomic", refuse)
    load_nuscenes(tmp_path, VERSION)
    load_nuscenes(tmp_path, VERSION)
    assert len(counted) == 2
    assert not validated.record_path(tmp_path, VERSION).exists()


def test_a_record_of_other_tables_is_not_trusted(tmp_path, counted):
    write_tiny(tmp_path)
    validated.record_path(tmp_path, VERSION).parent.mkdir(parents=True)
    validated.record_path(tmp_path, VERSION).write_text("0" * 40 + "\n")
    load_nuscenes(tmp_path, VERSION)
    assert len(counted) == 1
