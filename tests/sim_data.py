"""A small simulated data root with its permanence version, for the test modules' fixtures (not a
test module; `tests/` is on the path through the top-level conftest)."""

from __future__ import annotations

from pathlib import Path

from beyondsight.permanence.extend import extend
from beyondsight.sim.simulate import SimConfig, simulate


def simulated_root(root: Path, scenes: int, seed: int, n_keyframes: int) -> Path:
    """``root`` with ``v1.0-sim`` (``scenes`` scenes of ``n_keyframes``) and ``v1.0-sim-permanence``."""
    simulate(root, scenes=scenes, seed=seed, workers=1, config=SimConfig(n_keyframes=n_keyframes))
    extend(root, "v1.0-sim", workers=1)
    return root
