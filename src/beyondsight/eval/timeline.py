"""The samples of gt.json in time: scene and timestamp of each, and its frame within the scene.

Tracking needs each scene's frames in order, planning the sample k frames later; both read them
from here (``scene`` and ``timestamp`` of every gt.json sample, docs/design.md §3.3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from beyondsight.core.io import is_json_real
from beyondsight.core.types import NDArrayInt
from beyondsight.eval.json_fields import EvalInputError


@dataclass(frozen=True)
class Timeline:
    """Samples of gt.json in time: scene (S,) index into ``scene_names``, timestamp (S,) us, frame
    (S,) position within the scene in time order, and ``by_scene`` the sample indices of each scene
    in time order."""

    scene: NDArrayInt
    scene_names: tuple[str, ...]
    timestamp: NDArrayInt
    frame: NDArrayInt
    by_scene: tuple[NDArrayInt, ...]

    def later(self, k: int) -> NDArrayInt:
        """(S,) index of the sample ``k`` frames later in the same scene, -1 where the scene ends."""
        out = np.full(len(self.scene), -1, dtype=np.int64)
        for idx in self.by_scene:
            if k < len(idx):
                out[idx[: len(idx) - k]] = idx[k:]
        return out


def scene_timeline(gt_raw: Mapping[str, Any], sample_tokens: Sequence[str]) -> Timeline:
    """The `Timeline` of gt.json's samples (``scene`` and ``timestamp`` of each; `EvalInputError`
    naming the sample when one is missing or malformed)."""
    samples = gt_raw["samples"]
    names: dict[str, int] = {}
    scene = np.zeros(len(sample_tokens), dtype=np.int64)
    ts = np.zeros(len(sample_tokens), dtype=np.int64)
    for i, tok in enumerate(sample_tokens):
        rec = samples[tok]
        s, t = rec.get("scene"), rec.get("timestamp")
        if not isinstance(s, str):
            raise EvalInputError(f"gt: sample {tok!r}: field 'scene': must be a scene name, got {s!r}")
        if not is_json_real(t) or not math.isfinite(t) or not abs(t) < 2**63:
            raise EvalInputError(f"gt: sample {tok!r}: field 'timestamp': must be a number, got {t!r}")
        scene[i] = names.setdefault(s, len(names))
        ts[i] = int(t)
    order = np.lexsort((ts, scene))
    frame = np.zeros(len(scene), dtype=np.int64)
    by_scene = []
    for c in range(len(names)):
        idx = order[scene[order] == c]
        frame[idx] = np.arange(len(idx))
        by_scene.append(idx)
    return Timeline(scene, tuple(names), ts, frame, tuple(by_scene))
