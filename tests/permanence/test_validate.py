"""The label-quality study on simulated data, and its CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from handbuilt import build_version, car, moving

from beyondsight.cli import main
from beyondsight.core.errors import BeyondSightError
from beyondsight.permanence.extend import extend
from beyondsight.permanence.validate import validate
from beyondsight.sim.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("val") / "data"
    simulate(r, scenes=4, seed=2, workers=2, config=SimConfig(n_keyframes=30))
    extend(r, "v1.0-sim", workers=1)
    return r


def _row(table: list[dict], name: str) -> dict:
    return next(r for r in table if r["row"] == name)


def test_table_has_the_paper_rows_and_sensible_errors(root: Path) -> None:
    res = validate(root, "v1.0-sim")
    names = [r["row"] for r in res["holdout"]]
    for n in ("All", "Zero-point", "Extrapolated", "Interpolated", "Generated", "Vehicle", "Pedestrian",
              "Movable", "0-2s", "2-4s", "4-6s", "Stationary", "Straight", "Turning"):  # fmt: skip
        assert n in names
    t = res["holdout"]
    assert _row(t, "Zero-point")["metrics"] is None
    assert _row(t, "Interpolated")["metrics"]["l2_mean"] < _row(t, "Extrapolated")["metrics"]["l2_mean"]
    assert _row(t, "0-2s")["metrics"]["l2_mean"] < _row(t, "4-6s")["metrics"]["l2_mean"]
    shares = sum(_row(t, n)["labels"] for n in ("Zero-point", "Extrapolated", "Interpolated"))
    assert abs(shares - 1.0) < 1e-9
    assert "truth" in res and _row(res["truth"], "Generated")["metrics"]["n"] > 0
    assert 0.5 < res["coverage"] <= 1.0


def test_cli_writes_json_and_figures(root: Path, tmp_path: Path) -> None:
    out = tmp_path / "q.json"
    assert main(["validate", "--dataroot", str(root), "--version", "v1.0-sim", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["holdout"]
    assert (tmp_path / "occlusion_stats.png").exists()
    tol = tmp_path / "tolerance.json"
    assert main(["fit-tolerance", "--dataroot", str(root), "--version", "v1.0-sim", "--out", str(tol)]) == 0
    res = json.loads(tol.read_text())
    assert set(res["coefficients"]) == {"vehicle", "cyclist", "pedestrian", "static"}
    assert all(v >= 0 for c in res["coefficients"].values() for v in c.values())
    assert (tmp_path / "error_growth.png").exists()


def test_nothing_to_mask_is_a_clear_error(tmp_path: Path) -> None:
    build_version(tmp_path, {"s0": (4, [car({0: (0.0, 0.0, 0.0, 3), 2: (2.0, 0.0, 0.0, 3)})]), "s1": (2, [])})
    extend(tmp_path, "v1.0-hand", workers=1)
    with pytest.raises(BeyondSightError, match="no observable interval long enough"):
        validate(tmp_path, "v1.0-hand")


def test_validate_needs_the_permanence_version(tmp_path: Path, capsys) -> None:
    build_version(tmp_path, {"s0": (6, [car({k: (k * 1.0, 0.0, 0.0, 3) for k in range(6)})]), "s1": (2, [])})
    assert main(["validate", "--dataroot", str(tmp_path), "--version", "v1.0-hand"]) == 2
    assert "run `beyondsight extend` first" in capsys.readouterr().err


def test_fit_tolerance_without_pairs_uses_the_defaults(tmp_path: Path, capsys) -> None:
    build_version(tmp_path, {"s0": (4, [car({0: (0.0, 0.0, 0.0, 3)})]), "s1": (2, [])})
    out = tmp_path / "t.json"
    assert (
        main(["fit-tolerance", "--dataroot", str(tmp_path), "--version", "v1.0-hand", "--out", str(out)]) == 0
    )
    printed = capsys.readouterr().out
    assert "paper's coefficients are used" in printed
    assert json.loads(out.read_text())["coefficients"]["vehicle"]["alpha"] == 0.0568


@pytest.mark.parametrize("command", ["export-gt", "validate", "fit-tolerance"])
def test_commands_that_read_tables_validate_them_first(
    tmp_path: Path, capsys: pytest.CaptureFixture, command: str
) -> None:
    build_version(tmp_path, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (4, [])})
    table = tmp_path / "v1.0-hand" / "sample_annotation.json"
    anns = json.loads(table.read_text())
    anns[2]["translation"][0] = float("nan")
    table.write_text(json.dumps(anns))
    out = tmp_path / "out.json"
    argv = [command, "--dataroot", str(tmp_path), "--version", "v1.0-hand", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "sample_annotation" in err[0] and anns[2]["token"] in err[0] and "translation" in err[0]
    assert not out.exists()


def test_a_truncated_sim_truth_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    build_version(tmp_path, {"s0": (10, [car(moving([0, 1, 2, 3, 7, 8, 9]))]), "s1": (4, [])})
    extend(tmp_path, "v1.0-hand", workers=1)
    truth = tmp_path / "v1.0-hand" / "sim_truth.json"
    argv = [
        "validate",
        "--dataroot",
        str(tmp_path),
        "--version",
        "v1.0-hand",
        "--out",
        str(tmp_path / "q.json"),
    ]
    truth.write_text('[{"sample_token": "a", "instance_token": "b", "transl')
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(truth) in err[0] and "not valid JSON" in err[0]
    truth.write_text('[{"sample_token": "a", "instance_token": "b"}]')
    assert main(argv) == 2
    assert "record #0: field 'translation': missing" in capsys.readouterr().err
