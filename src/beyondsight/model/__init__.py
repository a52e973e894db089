"""BeyondSight and its SparseDrive baseline in plain PyTorch (no mmcv, no compiled ops).

Public API: `build_model`, `BeyondSightModel`, `Batch`, `Outputs`, `TemporalState`, `ModelConfig`,
`preset`. The interface contract is documented in `beyondsight.model.batch`.
"""

from beyondsight.model.batch import Batch, DetOutput, Outputs
from beyondsight.model.beyondsight import BeyondSightModel, build_model
from beyondsight.model.config import ModelConfig, preset
from beyondsight.model.instance_bank import TemporalState

__all__ = [
    "Batch",
    "BeyondSightModel",
    "DetOutput",
    "ModelConfig",
    "Outputs",
    "TemporalState",
    "build_model",
    "preset",
]
