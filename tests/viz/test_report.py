"""The demo report says what the numbers say: the summary table carries each model's metrics next
to the paper's, and each of the paper's claims is called "holds" or "does not hold" by its rule."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from beyondsight.permanence.extend import extend
from beyondsight.permanence.tolerance_fit import fit_tolerance_pairs
from beyondsight.permanence.validate import tolerance_pairs, validate
from beyondsight.sim.simulate import SimConfig, simulate
from beyondsight.viz.report import write_report


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, dict]:
    """The label statistics, label quality and tolerance of a small simulation, as the demo has them."""
    root = tmp_path_factory.mktemp("report") / "data"
    simulate(root, scenes=3, seed=5, workers=1, config=SimConfig(n_keyframes=16))
    out = extend(root, "v1.0-sim", workers=1)
    stats = json.loads((out / "stats.json").read_text())
    return stats, validate(root, "v1.0-sim"), fit_tolerance_pairs(tolerance_pairs(root, "v1.0-sim"))


def _metrics(obs: float, unobs: float, l2: float, cr: float) -> dict:
    return {
        "detection": {"obs": {"mAP": obs}, "unobs": {"mAP": unobs}, "all": {"mAP": (obs + unobs) / 2}},
        "planning": {"all": {"L2": {"avg": l2}, "collision_obs": {"avg": cr}}},
        "meta": {"ignore_rule": "any"},
    }


def _report(tmp_path: Path, study: tuple[dict, dict, dict], bs_unobs: float, bs_l2: float) -> str:
    metrics = {
        "baseline-standard": _metrics(0.30, 0.02, 1.9, 0.010),
        "baseline-permanence": _metrics(0.29, 0.03, 1.8, 0.009),
        "beyondsight": _metrics(0.31, bs_unobs, bs_l2, 0.008),
    }
    refs = {"constant-velocity": {"planning": {"all": {"L2": {"avg": 1.3}}}}}
    stats, quality, tol = study
    path = write_report(tmp_path, stats, quality, tol, metrics, {"beyondsight": "committed"}, {"total": 1.0}, {"samples": {}},
                        references=refs)  # fmt: skip
    return path.read_text()


def _claim(page: str, start: str) -> str:
    m = re.search(r"<li><b>(holds|does not hold)</b>: " + re.escape(start), page)
    assert m, start
    return m.group(1)


@pytest.mark.parametrize("bs_unobs, keeps", [(0.10, "holds"), (0.035, "does not hold")])
def test_the_hidden_actor_claim_follows_the_numbers(
    tmp_path: Path, study: tuple[dict, dict, dict], bs_unobs: float, keeps: str
) -> None:
    page = _report(tmp_path, study, bs_unobs, 1.2)
    assert _claim(page, "BeyondSight keeps hidden actors") == keeps
    assert _claim(page, "Observable detection is not degraded") == "holds"
    assert _claim(page, "Planning improves") == "holds"
    assert _claim(page, "The learned planner beats going on") == "holds"  # 1.2 < 1.3 m
    assert f"{bs_unobs:.3f} (0.249)" in page  # ours next to the paper's


def test_a_planner_behind_constant_velocity_is_called_so(
    tmp_path: Path, study: tuple[dict, dict, dict]
) -> None:
    page = _report(tmp_path, study, 0.1, 1.5)
    assert _claim(page, "The learned planner beats going on") == "does not hold"
    assert "L2 avg 1.500 vs 1.300 m" in page
    assert page.startswith("<!doctype html>") and page.count("<table") >= 2


def test_the_label_tables_carry_the_studys_numbers(tmp_path: Path, study: tuple[dict, dict, dict]) -> None:
    stats, quality, tol = study
    page = _report(tmp_path, study, 0.1, 1.2)
    for kind in ("observable", "zero-point", "interpolated", "extrapolated"):
        assert f"<td>{stats['boxes'][kind]}</td><td>{stats['fractions'][kind]:.1%}</td>" in page
    assert f"{quality['n_experiments']} holdout experiments" in page
    alpha = tol["coefficients"]["vehicle"]["alpha"]
    assert f"<td>Vehicle</td><td>{alpha:.4f}</td>" in page
