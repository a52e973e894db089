"""Model overrides shared by the training and demo tests (not a test module; `tests/` is on the path
through the top-level conftest)."""

from __future__ import annotations

#: a model small enough to train a few steps in seconds, in the JSON form `TrainConfig` stores
TINY = {
    "embed_dims": 32, "num_heads": 2, "num_anchors": 32, "num_decoder_layers": 2, "num_temp_instances": 16,
    "num_decode": 20, "num_det_keys": 8, "prior_ffn_dims": 32, "fusion_ffn_dims": 32,
    "bev": {"grid": [32, 32], "channels": [16, 32]},
}  # fmt: skip
