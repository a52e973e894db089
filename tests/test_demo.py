"""The end-to-end demo on a tiny configuration: every step runs, every artefact is written."""

from __future__ import annotations

import json
from pathlib import Path

from beyondsight.demo import DemoConfig, demo
from train_overrides import TINY


def test_demo_quick_end_to_end(tmp_path: Path) -> None:
    logs: list[str] = []
    cfg = DemoConfig(
        scenes=3,
        n_keyframes=6,
        max_steps=1,
        stage1_epochs=1,
        stage2_epochs=1,
        model_overrides=TINY,
        ablations=("prior",),
    )
    report = demo(tmp_path / "w", cfg, retrain=True, log=logs.append)
    work = tmp_path / "w"
    assert report == work / "report.html"
    page = report.read_text()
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
    # a re-run resumes: nothing is simulated or trained again
    logs.clear()
    demo(work, cfg, log=logs.append)
    assert not any(line.startswith(("[demo] simulate", "[demo] train")) for line in logs)


def test_committed_checkpoint_only_for_its_annotations_and_model_revision(tmp_path: Path) -> None:
    from beyondsight.demo import _matches, checkpoint_meta

    data = tmp_path / "data"
    (data / "v").mkdir(parents=True)
    (data / "v" / "sample_annotation.json").write_text("[]")
    ckpt = tmp_path / "c" / "model.pt"
    ckpt.parent.mkdir()
    cfg = DemoConfig()
    schedule = {"stage1_epochs": cfg.stage1_epochs, "stage2_epochs": cfg.stage2_epochs, "batch_size": cfg.batch_size,
                "max_steps": cfg.max_steps, "model_overrides": dict(cfg.model_overrides)}  # fmt: skip
    meta = checkpoint_meta(cfg, data, "v", schedule)
    (ckpt.parent / "meta.json").write_text(json.dumps(meta))
    assert _matches(ckpt, cfg, data, "v")
    assert not _matches(ckpt, DemoConfig(scenes=8), data, "v")
    assert not _matches(ckpt, DemoConfig(stage1_epochs=3.0), data, "v")  # another schedule
    assert not _matches(ckpt, DemoConfig(model_overrides={}), data, "v")
    (ckpt.parent / "meta.json").write_text(json.dumps(meta | {"model_revision": 1}))
    assert not _matches(ckpt, cfg, data, "v")  # trained with older model code
    (ckpt.parent / "meta.json").write_text(json.dumps(meta))
    (data / "v" / "sample_annotation.json").write_text("[{}]")
    assert not _matches(ckpt, cfg, data, "v")  # the labels changed since
