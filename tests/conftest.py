"""Test-session settings shared by every test module."""

from __future__ import annotations

import importlib.util

if importlib.util.find_spec("torch") is not None:
    import torch

    # the model's many small ops run far faster on one intra-op thread than with OpenMP hand-offs
    # between two busy cores (see benchmarks/README.md, "Training cost")
    torch.set_num_threads(1)
