"""evaluate / format_tables and the `beyondsight evaluate` command: metrics.json, tables, bad input."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from beyondsight.cli import main
from beyondsight.eval import evaluate, format_tables

ZERO_TOL = {g: (0.0, 0.0, 0.0) for g in ("vehicle", "cyclist", "pedestrian", "static")}


def _case() -> tuple[dict[str, Any], dict[str, Any]]:
    """One scene of 8 frames: two cars (one unobservable) driving along x, a pedestrian; the
    predictions are the GT with trajectories, track ids and a plan."""
    samples, results, plans = {}, {}, {}
    for f in range(8):
        tok = f"f{f}"
        boxes = []
        for i, (name, y, obs, v) in enumerate(
            [("car", 5.0, True, 2.0), ("car", -6.0, False, 3.0), ("pedestrian", 8.0, True, 1.0)]
        ):
            x = -10.0 + v * 0.5 * f
            fut = [[x + v * 0.5 * k, y] for k in range(1, 13)]
            boxes.append(
                {
                    "instance_token": f"inst{i}",
                    "translation": [x, y, 1.0],
                    "size": [0.7, 0.7, 1.7] if name == "pedestrian" else [1.8, 4.0, 1.5],
                    "rotation": [1.0, 0.0, 0.0, 0.0],
                    "velocity": [v, 0.0] if f else [None, None],
                    "detection_name": name,
                    "attribute_name": "",
                    "num_pts": 10 if obs else 0,
                    "observable": obs,
                    "provenance": "observable" if obs else "interpolated",
                    "unobs_duration": 0.0 if obs else 2.5,
                    "last_obs_speed": 0.0 if obs else v,
                    "last_obs_accel": 0.0,
                    "future": fut,
                    "future_mask": [f + k < 8 for k in range(1, 13)],
                }
            )
        samples[tok] = {
            "scene": "scene-x",
            "timestamp": 500_000 * f,
            "ego_translation": [4.0 * f, 0.0, 0.0],
            "ego_rotation": [1.0, 0.0, 0.0, 0.0],
            "ego_future": [[4.0 * k, 0.0] for k in range(1, 7)],
            "ego_future_mask": [f + k < 8 for k in range(1, 7)],
            "command": 2,
            "boxes": boxes,
        }
        results[tok] = [
            {
                **{k: b[k] for k in ("translation", "size", "rotation", "detection_name", "attribute_name")},
                "velocity": [0.0, 0.0],
                "detection_score": 0.8,
                "tracking_id": b["instance_token"],
                "trajs": [b["future"], b["future"]],
                "traj_scores": [0.7, 0.3],
                "observability_score": 1.0 if b["observable"] else 0.1,
            }
            for b in boxes
        ]
        plans[tok] = samples[tok]["ego_future"]
    return {"meta": {"split": "val"}, "samples": samples}, {"meta": {}, "results": results, "plans": plans}


def _strict_load(path: Path) -> Any:
    def no_constant(name: str) -> Any:
        raise AssertionError(f"metrics.json holds {name}")

    return json.loads(path.read_text(), parse_constant=no_constant)


def test_evaluate_runs_every_part_and_is_json_ready() -> None:
    gt, res = _case()
    m = evaluate(gt, res, ZERO_TOL)
    assert set(m) == {"detection", "tracking", "motion", "planning", "occlusion", "meta"}
    assert m["meta"]["skipped"] == {}
    json.dumps(m, allow_nan=False)
    assert m["motion"]["all"]["car"]["EPA"] == pytest.approx(1.0)
    assert m["motion"]["unobs"]["car"]["num_gt"] > 0
    assert m["planning"]["all"]["L2"]["avg"] == 0
    assert m["tracking"]["all"]["amota"] == pytest.approx(1.0)
    assert m["occlusion"]["2-4"]["TPR"] == pytest.approx(1.0)
    assert m["occlusion"]["0-2"]["TPR"] is None  # no GT in the bucket: NaN -> null


def test_evaluate_skips_and_says_why() -> None:
    gt, res = _case()
    del res["plans"]
    for boxes in res["results"].values():
        for p in boxes:
            del p["trajs"], p["traj_scores"], p["tracking_id"]
    m = evaluate(gt, res, ZERO_TOL)
    assert set(m) == {"detection", "occlusion", "meta"}
    assert set(m["meta"]["skipped"]) == {"tracking", "motion", "planning"}


def test_format_tables_prints_the_paper_tables() -> None:
    gt, res = _case()
    text = format_tables(evaluate(gt, res, ZERO_TOL, subset="high-occlusion"))
    for title in ("Perception", "Planning", "Observability-conditioned", "Occlusion duration"):
        assert title in text
    assert "high-occlusion" in text


def test_progress_wraps_the_steps() -> None:
    gt, res = _case()
    seen: list[str] = []

    def progress(it: Any) -> Any:
        for step in it:
            seen.append(step)
            yield step

    evaluate(gt, res, ZERO_TOL, progress=progress)
    assert set(seen) == {"detection", "tracking", "motion", "planning", "occlusion"}


def _write(tmp_path: Path, gt: dict[str, Any], res: dict[str, Any]) -> tuple[Path, Path]:
    g, r = tmp_path / "gt.json", tmp_path / "results.json"
    g.write_text(json.dumps(gt))
    r.write_text(json.dumps(res))
    return g, r


def test_cli_evaluate_prints_tables_and_writes_metrics_atomically(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    g, r = _write(tmp_path, *_case())
    tol = tmp_path / "tol.json"
    tol.write_text(json.dumps(ZERO_TOL))
    out = tmp_path / "out" / "metrics.json"
    argv = ["evaluate", "--gt", str(g), "--results", str(r), "--tolerance", str(tol), "--out", str(out)]
    assert main([*argv, "--subset", "high-occlusion"]) == 0
    printed = capsys.readouterr().out
    assert "Occlusion duration" in printed and str(out) in printed
    m = _strict_load(out)
    assert m["detection"]["all"]["mAP"] > 0
    assert m["meta"]["subset"] == "high-occlusion"
    assert sorted(p.name for p in out.parent.iterdir()) == ["metrics.json"]


def _mutations() -> dict[str, Callable[[dict[str, Any], dict[str, Any]], None]]:
    def missing_sample(gt: dict, res: dict) -> None:
        del res["results"]["f3"]

    def unknown_class(gt: dict, res: dict) -> None:
        res["results"]["f1"][0]["detection_name"] = "spaceship"

    def nan_translation(gt: dict, res: dict) -> None:
        res["results"]["f1"][0]["translation"][0] = math.nan

    def zero_size(gt: dict, res: dict) -> None:
        gt["samples"]["f2"]["boxes"][0]["size"][1] = 0.0

    def too_many_boxes(gt: dict, res: dict) -> None:
        res["results"]["f0"] = res["results"]["f0"] * 200

    def bad_trajectory(gt: dict, res: dict) -> None:
        res["results"]["f0"][0]["trajs"] = np.zeros((2, 6, 2)).tolist()

    def bad_plan(gt: dict, res: dict) -> None:
        res["plans"]["f0"] = [[0.0, 0.0]] * 5

    def no_future(gt: dict, res: dict) -> None:
        del gt["samples"]["f0"]["boxes"][1]["future"]

    fs = [missing_sample, unknown_class, nan_translation, zero_size, too_many_boxes, bad_trajectory]
    return {f.__name__: f for f in [*fs, bad_plan, no_future]}


@pytest.mark.parametrize("name", list(_mutations()))
def test_cli_bad_input_is_one_line_and_exit_code_2(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt, res = copy.deepcopy(_case())
    _mutations()[name](gt, res)
    g, r = tmp_path / "gt.json", tmp_path / "results.json"
    g.write_text(json.dumps(gt))  # NaN is written as the NaN literal, which json.load reads back
    r.write_text(json.dumps(res))
    out = tmp_path / "metrics.json"
    out.write_text("{}")
    assert main(["evaluate", "--gt", str(g), "--results", str(r), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("beyondsight evaluate: error:")
    assert out.read_text() == "{}"  # the old output is untouched


def test_cli_missing_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.json"
    assert main(["evaluate", "--gt", str(tmp_path / "nope.json"), "--results", "x", "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()
