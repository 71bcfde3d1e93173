"""``anchortools control`` (export.arm_control): the entry-point plugin of the CLI, and (slow) the
closed loops of the real arm, natively and through the arm FMU."""

import json
import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest

import anchortools.cli as cli
from export.arm_control import format_table

ROOT = Path(__file__).parents[2]
EP = EntryPoint(name="control", value="export.arm_control:register", group="anchortools.commands")


@pytest.fixture
def plugin(monkeypatch):
    """The CLI sees the control entry point (as an installed project does)."""
    import importlib.metadata

    real = importlib.metadata.entry_points
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda **kw: [EP] if kw.get("group") == cli.PLUGIN_GROUP else real(**kw))


def test_pyproject_declares_the_plugin():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["entry-points"]["anchortools.commands"]["control"] == EP.value


def test_cli_lists_and_dispatches_the_plugin(plugin, capsys):
    parser = cli.build_parser(["--help"])
    choices = parser._subparsers._group_actions[0].choices
    assert "control" in choices
    with pytest.raises(SystemExit) as exc:
        cli.main(["control", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--model" in out and "--target" in out and "--fmu" in out
    assert cli.main(["control", "--model", "missing.npz", "--out", "x", "--samples", "0"]) == 2  # one-line error


def test_results_table():
    rows = [{"target": "point", "controller": "feed_forward", "method": "feed_forward", "tip_rmse_cm": 1.0,
             "final_error_cm": 0.0, "last_20_mean_error_cm": 0.0, "solve_median_ms": None, "solve_p99_ms": None,
             "unsolved": 0, "plant_failures": 0}]
    table = format_table(rows)
    assert table.count("\n") == 3 and "| point | feed_forward | feed_forward | 1.00 | 0.000 | 0.000 | -- |" in table


@pytest.mark.slow
def test_control_command_on_the_real_arm_native_and_fmu(plugin, tmp_path, capsys):
    """Quick data, a HYBRID fitted on it, 30 samples to the point target through the arm FMU:
    no plant failure, every QP solved, the FMU loop equals the native one, the files written."""
    import anchortools as at
    from fmu_models.packaging import build_fmu

    at.generate_dataset(tmp_path / "data", preset="quick", workers=2, progress=False)
    ds = at.load_dataset(tmp_path / "data")
    model = at.make_predictor("hybrid", residual__alpha=1.0, clip_x=None, clip_u=None).fit(ds.train, ds.equilibria)
    at.save_predictor(model, tmp_path / "hybrid.npz")
    fmu = build_fmu("continuum_arm", tmp_path / "fmu", fmi_version=2)
    out = tmp_path / "out"
    assert cli.main(["control", "--model", str(tmp_path / "hybrid.npz"), "--target", "point", "--fmu", str(fmu),
                     "--samples", "30", "--out", str(out)]) == 0
    result = json.loads((out / "results.json").read_text())
    assert result["plant"] == "fmu" and len(result["rows"]) == 3  # feed-forward, mpc, mpc+ff
    assert all(r["plant_failures"] == 0 and r["unsolved"] == 0 for r in result["rows"])
    assert max(result["fmu_vs_native"].values()) < 1e-9
    assert (out / "results.md").read_text().startswith("| target |") and (out / "loop.rrd").stat().st_size > 0
    assert np.isfinite([r["tip_rmse_cm"] for r in result["rows"]]).all()
    assert "plant failures 0" in capsys.readouterr().out
