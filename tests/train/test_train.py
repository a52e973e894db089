"""Training machinery: streaming schedule, dataset frames, resume, determinism, predict output."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from beyondsight.core.errors import BeyondSightError
from beyondsight.eval.evaluate import evaluate
from beyondsight.eval.export_gt import export_gt
from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.train.dataset import SceneDataset, command_from_future
from beyondsight.train.loop import TrainConfig, load_model, stream_schedule, train
from beyondsight.train.predict import predict
from train_overrides import TINY


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train") / "data"
    simulate(root, scenes=3, seed=4, workers=1, config=SimConfig(n_keyframes=6))
    extend(root, "v1.0-sim", workers=1)
    return root


def test_schedule_streams_every_scene_in_time_order() -> None:
    lengths = [5, 3, 7, 4]
    steps = stream_schedule(lengths, 2, seed=0, epoch=0)
    assert all(len(s) == 2 for s in steps)
    seen = {(sc, k) for step in steps for sc, k in step}
    assert seen >= {(sc, k) for sc, n in enumerate(lengths) for k in range(n)}
    for stream in range(2):
        seq = [step[stream] for step in steps]
        for (s0, k0), (s1, k1) in itertools.pairwise(seq):
            assert (s1 == s0 and k1 == k0 + 1) or k1 == 0  # a scene is walked frame by frame
    assert stream_schedule(lengths, 2, 0, 1) != steps  # reshuffled per epoch
    assert stream_schedule(lengths, 2, 0, 0) == steps  # and deterministic


def test_frames_are_in_the_ego_frame_with_futures(data: Path) -> None:
    ds = SceneDataset(data, "v1.0-sim-permanence", "train")
    f = ds.frame(0, 1)
    assert f.points.shape[1] == 5 and np.abs(f.points[:, :2]).max() <= 51.2
    assert f.boxes.shape[1] == 9 and (np.hypot(f.boxes[:, 0], f.boxes[:, 1]) <= 55.0).all()
    assert f.future.shape == (len(f.boxes), 12, 2) and f.future_mask[:, 0].any()
    assert not f.observable.all()  # the permanence version carries unobservable targets
    assert f.prev_to_cur.shape == (4, 4) and not f.scene_start and ds.frame(0, 0).scene_start
    unaware = SceneDataset(data, "v1.0-sim-permanence", "train", observability_aware=False)
    assert unaware.frame(0, 1).observable.all()


def test_frames_carry_the_adaptive_tolerances_state_of_every_box(data: Path) -> None:
    """(t, |v|, |a|) of each target is its annotation's permanence fields: 0 seconds when observable
    (and for a zero-point box never observed before, which the evaluation gives no tolerance either)."""
    import json

    ds = SceneDataset(data, "v1.0-sim-permanence", "train")
    anns = json.loads((data / "v1.0-sim-permanence" / "sample_annotation.json").read_text())
    seen_hidden = 0
    for k in range(len(ds.scenes[0].sample_tokens)):
        f = ds.frame(0, k, sensors=False)
        rows = ds.scenes[0].ann_rows[k]
        near = {int(i) for i in rows}
        by_track = {int(ds.instance[i]): anns[int(i)] for i in near}
        for tid, obs, state in zip(f.track_ids, f.observable, f.unobs_state, strict=True):
            a = by_track[int(tid)]
            want = [a["unobs_duration"], abs(a["last_obs_speed"]), abs(a["last_obs_accel"])]
            np.testing.assert_allclose(state, want)
            assert state[0] == 0 or not obs
            seen_hidden += bool(state[0] > 0)
    assert seen_hidden > 0


def test_command_rule() -> None:
    mask = np.ones(6, dtype=bool)
    assert command_from_future(np.array([[k, 0.0] for k in range(6)]), mask) == 2
    assert command_from_future(np.array([[k, -0.5 * k] for k in range(6)]), mask) == 0
    assert command_from_future(np.array([[k, 0.5 * k] for k in range(6)]), mask) == 1


def test_resume_continues_at_the_same_step_and_same_seed_same_model(data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(batch_size=2, max_steps=4, checkpoint_every=2, model_overrides=TINY, seed=3)
    a = train(data, "v1.0-sim-permanence", tmp_path / "a", cfg)
    b = train(data, "v1.0-sim-permanence", tmp_path / "b", cfg)
    wa = torch.load(a, weights_only=True)["model"]
    wb = torch.load(b, weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # interrupted run: stop after stage 1 step 2 (simulated by a checkpoint written at step 2)
    c_dir = tmp_path / "c"
    train(data, "v1.0-sim-permanence", c_dir, TrainConfig(**{**cfg.__dict__, "max_steps": 2}))
    ck = torch.load(c_dir / "checkpoint.pt", weights_only=True)
    assert ck["stage"] == 3 and ck["step"] == 0  # a finished run records that both stages are done
    hist = torch.load(a, weights_only=True)["history"]
    assert [h["step"] for h in hist if h["stage"] == 1] == [1, 2, 3, 4]


def test_resume_from_a_mid_stage_checkpoint(data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(batch_size=2, max_steps=4, checkpoint_every=2, model_overrides=TINY, seed=1)
    work = tmp_path / "r"
    train(data, "v1.0-sim-permanence", work, cfg)
    full = torch.load(work / "model.pt", weights_only=True)["history"]
    # rebuild a mid-stage checkpoint: stage 1 after 2 steps
    ck = torch.load(work / "checkpoint.pt", weights_only=True)
    ck.update({"stage": 1, "step": 2, "history": [h for h in full if h["stage"] == 1 and h["step"] <= 2]})
    ck.pop("optimizer", None)
    torch.save(ck, work / "checkpoint.pt")
    logs: list[str] = []
    train(data, "v1.0-sim-permanence", work, cfg, resume=True, log=logs.append)
    assert "resuming stage 1 at step 2" in logs
    hist = torch.load(work / "model.pt", weights_only=True)["history"]
    assert [h["step"] for h in hist if h["stage"] == 1] == [1, 2, 3, 4]
    assert [h["step"] for h in hist if h["stage"] == 2] == [1, 2, 3, 4]


def test_predict_output_passes_the_evaluation_checks(data: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(batch_size=2, max_steps=1, model_overrides=TINY)
    ckpt = train(data, "v1.0-sim-permanence", tmp_path / "p", cfg)
    model, _ = load_model(ckpt)
    assert not model.training
    res = predict(ckpt, data, "v1.0-sim-permanence", "val", batch_size=2)
    splits = json.loads((data / "v1.0-sim" / "splits.json").read_text())
    assert len(res["results"]) == 6 * len(splits["val"])
    metrics = evaluate(export_gt(data, "v1.0-sim-permanence", "val"), res)  # the evaluator's input checks
    assert {"detection", "motion", "planning", "occlusion"} <= set(metrics)
    box = next(b for boxes in res["results"].values() for b in boxes)
    assert np.array(box["trajs"]).shape == (6, 12, 2) and len(box["traj_scores"]) == 6
    assert all(len(p) == 6 for p in res["plans"].values())

    # --hidden-score class: the decode of a checkpoint trained with hidden_score_without_centerness
    by_class = predict(ckpt, data, "v1.0-sim-permanence", "val", batch_size=2, hidden_score="class")
    payload = torch.load(ckpt, weights_only=True)
    payload["config"]["model_overrides"] = payload["config"]["model_overrides"] | {
        "hidden_score_without_centerness": True
    }
    torch.save(payload, tmp_path / "flag.pt")
    flagged = predict(tmp_path / "flag.pt", data, "v1.0-sim-permanence", "val", batch_size=2)
    assert by_class["results"] == flagged["results"] != res["results"]
    assert (by_class["meta"]["hidden_score"], res["meta"]["hidden_score"]) == ("class", "as-trained")
    base = train(data, "v1.0-sim-permanence", tmp_path / "b", TrainConfig(
        ablation="baseline", batch_size=2, max_steps=1, model_overrides=TINY))  # fmt: skip
    with pytest.raises(
        BeyondSightError, match="--hidden-score class needs a model with the observability head"
    ):
        predict(base, data, "v1.0-sim", "val", hidden_score="class")

    # --per-class-decode and --num-decode: the checkpoint's fields, overridden at decode
    wide = predict(
        ckpt, data, "v1.0-sim-permanence", "val", batch_size=2, per_class_decode=True, num_decode=7
    )
    assert (wide["meta"]["per_class_decode"], wide["meta"]["num_decode"]) == (True, 7)
    assert max(len(b) for b in wide["results"].values()) <= 7 < max(len(b) for b in res["results"].values())
    assert any(
        len({tuple(b["translation"]) for b in boxes}) < len(boxes) for boxes in wide["results"].values()
    )
    with pytest.raises(BeyondSightError, match=r"--num-decode must be in \[1, 500\], got 501"):
        predict(ckpt, data, "v1.0-sim-permanence", "val", num_decode=501)


def test_the_devkit_reads_the_tracking_submission(data: Path, tmp_path: Path) -> None:
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.tracking.data_classes import TrackingBox

    from beyondsight.core.classes import TRACKING_NAMES
    from beyondsight.train.predict import tracking_results, write_results

    # every box tracked: an untrained model's scores are below the default tracking threshold
    cfg = TrainConfig(batch_size=2, max_steps=1, model_overrides=TINY | {"tracking_threshold": 0.0})
    res = predict(train(data, "v1.0-sim-permanence", tmp_path / "t", cfg), data, "v1.0-sim-permanence", "val")
    tracked = [b for boxes in res["results"].values() for b in boxes if "tracking_id" in b]
    assert tracked and all(b["tracking_name"] == b["detection_name"] for b in tracked
                           if b["detection_name"] in TRACKING_NAMES)  # fmt: skip
    path = write_results(tracking_results(res), tmp_path / "tracking.json")
    config_factory("tracking_nips_2019")  # as a TrackingEval user does; it sets the devkit's class list
    boxes, _meta = load_prediction(str(path), 500, TrackingBox)  # what the devkit's TrackingEval runs
    assert set(boxes.sample_tokens) == set(res["results"])
    want = sum(b["detection_name"] in TRACKING_NAMES for b in tracked)
    assert want and len(boxes.all) == want
    assert all(b.tracking_id and b.tracking_score >= 0 for b in boxes.all)


def test_the_stage1_snapshot_restarts_stage2_with_another_schedule(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import beyondsight.train.loop as loop

    end_of_stage1: list[dict] = []

    def recording_save(path: Path, payload: dict) -> None:
        if path.name == "checkpoint.pt" and (payload["stage"], payload["step"]) == (2, 0):
            end_of_stage1.append({k: v.clone() for k, v in payload["model"].items()})
        real_save(path, payload)

    real_save = loop.save_atomic
    monkeypatch.setattr(loop, "save_atomic", recording_save)
    cfg = TrainConfig(batch_size=2, max_steps=3, checkpoint_every=2, model_overrides=TINY, seed=2)
    work = tmp_path / "s"
    train(data, "v1.0-sim-permanence", work, cfg)
    snap = torch.load(work / "stage1.pt", weights_only=True)
    assert (snap["stage"], snap["step"]) == (2, 0)
    assert "optimizer" not in snap and "history" not in snap
    assert (snap["world_size"], snap["config"]["seed"]) == (1, 2) and snap["steps_per_epoch"] > 0
    # the snapshot holds stage 1's last weights in fp16
    (full,) = end_of_stage1
    assert snap["model"].keys() == full.keys()
    for k, v in full.items():
        assert snap["model"][k].dtype == (torch.float16 if v.is_floating_point() else v.dtype), k
        assert torch.equal(snap["model"][k], v.half() if v.is_floating_point() else v), k
    monkeypatch.undo()
    # another stage-2 length from the snapshot: stage 1 is not rerun
    again = tmp_path / "again"
    again.mkdir()
    (again / "checkpoint.pt").write_bytes((work / "stage1.pt").read_bytes())
    logs: list[str] = []
    train(data, "v1.0-sim-permanence", again, TrainConfig(**{**cfg.__dict__, "max_steps": 5}), resume=True,
          log=logs.append)  # fmt: skip
    assert "resuming stage 2 at step 0" in logs
    hist = torch.load(again / "model.pt", weights_only=True)["history"]
    assert [h["step"] for h in hist] == [1, 2, 3, 4, 5] and {h["stage"] for h in hist} == {2}
    # a stage 2 with another planner input goes on from the same snapshot; a stage-1 field does not
    other = tmp_path / "other"
    other.mkdir()
    (other / "checkpoint.pt").write_bytes((work / "stage1.pt").read_bytes())
    planner = TrainConfig(**{**cfg.__dict__, "model_overrides": TINY | {"plan_from_odometry": True}})
    model, _ = load_model(train(data, "v1.0-sim-permanence", other, planner, resume=True))
    assert model.cfg.plan_from_odometry
    (other / "checkpoint.pt").write_bytes((work / "stage1.pt").read_bytes())
    detector = TrainConfig(**{**cfg.__dict__, "model_overrides": TINY | {"tracking_threshold": 0.1}})
    with pytest.raises(BeyondSightError, match=r"field 'config\.model_overrides'"):
        train(data, "v1.0-sim-permanence", other, detector, resume=True)


def test_a_longer_stage1_goes_on_from_the_snapshot_on_the_longer_cosine(data: Path, tmp_path: Path) -> None:
    from beyondsight.train.loop import _lr_factor

    cfg = TrainConfig(batch_size=2, stage1_epochs=0.25, stage2_epochs=0.25, warmup_iters=1,
                      model_overrides=TINY)  # fmt: skip
    short = tmp_path / "short"
    train(data, "v1.0-sim-permanence", short, cfg)
    snap = torch.load(short / "stage1.pt", weights_only=True)
    per_epoch = snap["steps_per_epoch"]
    done, total = round(0.25 * per_epoch), round(0.75 * per_epoch)
    assert 1 < done < total
    longer = tmp_path / "longer"
    longer.mkdir()
    (longer / "checkpoint.pt").write_bytes((short / "stage1.pt").read_bytes())
    logs: list[str] = []
    cfg3 = TrainConfig(**{**cfg.__dict__, "stage1_epochs": 0.75})
    hist = torch.load(train(data, "v1.0-sim-permanence", longer, cfg3, resume=True, log=logs.append),
                      weights_only=True)["history"]  # fmt: skip
    assert "stage 1 of 0.75 epochs goes on from the end of the checkpoint's 0.25" in logs
    assert f"resuming stage 1 at step {done}" in logs
    assert [h["step"] for h in hist if h["stage"] == 1] == list(range(done + 1, total + 1))
    assert [h["step"] for h in hist if h["stage"] == 2] == list(range(1, round(0.25 * per_epoch) + 1))
    # the first step after the snapshot has the longer cosine's learning rate at that step, not a
    # restarted schedule's peak
    assert hist[0]["lr"] == pytest.approx(cfg.lr_stage1 * _lr_factor(done, total, 1))
    assert hist[0]["lr"] < cfg.lr_stage1
    # the same or a shorter stage 1 from the snapshot goes straight to stage 2
    (longer / "checkpoint.pt").write_bytes((short / "stage1.pt").read_bytes())
    logs.clear()
    train(data, "v1.0-sim-permanence", longer, cfg, resume=True, log=logs.append)
    assert "resuming stage 2 at step 0" in logs


def test_exported_checkpoint_is_half_precision_and_loads(data: Path, tmp_path: Path) -> None:
    from beyondsight.train.loop import export_checkpoint

    ckpt = train(
        data,
        "v1.0-sim-permanence",
        tmp_path / "e",
        TrainConfig(batch_size=2, max_steps=1, model_overrides=TINY),
    )
    small = export_checkpoint(ckpt, tmp_path / "c" / "model.pt", {"scenes": 3})
    assert small.stat().st_size < 0.6 * ckpt.stat().st_size
    assert json.loads((tmp_path / "c" / "meta.json").read_text()) == {"scenes": 3}
    model, _ = load_model(small)
    full, _ = load_model(ckpt)
    for (k, a), b in zip(model.state_dict().items(), full.state_dict().values(), strict=True):
        assert a.dtype == b.dtype, k
        assert torch.allclose(a, b, atol=1e-2, rtol=1e-2), k


def test_loss_overrides_reach_the_model_and_survive_the_checkpoint(data: Path, tmp_path: Path) -> None:
    from beyondsight.train.loop import model_overrides

    over = model_overrides({"loss": {"uncarried_hidden": "ignore", "box_dim_weights": [1.0] * 10}})
    assert over["loss"].uncarried_hidden == "ignore" and over["loss"].box_dim_weights == (1.0,) * 10
    assert over["loss"].cls_weight == 2.0  # fields not named keep their defaults
    assert over["loss"].plan_cls_loss == "focal"  # LossConfig's, without a preset
    # with the preset, those of the preset: sim-small's softmax plan-mode loss stays
    assert (
        model_overrides({"loss": {"uncarried_hidden": "ignore"}}, "sim-small")["loss"].plan_cls_loss == "ce"
    )
    assert model_overrides({"bev": {"subcell": True}}, "nuscenes-r50")["bev"].subcell  # no BEV in the preset
    with pytest.raises(ValueError, match="uncarried_hidden"):
        model_overrides({"loss": {"uncarried_hidden": "drop"}})
    cfg = TrainConfig(
        batch_size=2, max_steps=1, model_overrides=TINY | {"loss": {"uncarried_hidden": "ignore"}}
    )
    model, _ = load_model(train(data, "v1.0-sim-permanence", tmp_path / "o", cfg))
    assert model.cfg.loss.uncarried_hidden == "ignore"
    table = {"vehicle": [0.0, 0.3, 0.4], "cyclist": [0.9, 0.2, 0.3], "pedestrian": [0.0, 0.0, 0.9]}
    loss = {"hidden_centerness": "tolerance", "hidden_centerness_tolerance": table}
    cfg = TrainConfig(batch_size=2, max_steps=2, model_overrides=TINY | {"loss": loss})
    model, _ = load_model(train(data, "v1.0-sim-permanence", tmp_path / "t", cfg))
    assert model.cfg.loss.hidden_centerness == "tolerance"
    assert model.cfg.loss.hidden_centerness_tolerance == table


@pytest.mark.parametrize(
    "field, value, message",
    [("stage2_epochs", 0.0, "stage2_epochs must be positive, got 0.0"),
     ("lr_stage1", -1e-4, "lr_stage1 must be positive"),
     ("backbone_mult_stage1", -0.5, "backbone_mult_stage1 must not be negative"),
     ("max_steps", 0, "max_steps must be at least 1, got 0"),
     ("batch_size", 0, "batch_size must be at least 1")],
)  # fmt: skip
def test_a_schedule_that_would_not_train_is_refused(
    tmp_path: Path, field: str, value: float, message: str
) -> None:

    cfg = TrainConfig(**{field: value})
    with pytest.raises(BeyondSightError, match=message):
        train(tmp_path / "no-data", "v1.0-sim", tmp_path / "w", cfg)
    assert not (tmp_path / "w").exists()  # refused before anything is written


class _Payload:
    """Unpickling this runs code: it creates the file named ``marker``."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path: Path) -> None:
    from beyondsight.cli import main
    from beyondsight.train.loop import load_model, load_payload

    marker = tmp_path / "pwned"
    bad = tmp_path / "model.pt"
    torch.save({"model": {}, "config": {}, "x": _Payload(str(marker))}, bad)
    with pytest.raises(BeyondSightError, match="not a checkpoint that loads as plain weights"):
        load_model(bad)
    with pytest.raises(BeyondSightError, match=r"model\.pt"):
        load_payload(bad)
    assert main(["predict", "--checkpoint", str(bad), "--dataroot", str(tmp_path), "--version", "v",
                 "--out", str(tmp_path / "r.json")]) == 2  # fmt: skip
    assert not marker.exists()
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(BeyondSightError, match=r"junk\.pt"):
        load_model(tmp_path / "junk.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(BeyondSightError, match="field 'model'"):
        load_model(tmp_path / "list.pt")


def test_results_with_non_finite_values_are_refused(tmp_path: Path) -> None:
    from beyondsight.train.predict import write_results

    out = tmp_path / "results.json"
    with pytest.raises(BeyondSightError, match="NaN or infinite"):
        write_results({"meta": {}, "results": {"s": [{"translation": [float("nan"), 0.0, 0.0]}]}}, out)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_the_fused_optimizer_makes_the_update_of_the_reference_adamw() -> None:
    from beyondsight.train.loop import adamw, param_groups

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(6, 5), torch.nn.Linear(5, 3))
    model.add_module("encoder", torch.nn.Linear(3, 2))  # the encoder group, at lr * mult
    twin = torch.nn.Sequential(torch.nn.Linear(6, 5), torch.nn.Linear(5, 3))
    twin.add_module("encoder", torch.nn.Linear(3, 2))
    twin.load_state_dict(model.state_dict())
    start = [p.detach().clone() for p in model.parameters()]
    fused = adamw(model, 1e-2, 0.5, 1e-2)
    reference = torch.optim.AdamW(param_groups(twin, 1e-2, 0.5, 1e-2), lr=1e-2, weight_decay=1e-2)
    assert fused.param_groups[0]["lr"] == 5e-3
    for step in range(5):
        x = torch.randn(4, 6, generator=torch.Generator().manual_seed(step))
        for net, opt in ((model, fused), (twin, reference)):
            opt.zero_grad()
            net(x).square().sum().backward()
            opt.step()
    for a, b in zip(model.parameters(), twin.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    assert all(not torch.equal(a, s) for a, s in zip(model.parameters(), start, strict=True))
