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
    with_floor = format_table([{**rows[0], "recovery_s": None, "recovery_to_floor_s": 1.5}])
    head, rule, row = with_floor.splitlines()
    assert "| recovery s | recovery to floor s |" in head and head.count("|") == rule.count("|") == row.count("|")
    assert row.endswith("| never | 1.50 | 0 | 0 |")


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


# ---------------------------------------------------------------------------- wrong plant, disturbances, metrics
def test_a_predictor_of_another_plant_is_refused(plugin, tmp_path, linear_data, capsys):
    """A 6-state predictor of the linear test plant against the 144-state arm: one line, exit 2,
    nothing written."""
    import anchortools as at

    equilibria, train = linear_data
    at.save_predictor(at.make_predictor("hybrid").fit(train, equilibria), tmp_path / "linear.npz")
    out = tmp_path / "out"
    assert cli.main(["control", "--model", str(tmp_path / "linear.npz"), "--out", str(out), "--samples", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "another plant" in err and len(err.splitlines()) == 1
    assert not (out / "results.json").exists()


def test_a_predictor_of_a_longer_arm_is_refused():
    from types import SimpleNamespace

    from anchortools.studies.regimes import ARMS
    from export.arm_control import check_predictor_fits
    from fmu_models import ContinuumArm

    stiff, dynamic = ContinuumArm(), ARMS["dynamic"].plant()
    model = SimpleNamespace(n_x_=144, n_u_=3, layout_=dynamic.state_layout(), dt_=0.03)
    with pytest.raises(ValueError, match=r"arm of length 0.8 m, but the stiff arm is 0.4 m long"):
        check_predictor_fits(model, stiff, "long.npz", "stiff")
    check_predictor_fits(model, dynamic, "long.npz", "dynamic")  # its own arm: accepted
    with pytest.raises(ValueError, match="sample period"):
        check_predictor_fits(SimpleNamespace(**{**vars(model), "dt_": 0.01}), dynamic, "x", "dynamic")


def test_disturbance_specs():
    from export.arm_control import Disturbance
    from fmu_models.rod.params import ContinuumArmParams

    assert Disturbance.parse("none") == Disturbance()
    assert Disturbance.parse("bias:0.002,0,0") == Disturbance("bias", (0.002, 0.0, 0.0))
    d = Disturbance.parse("tip-load:0.1,0,0@100")
    assert d == Disturbance("tip-load", (0.1, 0.0, 0.0), 100) and str(d) == "tip-load:0.1,0,0@100"
    p = ContinuumArmParams()
    assert Disturbance.parse("modulus:1.15").plant_params(p).youngs_modulus == pytest.approx(1.15 * p.youngs_modulus)
    assert Disturbance.parse("damping:2").plant_params(p).damping_time == pytest.approx(2 * p.damping_time)
    for bad in ("bias:1,2", "tip-load:0.1,0,0", "modulus:-1", "wind:3", "bias:a,b,c"):
        with pytest.raises(ValueError, match="--disturbance"):
            Disturbance.parse(bad)


def test_loop_metrics_of_a_known_error_sequence():
    from export.arm_control import loop_metrics
    from export.closed_loop import ClosedLoopResult

    err = np.array([0.0, 0.0, 0.05, 0.01, 0.003, 0.001, 0.001, 0.0])  # m, a disturbance at sample 2
    T = err.size
    y = np.zeros((T + 1, 3))
    y[1:, 0] = err
    res = ClosedLoopResult(t=0.03 * np.arange(T + 1), x=y, u=np.zeros((T, 3)), y=y, y_ref=np.zeros((T, 3)),
                           solved=np.ones(T, bool), solve_time_s=np.full(T, 1e-3), plans=np.zeros((T, 1, 3)),
                           solve_cpu_s=np.full(T, 5e-4))
    m = loop_metrics(res, start=2)
    assert m["peak_after_cm"] == pytest.approx(5.0) and m["final_error_cm"] == pytest.approx(0.0)
    assert m["recovery_s"] == pytest.approx(3 * 0.03)  # samples 2, 3, 4 above 0.2 cm, then within
    assert m["rmse_after_cm"] == pytest.approx(100 * np.sqrt(np.mean(err[2:] ** 2)))
    assert m["solve_cpu_median_ms"] == pytest.approx(0.5)
    # with a floor of 0.2 cm (no input does better): back within 0.2 cm of it after sample 3
    assert loop_metrics(res, start=2, floor=0.002)["recovery_to_floor_s"] == pytest.approx(2 * 0.03)
    assert "recovery_to_floor_s" not in m
    y[-1, 0] = 0.01  # out of the band at the end: never recovered
    assert loop_metrics(res, start=2)["recovery_s"] is None
