"""Pendulum-cart plant: reduced 2-state model vs an independently derived 4-state Lagrangian model,
energy conservation, RK4 order, C code generation, contract and input checks."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_models import PendulumCart, PendulumCartParams
from fmu_models.ode import rk4_step
from fmu_models.pendulum_cart import TEMPLATE_PARAMS, TRUE_PARAMS


def full_lagrangian_rhs(params: PendulumCartParams) -> ca.Function:
    """Four-state model [s, phi, sdot, phidot] built symbolically from the Lagrangian.

    Generalised coordinates q = (s, phi): cart position and pendulum angle (0 = hanging down).
    Bob at (s + l sin phi, -l cos phi). T = 1/2 M sdot^2 + 1/2 m |bob velocity|^2, V = -m g l cos phi.
    Euler-Lagrange: M(q) qddot = Q - (d/dq (dL/dqdot)) qdot + dL/dq with the mass matrix
    M(q) = d^2 T / dqdot^2 and generalised forces Q = (u, -c phidot). Nothing of the reduced
    formula is used here; CasADi differentiates L and the 2x2 system is solved numerically.
    """
    m, M, c, l, g = params.m, params.M, params.c, params.l, params.g
    q = ca.SX.sym("q", 2)
    qd = ca.SX.sym("qd", 2)
    u = ca.SX.sym("u", 1)
    s, phi = q[0], q[1]
    bob_v = ca.jacobian(ca.vertcat(s + l * ca.sin(phi), -l * ca.cos(phi)), q) @ qd
    T = 0.5 * M * qd[0] ** 2 + 0.5 * m * ca.dot(bob_v, bob_v)
    V = -m * g * l * ca.cos(phi)
    L = T - V
    dL_dqd = ca.gradient(L, qd)
    mass = ca.jacobian(dL_dqd, qd)
    Q = ca.vertcat(u[0], -c * qd[1])
    qdd = ca.solve(mass, Q - ca.jacobian(dL_dqd, q) @ qd + ca.gradient(L, q))
    x = ca.vertcat(q, qd)
    return ca.Function("full", [x, u, ca.SX.sym("p", 0)], [ca.vertcat(qd, qdd)])


def ramp_force(T, dt, amp, seed, every=2.0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    tw = np.arange(0.0, t[-1] + every, every)
    return np.interp(t, tw, rng.uniform(-amp, amp, tw.size))[:, None]


@pytest.mark.parametrize("params", [TRUE_PARAMS, TEMPLATE_PARAMS], ids=["true", "template"])
def test_reduced_matches_full_lagrangian_model(params):
    plant = PendulumCart(params, dt=0.02, n_substeps=10)
    T = 501  # 10 s
    u = ramp_force(T, plant.dt, 10.0, seed=3)
    x0 = np.array([-1.2, 0.5])
    reduced = plant.simulate(u, x0).x

    # (a) the same RK4 scheme on the 4-state model: s and sdot never enter the (phi, phidot)
    # stages, so both must agree to rounding error if the reduced formula is right.
    full = full_lagrangian_rhs(params)
    xs = ca.SX.sym("x", 4)
    us = ca.SX.sym("u", 1)
    step4 = ca.Function("s4", [xs, us], [rk4_step(full, xs, us, ca.DM(0, 1), plant.dt, 10)])
    X = np.zeros((T, 4))
    X[0] = [0.3, x0[0], -0.7, x0[1]]
    for k in range(T - 1):
        X[k + 1] = np.asarray(step4(X[k], u[k])).ravel()
    err_same_scheme = np.abs(X[:, [1, 3]] - reduced).max()
    assert err_same_scheme < 1e-10, err_same_scheme

    # (b) an independent adaptive integrator (DOP853, rtol 1e-12) on the 4-state model, piecewise
    # over each hold interval: checks the plant's RK4 discretisation as well.
    f4 = lambda t, x, uk: np.asarray(full(x, uk, ca.DM(0, 1))).ravel()  # noqa: E731
    xk = X[0].copy()
    ref = [xk[[1, 3]]]
    for k in range(T - 1):
        sol = solve_ivp(f4, (0, plant.dt), xk, args=(u[k, 0],), method="DOP853", rtol=1e-12, atol=1e-12)
        xk = sol.y[:, -1]
        ref.append(xk[[1, 3]])
    err_ref = np.abs(np.array(ref) - reduced).max()
    assert err_ref < 1e-8, err_ref


def _energy_drift(n_substeps, seconds=20.0):
    params = PendulumCartParams(m=1.0, M=1.0, c=0.0, l=1.0, g=9.81)
    plant = PendulumCart(params, dt=0.02, n_substeps=n_substeps)
    T = int(round(seconds / plant.dt)) + 1
    x = plant.simulate(np.zeros((T, 1)), [2.0, 0.0]).x  # large swing, +-115 degrees
    E = plant.energy(x)
    return np.abs(E - E[0]).max() / abs(E[0])


def test_energy_conserved_without_force_or_damping():
    # RK4 is not symplectic, so the energy E (see PendulumCart.energy) drifts. The global-error
    # bound gives |dE| <= C t h^4; for oscillations the leading error of RK4 is in the phase and
    # the amplitude error is one order higher (|R(i w h)|^2 = 1 - (w h)^6 / 72 for a linear
    # oscillator), so halving h divides the drift by 16 to 32. Measured over 20 s of +-115 degree
    # swings: relative drift 2.7e-7 at h = 5 ms (4 sub-steps), 9.4e-9 at h = 2.5 ms (8), ratio 28.
    # Bounds: 1e-6, 3e-8 and a ratio in [16, 40] (i.e. at least fourth order, at most ~fifth).
    d4, d8 = _energy_drift(4), _energy_drift(8)
    assert d4 < 1e-6, d4
    assert d8 < 3e-8, d8
    assert 16 < d4 / d8 < 40, d4 / d8
    # the default plant (10 sub-steps of 2 ms) conserves energy to better than 1e-8 over 20 s
    assert _energy_drift(10) < 1e-8


def test_rk4_global_order_four():
    plant_ref = PendulumCart.true(dt=0.1, n_substeps=256)
    u = ramp_force(31, 0.1, 5.0, seed=1)
    x0 = [-1.0, 0.0]
    ref = plant_ref.simulate(u, x0).x
    errs = [np.abs(PendulumCart.true(dt=0.1, n_substeps=n).simulate(u, x0).x - ref).max() for n in (4, 8, 16)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.7) & (orders < 4.3)), (errs, orders)


def test_zero_order_hold_and_step_contract():
    plant = PendulumCart.template(dt=0.05, n_substeps=5)
    step = plant.step_function()
    assert step.name_in() == ["sim_state", "u", "params"]
    assert step.name_out() == ["sim_state_next", "x", "residual_norm"]
    x0, u0 = np.array([0.4, -0.2]), np.array([3.0])
    s1, x1, r = step(x0, u0, plant.param_vector())
    assert float(r) == 0.0
    np.testing.assert_array_equal(np.asarray(s1), np.asarray(x1))
    # ZOH: one sample equals 5 RK4 steps of dt/5 with the input held.
    h = plant.dt / 5
    x = x0.copy()
    f = lambda x: plant.rhs(x, u0)  # noqa: E731
    for _ in range(5):
        k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)  # noqa: E702
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(np.asarray(x1).ravel(), x, rtol=0, atol=1e-14)
    res = plant.simulate(np.array([[3.0], [-7.0]]), x0)
    np.testing.assert_allclose(res.x[1], x, atol=1e-14)
    assert res.ok and res.x.shape == (2, 2) and res.dt == 0.05


def test_metadata():
    plant = PendulumCart.true()
    assert plant.param_names == ("m", "M", "c", "l", "g")
    np.testing.assert_array_equal(plant.param_vector(), [1.0, 1.0, 0.2, 1.0, 9.81])
    np.testing.assert_array_equal(PendulumCart.template().param_vector(), [0.9, 1.1, 1.0, 1.0, 9.81])
    layout = plant.state_layout()
    assert layout.n_x == 2 and layout.state_names == ("phi", "phidot")
    assert plant.n_u == 1 and plant.dt == 0.02
    # hanging-down rest is an equilibrium; positive force accelerates the bob backwards (phi'' < 0)
    np.testing.assert_allclose(plant.rhs([0.0, 0.0], [0.0]), [0.0, 0.0], atol=1e-15)
    assert plant.rhs([0.0, 0.0], [1.0])[1] < 0


def _compile(fun, tmp_path):
    src = fun.generate(f"{fun.name()}.c")
    shutil.move(src, tmp_path / src)
    so = tmp_path / f"{fun.name()}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-o", str(so), str(tmp_path / src), "-lm"], check=True)
    return ca.external(fun.name(), str(so))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
def test_codegen_compiled_matches_vm(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plant = PendulumCart.true()
    p = plant.param_vector()
    rng = np.random.default_rng(0)
    for fun in (plant.rhs_function(), plant.step_function()):
        ext = _compile(fun, tmp_path)
        for _ in range(20):
            x, u = rng.uniform(-3, 3, 2), rng.uniform(-10, 10, 1)
            for a, b in zip(fun.call([x, u, p]), ext.call([x, u, p])):
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-12)
    cg = ca.CodeGenerator("pc_both.c", {"with_header": True})
    cg.add(plant.rhs_function())
    cg.add(plant.step_function())
    cg.generate(str(tmp_path) + "/")
    assert (tmp_path / "pc_both.c").stat().st_size > 0


def test_bad_input_errors():
    with pytest.raises(ValueError, match="m must be > 0"):
        PendulumCartParams(m=0.0)
    with pytest.raises(ValueError, match="c must be >= 0"):
        PendulumCartParams(c=-1.0)
    with pytest.raises(ValueError, match="dt"):
        PendulumCart(dt=0.0)
    with pytest.raises(ValueError, match="n_substeps"):
        PendulumCart(n_substeps=0)
    with pytest.raises(TypeError, match="PendulumCartParams"):
        PendulumCart(params={"m": 1.0})
    plant = PendulumCart.true()
    with pytest.raises(ValueError, match="u_seq"):
        plant.simulate(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="x0"):
        plant.simulate(np.zeros((10, 1)), x0=[0.0, 0.0, 0.0])
    res = plant.simulate(np.array([[0.0], [np.nan], [0.0], [0.0]]), [0.1, 0.0])
    assert res.converged.tolist() == [True, True, False, False]
    assert np.isfinite(res.x[:2]).all() and np.isnan(res.x[2:]).all() and not res.ok


def test_equilibrium_under_constant_force():
    plant = PendulumCart.true()
    for F in (-10.0, -1.0, 0.0, 2.5):
        eq = plant.equilibrium([F])
        assert eq.converged and eq.residual < 1e-14
        assert abs(eq.x[0]) < np.pi / 2 and eq.x[1] == 0.0
        np.testing.assert_allclose(plant.rhs(eq.x, [F]), 0.0, atol=1e-14)
    # damped (c > 0): a constant force settles there from rest at phi = 0
    F = 3.0
    x = plant.simulate(np.full((3001, 1), F), [0.0, 0.0]).x
    np.testing.assert_allclose(x[-1], plant.equilibrium([F]).x, atol=1e-5)  # 60 s of decay
    with pytest.raises(ValueError, match="one finite force"):
        plant.equilibrium([1.0, 2.0])
