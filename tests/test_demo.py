"""The end-to-end demo on a tiny configuration: every step runs, every artefact is written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from beyondsight.core.constants import MAX_BOXES_PER_SAMPLE
from beyondsight.demo import DemoConfig, demo
from train_overrides import TINY


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    logs: list[str] = []
    # every input option of issue 20 at once: the nuScenes-like mix, aggregated sweeps, the
    # visibility raster and evidence, augmentation (the default path differs only in overrides)
    cfg = DemoConfig(
        scenes=3,
        n_keyframes=6,
        max_steps=1,
        stage1_epochs=1,
        stage2_epochs=1,
        model_overrides=TINY,
        ablations=("prior",),
        traffic="nuscenes",
        lidar_sweeps=2,
        visibility=True,
        augment=True,
        hidden_score="class",
        per_class_decode=True,
        num_decode=40,
        bootstrap_draws=4,
    )
    report = demo(tmp_path / "w", cfg, retrain=True, log=logs.append)
    work = tmp_path / "w"
    assert report == work / "report.html"
    assert any((work / "data" / "sweeps" / "LIDAR_TOP").iterdir())
    trained = {
        n: json.loads((work / n / "train_config.json").read_text()) for n in ("beyondsight", "ablation-prior")
    }
    assert (
        trained["beyondsight"]["augment"] and trained["beyondsight"]["model_overrides"]["visibility_evidence"]
    )
    assert trained["ablation-prior"]["model_overrides"]["bev"] == TINY["bev"] | {
        "lidar_sweeps": 2, "sweep_features": True, "visibility": True}  # fmt: skip
    assert "visibility_evidence" not in trained["ablation-prior"]["model_overrides"]  # no fusion decoder
    page = report.read_text()
    assert "the last 2 sweeps aggregated" in page and "the nuscenes class mix" in page
    assert "boxes called hidden scored by class confidence alone" in page
    rules = {
        n: (work / n / "hidden_score.txt").read_text().strip() for n in ("beyondsight", "ablation-prior")
    }
    # no observability head: no hidden-score rule; the other decode rules apply to every row
    assert rules == {"beyondsight": "class per-class-decode num-decode=40",
                     "ablation-prior": "as-trained per-class-decode num-decode=40"}  # fmt: skip
    assert "a box per (query, class) pair" in page and "40 boxes per sample" in page
    results = json.loads((work / "beyondsight" / "results.json").read_text())
    assert results["meta"]["per_class_decode"] and results["meta"]["num_decode"] == 40
    assert max(len(boxes) for boxes in results["results"].values()) <= 40
    for title in ("Open-loop planning", "Observability-conditioned (unobs)", "Label quality", "Adaptive matching",
                  "Object permanence by occlusion duration", "Ablation", "Upper bound on mAP_unobs"):  # fmt: skip
        assert title in page
    assert "+ Temporal prior (permanence annotations)" in page
    assert "<th>AMOTP (m)</th><th>recall</th><th>IDS</th>" in page
    for name in ("baseline-standard", "baseline-permanence", "beyondsight", "ablation-prior"):
        m = json.loads((work / name / "metrics.json").read_text())
        assert {"nuscenes", "obs", "unobs", "all"} <= set(m["detection"])
        b = json.loads((work / name / "persistence_bound.json").read_text())
        assert b["mAP_unobs"] == m["detection"]["unobs"]["mAP"]
        assert 0 <= b["seen"] <= b["hidden"] and 0.0 <= b["bound_last_sight"] <= 1.0
        assert sum(b["retention"]["n"]) == b["seen"]
        assert "trained in this run" in page
    assert (work / "tolerance.json").exists() and (work / "figures" / "occlusion_stats.png").exists()
    assert (work / "figures" / "retention.png").exists() and "figures/retention.png" in page
    cv = json.loads((work / "planning_reference.json").read_text())["constant-velocity"]["planning"]["all"]
    assert cv["num_samples"] == m["planning"]["all"]["num_samples"]  # the samples the models are scored on
    assert "Constant velocity (odometry, no model)" in page
    boot = json.loads((work / "bootstrap.json").read_text())
    assert list(boot["models"]) == [
        "beyondsight",
        "baseline-standard",
        "baseline-permanence",
        "ablation-prior",
    ]
    assert boot["models"]["beyondsight"]["mAP_unobs"]["value"] == json.loads(
        (work / "beyondsight" / "metrics.json").read_text())["detection"]["unobs"]["mAP"]  # fmt: skip
    assert set(boot["differences"]) == {f"beyondsight - {n}" for n in list(boot["models"])[1:]}
    assert (
        "Spread over val scenes (95 % intervals, 4 draws)" in page and "BeyondSight minus SparseDrive" in page
    )
    # a re-run resumes: nothing is simulated or trained again
    boot_written = (work / "bootstrap.json").stat().st_mtime_ns
    logs.clear()
    demo(work, cfg, log=logs.append)
    assert not any(line.startswith(("[demo] simulate", "[demo] train")) for line in logs)
    assert "[demo] export-gt ..." in logs  # each stage is announced as it starts
    assert (work / "bootstrap.json").stat().st_mtime_ns == boot_written  # reused, not drawn again
    # another configuration in the same work dir would score models on the wrong data: refused
    from dataclasses import replace

    from beyondsight.demo import DemoError

    for other, why in ((replace(cfg, scenes=4), "scenes = 3 (asked: 4)"),
                       (replace(cfg, traffic="default"), "traffic = nuscenes (asked: default)")):  # fmt: skip
        with pytest.raises(DemoError, match=re.escape(f"simulated with {why}")):
            demo(work, other, log=logs.append)

    # the same data in a new work dir, with training priced at hours: the demo stops and says why
    import shutil

    import beyondsight.demo as demo_module

    shutil.copytree(work / "data", tmp_path / "w2" / "data")
    monkeypatch.setattr(demo_module, "TRAIN_S_PER_STEP", 3600.0)
    logs.clear()
    with pytest.raises(DemoError, match="--allow-training"):
        demo(tmp_path / "w2", cfg, log=logs.append)
    assert any("no committed checkpoint" in line or "does not fit" in line for line in logs)
    assert not (tmp_path / "w2" / "beyondsight" / "model.pt").exists()


def _annotations(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [
        {
            "token": f"a{i:04d}",
            "sample_token": f"s{i // 10}",
            "translation": [float(v) for v in rng.uniform(-900, 900, 3)],
            "rotation": [float(v) for v in rng.normal(size=4)],
            "num_lidar_pts": int(rng.integers(0, 50)),
            "unobs_duration": float(rng.choice([0.0, 0.5, 1.5])),
        }
        for i in range(n)
    ]


def test_committed_checkpoint_only_for_its_annotations_and_model_revision(tmp_path: Path) -> None:
    from beyondsight.demo import _file_fingerprint, _file_sha1, checkpoint_fit, checkpoint_meta

    data = tmp_path / "data"
    (data / "v").mkdir(parents=True)
    table = data / "v" / "sample_annotation.json"
    anns = _annotations(3000)
    table.write_text(json.dumps(anns))
    ckpt = tmp_path / "c" / "model.pt"
    ckpt.parent.mkdir()
    cfg = DemoConfig()
    schedule = {"stage1_epochs": cfg.stage1_epochs, "stage2_epochs": cfg.stage2_epochs, "batch_size": cfg.batch_size,
                "max_steps": cfg.max_steps, "model_overrides": dict(cfg.model_overrides)}  # fmt: skip
    meta = checkpoint_meta(cfg, data, "v", schedule)
    (ckpt.parent / "meta.json").write_text(json.dumps(meta))

    def fit() -> tuple[bool, str]:
        _file_sha1.cache_clear()
        _file_fingerprint.cache_clear()
        f = checkpoint_fit(ckpt, cfg, data, "v")
        return f.ok, f.reason

    assert fit() == (True, f"the annotations it was made for (SHA-1 {meta['annotations_sha1'][:12]})")
    assert not checkpoint_fit(ckpt, DemoConfig(scenes=8), data, "v").ok
    assert not checkpoint_fit(ckpt, DemoConfig(stage1_epochs=3.0), data, "v").ok  # another schedule
    assert not checkpoint_fit(ckpt, DemoConfig(model_overrides={}), data, "v").ok
    assert not checkpoint_fit(ckpt, DemoConfig(encoder_lr_mult=(1.0, 0.1)), data, "v").ok
    _file_sha1.cache_clear()
    assert checkpoint_fit(ckpt, DemoConfig(hidden_score="class"), data, "v").ok  # a decode rule only
    (ckpt.parent / "meta.json").write_text(json.dumps(meta | {"model_revision": 1}))
    ok, reason = fit()
    assert not ok and reason.startswith("model code revision 1")  # trained with older model code
    (ckpt.parent / "meta.json").write_text(json.dumps(meta))

    # another CPU: the same data but for the last bits of some floats (as vectorised libm / BLAS
    # paths differ by CPU): the bytes differ, the checkpoint still serves, and says so
    rng = np.random.default_rng(1)
    noisy = json.loads(json.dumps(anns))
    for r in noisy[::7]:
        r["translation"] = [
            float(np.nextafter(v, v + rng.choice([-1, 1]) * np.inf)) for v in r["translation"]
        ]
        r["rotation"][0] += 3e-13
    table.write_text(json.dumps(noisy))
    ok, reason = fit()
    assert ok and "equal up to 1e-06 per float" in reason and meta["annotations_sha1"][:12] in reason

    # other data: one coordinate moved by 5 mm, one point count changed, one record fewer
    for change in ("move", "count", "drop"):
        other = json.loads(json.dumps(anns))
        if change == "move":
            other[1234]["translation"][1] += 0.005
        elif change == "count":
            other[17]["num_lidar_pts"] += 1
        else:
            other.pop()
        table.write_text(json.dumps(other))
        ok, reason = fit()
        assert not ok and reason.startswith("other annotations"), change
    # a checkpoint from before fingerprints: only its exact bytes
    (ckpt.parent / "meta.json").write_text(
        json.dumps({k: v for k, v in meta.items() if k != "annotations_fingerprint"})
    )
    table.write_text(json.dumps(noisy))
    assert not fit()[0]
    table.write_text(json.dumps(anns))
    assert fit()[0]


def test_demo_refuses_hours_of_training_unless_asked(tmp_path: Path) -> None:
    from beyondsight.demo import RICH_INPUT_COST, TRAIN_S_PER_STEP, DemoError, training_estimate

    data = tmp_path / "data"
    (data / "v1.0-sim").mkdir(parents=True)
    (data / "v1.0-sim" / "splits.json").write_text(json.dumps({"train": [f"sc{i}" for i in range(30)]}))
    (data / "v1.0-sim" / "scene.json").write_text(
        json.dumps([{"name": f"sc{i}", "nbr_samples": 40} for i in range(40)])
    )
    steps, seconds = training_estimate(data, "v1.0-sim", DemoConfig(), 6)
    # 30 scenes x 40 keyframes / batch 2 = 600 steps an epoch; 8 + 3 epochs; six models two at a time
    assert steps == 6600 and seconds == pytest.approx(6600 * TRAIN_S_PER_STEP * 3)
    capped = training_estimate(data, "v1.0-sim", DemoConfig(max_steps=60), 1)
    assert capped == (120, pytest.approx(120 * TRAIN_S_PER_STEP))
    rich = training_estimate(data, "v1.0-sim", DemoConfig(max_steps=60, lidar_sweeps=5), 1)
    assert rich == (120, pytest.approx(120 * TRAIN_S_PER_STEP * RICH_INPUT_COST))
    assert issubclass(DemoError, ValueError)


def test_row_overrides_merge_the_input_switches() -> None:
    from beyondsight.demo import DEMO_OVERRIDES

    assert DemoConfig().overrides_for("baseline") == DEMO_OVERRIDES  # the committed checkpoints' key
    cfg = DemoConfig(
        lidar_sweeps=5, visibility=True, model_overrides=DEMO_OVERRIDES | {"bev": {"subcell": True}}
    )
    bev = {"lidar_sweeps": 5, "sweep_features": True, "visibility": True, "subcell": True}
    assert cfg.overrides_for("beyondsight") == DEMO_OVERRIDES | {"bev": bev, "visibility_evidence": True}
    assert cfg.overrides_for("prior-fusion")["visibility_evidence"]
    for no_fusion in ("baseline", "prior"):
        assert cfg.overrides_for(no_fusion) == DEMO_OVERRIDES | {"bev": bev}
    # the user's own value wins, and the config's overrides are not changed in place
    user = DemoConfig(lidar_sweeps=3, model_overrides={"bev": {"sweep_features": False}})
    assert user.overrides_for("baseline")["bev"] == {"lidar_sweeps": 3, "sweep_features": False}
    assert user.model_overrides == {"bev": {"sweep_features": False}}


def test_committed_checkpoint_only_for_its_data_options(tmp_path: Path) -> None:
    from beyondsight.demo import checkpoint_fit, checkpoint_meta

    data = tmp_path / "data"
    (data / "v").mkdir(parents=True)
    (data / "v" / "sample_annotation.json").write_text(json.dumps(_annotations(50)))
    ckpt = tmp_path / "c" / "model.pt"
    ckpt.parent.mkdir()
    cfg = DemoConfig()
    tc = {"stage1_epochs": cfg.stage1_epochs, "stage2_epochs": cfg.stage2_epochs, "batch_size": cfg.batch_size,
          "max_steps": cfg.max_steps, "model_overrides": cfg.overrides_for("beyondsight")}  # fmt: skip
    meta = checkpoint_meta(cfg, data, "v", tc)
    assert meta["traffic"] == "default" and meta["sweeps"] is False
    # a checkpoint from before the options: made for the defaults
    old = {k: v for k, v in meta.items() if k not in ("traffic", "sweeps")}
    (ckpt.parent / "meta.json").write_text(json.dumps(old))
    assert checkpoint_fit(ckpt, cfg, data, "v").ok
    for other, why in ((DemoConfig(traffic="nuscenes"), "made for traffic = default"),
                       (DemoConfig(augment=True), "another schedule"),
                       (DemoConfig(visibility=True), "another schedule")):  # fmt: skip
        fit = checkpoint_fit(ckpt, other, data, "v")
        assert not fit.ok and why in fit.reason
    big = DemoConfig(lidar_sweeps=5, augment=True)
    tc_big = tc | {"model_overrides": big.overrides_for("beyondsight"), "augment": True}
    (ckpt.parent / "meta.json").write_text(json.dumps(checkpoint_meta(big, data, "v", tc_big)))
    assert checkpoint_fit(ckpt, big, data, "v").ok
    assert not checkpoint_fit(ckpt, cfg, data, "v").ok


def test_data_of_another_configuration_is_refused(tmp_path: Path) -> None:
    from beyondsight.demo import SIM_VERSION, DemoError, check_data_key

    data = tmp_path / "data"
    (data / SIM_VERSION).mkdir(parents=True)
    # a data root from before the key file: judged on its tables
    (data / SIM_VERSION / "scene.json").write_text(json.dumps([{"nbr_samples": 40}] * 40))
    check_data_key(data, DemoConfig())
    with pytest.raises(DemoError, match=r"scenes = 40 \(asked: 160\).*another --work-dir"):
        check_data_key(data, DemoConfig(scenes=160))
    # `make demo` (the large preset) in a work dir of the small demo, the default before: says so
    (data / "demo_data.json").write_text(json.dumps(DemoConfig().data_key()))
    with pytest.raises(
        DemoError, match=r"scenes = 40 \(asked: 160\).*\(the data of `--preset small`\); use another"
    ):
        check_data_key(data, DemoConfig.large())
    with pytest.raises(DemoError, match=r"sweeps = False \(asked: True\)"):
        check_data_key(data, DemoConfig(lidar_sweeps=5))
    (data / "demo_data.json").write_text(json.dumps(DemoConfig(traffic="nuscenes").data_key()))
    check_data_key(data, DemoConfig(traffic="nuscenes"))
    with pytest.raises(DemoError, match="traffic = nuscenes"):
        check_data_key(data, DemoConfig())


def test_demo_command_line_sets_the_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    import beyondsight.demo as demo_module
    from beyondsight.cli import main

    seen = {}
    monkeypatch.setattr(demo_module, "demo", lambda work, cfg, **kw: seen.update(cfg=cfg, **kw))
    main(["demo", "--work-dir", "w", "--preset", "small", "--scenes", "160", "--traffic", "nuscenes", "--lidar-sweeps", "5",
          "--visibility", "--augment", "--stage1-epochs", "3", "--model-override", 'bev={"subcell":true}',
          "--hidden-score", "class", "--encoder-lr-mult", "1", "0.1"])  # fmt: skip
    cfg = seen["cfg"]
    assert (cfg.scenes, cfg.traffic, cfg.lidar_sweeps, cfg.visibility, cfg.augment) == (
        160,
        "nuscenes",
        5,
        True,
        True,
    )
    assert (cfg.stage1_epochs, cfg.stage2_epochs) == (3.0, DemoConfig().stage2_epochs)
    assert cfg.hidden_score == "class" and cfg.encoder_lr_mult == (1.0, 0.1)
    assert cfg.model_overrides == DemoConfig().model_overrides | {"bev": {"subcell": True}}
    main(["demo", "--work-dir", "w", "--quick"])
    assert seen["cfg"] == DemoConfig.quick()
    main(["demo", "--work-dir", "w", "--preset", "small", "--per-class-decode", "--num-decode", "300"])
    assert (seen["cfg"].per_class_decode, seen["cfg"].num_decode) == (True, 300)
    main(
        ["demo", "--work-dir", "w", "--no-per-class-decode", "--num-decode", "100"]
    )  # the large preset's, undone
    assert seen["cfg"] == replace(DemoConfig.large(), per_class_decode=False, num_decode=100)


def test_demo_refuses_a_bad_configuration_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from beyondsight.cli import main
    from beyondsight.demo import DemoError

    bad_configs = (DemoConfig(lidar_sweeps=0), DemoConfig(scenes=1), DemoConfig(traffic="rush-hour"),
                   DemoConfig(hidden_score="centerness"), DemoConfig(num_decode=0),
                   DemoConfig(num_decode=MAX_BOXES_PER_SAMPLE + 1))  # fmt: skip
    for bad in bad_configs:
        with pytest.raises(DemoError, match="demo: traffic"):
            demo(tmp_path / "w", bad)
    assert main(["demo", "--work-dir", str(tmp_path / "w"), "--lidar-sweeps", "0"]) == 2
    assert "lidar_sweeps 0 (>= 1)" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()  # refused before anything is written


def test_large_preset_has_its_own_checkpoints_and_trains_what_it_checks(tmp_path: Path) -> None:
    from dataclasses import asdict

    from beyondsight.demo import CHECKPOINTS, DEMO_OVERRIDES, checkpoint_fit, checkpoint_meta

    large, default = DemoConfig.large(), DemoConfig()
    assert default.checkpoint_dir("beyondsight") == CHECKPOINTS / "beyondsight"  # the committed rows stay
    assert large.checkpoint_dir("beyondsight") == CHECKPOINTS / "large" / "beyondsight"
    tc = large.train_config("beyondsight")
    assert (tc.stage1_epochs, tc.stage2_epochs, tc.augment) == (3.0, 0.5, True)
    assert (tc.backbone_mult_stage1, tc.backbone_mult_stage2) == (1.0, 0.1)
    # decode rules, not training settings: SparseDrive's 300 boxes, a box per (query, class) pair
    assert large.decode_of("baseline") == {
        "hidden_score": "as-trained",
        "per_class_decode": True,
        "num_decode": 300,
    }
    assert large.decode_of("beyondsight")["hidden_score"] == "class"
    assert tc.model_overrides["loss"] == DEMO_OVERRIDES["loss"] | {"uncarried_hidden": "ignore"}
    assert tc.model_overrides["bev"] == {"lidar_sweeps": 5, "sweep_features": True, "visibility": True,
                                         "subcell": True}  # fmt: skip
    assert tc.model_overrides["visibility_evidence"] and "visibility_evidence" not in (
        large.train_config("baseline").model_overrides
    )
    assert DEMO_OVERRIDES["loss"] == {"plan_cls_loss": "ce"}  # not changed in place by the preset
    for row in ("beyondsight", "baseline", "prior"):  # every row plans from the odometry it is given
        overrides = large.train_config(row).model_overrides
        assert overrides["plan_from_odometry"] and overrides["ego_odometry"]
    assert "plan_from_odometry" not in default.train_config("beyondsight").model_overrides
    # what the preset trains is what its committed-checkpoint check accepts, and nothing else
    data = tmp_path / "data"
    (data / "v").mkdir(parents=True)
    (data / "v" / "sample_annotation.json").write_text(json.dumps(_annotations(50)))
    ckpt = tmp_path / "c" / "model.pt"
    ckpt.parent.mkdir()
    (ckpt.parent / "meta.json").write_text(json.dumps(checkpoint_meta(large, data, "v", asdict(tc))))
    assert checkpoint_fit(ckpt, large, data, "v", "beyondsight").ok
    assert not checkpoint_fit(ckpt, large, data, "v", "baseline").ok  # no visibility evidence there
    assert not checkpoint_fit(ckpt, default, data, "v", "beyondsight").ok


def test_the_committed_large_rows_were_trained_with_the_preset_they_serve() -> None:
    """Each committed row of `--preset large` holds the schedule and overrides the preset checks
    (`checkpoint_fit`'s first test), so the demo does not retrain it on the preset's data."""
    from beyondsight.core.ablations import ABLATIONS
    from beyondsight.demo import MODELS

    large = DemoConfig.large()
    rows = {name: ablation for name, ablation, _ in MODELS} | {f"ablation-{a}": a for a in large.ablations}
    assert set(ABLATIONS) >= set(rows.values())
    for name, ablation in rows.items():
        trained = json.loads((large.checkpoint_dir(name) / "meta.json").read_text())["train_config"]
        assert trained["model_overrides"] == large.overrides_for(ablation), name
        schedule = (trained["stage1_epochs"], trained["stage2_epochs"])
        assert schedule == (large.stage1_epochs, large.stage2_epochs), name


def test_demo_command_line_preset(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    import beyondsight.demo as demo_module
    from beyondsight.cli import main

    seen = {}
    monkeypatch.setattr(demo_module, "demo", lambda work, cfg, **kw: seen.update(cfg=cfg, **kw))
    main(["demo", "--work-dir", "w", "--preset", "large"])
    assert seen["cfg"] == DemoConfig.large()
    main(["demo", "--work-dir", "w", "--preset", "large", "--hidden-score", "as-trained", "--ablations", ""])
    assert (seen["cfg"].hidden_score, seen["cfg"].ablations) == ("as-trained", ())
    assert seen["cfg"].scenes == 160 and seen["cfg"].checkpoint_set == "large"
    from beyondsight.cli import DEMO_PRESETS
    from beyondsight.demo import PRESETS

    assert set(DEMO_PRESETS) == set(PRESETS)  # the parser's choices are the presets there are
    main(["demo", "--work-dir", "w"])
    assert seen["cfg"] == DemoConfig.large()  # no flag given: the large preset, untouched (`make demo`)
    main(["demo", "--work-dir", "w", "--preset", "small"])
    assert seen["cfg"] == DemoConfig()
    main(["demo", "--work-dir", "w", "--quick"])
    assert seen["cfg"] == DemoConfig.quick()
    for preset in ("large", "small"):
        assert main(["demo", "--work-dir", "w", "--quick", "--preset", preset]) == 2
        assert f"--quick and --preset {preset}" in capsys.readouterr().err


def test_demo_refuses_a_disk_too_small_before_it_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    from beyondsight.demo import DemoError, check_disk, disk_estimate

    data, results = disk_estimate(DemoConfig.large())
    # against what the large demo wrote on 2026-12-24: 17 GB of data, 3.5 GB of results files
    assert 17e9 <= data <= 20e9 and 3.2e9 <= results <= 4.2e9
    assert disk_estimate(DemoConfig.large(), simulated=True) == (0, results)
    assert sum(disk_estimate(DemoConfig.quick())) < 0.5e9
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=10**9))
    with pytest.raises(DemoError, match=r"w has 1\.0 GB free, the demo writes about 21\.9 GB there"):
        demo(tmp_path / "w", DemoConfig.large())
    assert not (tmp_path / "w").exists()  # refused before anything is written
    work = tmp_path / "rerun"
    work.mkdir()
    with pytest.raises(DemoError, match=r"\(3\.7 GB of results files\)"):
        check_disk(work, DemoConfig.large(), simulated=True)
    (work / "beyondsight").mkdir()
    with open(work / "beyondsight" / "results.json", "wb") as f:  # a sparse file: size, no blocks
        f.truncate(3 * 10**9)
    check_disk(work, DemoConfig.large(), simulated=True)  # a rerun replaces the results already there


def test_a_row_scored_with_other_decode_rules_is_predicted_again(tmp_path: Path) -> None:
    from beyondsight.demo import HIDDEN_SCORE_FILE, decode_label, needs_predict

    large = DemoConfig.large()
    row = tmp_path / "beyondsight"
    row.mkdir()
    assert needs_predict(row, large.decode_of("beyondsight"))  # no results yet
    (row / "results.json").write_text("{}")
    assert needs_predict(row, large.decode_of("beyondsight"))  # no label: made as trained
    # a work dir of the release before the large preset's 300 boxes, a box per (query, class) pair
    (row / HIDDEN_SCORE_FILE).write_text("class\n")
    assert needs_predict(row, large.decode_of("beyondsight"))
    (row / HIDDEN_SCORE_FILE).write_text(decode_label(large.decode_of("beyondsight")) + "\n")
    assert not needs_predict(row, large.decode_of("beyondsight"))
    assert needs_predict(row, DemoConfig.large().decode_of("baseline"))  # as-trained, the same file
