"""The scene plot draws what the scene holds: one panel per requested keyframe, boxes in the colour
of their provenance, hidden truth dashed in its own colour, and the LiDAR points."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.image import imread

from beyondsight.viz.scene import HIDDEN_COLOR, PROVENANCE_COLORS, parse_frames, plot_scene
from sim_data import simulated_root


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = simulated_root(tmp_path_factory.mktemp("scene") / "data", 2, 3, 12)
    return root


def _share(image: np.ndarray, color: str, tol: float = 0.06) -> float:
    """Share of the panels' pixels within ``tol`` of ``color`` (the legend strip at the bottom,
    which shows every colour, left out)."""
    panels = image[: int(0.9 * image.shape[0]), :, :3]
    return float((np.abs(panels - np.array(to_rgb(color))).max(axis=-1) < tol).mean())


def _hidden_in(root: Path, scene: str, frames: list[int]) -> int:
    """Unreleased actors of the simulator's truth in the scene's keyframes ``frames``."""
    from nuscenes.nuscenes import NuScenes

    from beyondsight.nuscenes.sim_truth import read_sim_truth

    nusc = NuScenes("v1.0-sim", str(root), verbose=False)
    first = next(s for s in nusc.scene if s["name"] == scene)["first_sample_token"]
    tokens = [first]
    while nusc.get("sample", tokens[-1])["next"]:
        tokens.append(nusc.get("sample", tokens[-1])["next"])
    wanted = {tokens[k] for k in frames}
    rows = read_sim_truth(root / "v1.0-sim" / "sim_truth.json")
    return sum(1 for r in rows if r["sample_token"] in wanted and not r["released"] and r["in_scene"])


def test_panels_follow_the_frames_and_colours_follow_provenance(root: Path, tmp_path: Path) -> None:
    one = imread(plot_scene(root, "v1.0-sim-permanence", "scene-0000", tmp_path / "one.png", "5:6"))
    four = imread(plot_scene(root, "v1.0-sim-permanence", "scene-0000", tmp_path / "four.png", "0:12:3"))
    assert parse_frames("0:12:3", 12) == [0, 3, 6, 9]
    assert four.shape[1] > 3 * one.shape[1]  # four panels side by side
    for provenance in ("observable", "zero-point"):
        assert _share(four, PROVENANCE_COLORS[provenance]) > 1e-5, provenance
    hidden = _hidden_in(root, "scene-0000", [0, 3, 6, 9])
    assert (_share(four, HIDDEN_COLOR) > 1e-6) == (hidden > 0)  # the simulator's hidden actors, dashed
    assert four[..., :3].std() > 0.05  # not a blank canvas


def test_generated_boxes_are_drawn_in_the_permanence_version_only(root: Path, tmp_path: Path) -> None:
    orig = imread(plot_scene(root, "v1.0-sim", "scene-0000", tmp_path / "orig.png", "2:12:3"))
    perm = imread(plot_scene(root, "v1.0-sim-permanence", "scene-0000", tmp_path / "perm.png", "2:12:3"))
    generated = [PROVENANCE_COLORS["interpolated"], PROVENANCE_COLORS["extrapolated"]]
    assert sum(_share(perm, c) for c in generated) > 3 * sum(_share(orig, c) for c in generated) + 1e-6
