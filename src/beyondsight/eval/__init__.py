"""Observability-conditioned evaluation (DESIGN §4): pure NumPy/SciPy, vectorized, never torch.

Detection: `evaluate_detection` (mAP, TP errors, NDS for the subsets nuscenes / obs / unobs / all;
subset `nuscenes` equals nuscenes-devkit). Inputs: `load_gt`, `load_results` validate gt.json and
results.json and raise `EvalInputError` with one line naming sample, box and field.
"""

from beyondsight.eval.detection import SUBSETS, SubsetSpec, evaluate_detection, evaluate_subsets, subset_specs
from beyondsight.eval.inputs import EvalInputError, GroundTruth, PredBoxes, load_gt, load_results
from beyondsight.eval.tolerance_rule import box_tolerance, normalize_tolerance

__all__ = [
    "SUBSETS",
    "EvalInputError",
    "GroundTruth",
    "PredBoxes",
    "SubsetSpec",
    "box_tolerance",
    "evaluate_detection",
    "evaluate_subsets",
    "load_gt",
    "load_results",
    "normalize_tolerance",
    "subset_specs",
]
