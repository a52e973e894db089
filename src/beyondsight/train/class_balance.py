"""Per-class loss weights from a split's class frequencies (`LossConfig.class_weights`).

Why: the detector trains on scene streams, so a scene cannot be resampled per class the way CBGS
(Zhu et al. 2019) resamples single frames; weighting each matched target by its class is the
loss-side form of the same balance. A class ``c`` with ``n_c`` annotations in the training split
weighs ``(n_max / n_c) ** power``, capped at ``max_weight``: ``power`` 0.5 is the square-root
balance of CBGS's sampling ratios, and the cap keeps a class with a handful of examples from
dominating the gradient. The weights are then scaled so that their mean over the split's
annotations is 1: as CBGS keeps the batch size, the balance moves the gradient between classes
without raising its scale. A class absent from the split weighs 1 (it has no target to weigh).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Mapping

from ..core.classes import DETECTION_NAMES, category_to_detection_name


def class_weights(
    counts: Mapping[str, int], power: float = 0.5, max_weight: float = 5.0
) -> tuple[float, ...]:
    """Weights in `DETECTION_NAMES` order from annotation ``counts`` per detection class."""
    if not (power >= 0 and max_weight >= 1):
        raise ValueError(f"class balance: power {power} must be >= 0 and max_weight {max_weight} >= 1")
    n = [max(int(counts.get(c, 0)), 0) for c in DETECTION_NAMES]
    if sum(n) == 0:
        return (1.0,) * len(DETECTION_NAMES)
    raw = [min(max_weight, (max(n) / k) ** power) if k else 0.0 for k in n]
    mean = sum(k * w for k, w in zip(n, raw, strict=True)) / sum(n)
    return tuple(round(w / mean, 4) if k else 1.0 for k, w in zip(n, raw, strict=True))


def split_class_counts(dataroot: str | os.PathLike[str], version: str, split: str) -> dict[str, int]:
    """Annotations per detection class in the scenes of ``split`` (the devkit's category mapping)."""
    from ..nuscenes.reader import load_nuscenes, load_splits

    scenes = set(load_splits(dataroot, version).get(split, ()))
    nusc = load_nuscenes(dataroot, version)
    in_split = {s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in scenes}
    counts: Counter[str] = Counter()
    for a in nusc.sample_annotation:
        if a["sample_token"] in in_split:
            name = category_to_detection_name(a["category_name"])
            if name is not None:
                counts[name] += 1
    return dict(counts)
