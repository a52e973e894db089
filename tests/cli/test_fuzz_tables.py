"""Commands that read a version's tables (`extend`, `export-gt`, `validate`, `fit-tolerance`) under
hostile tables, property-style: any field of any record replaced by a hostile value either works
or is refused in one line naming the table file and the field, with nothing written; never a
traceback, never a silently wrong number."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from cli_run import assert_refused, leftovers, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from permanence.handbuilt import build_version, car, moving

TABLES = ("sample_annotation", "instance", "sample", "ego_pose", "scene", "sample_data", "category")
HOSTILE = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from([float("nan"), float("inf"), -1, 0, 10**30, "", "x", [], [0.0, 0.0, 0.0, 0.0]]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=2, max_size=4),
)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fuzz-tables") / "data"
    parked = car({k: (5.0, 8.0, 0.0, 5 if k % 3 else 0) for k in range(10)}, "vehicle.parked")
    build_version(
        root, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9])), parked]), "s1": (6, [car(moving(range(4)))])}
    )
    return root


def _mutated(clean: Path, tmp: Path, table: str, index: int, field: str, value: object) -> Path:
    root = tmp / "data"
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(clean, root)
    path = root / "v1.0-hand" / f"{table}.json"
    records = json.loads(path.read_text())
    records[index][field] = value
    path.write_text(json.dumps(records))
    return root


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=HOSTILE)
def test_extend_on_a_hostile_table_works_or_is_refused_in_one_line(
    clean: Path, tmp_path: Path, data: st.DataObject, value: object
) -> None:
    table = data.draw(st.sampled_from(TABLES))
    records = json.loads((clean / "v1.0-hand" / f"{table}.json").read_text())
    index = data.draw(st.integers(0, len(records) - 1))
    field = data.draw(st.sampled_from(sorted(k for k in records[index] if k != "token")))
    root = _mutated(clean, tmp_path, table, index, field, value)
    code, err = run(["extend", "--dataroot", root, "--version", "v1.0-hand", "--workers", "1"])
    out = root / "v1.0-hand-permanence"
    if code == 0:
        assert (out / "sample_annotation.json").exists()
    else:
        line = assert_refused(code, err, outputs=[out], root=root)
        # the record at fault: the one changed, or one that the change broke (a sample left without
        # its key frame, a chain cut short) named in the standard record-error form
        assert (f"{table}.json" in line and field in line) or re.search(
            r"\w+\.json token=\S+ field=\S+", line
        ), line
    assert leftovers(root) == []


@pytest.mark.parametrize(
    "table, field, value",
    [("sample_annotation", "translation", [float("nan"), 0.0, 0.85]),
     ("sample_annotation", "rotation", [0.0, 0.0, 0.0, 0.0]),
     ("sample_annotation", "rotation", [2.0, 0.0, 0.0, 0.0]),
     ("sample_annotation", "translation", [True, 0.0, 0.85]),
     ("sample_annotation", "translation", [10**400, 0.0, 0.85]),  # beyond float range
     ("sample_annotation", "num_lidar_pts", -3),
     ("sample", "next", "cycle")],
)  # fmt: skip
@pytest.mark.parametrize("command", ["extend", "export-gt", "validate", "fit-tolerance"])
def test_every_table_reader_refuses_broken_values(
    clean: Path, tmp_path: Path, command: str, table: str, field: str, value: object
) -> None:
    if value == "cycle":  # the last sample of s0 points back at the first: a prev/next cycle
        value = json.loads((clean / "v1.0-hand" / "sample.json").read_text())[0]["token"]
        index = 9
    else:
        index = 0
    root = _mutated(clean, tmp_path, table, index, field, value)
    out = tmp_path / "out.json"
    argv = {
        "extend": ["extend", "--dataroot", root, "--version", "v1.0-hand", "--workers", "1"],
        "export-gt": [
            "export-gt",
            "--dataroot",
            root,
            "--version",
            "v1.0-hand",
            "--split",
            "train",
            "--out",
            out,
        ],
        "validate": ["validate", "--dataroot", root, "--version", "v1.0-hand", "--out", out],
        "fit-tolerance": ["fit-tolerance", "--dataroot", root, "--version", "v1.0-hand", "--out", out],
    }[command]
    code, err = run(argv)
    assert_refused(code, err, f"{table}.json", field, outputs=[out, root / "v1.0-hand-permanence"], root=root)
