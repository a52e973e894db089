"""Observability-conditioned evaluation (docs/design.md §4): pure NumPy/SciPy, vectorized, never torch.

Detection: `evaluate_detection` (mAP, TP errors, NDS for the subsets nuscenes / obs / unobs / all;
subset `nuscenes` equals nuscenes-devkit). Inputs: `load_inputs` (or `load_gt`, `load_results`)
validates gt.json and results.json into typed arrays, every optional field included, and raises
`EvalInputError` with one line naming sample, box and field; the single metrics take only those.

Everything else: `evaluate` (gt.json + results.json -> metrics.json content: detection, tracking,
motion, planning, occlusion) and `format_tables`; `export_gt` (a version and split -> gt.json
content); the single metrics `evaluate_tracking`, `evaluate_motion`, `evaluate_planning`,
`evaluate_occlusion`.
"""

from beyondsight.eval.detection import SUBSETS, SubsetSpec, evaluate_detection, evaluate_subsets, subset_specs
from beyondsight.eval.evaluate import evaluate, format_tables
from beyondsight.eval.export_gt import export_gt
from beyondsight.eval.inputs import (
    EvalInputError,
    EvalInputs,
    GroundTruth,
    PredBoxes,
    load_gt,
    load_inputs,
    load_results,
)
from beyondsight.eval.motion import evaluate_motion
from beyondsight.eval.occlusion import evaluate_occlusion
from beyondsight.eval.planning import evaluate_planning
from beyondsight.eval.tolerance_apply import box_tolerance, normalize_tolerance
from beyondsight.eval.tracking import evaluate_tracking

__all__ = [
    "SUBSETS",
    "EvalInputError",
    "EvalInputs",
    "GroundTruth",
    "PredBoxes",
    "SubsetSpec",
    "box_tolerance",
    "evaluate",
    "evaluate_detection",
    "evaluate_motion",
    "evaluate_occlusion",
    "evaluate_planning",
    "evaluate_subsets",
    "evaluate_tracking",
    "export_gt",
    "format_tables",
    "load_gt",
    "load_inputs",
    "load_results",
    "normalize_tolerance",
    "subset_specs",
]
