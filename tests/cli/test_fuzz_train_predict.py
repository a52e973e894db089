"""`train` and `predict` under hostile checkpoints and arguments: a one-line refusal naming the file
or the option (exit 2), nothing written, no code run from a checkpoint; never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from cli_run import assert_refused, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.train.config import TrainConfig
from beyondsight.train.loop import train
from train_overrides import TINY

VERSION = "v1.0-sim-permanence"
#: `TINY` as ``train`` arguments
TINY_ARGS = [a for k, v in TINY.items() for a in ("--model-override", f"{k}={json.dumps(v)}")]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("fuzz-train")
    root = base / "data"
    simulate(root, scenes=2, seed=8, workers=1, config=SimConfig(n_keyframes=4))
    extend(root, "v1.0-sim", workers=1)
    ckpt = train(root, VERSION, base / "w", TrainConfig(batch_size=1, max_steps=1, model_overrides=TINY))
    return root, ckpt


def _predict(root: Path, ckpt: Path, out: Path, *extra: str) -> tuple[int, str]:
    return run(["predict", "--checkpoint", ckpt, "--dataroot", root, "--version", VERSION, "--split", "train",
                "--out", out, *extra])  # fmt: skip


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 0.99), flips=st.lists(st.integers(0, 10**9), max_size=8))
def test_a_damaged_checkpoint_is_refused_in_one_line(
    trained: tuple[Path, Path], tmp_path: Path, cut: float, flips: list[int]
) -> None:
    root, ckpt = trained
    data = bytearray(ckpt.read_bytes())
    data = data[: int(len(data) * cut)] if not flips else data
    for f in flips:
        data[f % len(data)] ^= 0xFF
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(data))
    out = tmp_path / "r.json"
    code, err = _predict(root, bad, out)
    if code == 0:  # a flipped byte inside a weight is still a loadable checkpoint
        assert flips and json.loads(out.read_text())["results"]
        out.unlink()
    else:
        assert_refused(code, err, "bad.pt", outputs=[out], root=tmp_path)


@pytest.mark.parametrize(
    "what", ["directory", "no config", "unknown ablation", "unknown preset", "nan weights"]
)
def test_broken_checkpoints_are_refused(trained: tuple[Path, Path], tmp_path: Path, what: str) -> None:
    root, ckpt = trained
    payload = torch.load(ckpt, weights_only=True)
    bad = tmp_path / "bad.pt"
    if what == "directory":
        bad.mkdir()
    elif what == "no config":
        payload.pop("config")
    elif what == "unknown ablation":
        payload["config"]["ablation"] = "nope"
    elif what == "unknown preset":
        payload["config"]["preset"] = "nope"
    elif what == "nan weights":
        payload["model"] = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                            for k, v in payload["model"].items()}  # fmt: skip
    if what != "directory":
        torch.save(payload, bad)
    out = tmp_path / "r.json"
    code, err = _predict(root, bad, out)
    names = {"nan weights": ("r.json", "NaN")}.get(what, ("bad.pt",))
    assert_refused(code, err, *names, outputs=[out], root=tmp_path)


@pytest.mark.parametrize(
    "argv, message",
    [(["--preset", "nope"], "unknown preset 'nope'"),
     (["--config", "nope"], "unknown preset 'nope'"),
     (["--model-override", "embed_dims=x"], "is not JSON"),
     (["--model-override", 'embed_dims="x"'], "model override embed_dims"),
     (["--model-override", "not_a_field=1"], "not_a_field"),
     (["--model-override", 'bev={"gird": 1}'], "gird"),
     (["--device", "cuda"], "--device 'cuda'"),
     (["--device", "tpu"], "--device 'tpu'"),
     (["--batch-size", "0"], "batch_size"),
     (["--grad-clip", "0"], "grad_clip"),
     (["--lr", "-1"], "lr_stage1"),
     (["--encoder-lr-mult", "1", "-0.1"], "backbone_mult_stage2 must not be negative"),
     (["--split", "nope"], "nope"),
     (["--class-balance", "-1"], "--class-balance -1.0: class balance: power"),
     (["--class-balance", "0.5", "--model-override", 'loss={"class_weights": [1,1,1,1,1,1,1,1,1,1]}'],
      "--class-balance sets loss.class_weights")],
)  # fmt: skip
def test_bad_train_arguments_are_refused_before_any_work(
    trained: tuple[Path, Path], tmp_path: Path, argv: list[str], message: str
) -> None:
    if argv[:2] == ["--device", "cuda"] and torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    root, _ = trained
    work = tmp_path / "w"
    code, err = run(["train", "--dataroot", root, "--version", VERSION, "--work-dir", work, "--max-steps", "1",
                     *argv])  # fmt: skip
    assert_refused(code, err, message, outputs=[work / "model.pt", work / "checkpoint.pt"], root=tmp_path)


def test_predict_refuses_a_cuda_device_without_cuda(trained: tuple[Path, Path], tmp_path: Path) -> None:
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    root, ckpt = trained
    code, err = _predict(root, ckpt, tmp_path / "r.json", "--device", "cuda:0")
    assert_refused(code, err, "--device 'cuda:0'", outputs=[tmp_path / "r.json"], root=tmp_path)


def test_resume_refuses_a_checkpoint_of_another_model(trained: tuple[Path, Path], tmp_path: Path) -> None:
    root, ckpt = trained
    work = tmp_path / "w"
    work.mkdir()
    (work / "checkpoint.pt").write_bytes(ckpt.read_bytes())
    code, err = run(["train", "--dataroot", root, "--version", VERSION, "--work-dir", work, "--resume",
                     "--ablation", "baseline", "--max-steps", "1", "--model-override", "embed_dims=32"])  # fmt: skip
    assert_refused(code, err, "checkpoint.pt", "config.", outputs=[work / "model.pt"], root=tmp_path)


def _train_record(root: Path, work: Path, *extra: str) -> dict:
    """``train_config.json`` of a one-step training of the tiny model with ``extra`` arguments."""
    code, err = run(["train", "--dataroot", root, "--version", VERSION, "--work-dir", work, "--max-steps", "1",
                     "--batch-size", "1", *extra, *TINY_ARGS])  # fmt: skip
    assert code == 0, err
    return json.loads((work / "train_config.json").read_text())


def test_the_encoder_learning_rate_share_reaches_the_training_record(
    trained: tuple[Path, Path], tmp_path: Path
) -> None:
    record = _train_record(trained[0], tmp_path / "w", "--encoder-lr-mult", "1", "0.25")
    assert (record["backbone_mult_stage1"], record["backbone_mult_stage2"]) == (1.0, 0.25)


def test_class_balance_sets_the_loss_weights_from_the_training_split(
    trained: tuple[Path, Path], tmp_path: Path
) -> None:
    from beyondsight.train.checkpoints import load_model
    from beyondsight.train.class_balance import class_weights, split_class_counts

    root, work = trained[0], tmp_path / "w"
    record = _train_record(root, work, "--class-balance", "0.5")
    want = class_weights(split_class_counts(root, VERSION, "train"), 0.5)
    assert len(set(want)) > 1  # the split's classes are not balanced: the weights differ
    assert tuple(record["model_overrides"]["loss"]["class_weights"]) == want
    model, _ = load_model(work / "model.pt")
    assert model.cfg.loss.class_weights == want
    assert model.cfg.loss.plan_cls_loss == "ce"  # the preset's other loss settings stay


@pytest.mark.parametrize(("rank", "printed"), [(None, True), ("0", True), ("1", False)])
def test_class_weights_are_printed_once_under_torchrun(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, rank: str | None, printed: bool
) -> None:
    import argparse

    import beyondsight.train.class_balance as class_balance
    from beyondsight.cli import _with_class_balance
    from beyondsight.core.classes import DETECTION_NAMES

    monkeypatch.setattr(class_balance, "split_class_counts", lambda *a: dict.fromkeys(DETECTION_NAMES, 3))
    if rank is None:
        monkeypatch.delenv("RANK", raising=False)
    else:
        monkeypatch.setenv("RANK", rank)
    args = argparse.Namespace(dataroot="d", version="v", split="train", class_balance=0.5)
    out = _with_class_balance({}, args)
    assert out["loss"]["class_weights"] == [1.0] * len(DETECTION_NAMES)  # every rank gets the weights
    assert ("class weights:" in capsys.readouterr().out) is printed
