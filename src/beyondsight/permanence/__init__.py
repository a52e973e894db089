"""nuScenes-Permanence: zero-point boxes kept, gaps interpolated and extrapolated, provenance labels."""

from .extend import extend

__all__ = ["extend"]
