"""The scene bootstrap: its resampling, its identity draw against `evaluate`, its paired differences."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from beyondsight.cli import main
from beyondsight.eval import evaluate
from beyondsight.eval.bootstrap import METRICS, _load, resample_scenes, scene_bootstrap
from beyondsight.eval.tolerance_apply import normalize_tolerance


def _case(
    noise: float, seed: int = 0, n_scenes: int = 6, frames: int = 8
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``n_scenes`` scenes of cars and pedestrians driving along x, some hidden; the predictions are
    the GT moved by ``noise`` (m, per box), with scores that fall with the error, a false positive
    per frame and a plan off by ``noise``."""
    rng = np.random.default_rng(seed)
    truth = np.random.default_rng(99)  # the same GT for every noise level
    samples, results, plans = {}, {}, {}
    for s in range(n_scenes):
        actors = [("car" if i % 3 else "pedestrian", truth.uniform(-20, 20), bool(truth.random() > 0.3),
                   truth.uniform(0.5, 3.0)) for i in range(5)]  # fmt: skip
        for f in range(frames):
            tok = f"s{s}f{f}"
            boxes, preds = [], []
            for i, (name, y, obs, v) in enumerate(actors):
                x = -15.0 + v * 0.5 * f
                boxes.append({"instance_token": f"s{s}i{i}", "translation": [x, y, 1.0],
                              "size": [0.7, 0.7, 1.7] if name == "pedestrian" else [1.8, 4.0, 1.5],
                              "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [v, 0.0], "detection_name": name,
                              "attribute_name": "", "num_pts": 10 if obs else 0, "observable": obs,
                              "provenance": "observable" if obs else "interpolated",
                              "unobs_duration": 0.0 if obs else 1.5, "last_obs_speed": 0.0 if obs else v,
                              "last_obs_accel": 0.0})  # fmt: skip
                err = rng.normal(0, noise * (1 if obs else 2), 2)
                preds.append({"translation": [x + err[0], y + err[1], 1.0], "size": boxes[-1]["size"],
                              "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [v, 0.0], "detection_name": name,
                              "attribute_name": "", "detection_score": float(np.exp(-np.hypot(*err)) * rng.uniform(0.5, 1))})  # fmt: skip
            preds.append(dict(preds[0], translation=[rng.uniform(-30, 30), rng.uniform(-30, 30), 1.0],
                              detection_score=float(rng.uniform(0, 0.6))))  # fmt: skip
            samples[tok] = {"scene": f"scene-{s}", "timestamp": 500_000 * f, "ego_translation": [4.0 * f, 0.0, 0.0],
                            "ego_rotation": [1.0, 0.0, 0.0, 0.0], "ego_future": [[4.0 * k, 0.0] for k in range(1, 7)],
                            "ego_future_mask": [f + k < frames for k in range(1, 7)], "command": 2, "boxes": boxes}  # fmt: skip
            results[tok] = preds
            plans[tok] = (np.asarray(samples[tok]["ego_future"]) + rng.normal(0, noise, (6, 2))).tolist()
    return {"meta": {"split": "val"}, "samples": samples}, {"meta": {}, "results": results, "plans": plans}


def _figures(m: dict[str, Any]) -> dict[str, float]:
    return {"mAP": m["detection"]["nuscenes"]["mAP"], "mAP_obs": m["detection"]["obs"]["mAP"],
            "mAP_unobs": m["detection"]["unobs"]["mAP"], "L2_avg": m["planning"]["all"]["L2"]["avg"],
            "collision_all_avg": m["planning"]["all"]["collision_all"]["avg"]}  # fmt: skip


@pytest.mark.parametrize("tied_scores", [False, True])
def test_a_draw_scores_as_evaluate_scores_the_resampled_split(tied_scores: bool) -> None:
    """The draws keep the full split's matching and only rank again: with scores tied across
    samples too (rounded to 0.1), where the devkit's order breaks ties by the position in the file."""
    gt, res = _case(0.8)
    if tied_scores:
        for boxes in res["results"].values():
            for b in boxes:
                b["detection_score"] = round(b["detection_score"], 1)
    inputs = _load(gt, {"m": res}, normalize_tolerance(None), "any")
    scenes = [f"scene-{s}" for s in range(6)]
    full = dict(zip(METRICS, inputs.score(np.arange(48))[0], strict=True))
    assert full == pytest.approx(_figures(evaluate(gt, res)), abs=1e-12)
    assert 0 < full["mAP_unobs"] < full["mAP_obs"] < 1 and full["L2_avg"] > 0
    for drawn in (["scene-3", "scene-1", "scene-3", "scene-5", "scene-5", "scene-5"], ["scene-2"]):
        order = np.concatenate([np.arange(8) + 8 * scenes.index(sc) for sc in drawn])
        got = dict(zip(METRICS, inputs.score(order)[0], strict=True))
        g_d, r_d = resample_scenes(gt, res, drawn)
        want = _figures(evaluate(g_d, r_d))
        for key in ("mAP", "mAP_obs", "mAP_unobs"):  # the same arrays in the same order: bit for bit
            assert got[key] == want[key]
        assert got["L2_avg"] == pytest.approx(want["L2_avg"], rel=1e-12)
        assert got["collision_all_avg"] == pytest.approx(want["collision_all_avg"], abs=1e-12)
    # the draw's ground truth is built once for all models: a second model changes nothing of the first's
    _, other = _case(1.5, seed=4)
    both = _load(gt, {"m": res, "other": other}, normalize_tolerance(None), "any")
    np.testing.assert_array_equal(both.score(order)[0], inputs.score(order)[0])
    alone = _load(gt, {"other": other}, normalize_tolerance(None), "any")
    np.testing.assert_array_equal(both.score(order)[1], alone.score(order)[0])


def test_a_scene_drawn_twice_is_two_scenes() -> None:
    gt, res = _case(0.8)
    g2, r2 = resample_scenes(gt, res, ["scene-2", "scene-2"])
    assert {r["scene"] for r in g2["samples"].values()} == {"scene-2~0", "scene-2~1"}
    assert len(g2["samples"]) == 16 and set(r2["plans"]) == set(g2["samples"]) == set(r2["results"])
    with pytest.raises(ValueError, match="scene 'scene-9'"):
        resample_scenes(gt, res, ["scene-9"])


def test_draws_are_seeded_and_paired() -> None:
    gt, good = _case(0.3, seed=1)
    _, bad = _case(1.2, seed=2)
    boot = scene_bootstrap(gt, {"good": good, "bad": bad}, n=20, seed=3)
    again = scene_bootstrap(gt, {"good": good, "bad": bad}, n=20, seed=3, workers=2)
    np.testing.assert_array_equal(boot.draws["good"], again.draws["good"])
    s = boot.summary()
    for m in ("mAP", "mAP_obs", "L2_avg"):
        assert s["good"][m]["std"] > 0 and s["good"][m]["lo"] <= s["good"][m]["hi"]
    d = boot.difference("good", "bad")
    assert d["mAP"]["share_higher"] == 1.0 and d["mAP"]["lo"] > 0  # the better model wins every draw
    assert d["L2_avg"]["share_higher"] == 0.0 and d["L2_avg"]["hi"] < 0
    same = boot.difference("good", "good")
    assert all(v["value"] == 0 and v["lo"] == 0 == v["hi"] and v["share_higher"] == 0 for v in same.values())
    no_plans = {k: v for k, v in bad.items() if k != "plans"}
    s = scene_bootstrap(gt, {"no plans": no_plans}, n=5).summary()["no plans"]
    assert np.isnan(s["L2_avg"]["value"]) and np.isnan(s["L2_avg"]["lo"]) and s["mAP"]["std"] > 0
    with pytest.raises(ValueError, match="at least 2 draws"):
        scene_bootstrap(gt, {"good": good}, n=1)


def test_cli_bootstrap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, good = _case(0.3, seed=1)
    _, bad = _case(1.2, seed=2)
    for name, obj in (("gt", gt), ("good", good), ("bad", bad)):
        (tmp_path / f"{name}.json").write_text(json.dumps(obj))
    out = tmp_path / "boot.json"
    args = ["bootstrap", "--gt", str(tmp_path / "gt.json"), "--results", f"good={tmp_path / 'good.json'}",
            f"bad={tmp_path / 'bad.json'}", "--n", "5", "--out", str(out)]  # fmt: skip
    assert main(args) in (None, 0)
    written = json.loads(out.read_text())
    assert set(written["models"]) == {"good", "bad"} and "good - bad" in written["differences"]
    assert "good - bad: mAP +" in capsys.readouterr().out
    (tmp_path / "no_plans.json").write_text(json.dumps({k: v for k, v in bad.items() if k != "plans"}))
    assert main([*args[:4], f"np={tmp_path / 'no_plans.json'}", "--n", "3", "--out", str(out)]) in (None, 0)
    assert "L2_avg - [-, -]" in capsys.readouterr().out  # a figure the model has not, printed as such
    assert main([*args[:4], "good.json", "--out", str(out)]) == 2
    assert "give NAME=results.json" in capsys.readouterr().err
    assert main([*args[:-2], "--level", "95", "--out", str(out)]) == 2
    assert "must lie between 0 and 1" in capsys.readouterr().err
    assert main([*args[:-4], "--n", "1", "--out", str(out)]) == 2
    assert "at least 2 draws" in capsys.readouterr().err
