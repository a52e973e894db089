"""What the probe scripts share: their command line and the streaming loop over val scenes."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import torch
from torch import nn

from beyondsight.model.batch import Outputs
from beyondsight.model.instance_bank import TemporalState
from beyondsight.train.dataset import Frame, SceneDataset
from beyondsight.train.loop import collate


def probe_parser(doc: str, split: str | None = "val") -> argparse.ArgumentParser:
    """``--checkpoint --dataroot --version [--split] --scenes``; ``split=None`` leaves ``--split`` out."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--dataroot", default="work/data")
    ap.add_argument("--version", default="v1.0-sim-permanence")
    if split is not None:
        ap.add_argument("--split", default=split)
    ap.add_argument("--scenes", type=int, default=4)
    return ap


@torch.no_grad()
def stream(
    model: nn.Module, ds: SceneDataset, scenes: int
) -> Iterator[tuple[Frame, TemporalState | None, Outputs, TemporalState]]:
    """The first ``scenes`` scenes one frame at a time, batch 1, as `predict` runs them:
    ``(frame, state before, outputs, state after)``."""
    for sc in range(min(scenes, len(ds.scenes))):
        state = None
        for k in range(ds.scene_lengths()[sc]):
            f = ds.frame(sc, k)
            f.scene_start = state is None
            before = state
            out, state = model(collate([f], "cpu"), state, stage=2)
            yield f, before, out, state
