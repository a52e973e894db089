"""Where commands write: an output given as a symbolic link is written through (the link kept, its
target replaced atomically), a version folder that is a link is refused, and an output that cannot
be a file fails in one line before the work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_run import assert_refused, leftovers, run

from beyondsight.permanence.extend import extend
from permanence.handbuilt import build_version, car, moving


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("outputs") / "data"
    build_version(
        root, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (6, [car(moving(range(6)))])}
    )
    extend(root, "v1.0-hand", workers=1)
    return root


def _commands(data: Path, out: Path) -> dict[str, list]:
    return {
        "export-gt": ["export-gt", "--dataroot", data, "--version", "v1.0-hand-permanence", "--split", "train",
                      "--out", out],
        "validate": ["validate", "--dataroot", data, "--version", "v1.0-hand", "--out", out,
                     "--figures", out.parent],
        "fit-tolerance": ["fit-tolerance", "--dataroot", data, "--version", "v1.0-hand", "--out", out],
    }  # fmt: skip


@pytest.mark.parametrize("command", ["export-gt", "validate", "fit-tolerance"])
def test_an_output_that_is_a_symlink_is_written_through(data: Path, tmp_path: Path, command: str) -> None:
    target = tmp_path / "elsewhere" / "out.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "out.json"
    link.symlink_to(target)
    code, err = run(_commands(data, link)[command])
    assert code == 0, err
    assert link.is_symlink() and link.resolve() == target
    json.loads(target.read_text())  # replaced by the new output
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["export-gt", "validate", "fit-tolerance"])
def test_an_output_that_is_a_directory_is_refused_before_the_work(
    data: Path, tmp_path: Path, command: str
) -> None:
    out = tmp_path / "out.json"
    out.mkdir()
    code, err = run(_commands(data, out)[command])
    assert_refused(code, err, str(out), "is a directory", root=tmp_path)
    assert not any(out.iterdir())


def test_extend_refuses_a_permanence_folder_that_is_a_symlink(data: Path, tmp_path: Path) -> None:
    root = tmp_path / "data"
    build_version(root, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (4, [])})
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (root / "v1.0-hand-permanence").symlink_to(elsewhere)
    code, err = run(["extend", "--dataroot", root, "--version", "v1.0-hand", "--workers", "1"])
    assert_refused(code, err, "v1.0-hand-permanence", "symbolic link", root=root)
    assert (root / "v1.0-hand-permanence").is_symlink() and not any(elsewhere.iterdir())
