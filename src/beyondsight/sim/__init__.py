"""The occlusion-aware driving simulator: the embedded default dataset."""

from .simulate import SimConfig, simulate

__all__ = ["SimConfig", "simulate"]
