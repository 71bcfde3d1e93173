"""Van der Pol plant: accuracy against an adaptive integrator, RK4 order, input handling,
C code generation, contract and input checks."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_models import VanDerPol, VanDerPolParams
from fmu_models.van_der_pol import MU_TEMPLATE


def vdp_numpy(t, x, mu, b, u):
    return [x[1], mu * (1 - x[0] ** 2) * x[1] - x[0] + b * u]


@pytest.mark.parametrize("mu", [0.0, 0.72, 2.0])
def test_matches_adaptive_integrator(mu):
    plant = VanDerPol(VanDerPolParams(mu=mu), dt=0.02, n_substeps=10)
    T = 451  # 9 s
    x0 = np.array([1.5, -1.0])
    x = plant.simulate(n_steps=T, x0=x0).x
    sol = solve_ivp(vdp_numpy, (0, (T - 1) * plant.dt), x0, args=(mu, 1.0, 0.0), method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=np.arange(T) * plant.dt)
    assert np.abs(sol.y.T - x).max() < 1e-8


def test_input_enters_velocity_equation_with_zero_order_hold():
    rng = np.random.default_rng(2)
    u = rng.uniform(-1, 1, (101, 1))
    plant = VanDerPol(VanDerPolParams(mu=0.5, input_gain=2.0), dt=0.02, n_substeps=10)
    x = plant.simulate(u, [0.5, 0.5]).x
    xk, ref = np.array([0.5, 0.5]), [np.array([0.5, 0.5])]
    for k in range(100):
        xk = solve_ivp(vdp_numpy, (0, 0.02), xk, args=(0.5, 2.0, u[k, 0]), method="DOP853",
                       rtol=1e-12, atol=1e-12).y[:, -1]
        ref.append(xk)
    assert np.abs(np.array(ref) - x).max() < 1e-9
    # input_gain = 0 makes the input a dummy (the benchmark's u = 1 convention)
    dummy = VanDerPol(VanDerPolParams(mu=0.5, input_gain=0.0))
    np.testing.assert_array_equal(dummy.simulate(np.ones((50, 1)), [1, 0]).x,
                                  dummy.simulate(np.zeros((50, 1)), [1, 0]).x)


def test_rk4_global_order_four():
    params = VanDerPolParams(mu=1.0)
    x0 = [2.0, 0.0]
    ref = VanDerPol(params, dt=0.2, n_substeps=512).simulate(n_steps=21, x0=x0).x
    errs = np.array([np.abs(VanDerPol(params, dt=0.2, n_substeps=n).simulate(n_steps=21, x0=x0).x - ref).max()
                     for n in (4, 8, 16)])
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > 3.7) & (orders < 4.3)), (errs, orders)


def test_metadata_and_contract():
    plant = VanDerPol(VanDerPolParams(mu=MU_TEMPLATE))
    assert plant.param_names == ("mu", "input_gain")
    np.testing.assert_array_equal(plant.param_vector(), [MU_TEMPLATE, 1.0])
    assert plant.state_layout().state_names == ("x1", "x2")
    assert (plant.n_x, plant.n_u, plant.dt) == (2, 1, 0.02)
    step = plant.step_function()
    s1, x1, r = step([1.0, 2.0], [0.0], plant.param_vector())
    assert float(r) == 0.0 and np.array_equal(np.asarray(s1), np.asarray(x1))
    res = plant.simulate(n_steps=3, x0=[1.0, 2.0])
    np.testing.assert_allclose(res.x[1], np.asarray(x1).ravel(), atol=1e-15)
    np.testing.assert_array_equal(res.u, np.zeros((3, 1)))
    np.testing.assert_allclose(plant.rhs([[2.0, 1.0]]), [[1.0, MU_TEMPLATE * (1 - 4) - 2.0]])


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
def test_codegen_compiled_matches_vm(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plant = VanDerPol(VanDerPolParams(mu=0.3))
    p = plant.param_vector()
    rng = np.random.default_rng(0)
    for fun in (plant.rhs_function(), plant.step_function()):
        src = fun.generate(f"{fun.name()}.c")
        so = tmp_path / f"{fun.name()}.so"
        subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-o", str(so), str(tmp_path / src), "-lm"],
                       check=True)
        ext = ca.external(fun.name(), str(so))
        for _ in range(20):
            x, u = rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 1)
            for a, b in zip(fun.call([x, u, p]), ext.call([x, u, p])):
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-12)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="mu must be >= 0"):
        VanDerPolParams(mu=-0.1)
    with pytest.raises(ValueError, match="input_gain must be finite"):
        VanDerPolParams(input_gain=np.inf)
    plant = VanDerPol()
    with pytest.raises(ValueError, match="u_seq or n_steps"):
        plant.simulate()
    with pytest.raises(ValueError, match="u_seq must have shape"):
        plant.simulate(np.zeros((5, 3)))
    res = plant.simulate(n_steps=60, x0=[1e3, 1e3])  # blows up: NaN from the first non-finite sample
    assert res.converged[0] and not res.ok
    first_bad = int(np.argmin(res.converged))
    assert np.isnan(res.x[first_bad:]).all() and np.isfinite(res.x[:first_bad]).all()


def test_one_step_is_vectorised_simulate_step():
    plant = VanDerPol(VanDerPolParams(mu=0.4, input_gain=1.5))
    rng = np.random.default_rng(4)
    x, u = rng.uniform(-2, 2, (6, 2)), rng.uniform(-1, 1, (6, 1))
    nxt = plant.one_step(x, u)
    assert nxt.shape == (6, 2)
    for i in range(6):
        np.testing.assert_allclose(nxt[i], plant.simulate(np.vstack([u[i], u[i]]), x[i]).x[1], atol=1e-15)
    with pytest.raises(ValueError, match="one_step"):
        plant.one_step(x, u[:3])


def test_equilibrium():
    plant = VanDerPol(VanDerPolParams(mu=0.5, input_gain=2.0))
    eq = plant.equilibrium([0.3])
    np.testing.assert_allclose(eq.x, [0.6, 0.0])
    assert eq.converged and eq.residual < 1e-15 and not eq.info["stable"]
    assert not VanDerPol().equilibrium([0.0]).info["stable"]  # the unforced origin: inside the limit cycle


@pytest.mark.parametrize("u,stable", [(0.9, False), (-0.9, False), (1.2, True), (-1.5, True), (3.0, True)])
def test_equilibrium_stability_switches_at_unit_forcing(u, stable):
    """Trace mu (1 - (b u)^2), determinant 1: stable exactly for |b u| > 1 (b = 1, mu = 1); a
    simulation from (1, 0) ends at the fixed point when stable and keeps oscillating otherwise."""
    plant = VanDerPol()
    assert plant.equilibrium([u]).info["stable"] is stable
    x = plant.simulate(np.full((3000, 1), u), np.array([1.0, 0.0])).x
    swing = np.ptp(x[-500:, 0])
    assert (swing < 1e-3) if stable else (swing > 1.0), swing
    with pytest.raises(ValueError, match="one finite number"):
        plant.equilibrium([np.nan])
