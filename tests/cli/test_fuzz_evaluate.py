"""`evaluate` and `export-gt` under hostile input, property-style: any field of any box of gt.json or
results.json replaced by a hostile value either scores (exit 0, strict JSON written) or is refused
in one line naming the file and the field, with nothing written (exit 2); never a traceback."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pytest
from cli_run import assert_refused, leftovers, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beyondsight.eval.export_gt import export_gt
from beyondsight.permanence.extend import extend
from permanence.handbuilt import build_version, car, moving

HOSTILE = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from([float("nan"), float("inf"), -1e308, 10**400, -1, 0, 7, ""]),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    root = tmp_path_factory.mktemp("fuzz-eval")
    parked = car({k: (5.0, 8.0, 0.0, 5 if k % 3 else 0) for k in range(10)}, "vehicle.parked")
    build_version(root, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9])), parked]), "s1": (6, [])})
    extend(root, "v1.0-hand", workers=1)
    gt = export_gt(root, "v1.0-hand-permanence", "train")
    results = {
        tok: [{"sample_token": tok, "translation": b["translation"], "size": b["size"], "rotation": b["rotation"],
               "velocity": b["velocity"], "detection_name": b["detection_name"], "detection_score": 0.5 + 0.01 * i,
               "attribute_name": b["attribute_name"], "observability_score": 0.5}
              for i, b in enumerate(s["boxes"])]
        for tok, s in gt["samples"].items()
    }  # fmt: skip
    return root, gt, {"meta": {"use_lidar": True}, "results": results}


def _write(path: Path, obj: object) -> Path:
    path.write_text(json.dumps(obj))  # NaN / Infinity literals too: the reader must refuse them
    return path


def _box_field(doc: dict, key: str, data: st.DataObject) -> tuple[list, str]:
    samples = doc[key]
    tok = data.draw(
        st.sampled_from(sorted(t for t, v in samples.items() if (v["boxes"] if key == "samples" else v)))
    )
    boxes = samples[tok]["boxes"] if key == "samples" else samples[tok]
    box = boxes[data.draw(st.integers(0, len(boxes) - 1))]
    return box, data.draw(st.sampled_from(sorted(box)))


def _check(tmp: Path, gt: dict, res: dict, hostile_file: str, field: str) -> None:
    out = tmp / "metrics.json"
    code, err = run(["evaluate", "--gt", _write(tmp / "gt.json", gt), "--results", _write(tmp / "res.json", res),
                     "--out", out])  # fmt: skip
    if code == 0:
        json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
        out.unlink()
    else:
        line = assert_refused(code, err, outputs=[out], root=tmp)
        assert str(tmp / hostile_file) in line and field in line, line
    assert leftovers(tmp) == []


@pytest.mark.parametrize("key, name", [("results", "res.json"), ("samples", "gt.json")])
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=HOSTILE)
def test_a_hostile_field_scores_or_is_refused_in_one_line(
    files: tuple[Path, dict, dict], tmp_path: Path, key: str, name: str, data: st.DataObject, value: object
) -> None:
    _, gt, res = copy.deepcopy(files)
    box, field = _box_field(res if key == "results" else gt, key, data)
    box[field] = value
    _check(tmp_path, gt, res, name, field)


@pytest.mark.parametrize(
    "where, field, value, message",
    [("res", "translation", [0.0, True, 0.0], "translation"),
     ("res", "rotation", [0.0, 0.0, 0.0, 0.0], "rotation"),
     ("res", "detection_score", math.nan, "detection_score"),
     ("res", "detection_name", "ufo", "detection_name"),
     ("res", "detection_score", 10**400, "detection_score"),  # beyond float range
     ("gt", "num_pts", 10**30, "num_pts"),  # beyond int64
     ("gt", "last_obs_accel", 10**400, "last_obs_accel"),
     ("gt", "provenance", "guessed", "provenance"),
     ("gt", "size", [1.0, -2.0, 1.0], "size")],
)  # fmt: skip
def test_known_hostile_values_are_refused(
    files: tuple[Path, dict, dict], tmp_path: Path, where: str, field: str, value: object, message: str
) -> None:
    _, gt, res = copy.deepcopy(files[1]), copy.deepcopy(files[1]), copy.deepcopy(files[2])
    doc = gt if where == "gt" else res
    box = (
        next(iter(doc["samples"].values()))["boxes"][0]
        if where == "gt"
        else next(iter(res["results"].values()))[0]
    )
    box[field] = value
    out = tmp_path / "m.json"
    code, err = run(["evaluate", "--gt", _write(tmp_path / "gt.json", gt), "--results",
                     _write(tmp_path / "res.json", res), "--out", out])  # fmt: skip
    assert_refused(code, err, f"{where}.json", message, outputs=[out], root=tmp_path)


def test_a_driving_command_out_of_range_is_refused(files: tuple[Path, dict, dict], tmp_path: Path) -> None:
    gt, res = copy.deepcopy(files[1]), files[2]
    next(iter(gt["samples"].values()))["command"] = 7
    code, err = run(["evaluate", "--gt", _write(tmp_path / "gt.json", gt), "--results",
                     _write(tmp_path / "res.json", res | {"plans": {}}), "--out", tmp_path / "m.json"])  # fmt: skip
    assert_refused(code, err, "gt.json", "command", outputs=[tmp_path / "m.json"], root=tmp_path)


def test_boxes_without_a_tracking_id_are_counted_not_dropped_silently(
    files: tuple[Path, dict, dict], tmp_path: Path
) -> None:
    gt, res = files[1], copy.deepcopy(files[2])
    boxes = [b for v in res["results"].values() for b in v]
    for i, b in enumerate(boxes[: len(boxes) // 2]):
        b["tracking_id"] = f"t{i % 3}"
    out = tmp_path / "m.json"
    code, err = run(["evaluate", "--gt", _write(tmp_path / "gt.json", gt), "--results",
                     _write(tmp_path / "res.json", res), "--out", out])  # fmt: skip
    assert code == 0, err
    assert json.loads(out.read_text())["meta"]["untracked_boxes"] == len(boxes) - len(boxes) // 2


def test_export_gt_refuses_an_unknown_split_in_one_line(
    files: tuple[Path, dict, dict], tmp_path: Path
) -> None:
    root = files[0]
    out = tmp_path / "gt.json"
    code, err = run(["export-gt", "--dataroot", root, "--version", "v1.0-hand-permanence", "--split", "nope",
                     "--out", out])  # fmt: skip
    assert_refused(code, err, "nope", outputs=[out], root=tmp_path)


@pytest.mark.parametrize("timestamp", [10**400, 1e300])
def test_a_sample_timestamp_out_of_range_is_refused(
    files: tuple[Path, dict, dict], tmp_path: Path, timestamp
) -> None:
    gt, res = copy.deepcopy(files[1]), copy.deepcopy(files[2])
    next(iter(gt["samples"].values()))["timestamp"] = timestamp
    for i, b in enumerate(b for v in res["results"].values() for b in v):
        b["tracking_id"] = f"t{i}"  # tracking reads the timestamps
    out = tmp_path / "m.json"
    code, err = run(["evaluate", "--gt", _write(tmp_path / "gt.json", gt), "--results",
                     _write(tmp_path / "res.json", res), "--out", out])  # fmt: skip
    assert_refused(code, err, "timestamp", outputs=[out], root=tmp_path)
