"""The command line: --help and --version are fast and work; errors are one line with exit code 2
(bad input, unreadable or unwritable files) or 1 (anything unexpected, traceback only with --debug)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from beyondsight.cli import main


def test_help_and_version_do_not_load_the_heavy_modules() -> None:
    code = (
        "import sys; from beyondsight.cli import build_parser; build_parser().format_help(); "
        "[build_parser().parse_args([c, '--help']) for c in ()]; "
        "print(sorted(m for m in ('torch', 'nuscenes', 'scipy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    for argv in (["--help"], ["--version"], ["fit-tolerance", "--help"], ["evaluate", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0


def _gt(tmp_path: Path) -> Path:
    gt = {"meta": {}, "samples": {"s0": {"ego_translation": [0.0, 0.0, 0.0], "boxes": []}}}
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt))
    return path


def test_an_output_that_is_a_directory_fails_before_the_work(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    gt = _gt(tmp_path)
    res = tmp_path / "res.json"
    res.write_text(json.dumps({"meta": {}, "results": {"s0": []}}))
    (tmp_path / "out").mkdir()
    assert main(["evaluate", "--gt", str(gt), "--results", str(res), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a directory" in err[0] and str(tmp_path / "out") in err[0]
    (tmp_path / "file").write_text("x")
    assert (
        main(["evaluate", "--gt", str(gt), "--results", str(res), "--out", str(tmp_path / "file" / "m.json")])
        == 2
    )
    assert "is not a directory" in capsys.readouterr().err


def test_unexpected_errors_are_one_line_with_exit_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import beyondsight.eval_cli as eval_cli

    def boom(args: object) -> None:
        raise RuntimeError("something\nbroke")

    monkeypatch.setattr(eval_cli, "_run_evaluate", boom)
    argv = ["evaluate", "--gt", "g", "--results", "r", "--out", "o"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "RuntimeError: something broke" in err[0] and "--debug" in err[0]
    with pytest.raises(RuntimeError):
        main(["--debug", *argv])


def test_unknown_ignore_rule_is_refused_by_the_parser() -> None:
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--gt", "g", "--results", "r", "--out", "o", "--ignore-rule", "some"])
    assert e.value.code == 2


def test_hostile_json_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    res = tmp_path / "res.json"
    res.write_text(json.dumps({"meta": {}, "results": {"s0": []}}))
    for name, text in (
        ("deep.json", "[" * 100_000 + "]" * 100_000),
        ("long.json", '{"a": ' + "9" * 5000 + "}"),
    ):
        (tmp_path / name).write_text(text)
        argv = [
            "evaluate",
            "--gt",
            str(tmp_path / name),
            "--results",
            str(res),
            "--out",
            str(tmp_path / "m.json"),
        ]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and name in err[0]
    assert not (tmp_path / "m.json").exists()


def test_plot_scene_frames_with_step_zero_is_refused() -> None:
    from beyondsight.core.errors import BeyondSightError
    from beyondsight.viz.scene import parse_frames

    with pytest.raises(BeyondSightError, match="step != 0"):
        parse_frames("0:10:0", 20)
    assert parse_frames("0:10:5", 20) == [0, 5]


def test_every_option_has_a_help_text_and_shows_its_default() -> None:
    import argparse

    from beyondsight.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        for action in parser._actions:
            assert action.help, f"{name} {action.option_strings}"
        assert "(default:" in parser.format_help(), name
