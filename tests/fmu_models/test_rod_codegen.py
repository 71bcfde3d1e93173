"""The step Function contract, compiled vs CasADi-evaluated agreement, the compile cache,
and re-creation in worker processes."""

import os
import pickle
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from fmu_models import ContinuumArm, ContinuumArmParams, Plant
from fmu_models import compile_cache
from fmu_models.rod import compiled as cmod


@pytest.fixture(scope="module")
def arm():
    return ContinuumArm()


def _inputs(T):
    t = np.arange(T) * 0.03
    return 0.02 * np.stack([np.sin(2 * np.pi * 1.1 * t), np.sin(2 * np.pi * 0.6 * t + 1), np.sin(2 * np.pi * 1.7 * t + 2)], 1)


def test_contract(arm):
    assert isinstance(arm, Plant)
    assert (arm.name, arm.n_x, arm.n_u, arm.dt) == ("continuum_arm", 144, 3, 0.03)
    lay = arm.state_layout()
    assert lay.n_x == 144 and lay.n_points == 6 and lay.arc_length[-1] == pytest.approx(arm.params.length)
    assert len(arm.param_names) == arm.param_vector().size == 31
    p = arm.param_vector()
    assert p[arm.param_names.index("youngs_modulus")] == 54e9
    assert p[arm.param_names.index("dt")] == 0.03
    f = arm.step_function()
    assert isinstance(f, ca.Function)
    assert f.name_in() == ["sim_state", "u", "params"]
    assert f.name_out() == ["sim_state_next", "x", "residual_norm"]
    assert f.size1_in(0) == arm.n_sim_state and f.size1_out(1) == 144


def test_compiled_and_casadi_steps_agree(arm):
    assert arm.is_compiled
    vm, cc = arm.step_function(compiled=False), arm.step_function(compiled=True)
    assert cc.class_name() == "External" and vm.class_name() != "External"
    assert cc.name_out() == vm.name_out() == ["sim_state_next", "x", "residual_norm"]
    p = arm.param_vector()
    U = _inputs(15)
    S_vm = S_cc = arm.equilibrium(U[0], keep_state=True).info["sim_state"]
    for k in range(14):
        S_vm, x_vm, r_vm = (np.asarray(o).ravel() for o in vm(S_vm, U[k], p))
        S_cc, x_cc, r_cc = (np.asarray(o).ravel() for o in cc(S_cc, U[k], p))
        assert r_vm[0] <= arm.params.tol and r_cc[0] <= arm.params.tol
        np.testing.assert_allclose(x_cc, x_vm, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(S_cc, S_vm, rtol=1e-9, atol=1e-10)
    # and simulate() (compiled hot loop) gives the same samples
    res = arm.simulate(U)
    np.testing.assert_allclose(res.x[-1], x_vm, rtol=1e-10, atol=1e-12)


def test_uncompiled_arm_gives_the_same_results(arm):
    slow = ContinuumArm(compile=False)
    assert not slow.is_compiled
    u = [0.02, -0.005, 0.01]
    np.testing.assert_allclose(slow.equilibrium(u).x, arm.equilibrium(u).x, rtol=1e-10, atol=1e-12)
    U = _inputs(6)
    a, b = slow.simulate(U), arm.simulate(U)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-12)


def test_nan_state_reports_infinite_residual(arm):
    # fast-Newton-style solvers can return NaN "successfully": the step must say so
    ng = arm._model.n_g
    S = arm.equilibrium([0.0, 0.0, 0.0], keep_state=True).info["sim_state"].copy()
    S[ng + ng * ng + 5] = np.nan  # a NaN in the BDF-alpha history
    for f in (arm.step_function(), arm.step_function(compiled=True)):
        r = float(np.asarray(f(S, [0.0, 0.0, 0.0], arm.param_vector())[2]).item())
        assert r == np.inf


def test_stored_jacobian_is_only_a_warm_start(arm):
    ng = arm._model.n_g
    S = arm.equilibrium([0.0, 0.0, 0.0], keep_state=True).info["sim_state"]
    f = arm.step_function(compiled=True)
    u, p = [0.004, -0.002, 0.0], arm.param_vector()
    ref = [np.asarray(o).ravel() for o in f(S, u, p)]
    for junk in (np.nan, 0.0, 1e3):
        S2 = S.copy()
        S2[ng : ng + ng * ng] = junk  # no, zero or a wrong Jacobian: the solver refreshes it
        out = [np.asarray(o).ravel() for o in f(S2, u, p)]
        assert out[2][0] <= arm.params.tol
        np.testing.assert_allclose(out[1], ref[1], rtol=1e-7, atol=1e-9)


def test_step_function_generates_self_contained_c(tmp_path, arm):
    f = arm.step_function()
    cg = ca.CodeGenerator("rod_step_cg.c")
    cg.add(f)
    cg.generate(str(tmp_path) + os.sep)
    src = (tmp_path / "rod_step_cg.c").read_text()
    assert "#error" not in src and "callback" not in src.lower()


def test_compile_cache_builds_once_and_atomically(tmp_path, monkeypatch):
    monkeypatch.setenv("ANCHORTOOLS_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    f = ca.Function("cache_probe", [x], [ca.sin(x) * 3])
    (g,), ok = cmod.compiled("probe", [f])
    assert ok and float(g([1.0, 2.0])[0]) == pytest.approx(3 * np.sin(1.0))
    libs = list((tmp_path / "casadi").glob("probe_*.so"))
    assert len(libs) == 1 and not list((tmp_path / "casadi").glob(".build_*"))
    mtime = libs[0].stat().st_mtime_ns
    cmod.compiled("probe", [f])
    assert libs[0].stat().st_mtime_ns == mtime  # reused, not rebuilt
    f2 = ca.Function("cache_probe", [x], [ca.cos(x)])
    cmod.compiled("probe", [f2])
    assert len(list((tmp_path / "casadi").glob("probe_*.so"))) == 2  # new source, new key


def test_concurrent_processes_share_one_build(tmp_path):
    code = (
        "import casadi as ca, sys;"
        "from fmu_models.rod import compiled as c;"
        "x = ca.SX.sym('x');"
        "(g,), ok = c.compiled('race', [ca.Function('race_probe', [x], [x * x + 1])]);"
        "sys.stdout.write(str(ok) + ' ' + str(float(g(3.0))))"
    )
    env = dict(os.environ, ANCHORTOOLS_CACHE=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE) for _ in range(3)]
    outs = [p.communicate()[0].decode() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert outs == ["True 10.0"] * 3
    assert len(list((tmp_path / "casadi").glob("race_*.so"))) == 1
    assert not list((tmp_path / "casadi").glob(".build_*"))  # no temporary files left


def test_no_compiler_falls_back_to_casadi(tmp_path, monkeypatch):
    monkeypatch.setenv("ANCHORTOOLS_CACHE", str(tmp_path))
    monkeypatch.setattr(compile_cache, "find_compiler", lambda: None)
    x = ca.SX.sym("x")
    f = ca.Function("nocc_probe", [x], [2 * x])
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        (g,), ok = cmod.compiled("nocc", [f])
    assert not ok and g is f


def test_pickle_and_worker_process_recreation(arm):
    clone = pickle.loads(pickle.dumps(arm))
    assert clone.params == arm.params
    u = [0.01, 0.02, -0.01]
    np.testing.assert_array_equal(clone.equilibrium(u).x, arm.equilibrium(u).x)
    pickle.loads(pickle.dumps(arm.params))  # the dataclass itself pickles
    code = (
        "import numpy as np, pickle, sys;"
        "from fmu_models import ContinuumArm;"
        "arm = pickle.loads(sys.stdin.buffer.read());"
        "eq = arm.equilibrium([0.01, 0.02, -0.01]);"
        "sys.stdout.write(repr(float(eq.x[-24])) + ' ' + str(arm.is_compiled))"
    )
    out = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(arm), capture_output=True, check=True)
    val, comp = out.stdout.decode().split()
    assert float(val) == arm.equilibrium(u).x[-24] and comp == "True"
