"""export.to_fmu: a linear plant's HYBRID predictor (with memory) as an FMI 2/3 Co-Simulation FMU
equals ``predictor.rollout`` to 1e-12 in FMPy and libcosim, passes both validators, and keeps
its internal state through FMU states; ``anchortools fmu export`` builds it from a saved file."""

import subprocess
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import fmpy
import fmpy.fmi1
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from anchortools import Equilibria, Trajectories, make_predictor, save_predictor
from anchortools.models.baselines import DMDc, N4SID
from conftest import LinearPlant
from export.fmu_export import to_fmu
from fmu_models.packaging.importers import libcosim_available, run_libcosim
from fmu_testing import input_signal, open_instance

TOL = 1e-12  # the goal: the FMU equals predictor.rollout to round-off
Y0 = np.array([0.1, 0.2, -0.3])
OUT = ["y[1]", "y[2]", "y[3]"]


@pytest.fixture(scope="module")
def predictor():
    plant = LinearPlant.random(3, 2, seed=1, radius=0.8)
    rng = np.random.default_rng(7)
    u_eq = rng.uniform(-1, 1, size=(50, 2))
    u = rng.uniform(-1, 1, size=(4, 40, 2))
    train = Trajectories(plant.simulate(rng.normal(size=(4, 3)), u[:, :-1]), u, dt=0.1)
    return make_predictor("hybrid", history=2).fit(equilibria=Equilibria(u_eq, u_eq @ plant.M.T), trajectories=train)


@pytest.fixture(scope="module")
def fmus(predictor, tmp_path_factory):
    d = tmp_path_factory.mktemp("surrogate_fmus")
    return {v: to_fmu(predictor, d, fmi_version=v, name="hybrid_linear", input_bounds=(-2, 2), y_start=Y0) for v in (2, 3)}


def _inputs(T=30):
    return np.random.default_rng(3).uniform(-1, 1, (T, 2))


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_run_equals_the_rollout(predictor, fmus, version):
    U = _inputs()
    t = np.arange(len(U)) * 0.1
    res = fmpy.simulate_fmu(str(fmus[version]), stop_time=t[-1], output_interval=0.1,
                            input=input_signal(["u[1]", "u[2]"], t, U), output=OUT)
    Y = np.column_stack([res[n] for n in OUT])
    assert np.abs(Y - predictor.rollout(Y0[None], U[None, :-1])[0]).max() <= TOL


@pytest.mark.skipif(not libcosim_available(), reason="libcosimpy not installed")
def test_libcosim_run_equals_the_rollout(predictor, fmus):
    U = _inputs()
    _, Y = run_libcosim(fmus[2], 0.1, len(U), OUT, inputs={"u[1]": U[:, 0], "u[2]": U[:, 1]})
    assert np.abs(Y - predictor.rollout(Y0[None], U[None])[0, 1:]).max() <= TOL


@pytest.fixture(scope="module")
def linear_data():
    plant = LinearPlant.random(3, 2, seed=1, radius=0.8)
    rng = np.random.default_rng(7)
    u_eq = rng.uniform(-1, 1, size=(50, 2))
    u = rng.uniform(-1, 1, size=(6, 60, 2))
    return Equilibria(u_eq, u_eq @ plant.M.T), Trajectories(plant.simulate(rng.normal(size=(6, 3)), u[:, :-1]), u,
                                                            dt=0.1)


#: Other models with the CasADi state-space form: an embedded baseline, latent-state models.
OTHER_MODELS = {
    "dmdc_h2": lambda eq, train: DMDc(history=2).fit(train),
    "n4sid": lambda eq, train: N4SID(order=3).fit(train),
    "latent_hybrid": lambda eq, train: make_predictor("latent_hybrid", order=2).fit(train, eq),
    "residual_direct": lambda eq, train: make_predictor("residual", residual__form="direct").fit(train),
}


@pytest.mark.parametrize("name", sorted(OTHER_MODELS))
def test_other_models_with_a_casadi_form_export_exactly(name, linear_data, tmp_path):
    """Whatever the internal state (a delay embedding, N4SID's or the latent anchored model's
    latent state started from the output, none), the FMU's outputs are ``rollout``'s."""
    model = OTHER_MODELS[name](*linear_data)
    fmu = to_fmu(model, tmp_path, fmi_version=2, name=name, input_bounds=(-2, 2), y_start=Y0)
    assert validate_fmu(str(fmu)) == []
    U = _inputs()
    t = np.arange(len(U)) * 0.1
    res = fmpy.simulate_fmu(str(fmu), stop_time=t[-1], output_interval=0.1,
                            input=input_signal(["u[1]", "u[2]"], t, U), output=OUT)
    Y = np.column_stack([res[n] for n in OUT])
    ref = model.rollout(Y0[None], U[None, :-1])[0]
    assert np.abs(Y - ref).max() <= TOL * max(1.0, np.abs(ref).max())


@pytest.mark.parametrize("version", [2, 3])
def test_validators_accept_without_warning(fmus, version):
    assert validate_fmu(str(fmus[version])) == []
    exe = Path(sys.executable).parent / "fmutool"
    if not exe.exists():
        pytest.skip("fmu-manipulation-toolbox not installed")
    out = subprocess.run([str(exe), "-input", str(fmus[version]), "-check"], capture_output=True, text=True, timeout=120)
    text = out.stdout + out.stderr
    assert f"No semantic error against the FMI-{version} standard" in text, text
    assert {line.split("|")[0].strip() for line in text.splitlines() if line.strip()} == {"INFO"}, text


def test_start_output_parameters_fmu_state_and_step_size(predictor, fmus):
    md = fmpy.read_model_description(str(fmus[2]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "parameter"] == [f"start.{n}" for n in OUT]
    assert {(v.name, v.min, v.max) for v in md.modelVariables if v.causality == "input"} == {
        ("u[1]", "-2.0", "2.0"), ("u[2]", "-2.0", "2.0")}
    log = []
    fmu = open_instance(fmus[2], log)
    y0 = np.array([1.0, -1.0, 0.5])
    fmu.setupExperiment(startTime=0.0)
    fmu.setReal([vr[f"start.{n}"] for n in OUT], list(y0))
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    out = [vr[n] for n in OUT]
    assert np.array_equal(fmu.getReal(out), y0)
    U = _inputs(12)

    def run(k0, k1):
        for k in range(k0, k1):
            fmu.setReal([vr["u[1]"], vr["u[2]"]], list(U[k]))
            fmu.doStep(k * 0.1, 0.1)
        return np.array(fmu.getReal(out))

    run(0, 4)
    blob = fmu.serializeFMUstate(fmu.getFMUstate())
    first = run(4, 8)
    fmu.setFMUstate(fmu.deSerializeFMUstate(blob))
    assert np.array_equal(run(4, 8), first)  # the history inside z was restored too
    assert np.abs(first - predictor.rollout(y0[None], U[None, :8])[0, 8]).max() <= TOL
    with pytest.raises(fmpy.fmi1.FMICallException, match="status 3"):  # not a multiple of dt = 0.1 s: refused
        fmu.doStep(0.8, 0.15)
    assert any("not a multiple of the sample period" in m for _, _, m in log)
    fmu.freeInstance()


def test_bad_arguments_are_one_line_errors(predictor, tmp_path):
    with pytest.raises(ValueError, match="input_names: 1 entries, the predictor has 2"):
        to_fmu(predictor, tmp_path, input_names=["a"])
    with pytest.raises(ValueError, match="not a C identifier"):
        to_fmu(predictor, tmp_path, name="my surrogate")
    with pytest.raises(ValueError, match="CasadiForm"):
        to_fmu(object(), tmp_path)


EP = EntryPoint(name="export", value="export.fmu_export:run_cli", group="anchortools.fmu_actions")


def test_cli_fmu_export(predictor, tmp_path, monkeypatch, capsys):
    import importlib.metadata

    import anchortools.cli as cli
    from anchortools.cli.fmu import ACTION_GROUP

    real = importlib.metadata.entry_points
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda **kw: [EP] if kw.get("group") == ACTION_GROUP else real(**kw))
    save_predictor(predictor, tmp_path / "model.npz")
    assert cli.main(["fmu", "export", str(tmp_path / "model.npz"), "--out", str(tmp_path / "out"), "--fmi", "3",
                     "--inputs", "a,b", "--bounds=-1:1,-3:3"]) == 0
    path = Path(capsys.readouterr().out.strip())
    md = fmpy.read_model_description(str(path))
    assert [(v.name, v.max) for v in md.modelVariables if v.causality == "input"] == [("a", "1.0"), ("b", "3.0")]
    assert cli.main(["fmu", "export", str(tmp_path / "model.npz"), "--out", str(tmp_path), "--bounds", "1:0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("anchortools fmu export: error:") and "--bounds" in err and "\n" not in err


def test_start_output_from_the_plant_fmu(tmp_path):
    """y_start='like': the start parameters are the plant FMU's outputs after its initialisation
    (Van der Pol starts at its default_x0 = (1, 0); a set start state moves them)."""
    from fmu_testing import cached_fmu

    vdp = cached_fmu("van_der_pol", 2, "cs")
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.5, 0.5, (3, 30, 1))
    x = rng.normal(size=(3, 30, 2))
    p = make_predictor("hybrid").fit(Trajectories(x, u, dt=0.02), Equilibria(np.zeros((4, 1)), np.zeros((4, 2))))
    fmu = to_fmu(p, tmp_path, name="vdp_surrogate", like=vdp, y_start="like", output_names=["x1", "x2"])
    md = fmpy.read_model_description(str(fmu))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name.startswith("start.")}
    assert starts == {"start.x1": 1.0, "start.x2": 0.0}
    with pytest.raises(ValueError, match="y_start must be numbers, or 'like' with a plant FMU given as like="):
        to_fmu(p, tmp_path, y_start="like")
    with pytest.raises(ValueError, match=r"y_start='like': .* has no outputs \['y\[1\]', 'y\[2\]'\]"):
        to_fmu(p, tmp_path, like=vdp, y_start="like", output_names=["y[1]", "y[2]"])
