"""nuScenes-Permanence: zero-point boxes kept, gaps interpolated and extrapolated, provenance labels."""

from .extend import extend
from .validate import fit_tolerance, validate

__all__ = ["extend", "fit_tolerance", "validate"]
