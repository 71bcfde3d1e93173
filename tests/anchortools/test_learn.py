"""``anchortools learn`` (issue 15): settling criterion, Latin hypercube, refusals, the pipeline
end to end on the project's Van der Pol FMU, resumption (after an exception and after SIGKILL),
atomic writes, the report's figures, Model Exchange against Co-Simulation, and FMUs the
project did not write (built here with pythonfmu), among them a linear one learned exactly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")

import anchortools.fmu.learn as learn_mod
import anchortools.fmu.learn_report as report_mod
from anchortools import load_dataset, load_predictor
from anchortools.cli import main
from anchortools.analysis.certified import CertifiedGrid
from anchortools.fmu.learn import (
    LearnPreset,
    SettlingCriterion,
    latin_hypercube,
    learn_fmu,
    settle,
)
from anchortools.analysis.study import StudyConfig

sys.path.append(str(Path(__file__).resolve().parents[1] / "fmu_models"))  # the misbehaving test FMU
from fmu_testing import cached_fmu  # noqa: E402
from strict_fmu import strict_fmu  # noqa: E402

TINY = LearnPreset("tiny", n_equilibria=24, n_train=4, n_test=2, n_steps=60, equilibria_per_task=8)
FAST = ("equilibrium_prior", "residual", "hybrid")
#: A two-candidate memory family for the tests (the default LEARN_GRID has 57).
SMALL_GRID = CertifiedGrid(presets=("hybrid",), multistep=((0, None),), alphas=(1e-4,), histories=(0, 1))


@pytest.fixture(autouse=True)
def small_export_grid(monkeypatch):
    monkeypatch.setattr(learn_mod, "LEARN_GRID", SMALL_GRID)


@pytest.fixture(scope="module")
def vdp():
    return cached_fmu("van_der_pol", 2, "cs")  # dt = 0.02 s; built once per test process, shared with the FMU tests


# ---------------------------------------------------------------------------- settling criterion
@pytest.mark.parametrize("tau,rate_tol", [(0.5, 1e-3), (2.0, 1e-2), (1.0, 1e-4)])
def test_settling_time_of_a_first_order_lag_is_analytic(tau, rate_tol):
    """tau y' = u - y from rest, sampled exactly: settled at tau ln(1 + 1/(rate_tol tau)), to one sample."""
    dt, u = 0.01, 2.0
    state = {"k": 0}

    def step():
        state["k"] += 1
        return np.array([u * (1 - np.exp(-state["k"] * dt / tau))])

    crit = SettlingCriterion(rate_tol=rate_tol, window=0.2, t_max=100.0)
    y, ok, t_s, t_end = settle(step, np.zeros(1), dt, crit)
    expected = tau * np.log(1 + 1 / (rate_tol * tau))
    assert ok
    assert abs(t_s - expected) <= dt + 1e-12
    assert t_end == pytest.approx(t_s + 0.2)
    assert y[0] == pytest.approx(u * (1 - np.exp(-t_end / tau)))


def test_an_integrator_never_settles():
    dt = 0.05
    y = np.zeros(1)

    def step():
        y[0] += 0.3 * dt
        return y.copy()

    _, ok, t_s, t_end = settle(step, np.zeros(1), dt, SettlingCriterion(t_max=5.0, window=0.5))
    assert not ok and np.isnan(t_s) and t_end == pytest.approx(5.0)


def test_settling_criterion_is_checked():
    with pytest.raises(ValueError, match="window"):
        SettlingCriterion(window=5.0, t_max=1.0)
    with pytest.raises(ValueError, match="rate_tol"):
        SettlingCriterion(rate_tol=-1)


def test_latin_hypercube_puts_one_point_in_each_stratum():
    rng = np.random.default_rng(3)
    lo, hi = np.array([-1.0, 0.1, 5.0]), np.array([1.0, 0.2, 9.0])
    u = latin_hypercube(rng, 50, lo, hi)
    assert u.shape == (50, 3) and (u >= lo).all() and (u <= hi).all()
    for j in range(3):
        strata = np.floor((u[:, j] - lo[j]) / (hi[j] - lo[j]) * 50).astype(int)
        assert sorted(strata) == list(range(50))


# ---------------------------------------------------------------------------- refusals
def test_refusals_are_one_line(vdp, tmp_path, capsys):
    out = str(tmp_path / "out")
    assert main(["learn", str(vdp), "--out", out]) == 2
    assert "input 'u' has no bounded range" in capsys.readouterr().err
    assert main(["learn", str(vdp), "--out", out, "--bounds", "u=-1:1", "--outputs", "x9"]) == 2
    assert "has no real output 'x9'" in capsys.readouterr().err
    assert main(["learn", str(vdp), "--out", out, "--bounds", "u=1:-1"]) == 2
    assert "--bounds u=1:-1: need LO < HI, both finite" in capsys.readouterr().err
    assert main(["learn", str(vdp), "--out", out, "--bounds", "u=-1:1", "--dt", "0.03"]) == 2
    assert "not a whole multiple" in capsys.readouterr().err
    # an FMU whose binary is missing fails to instantiate
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(vdp) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item.filename))
    assert main(["learn", str(broken), "--out", out, "--bounds", "u=-1:1"]) == 2
    err = capsys.readouterr().err
    assert "failed its preflight (instantiate, initialise" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "text.fmu").write_text("not an FMU")
    assert main(["learn", str(tmp_path / "text.fmu"), "--out", out, "--bounds", "u=-1:1"]) == 2
    assert "not an FMU" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.json").exists()


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err.strip()


@pytest.mark.parametrize("given", ["3:-3", "nan:1", "-inf:1", "1:1"])
def test_given_bounds_are_checked_as_given(vdp, tmp_path, capsys, given):
    """Bad --bounds name the bounds given, not the FMU's missing min/max."""
    assert main(["learn", str(vdp), "--out", str(tmp_path / "o"), f"--bounds=u={given}"]) == 2
    assert _error(capsys) == f"anchortools learn: error: --bounds u={given}: need LO < HI, both finite"


@pytest.mark.parametrize("dt,message", [("0", "--dt must be > 0 s, got 0"), ("-1", "--dt must be > 0 s, got -1"),
                                        ("inf", "--dt must be a finite number > 0 s, got inf")])
def test_dt_must_be_positive(vdp, tmp_path, capsys, dt, message):
    assert main(["learn", str(vdp), "--out", str(tmp_path / "o"), "--bounds", "u=-1:1", "--dt", dt]) == 2
    assert _error(capsys) == f"anchortools learn: error: {message}"


def test_set_names_are_checked_before_instantiating(vdp, tmp_path, capsys, monkeypatch):
    def never(*a, **k):
        raise AssertionError("instantiated the FMU")

    monkeypatch.setattr(learn_mod, "FMUPlant", never)
    out = str(tmp_path / "o")
    assert main(["learn", str(vdp), "--out", out, "--bounds", "u=-1:1", "--set", "nope=1"]) == 2
    assert _error(capsys) == "anchortools learn: error: --set nope: the FMU has no variable 'nope'"
    assert main(["learn", str(vdp), "--out", out, "--bounds", "u=-1:1", "--set", "mux=1"]) == 2
    assert _error(capsys) == "anchortools learn: error: --set mux: the FMU has no variable 'mux' (close names: mu)"


@pytest.mark.parametrize("given,shown", [("0", "0"), ("nan", "nan"), ("-5", "-5")])
def test_settle_time_must_be_positive(vdp, tmp_path, capsys, given, shown):
    assert main(["learn", str(vdp), "--out", str(tmp_path / "o"), "--bounds", "u=-1:1",
                 f"--settle-time={given}"]) == 2
    assert _error(capsys) == f"anchortools learn: error: --settle-time must be a finite number > 0 s, got {shown}"


def test_the_uncertified_note_names_the_trade():
    better = {"name": "residual", "validation_rollout_rmse": 0.2, "ratio": 4.5, "file": "predictors/best_uncertified.npz"}
    assert report_mod.uncertified_note(better, "OUT") == (
        "residual (not certified) has a 4.5x lower validation rollout RMSE; its file is "
        "OUT/predictors/best_uncertified.npz")


def test_settling_warning_below_half():
    crit = SettlingCriterion(t_max=10.0, window=0.5)
    assert learn_mod.settling_warning({"n_used": 19, "n_total": 200}, crit) == (
        "only 19 of 200 constant-input runs settled within 10 s; the anchor sees a small part of the input box "
        "(a longer --settle-time may help)")
    assert learn_mod.settling_warning({"n_used": 100, "n_total": 200}, crit) is None


def test_cli_warns_about_few_settled_runs_and_notes_the_uncertified_better(vdp, tmp_path, capsys, monkeypatch):
    """Van der Pol with u in [-0.8, 2.4]: |u| < 1 is inside the limit cycle, so 3 of the 8 runs
    settle; the certified anchor is exported although an uncertified predictor rolls out better."""
    monkeypatch.setitem(learn_mod.PRESETS, "quick", LearnPreset("quick", n_equilibria=8, n_train=3, n_test=2,
                                                                n_steps=40, predictors=FAST))
    monkeypatch.setattr(learn_mod, "LEARN_GRID", CertifiedGrid(presets=()))  # the Table I predictors alone
    out = tmp_path / "o"
    assert main(["learn", str(vdp), "--out", str(out), "--bounds=u=-0.8:2.4", "--dt", "0.1",
                 "--settle-time", "40", "--quiet"]) == 0
    captured = capsys.readouterr()
    warning = ("only 3 of 8 constant-input runs settled within 40 s; the anchor sees a small part of the input box "
               "(a longer --settle-time may help)")
    assert captured.err.strip().splitlines() == [f"anchortools learn: warning: {warning}"]
    results = json.loads((out / "results.json").read_text())
    assert results["warnings"] == [warning]
    best = results["best"]
    better = best["uncertified_better"]
    rows = {c["name"]: c for c in best["candidates"]}
    assert best["certified"] and rows[best["name"]]["certified"] and not rows[better["name"]]["certified"]
    scored = [c["validation_rollout_rmse"] for c in best["candidates"] if c["validation_rollout_rmse"] is not None]
    assert better["validation_rollout_rmse"] == min(scored) < best["validation_rollout_rmse"]
    note = (f"note: {better['name']} (not certified) has a {better['ratio']:.3g}x lower validation rollout RMSE; "
            f"its file is {out / 'predictors' / 'best_uncertified.npz'}")
    assert captured.out.strip().splitlines()[-1] == note
    assert (out / "predictors" / "best_uncertified.npz").is_file()
    report = (out / "report.md").read_text()
    assert f"**Warning:** {warning}." in report
    assert f"Note: {report_mod.uncertified_note(better)}." in report


def test_a_fit_that_fails_after_few_settled_runs_names_the_settling(vdp, tmp_path, capsys, monkeypatch):
    """The same 3 of 8 settled runs, and a predictor that cannot be fitted on them (as on the
    hardware tail with a 10 s settle time, where only the runs inside the pumps' deadzone settle,
    all at zero): the one-line error gives the fit's reason and the likely cause."""
    monkeypatch.setitem(learn_mod.PRESETS, "quick", LearnPreset("quick", n_equilibria=8, n_train=3, n_test=2,
                                                                n_steps=40, predictors=FAST))

    def constant(*args, **kwargs):
        raise ValueError("NeuralPrior.fit: every output is constant on the training data")

    monkeypatch.setattr(learn_mod, "run_study", constant)
    assert main(["learn", str(vdp), "--out", str(tmp_path / "o"), "--bounds=u=-0.8:2.4", "--dt", "0.1",
                 "--settle-time", "40", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("anchortools learn: error: NeuralPrior.fit: every output is constant on the training data; "
                       "only 3 of 8 constant-input runs settled within 40 s; the anchor sees a small part of the "
                       "input box (a longer --settle-time may help)")


# ---------------------------------------------------------------------------- the pipeline
def test_van_der_pol_end_to_end_and_resume(vdp, tmp_path, monkeypatch):
    import casadi as ca
    import h5py

    out = tmp_path / "vdp"
    crit = SettlingCriterion(t_max=30.0, window=1.0)
    kw = {"bounds": {"u": (-3.0, 3.0)}, "dt": 0.1, "preset": TINY, "criterion": crit, "progress": False}

    # a run killed after every task finished but before the files were written ...
    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(learn_mod, "_assemble", killed)
    with pytest.raises(KeyboardInterrupt):
        learn_fmu(vdp, out, **kw)
    n_parts = len(list((out / "data" / ".parts").glob("*.npz")))
    assert n_parts == 3 + 4 + 2
    monkeypatch.undo()
    # ... resumes with nothing recomputed
    res = learn_fmu(vdp, out, **kw)
    s = res.summary
    assert s["data"]["n_computed"] == 0 and s["data"]["n_reused"] == n_parts
    c2 = s["data"]["counts"]["D2_dataset.h5"]
    # |u| < 1 is inside Van der Pol's limit cycle: never settles, excluded and counted
    assert 0 < c2["n_used"] < 24 and c2["n_excluded"] == 24 - c2["n_used"]
    assert list(c2["reasons"]) == ["not settled within 30 s"]
    with h5py.File(out / "data" / "D2_dataset.h5") as f:
        plant = json.loads(f.attrs["plant"])
        u2, ok = f["D2_inputs"][:, 0], f["D2_converged"][:].astype(bool)
    assert plant["fmu_sha256"] == s["fmu"]["sha256"] and len(plant["fmu_sha256"]) == 64
    assert plant["state_names"] == ["x1", "x2"] and plant["input_names"] == ["u"]
    assert (np.abs(u2[ok]) > 1).all()
    table = s["table1"]
    assert set(table) == set(TINY.predictors)
    assert all(np.isfinite(r["state_rmse"]) for r in table.values())
    assert "| hybrid |" in (out / "report.md").read_text()
    assert json.loads((out / "results.json").read_text())["best"]["name"] == s["best"]["name"]
    # the export: a certified candidate chosen by validation rollouts, its Function equal to its rollout
    best = s["best"]
    rows = {c["name"]: c for c in best["candidates"]}
    assert best["certified"] and rows[best["name"]]["certified"]
    passed_over = {r["name"] for r in best["rejected_after_refit"]}  # certified on the fit part only
    eligible = [c["validation_rollout_rmse"] for c in best["candidates"] if c["certified"]
                and c["validation_rollout_rmse"] is not None and c["name"] not in passed_over]
    assert best["validation_rollout_rmse"] == min(eligible)
    assert best["casadi"]["max_abs_diff"] < 1e-10
    assert s["warnings"] == []  # 2/3 of the box is outside the limit cycle
    exported = load_predictor(out / best["file"])
    F = ca.Function.load(str(out / "best_predictor.casadi"))
    assert F.name_in() == ["z", "u"] and F.size1_in(0) == exported.n_z_
    x0, U = np.array([[0.5, -0.2]]), np.full((1, 20, 1), 1.5)
    z, ys = exported.encode(x0), [x0]
    for k in range(20):
        z = np.asarray(F(z.T, U[:, k].T)).T
        ys.append(z[:, :2])
    np.testing.assert_allclose(np.stack(ys, axis=1), exported.rollout(x0, U), rtol=1e-12, atol=1e-12)
    fresh = best["fresh_inputs"]["export"]
    assert set(fresh) == {"horizon", "one_step", "persistence_one_step", "rollout", "zero", "hold"}
    assert {"N4SID", "MLP", "DMDc (h = 2)", "MLP (h = 2)"} <= set(best["fresh_inputs"])  # COMPARISON_BASELINES
    # a complete run is not recomputed; another configuration is refused
    assert learn_fmu(vdp, out, **kw).summary["data"]["already_complete"]
    with pytest.raises(ValueError, match="another learn configuration"):
        learn_fmu(vdp, out, **dict(kw, seed=1))


def test_cli_prints_the_table(vdp, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(learn_mod.PRESETS, "quick", LearnPreset("quick", n_equilibria=8, n_train=3, n_test=2,
                                                                n_steps=40, predictors=FAST))
    assert main(["learn", str(vdp), "--out", str(tmp_path / "o"), "--bounds", "u=2:3", "--dt", "0.1",
                 "--settle-time", "40", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "D2 8/8 settled" in text and "hybrid" in text and "best_predictor.casadi" in text


# ---------------------------------------------------------------------------- FMUs the project did not write
_PYTHONFMU_HEADER = '''
import math
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class BoundedReal(Real):
    """A Real with min/max (pythonfmu 0.7.0's Real declares no bounds)."""

    def __init__(self, name, lo, hi, **kwargs):
        super().__init__(name, **kwargs)
        self._bounds = (lo, hi)

    def to_xml(self):
        node = super().to_xml()
        node.find("Real").set("min", repr(float(self._bounds[0])))
        node.find("Real").set("max", repr(float(self._bounds[1])))
        return node
'''

_TANKS = '''
class Tanks(Fmi2Slave):
    """Two cascaded tanks (Torricelli outflow): h1' = q - sqrt(h1), h2' = sqrt(h1) - 0.8 sqrt(h2)."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=40.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.q, self.h1, self.h2 = 0.5, 0.0, 0.0
        self.register_variable(BoundedReal("q", 0.1, 1.0, causality=Fmi2Causality.input, start=0.5))
        self.register_variable(Real("h1", causality=Fmi2Causality.output))
        self.register_variable(Real("h2", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        h = step_size / 10
        for _ in range(10):
            f1, f2 = math.sqrt(max(self.h1, 0.0)), math.sqrt(max(self.h2, 0.0))
            self.h1 += h * (self.q - f1)
            self.h2 += h * (f1 - 0.8 * f2)
        return True
'''

_INTEGRATOR = '''
class Integrator(Fmi2Slave):
    """y' = u: no input settles it."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y = 0.0, 0.0
        self.register_variable(BoundedReal("u", 0.2, 1.0, causality=Fmi2Causality.input, start=0.5))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y += step_size * self.u
        return True
'''

_NO_OUTPUTS = '''
class Silent(Fmi2Slave):
    """An input and no outputs."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.register_variable(BoundedReal("u", 0.0, 1.0, causality=Fmi2Causality.input, start=0.5))

    def do_step(self, current_time, step_size):
        return True
'''


def _pythonfmu(tmp_path, name, body):
    pytest.importorskip("pythonfmu")
    script = tmp_path / f"{name.lower()}.py"
    script.write_text(textwrap.dedent(_PYTHONFMU_HEADER) + textwrap.dedent(body))
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(tmp_path)],
                   check=True, capture_output=True, cwd=tmp_path)
    return tmp_path / f"{name}.fmu"


def test_third_party_fmu_end_to_end(tmp_path):
    """A nonlinear plant packaged by pythonfmu (not by the project): settles to the analytic
    equilibria h1 = q^2, h2 = (q / 0.8)^2 and runs through with a finite report."""
    fmu = _pythonfmu(tmp_path, "Tanks", _TANKS)
    res = learn_fmu(fmu, tmp_path / "out", preset=LearnPreset("t", n_equilibria=12, n_train=3, n_test=2, n_steps=60,
                                                              equilibria_per_task=6, predictors=FAST),
                    progress=False)
    s = res.summary
    assert s["fmu"]["input_names"] == ["q"] and s["fmu"]["output_names"] == ["h1", "h2"]
    from anchortools import load_dataset

    d2 = load_dataset(tmp_path / "out" / "data").equilibria
    assert len(d2) == 12
    q = d2.u[:, 0]
    np.testing.assert_allclose(d2.x[:, 0], q**2, rtol=2e-2)
    np.testing.assert_allclose(d2.x[:, 1], (q / 0.8) ** 2, rtol=2e-2)
    assert all(np.isfinite(r["state_rmse"]) for r in s["table1"].values())
    assert (tmp_path / "out" / "best_predictor.casadi").is_file()


def test_third_party_refusals(tmp_path, capsys):
    integ = _pythonfmu(tmp_path, "Integrator", _INTEGRATOR)
    assert main(["learn", str(integ), "--out", str(tmp_path / "i"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "none of the 200 constant-input runs settled" in err and "integrator" in err
    silent = _pythonfmu(tmp_path, "Silent", _NO_OUTPUTS)
    assert main(["learn", str(silent), "--out", str(tmp_path / "s")]) == 2
    assert "has no real outputs" in capsys.readouterr().err


# ---------------------------------------------------------------------------- exact recovery of a linear FMU
_LINEAR = '''
class Linear(Fmi2Slave):
    """Discrete-time LTI, exact in floating point: x+ = A x + B u per 0.1 s step, y = x.
    A = [[0.9, 0.2], [-0.1, 0.8]] (eigenvalues 0.85 +- 0.13i, |lambda| = 0.86), B = [[0.5, 0], [0.1, 0.3]]."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u1, self.u2, self.x1, self.x2 = 0.0, 1.0, 0.0, 0.0
        self.register_variable(BoundedReal("u1", -1.0, 1.0, causality=Fmi2Causality.input, start=0.0))
        self.register_variable(BoundedReal("u2", 0.0, 2.0, causality=Fmi2Causality.input, start=1.0))
        self.register_variable(Real("x1", causality=Fmi2Causality.output))
        self.register_variable(Real("x2", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        x1, x2 = self.x1, self.x2
        self.x1 = 0.9 * x1 + 0.2 * x2 + 0.5 * self.u1
        self.x2 = -0.1 * x1 + 0.8 * x2 + 0.1 * self.u1 + 0.3 * self.u2
        return True
'''

#: HYBRID with a linear, unsaturated residual and (almost) no ridge: the one-step map of a
#: linear plant, x+ = A' x + B' u + c in normalised units, is then exactly representable
#: (R = ((A' / (1 - beta)) - I) x_bar + D u + d for any affine anchor), so the fit recovers it.
EXACT_HYBRID = {"beta": 0.5, "anchor__alpha": 1e-12, "residual__alpha": 1e-12, "residual__clip": None,
                "clip_x": None, "clip_u": None}


def test_a_linear_fmu_is_learned_exactly(tmp_path):
    """A discrete-time linear FMU (pythonfmu): HYBRID's OOD test rollouts match to < 1e-8 (raw units)."""
    fmu = _pythonfmu(tmp_path, "Linear", _LINEAR)
    study = StudyConfig(predictors=("hybrid", "equilibrium_prior"), grids={"hybrid": {}, "equilibrium_prior": {}},
                        fixed={"hybrid": EXACT_HYBRID, "equilibrium_prior": {"anchor__alpha": 1e-12}}, s_len=1.0)
    res = learn_fmu(fmu, tmp_path / "out", preset=TINY, study=study, progress=False)
    s = res.summary
    assert s["study_config"]["fixed"]["hybrid"]["residual__clip"] is None
    assert s["study"]["hyperparameters"]["hybrid"]["best_params"] == EXACT_HYBRID
    assert s["table1"]["hybrid"]["state_rmse_raw"] < 1e-8
    assert s["table1"]["hybrid"]["completion_rate"] == 1.0
    # the anchor alone cannot follow the dynamics: the exactness is the residual's
    assert s["table1"]["equilibrium_prior"]["state_rmse_raw"] > 1e-3
    # and the learned one-step map is A x + B u itself
    A, B = np.array([[0.9, 0.2], [-0.1, 0.8]]), np.array([[0.5, 0.0], [0.1, 0.3]])
    rng = np.random.default_rng(1)
    x, u = rng.uniform(-1, 2, (5, 2)), rng.uniform([-1, 0], [1, 2], (5, 2))
    np.testing.assert_allclose(res.predictors["hybrid"].step(x, u), x @ A.T + u @ B.T, rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="not both"):
        learn_fmu(fmu, tmp_path / "o2", preset=TINY, study=study, predictors=("hybrid",), progress=False)


# ---------------------------------------------------------------------------- SIGKILL mid-run, resume
_KILLED_RUN = '''
import json, os, signal, sys

import anchortools.fmu.learn as L
from anchortools.fmu.learn import LearnPreset, SettlingCriterion

fmu, out, kill_at, kw = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
kw["preset"] = LearnPreset(**kw["preset"])
kw["criterion"] = SettlingCriterion(**kw["criterion"])
kw["bounds"] = {k: tuple(v) for k, v in kw["bounds"].items()}
run_task, calls = L._run_task, []


def killed_at(factory, task):
    if len(calls) == kill_at:  # the first kill_at parts are written: die without any clean-up
        os.kill(os.getpid(), signal.SIGKILL)
    calls.append(task.part_name)
    return run_task(factory, task)


L._run_task = killed_at
L.learn_fmu(fmu, out, **kw)
'''


def _h5_contents(path) -> dict:
    import h5py

    with h5py.File(path) as f:
        out = {f"attr:{k}": (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_a_killed_learn_resumes_with_nothing_recomputed(vdp, tmp_path, monkeypatch):
    """SIGKILL after 4 of 9 tasks: the rerun computes exactly the 5 others, and the data sets
    equal an uninterrupted run's bit for bit."""
    from dataclasses import asdict

    kw = {"bounds": {"u": (-3.0, 3.0)}, "dt": 0.1, "preset": TINY, "criterion": SettlingCriterion(t_max=30.0, window=1.0),
          "predictors": ("equilibrium_prior",), "progress": False}
    spec = json.dumps(dict(kw, preset=asdict(TINY), criterion=asdict(kw["criterion"])))
    script = tmp_path / "killed.py"
    script.write_text(_KILLED_RUN)
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(p) for p in sys.path if p]))
    proc = subprocess.run([sys.executable, str(script), str(vdp), str(out), "4", spec], env=env, capture_output=True, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    parts = {p.name for p in (out / "data" / ".parts").glob("*.npz")}
    assert len(parts) == 4 and not (out / "data" / "D2_dataset.h5").exists()

    executed = []
    run_task = learn_mod._run_task

    def counted(factory, task):
        executed.append(task.part_name)
        return run_task(factory, task)

    monkeypatch.setattr(learn_mod, "_run_task", counted)
    s = learn_fmu(vdp, out, **kw).summary
    assert s["data"]["n_reused"] == 4 and s["data"]["n_computed"] == 5
    assert len(executed) == 5 and not parts & set(executed)  # nothing finished before the kill ran again
    executed.clear()
    ref = tmp_path / "uninterrupted"
    learn_fmu(vdp, ref, **kw)
    assert len(executed) == 9
    for name in ("D2_dataset.h5", "D1_train.h5", "D1_test.h5"):
        a, b = _h5_contents(out / "data" / name), _h5_contents(ref / "data" / name)
        assert a.keys() == b.keys()
        for key in a:
            va, vb = np.asarray(a[key]), np.asarray(b[key])
            assert va.dtype == vb.dtype and va.shape == vb.shape, (name, key)
            assert va.tobytes() == vb.tobytes(), (name, key)  # bit for bit, NaNs included


# ---------------------------------------------------------------------------- atomic writes, figures
def test_every_file_is_written_atomically_and_the_report_has_figures(vdp, tmp_path, monkeypatch):
    import contextlib

    import anchortools.core.files
    import anchortools.data.jobs
    import anchortools.fmu.export_choice
    import anchortools.io.persistence
    import anchortools.io.reports
    import fmu_models.dataset_writers
    from fmu_models.files import atomic_write

    written = set()

    @contextlib.contextmanager
    def recorded(path, **kw):
        written.add(os.path.realpath(path))
        with atomic_write(path, **kw) as tmp:
            yield tmp

    for mod in (anchortools.core.files, anchortools.io.reports, anchortools.io.persistence,
                fmu_models.dataset_writers, anchortools.data.jobs, anchortools.fmu.export_choice):
        monkeypatch.setattr(mod, "atomic_write", recorded)
    out = tmp_path / "o"
    learn_fmu(vdp, out, bounds={"u": (2.0, 3.0)}, dt=0.1, criterion=SettlingCriterion(t_max=30.0, window=1.0),
              preset=LearnPreset("t", n_equilibria=6, n_train=3, n_test=2, n_steps=40, predictors=FAST),
              progress=False)
    files = {os.path.realpath(p) for p in out.rglob("*") if p.is_file() and p.name != ".generate.lock"}
    assert files and files <= written, sorted(files - written)
    assert not [p for p in out.rglob("*.tmp")]
    report = (out / "report.md").read_text()
    for name in ("figures/error_over_time.png", "figures/rollout_outputs.png"):
        assert f"]({name})" in report
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = json.loads((out / "results.json").read_text())["figures"]["outputs_drawn"]
    assert sorted(drawn) == ["x1", "x2"]


def test_state_error_over_time():
    x = np.zeros((2, 3, 2))
    pred = x + np.array([3.0, 4.0]) * np.array([0.0, 1.0, np.nan])[None, :, None]
    e = report_mod.state_error_over_time(x, pred, std=np.array([1.0, 2.0]), eps=0.0)
    np.testing.assert_allclose(e[:, :2], [[0.0, np.sqrt((9 + 4) / 2)]] * 2)
    assert np.isnan(e[:, 2]).all()


# ---------------------------------------------------------------------------- Model Exchange
@pytest.mark.slow
def test_model_exchange_gives_the_co_simulation_data(vdp, tmp_path):
    """The project's Van der Pol FMU as FMI 3 Model Exchange (RK4 here, 10 steps per 0.02 s)
    and as FMI 2 Co-Simulation (the same RK4 compiled into the FMU).

    Same scheme and step: the data agree up to floating-point evaluation order (C against
    numpy). D2 tightly: the settled states are fixed points of a contracting flow, roundoff does
    not grow there. D1 more loosely (1e-9): along the driven trajectories (partly on Van der
    Pol's limit cycle, where errors are not damped) roundoff differences may grow over the 60
    samples. With 20 RK4 steps the data differ (another integrator) by the RK4 error only.
    Inputs below -1 (outside the limit cycle) so that every settling run ends early."""
    me = cached_fmu("van_der_pol", 3, "me")
    kw = {"bounds": {"u": (-3.0, -1.2)}, "dt": 0.1, "preset": TINY, "criterion": SettlingCriterion(t_max=30.0, window=1.0),
          "predictors": ("equilibrium_prior",), "progress": False}
    runs = {"cs": learn_fmu(vdp, tmp_path / "cs", **kw), "me": learn_fmu(me, tmp_path / "me", **kw),
            "me20": learn_fmu(me, tmp_path / "me20", me_substeps=20, **kw)}
    assert runs["cs"].summary["fmu"]["interface"] == "cs" and runs["me"].summary["fmu"]["interface"] == "me"
    assert "Model Exchange, RK4 with 10 steps" in (tmp_path / "me" / "report.md").read_text()
    data = {k: load_dataset(tmp_path / k / "data") for k in runs}
    cs, me10, me20 = data["cs"], data["me"], data["me20"]
    assert cs.equilibria.n_total == me10.equilibria.n_total == 24
    np.testing.assert_array_equal(cs.equilibria.u, me10.equilibria.u)
    np.testing.assert_allclose(me10.equilibria.x, cs.equilibria.x, rtol=0, atol=1e-12)
    for part in ("train", "test"):
        np.testing.assert_allclose(getattr(me10, part).x, getattr(cs, part).x, rtol=0, atol=1e-9)
        d = np.abs(getattr(me20, part).x - getattr(cs, part).x).max()
        assert 0 < d < 1e-6  # RK4 at h = 2 ms against 1 ms: global error O(h^4)


def test_model_exchange_refusals(tmp_path, capsys):
    me = cached_fmu("van_der_pol", 3, "me")
    with pytest.raises(ValueError, match="has no Co-Simulation interface"):
        learn_mod.describe_fmu(me, bounds={"u": (-1, 1)}, interface="cs")
    with pytest.raises(ValueError, match="me_substeps"):
        learn_mod.describe_fmu(me, bounds={"u": (-1, 1)}, me_substeps=0)
    info = learn_mod.describe_fmu(me, bounds={"u": (-1, 1)})
    assert info.interface == "me" and info.me_substeps == 10
    assert main(["learn", str(me), "--out", str(tmp_path / "o"), "--bounds", "u=-1:1", "--interface", "cs"]) == 2
    assert "has no Co-Simulation interface" in capsys.readouterr().err


# ---------------------------------------------------------------------------- an FMU whose outputs are not its state
_CHAIN = '''
class Chain(Fmi2Slave):
    """Two 1 kg masses: ground-1 spring 4 N/m, 1-2 cubic spring 2 d + 1.5 d^3 N, dampers 1 N s/m;
    force F on mass 2 (RK4, 10 steps per 0.05 s); the outputs are the positions only."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=30.0, step_size=0.05)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.F, self.q1, self.q2, self.v1, self.v2 = 0.0, 0.0, 0.0, 0.0, 0.0
        self.register_variable(BoundedReal("F", -5.0, 5.0, causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("q1", causality=Fmi2Causality.output))
        self.register_variable(Real("q2", causality=Fmi2Causality.output))

    def _rhs(self, q1, q2, v1, v2):
        d = q2 - q1
        s = 2.0 * d + 1.5 * d ** 3
        return v1, v2, -4.0 * q1 + s - v1, -s - v2 + self.F

    def do_step(self, current_time, step_size):
        h = step_size / 10
        y = (self.q1, self.q2, self.v1, self.v2)
        for _ in range(10):
            k1 = self._rhs(*y)
            k2 = self._rhs(*(a + h / 2 * b for a, b in zip(y, k1)))
            k3 = self._rhs(*(a + h / 2 * b for a, b in zip(y, k2)))
            k4 = self._rhs(*(a + h * b for a, b in zip(y, k3)))
            y = tuple(a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4))
        self.q1, self.q2, self.v1, self.v2 = y
        return True
'''


def test_memory_makes_a_positions_only_fmu_learnable(tmp_path):
    """The velocities are hidden: no memoryless map of the positions predicts the chain, a
    delay-embedded one does. The export (chosen by validation rollouts, certified) beats repeating
    the last output one step ahead and predicting zero over 100 steps of fresh inputs."""
    fmu = _pythonfmu(tmp_path, "Chain", _CHAIN)
    grid = CertifiedGrid(presets=("residual", "hybrid"), multistep=((0, None),), alphas=(1e-4,), histories=(0, 3))
    res = learn_fmu(fmu, tmp_path / "out", preset=LearnPreset("c", n_equilibria=16, n_train=6, n_test=3, n_steps=160,
                                                              equilibria_per_task=8, predictors=FAST),
                    export_grid=grid, progress=False)
    best = res.summary["best"]
    assert best["certified"] and best["params"].get("history") == 3
    fresh = best["fresh_inputs"]
    assert fresh["export"]["one_step"] < fresh["export"]["persistence_one_step"] / 10
    assert fresh["export"]["rollout"] < fresh["export"]["zero"] / 2
    assert fresh["export"]["rollout"] < fresh["memoryless"]["rollout"] / 2  # the gain is the memory's
    assert best["casadi"]["n_z"] == 2 * 4 + 1 * 3 and best["casadi"]["max_abs_diff"] < 1e-10
    assert "without memory, h = 0 (" in (tmp_path / "out" / "report.md").read_text()


def test_a_latent_state_makes_a_positions_only_fmu_learnable(tmp_path):
    """The same chain with memoryless and latent-state candidates only: the export is a latent
    anchored predictor (its state [q; s]), certified, saved and exported exactly, and its rollout
    of fresh inputs beats the best memoryless candidate's (measured 0.088 vs 0.136 m; predicting
    zero 0.127; one step ahead its Kalman filter, 0.048, does worse than persistence, 0.020)."""
    fmu = _pythonfmu(tmp_path, "Chain", _CHAIN)
    grid = CertifiedGrid(presets=("hybrid",), multistep=((0, None),), alphas=(1e-4,), histories=(0,),
                         latent_presets=("latent_hybrid",), latent=({"order": 2}, {"order": 4}))
    res = learn_fmu(fmu, tmp_path / "out", preset=LearnPreset("c", n_equilibria=16, n_train=6, n_test=3, n_steps=160,
                                                              equilibria_per_task=8, predictors=FAST),
                    export_grid=grid, progress=False)
    best = res.summary["best"]
    assert best["certified"] and best["preset"] == "latent_hybrid", best["name"]
    assert best["name"] == f"latent_hybrid+n{best['params']['order']}"
    fresh = best["fresh_inputs"]
    assert fresh["export"]["rollout"] < min(fresh["export"]["zero"], fresh["memoryless"]["rollout"] / 1.3)
    assert best["casadi"]["n_z"] == 2 + best["params"]["order"] and best["casadi"]["max_abs_diff"] < 1e-9
    loaded = load_predictor(tmp_path / "out" / best["file"])
    assert type(loaded).__name__ == "LatentAnchoredPredictor"
    assert f"without memory, h = 0 ({best['memoryless_name']})" in (tmp_path / "out" / "report.md").read_text()


# ---------------------------------------------------------------------------- misbehaving FMUs, temporary folders
def _fmu_folders(tmpdir) -> list:
    return sorted(p.name for p in tmpdir.iterdir() if p.name.startswith("anchortools-fmu-"))


def _in_tmpdir(tmpdir, *argv):
    """A subprocess whose temporary directory is ``tmpdir``."""
    env = dict(os.environ, TMPDIR=str(tmpdir), PYTHONPATH=os.pathsep.join([str(p) for p in sys.path if p]))
    return subprocess.run([sys.executable, *map(str, argv)], env=env, capture_output=True, text=True, timeout=120)


def _learn_cli(tmpdir, *args):
    """``anchortools learn`` in a subprocess whose temporary directory is ``tmpdir``."""
    return _in_tmpdir(tmpdir, "-m", "anchortools", "learn", *args)


_TWO_WORKERS = """
import sys
from anchortools.fmu.learn import LearnPreset, SettlingCriterion, learn_fmu
learn_fmu(sys.argv[1], sys.argv[2], bounds={"u": (2.0, 3.0)}, dt=0.1, workers=2, timeout=100,
          criterion=SettlingCriterion(t_max=20.0, window=1.0), predictors=("equilibrium_prior",), progress=False,
          preset=LearnPreset("t", n_equilibria=8, n_train=3, n_test=2, n_steps=30, equilibria_per_task=2))
"""


def test_a_hung_fmu_ends_learn_in_one_line_within_the_limit(tmp_path):
    """doStep sleeps forever: the preflight's call is over --step-timeout, one line, exit 2, no folder left."""
    fmu = strict_fmu(tmp_path / "fmu", 2, "cs", hang="DoStep")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    res = _learn_cli(tmpdir, fmu, "--out", tmp_path / "o", "--step-timeout", "1", "--quiet")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"anchortools learn: error: {fmu.name}: fmi2DoStep did not "
                                                   "return within 1 s (running for "), lines
    assert _fmu_folders(tmpdir) == []


_SLOW_ABOVE = '''
import time


class SlowAbove(Fmi2Slave):
    """y' = u - y; doStep sleeps for ever once u > 0.9 (a hang in some runs only, not in the preflight)."""

    author = "anchortools tests"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y = 0.5, 0.0
        self.register_variable(BoundedReal("u", 0.0, 1.0, causality=Fmi2Causality.input, start=0.5))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        while self.u > 0.9:
            time.sleep(1)
        self.y += step_size * (self.u - self.y)
        return True
'''


def test_a_hung_worker_is_killed_and_no_folder_is_left(tmp_path, vdp):
    """--workers 2: a normal run leaves no extracted folder; a run whose doStep hangs in a worker
    stops in one line naming the FMU and the call, and the killed worker's folder is removed."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    ok = _in_tmpdir(tmpdir, "-c", _TWO_WORKERS, vdp, tmp_path / "vdp")
    assert ok.returncode == 0, ok.stderr
    assert _fmu_folders(tmpdir) == []
    fmu = _pythonfmu(tmp_path, "SlowAbove", _SLOW_ABOVE)
    res = _learn_cli(tmpdir, fmu, "--out", tmp_path / "slow", "--workers", "2", "--step-timeout", "1", "--quiet")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{fmu.name}: fmi2DoStep did not return within 1 s" in lines[0], lines
    assert "the worker process was killed" in lines[0]
    assert _fmu_folders(tmpdir) == []


_NO_STEP = '''
class NoStep(Fmi2Slave):
    """y' = u - y with no DefaultExperiment (pythonfmu's default): the step is --dt."""

    author = "anchortools tests"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y = 0.5, 0.0
        self.register_variable(BoundedReal("u", 0.0, 1.0, causality=Fmi2Causality.input, start=0.5))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y += step_size * (self.u - self.y)
        return True
'''


def test_dt_steps_an_fmu_without_a_default_step_size(tmp_path, capsys):
    fmu = _pythonfmu(tmp_path, "NoStep", _NO_STEP)
    assert main(["learn", str(fmu), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert _error(capsys) == (f"anchortools learn: error: {fmu.name} declares no default step size (DefaultExperiment "
                              "stepSize): give the sample period with --dt, the FMU is then stepped by it")
    info = learn_mod.describe_fmu(fmu, dt=0.05)
    assert (info.fmu_step, info.dt, info.substeps) == (0.05, 0.05, 1)
    res = learn_fmu(fmu, tmp_path / "o", dt=0.05, criterion=SettlingCriterion(t_max=20.0, window=1.0),
                    preset=LearnPreset("t", n_equilibria=6, n_train=3, n_test=2, n_steps=30,
                                       predictors=("equilibrium_prior",)), progress=False)
    d2 = load_dataset(tmp_path / "o" / "data").equilibria
    assert res.summary["fmu"]["dt"] == 0.05 and len(d2) == 6
    np.testing.assert_allclose(d2.x[:, 0], d2.u[:, 0], atol=1e-2)  # y settles at u
