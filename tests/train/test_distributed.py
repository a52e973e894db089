"""Data-parallel training on the CPU: equal step counts on every rank, and a real 2-process
``torchrun`` (gloo) run whose ranks end with equal weights."""

from __future__ import annotations

import csv
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from beyondsight.train.checkpoints import load_payload, weights_digest
from beyondsight.train.distributed import resume_step, split_scenes
from beyondsight.train.streams import stream_schedule
from sim_data import simulated_root
from train_overrides import TINY


def test_uneven_splits_give_every_rank_the_same_number_of_steps() -> None:
    lengths = [40] * 699 + [37]  # 700 scenes, one short: per-rank epochs differ without padding
    ranks = split_scenes(lengths, 2)
    assert sorted(i for r in ranks for i in r) == list(range(700))  # every scene once, whole
    own = [len(stream_schedule([lengths[i] for i in r], 1, 0, 0)) for r in ranks]
    assert own[0] != own[1]  # batch 1: 14,000 vs 13,997 frames
    agreed = max(own)
    padded = [stream_schedule([lengths[i] for i in r], 1, 0, 0, min_steps=agreed) for r in ranks]
    assert [len(p) for p in padded] == [agreed, agreed]
    for r, steps in zip(ranks, padded, strict=True):
        assert {sc for step in steps for sc, _ in step} == set(range(len(r)))  # local scene indices
        seq = [step[0] for step in steps]
        assert all(k1 == k0 + 1 or k1 == 0 for (_, k0), (_, k1) in itertools.pairwise(seq))


def test_split_scenes_balances_frames_and_is_deterministic() -> None:
    lengths = [10, 3, 7, 8, 2, 9, 5]
    ranks = split_scenes(lengths, 3)
    loads = [sum(lengths[i] for i in r) for r in ranks]
    assert max(loads) - min(loads) <= max(lengths) // 2
    assert ranks == split_scenes(lengths, 3) and all(r == sorted(r) for r in ranks)


def test_resume_with_another_number_of_ranks_keeps_the_epoch_fraction() -> None:
    logs: list[str] = []
    payload = {"step": 30, "steps_per_epoch": 100, "world_size": 2}
    assert resume_step(payload, 200, logs.append) == 60
    assert "100/epoch -> 60 of 200/epoch" in logs[0]
    assert resume_step(payload, 100, logs.append) == 30


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = simulated_root(tmp_path_factory.mktemp("ddp") / "data", 4, 2, 5)
    return root


@pytest.mark.slow
def test_torchrun_two_cpu_ranks_end_with_equal_weights(data: Path, tmp_path: Path) -> None:
    work = tmp_path / "w"
    overrides = [f"--model-override={k}={json.dumps(v)}" for k, v in TINY.items()]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "beyondsight.cli", "train", "--dataroot", str(data), "--version", "v1.0-sim-permanence",
           "--work-dir", str(work), "--device", "cpu", "--batch-size", "1", "--max-steps", "3",
           "--checkpoint-every", "2", "--split", "train", *overrides]  # fmt: skip
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "on 2 rank(s)" in run.stdout
    payload = load_payload(work / "model.pt")
    assert payload["world_size"] == 2
    digests = payload["rank_digests"]
    assert len(digests) == 2 and digests[0] == digests[1] == weights_digest(payload["model"])
    first = torch.load(work / "checkpoint.pt", weights_only=True)
    assert first["stage"] == 3  # both stages done
    with (work / "train_log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["stage"], r["step"]) for r in rows] == [(s, str(k)) for s in "12" for k in (1, 2, 3)]
    assert all(float(r["loss"]) == float(r["loss"]) for r in rows)  # finite, not NaN
