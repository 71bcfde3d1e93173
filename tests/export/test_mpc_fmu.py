"""export.mpc_fmu: the condensed QP MPC as a controller FMU (CasADi's generated C of the QP and of
DAQP, linked statically). Its plans equal MPController's, replayed on the same measurements, to
round-off in FMPy (FMI 2 and 3); the FMU validates, carries DAQP's licence and needs no Python;
what it cannot carry (estimators, targets, rate bounds, other QP plugins, a model without the
applied input in its state) is refused in one line."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from export import ControllerConfig, DisturbanceEstimator, MPController, QPSolverConfig, TrackingWeights
from export.mpc_fmu import DelayedLinearModel, QPControllerStep, controller_fmu
from fmu_testing import open_instance

N = 6
#: A lightly damped oscillator sampled at 0.1 s (x = position, velocity), one input.
A = np.array([[0.995, 0.0998], [-0.0998, 0.985]])
B = np.array([[0.005], [0.0998]])
TOL = 1e-12  # plans to round-off (the FMU's gradient is the controller's, re-associated)


def _controller(**config):
    cfg = dict(horizon=N, method="qp", estimator=DisturbanceEstimator(model=None),
               weights=TrackingWeights(q=1.0, r=1e-2, s=1e-2, y_scale=(1.0, 1.0), u_scale=(1.0,)))
    cfg.update(config)
    return MPController(DelayedLinearModel(A, B, 0.1), [0, 1], -0.5, 0.5, ControllerConfig(**cfg))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("mpc_fmus")
    return {v: controller_fmu(_controller(), d, [0.3, 0.0], input_names=["x", "v"], input_units=["m", "m/s"],
                              plant_inputs=["F"], output_units=["N"], name="mpc_osc", fmi_version=v) for v in (2, 3)}


def _run_fmu(fmu, Y):
    """Step the FMU with the measurements Y (T, 2); the outputs (T, N) after each step."""
    inst = open_instance(fmu)
    md_vrs = {v.name: v.valueReference for v in fmpy.read_model_description(str(fmu)).modelVariables}
    vr_in = [md_vrs["x"], md_vrs["v"]]
    vr_out = [md_vrs["F"]] + [md_vrs[f"plan[{k}].F"] for k in range(1, N)]
    v3 = hasattr(inst, "setFloat64")
    set_, get = (inst.setFloat64, inst.getFloat64) if v3 else (inst.setReal, inst.getReal)
    try:
        if v3:
            inst.enterInitializationMode(startTime=0.0)
        else:
            inst.setupExperiment(startTime=0.0)
            inst.enterInitializationMode()
        inst.exitInitializationMode()
        out = []
        for k, y in enumerate(Y):
            set_(vr_in, list(y))
            inst.doStep(k * 0.1, 0.1)
            out.append(get(vr_out))
        inst.terminate()
    finally:
        inst.freeInstance()
    return np.array(out)


def _replay(ctl, Y, reference):
    """The Python controller on the same measurements: xi_k = [y_k; the input it returned last]."""
    ctl.reset(u_prev=np.zeros(1))
    u, plans = np.zeros(1), []
    for y in Y:
        res = ctl.solve(np.concatenate([y, u]), reference)
        plans.append(res.plan.ravel())
        u = res.u
    return np.array(plans)


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_plans_equal_the_python_mpc(fmus, version):
    rng = np.random.default_rng(5)
    Y = np.cumsum(rng.normal(0, 0.3, (40, 2)), axis=0)  # measurements that keep the box active
    got = _run_fmu(fmus[version], Y)
    want = _replay(_controller(), Y, [0.3, 0.0])
    assert np.abs(got - want).max() <= TOL
    assert np.sum(np.abs(want[:, 0]) >= 0.5 - 1e-12) >= 5  # the bounds were active (a QP, not a gain)
    assert np.abs(got).max() <= 0.5


def test_fmu_is_valid_self_contained_and_carries_the_daqp_licence(fmus):
    for v, fmu in fmus.items():
        assert validate_fmu(str(fmu)) == []
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            assert "documentation/licenses/daqp-external-LICENSE" in names
            assert "MIT License" in z.read("documentation/licenses/daqp-external-LICENSE").decode()
            binary = [n for n in names if n.startswith("binaries/") and n.endswith(".so")]
            assert len(binary) == 1
            so = Path(fmus[v]).parent / f"check_{v}.so"
            so.write_bytes(z.read(binary[0]))
        nm = shutil.which("nm")
        if nm is None:
            continue
        undefined = subprocess.run([nm, "-D", "--undefined-only", str(so)], capture_output=True, text=True).stdout
        assert "daqp" not in undefined and "casadi" not in undefined and "python" not in undefined.lower()
        exported = subprocess.run([nm, "-D", "--defined-only", str(so)], capture_output=True, text=True).stdout
        assert "daqp_" not in exported  # the static library's symbols stay local


def test_fmutool_check_has_no_warning(fmus):
    exe = shutil.which("fmutool") or str(Path(sys.executable).parent / "fmutool")
    if not Path(exe).exists():
        pytest.skip("fmu-manipulation-toolbox not installed")
    for v, fmu in fmus.items():
        out = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)
        text = out.stdout + out.stderr
        assert f"No semantic error against the FMI-{v} standard" in text, text
        assert {line.split("|")[0].strip() for line in text.splitlines() if line.strip()} == {"INFO"}, text


@pytest.mark.parametrize("config,message", [
    ({"estimator": DisturbanceEstimator(model="state")}, "cannot carry the 'state' disturbance estimator"),
    ({"qp": QPSolverConfig("osqp")}, "QP plugin 'osqp' (only 'daqp')"),
    ({"du_max": 0.1}, "cannot carry rate bounds"),
    ({"method": "ipopt"}, "method 'ipopt'"),
])
def test_what_the_fmu_cannot_carry_is_refused(config, message):
    with pytest.raises(ValueError, match="QPControllerStep: the controller FMU") as err:
        QPControllerStep(_controller(**config), [0.0, 0.0])
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_model_without_the_applied_input_is_refused():
    class Plain(DelayedLinearModel):  # x+ = A x + B v: the state does not hold the input being applied
        def __init__(self):
            super().__init__(A, B, 0.1)
            self.A, self.B, self.n_x_, self.n_z_ = A, B, 2, 2

    ctl = MPController(Plain(), [0, 1], -0.5, 0.5, ControllerConfig(horizon=N, method="qp",
                                                                   estimator=DisturbanceEstimator(model=None)))
    with pytest.raises(ValueError, match=r"must end in the input being applied \(state \[y; u_applied\]"):
        QPControllerStep(ctl, [0.0, 0.0])
    with pytest.raises(ValueError, match="need a finite square A"):
        DelayedLinearModel(np.ones((2, 3)), B, 0.1)
