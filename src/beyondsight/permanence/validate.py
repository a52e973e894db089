"""Label validation: holdout reconstruction (the paper's label-quality table), and the truth beside it.

Paper, supplementary "Validation of New Annotations": errors of masked-and-reconstructed observable
intervals are stratified by provenance, class, occlusion duration and motion, and
"prevalence-weighted ... according to the distribution of generated unobservable labels".

Here, on the scenes of the validation split (the forecasting prior never saw them): the masking
experiments of `holdout`, stratified and weighted by `strata` (label shares are those of
``VERSION-permanence``), measured by `quality`. Beyond the paper: with ``sim_truth.json`` the same
rows are computed for the generated labels themselves against the true hidden states
(`label_truth`), so one sees how well the holdout predicts the real error.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.errors import BeyondSightError
from .holdout import MAX_INTERIOR, fit_tolerance, holdout, tolerance_pairs
from .label_truth import generated_labels
from .quality import format_quality, quality_table
from .strata import (
    DURATION_BINS,
    GROUP_ROWS,
    MOTION_ROWS,
    TURNING_YAW_RATE,
    duration_bin,
    motion_stratum,
    prevalence_weights,
)

__all__ = [
    "DURATION_BINS",
    "GROUP_ROWS",
    "MAX_INTERIOR",
    "MOTION_ROWS",
    "TURNING_YAW_RATE",
    "duration_bin",
    "fit_tolerance",
    "format_quality",
    "generated_labels",
    "holdout",
    "motion_stratum",
    "prevalence_weights",
    "quality_table",
    "tolerance_pairs",
    "validate",
]


def validate(dataroot: str | os.PathLike[str], version: str) -> dict:
    """The label-quality study (docs/design.md §6): holdout table, truth table (simulator), prior vs CV."""
    rows, _works, prior = holdout(dataroot, version)
    labels = generated_labels(dataroot, version)
    if not len(rows.get("error", [])):
        raise BeyondSightError(
            f"{version}: no observable interval long enough to mask (need 3 consecutive observed keyframes)"
        )
    w, coverage = prevalence_weights(rows, labels)
    result = {
        "version": version,
        "holdout": quality_table(rows, labels, w),
        "coverage": coverage,
        "n_experiments": len(rows["error"]),
        "prior_groups": sorted(prior.groups) if prior else [],
    }
    if np.isfinite(labels["error"]).any():
        truth_rows = {k: labels[k] for k in ("provenance", "group", "duration", "motion", "error", "iou")}
        gen = labels["provenance"] != "zero-point"
        result["truth"] = quality_table({k: v[gen] for k, v in truth_rows.items()}, labels, None)
    ex = rows["provenance"] == "extrapolated"
    dur = duration_bin(rows["duration"])
    result["prior_vs_cv"] = {
        b: {
            "ours_m": float(rows["error"][ex & (dur == b)].mean()) if (ex & (dur == b)).any() else None,
            "cv_m": float(rows["cv_error"][ex & (dur == b)].mean()) if (ex & (dur == b)).any() else None,
            "n": int((ex & (dur == b)).sum()),
        }
        for b in [d[2] for d in DURATION_BINS]
    }
    return result
