"""Soft-tail plant: closed forms (steady pressure, static angle, pressure time constant, bending
mode) against simulations, the static map's shape, the switching-frequency design claim, an
adaptive reference integrator, measurement noise, input bounds, and its FMUs (FMI 2/3 CS, FMI 3
ME) against the native plant."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_models import SoftTail, SoftTailParams
from fmu_models.soft_tail import orifice_flow, stiffening_angle

P = SoftTailParams()


def tail_numpy(t, x, u1, u2, q=P):
    """The model of the module docstring written again in NumPy (reference for the CasADi rhs)."""
    def chamber(p, u):
        q_out = q.c_v * np.sign(p) * (np.sqrt(abs(p) + q.p_eps) - np.sqrt(q.p_eps))
        return (q.q_max * u * (1 - p / q.p_stall) - q_out) / q.C

    p1, p2, th, om = x
    return [chamber(p1, u1), chamber(p2, u2), om, (q.a * (p1 - p2) - q.b * om - q.k1 * th - q.k3 * th**3) / q.J]


def square_wave(level, freq, T, dt=0.02):
    """Antagonistic switching: pump 1 at ``level`` and pump 2 off, swapped every half-period."""
    half = round(0.5 / freq / dt)
    k = np.arange(T)
    on1 = (k // half) % 2 == 0
    return np.column_stack([np.where(on1, level, 0.0), np.where(on1, 0.0, level)]), half


# ---------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("u1", [0.0, 0.05, 0.3, 0.7, 1.0])
def test_steady_pressure_closed_form_equals_long_simulation(u1):
    plant = SoftTail()
    u = np.array([u1, 0.4])
    p_ss = plant.steady_pressure(u)
    # closed form: inflow = outflow, to rounding
    q_in = P.q_max * u * (1 - p_ss / P.p_stall)
    assert np.abs(q_in - orifice_flow(p_ss, P.c_v, P.p_eps)).max() <= 1e-13 * P.q_max
    # 40 s from rest (> 70 pressure time constants, > 130 bending decay times): the fixed point
    x = plant.simulate(np.tile(u, (2001, 1))).x
    eq = plant.equilibrium(u)
    assert eq.converged and eq.residual <= 1e-12
    np.testing.assert_allclose(x[-1, :2], p_ss, rtol=0, atol=1e-9)  # kPa
    np.testing.assert_allclose(x[-1], eq.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plant.rhs(eq.x, u), 0.0, atol=1e-12)


def test_static_angle_solves_the_stiffening_balance():
    rng = np.random.default_rng(0)
    moments = np.concatenate([[0.0, 1e-12, -1e-12], rng.uniform(-0.2, 0.2, 200)])  # N m
    for k1, k3 in [(P.k1, P.k3), (0.02, 0.0), (0.02, 1e-14), (1e-3, 5.0)]:
        th = stiffening_angle(moments, k1, k3)
        terms = np.abs(k1 * th) + np.abs(k3 * th**3)  # the rounding scale of the balance
        assert np.all(np.abs(k1 * th + k3 * th**3 - moments) <= 1e-15 * terms), (k1, k3)
        # the unique real root (the cubic's derivative k1 + 3 k3 theta^2 > 0)
        for m, t in zip(moments[::40], th[::40]):
            roots = np.roots([k3, 0.0, k1, -m]) if k3 > 0 else np.array([m / k1])
            real = roots[np.abs(roots.imag) < 1e-9].real
            assert real.size == 1 and abs(real[0] - t) <= 1e-9 * max(1.0, abs(t))
    plant = SoftTail()
    for u in ([0.6, 0.1], [0.2, 0.95], [1.0, 0.0]):
        p1, p2 = plant.steady_pressure(u)
        th = plant.static_angle(u)
        assert abs(P.k1 * th + P.k3 * th**3 - P.a * (p1 - p2)) <= 1e-15
        assert plant.equilibrium(u).x[2] == pytest.approx(float(th), abs=1e-15)
    with pytest.raises(ValueError, match="k1 > 0"):
        stiffening_angle(1.0, 0.0, 1.0)


@pytest.mark.parametrize("u0,du", [(0.1, 1e-4), (0.5, 1e-4), (1.0, -1e-4), (0.0, 1e-6)])
def test_pressure_time_constant_matches_a_step_response_fit(u0, du):
    """Small step of one duty from its equilibrium; tau from a log-linear fit of
    p_ss_new - p(t) over three time constants equals C / (dq_out/dp + q_max u / p_stall)."""
    plant = SoftTail()
    tau = float(plant.pressure_time_constant(u0))
    x0 = plant.equilibrium([u0, 0.0]).x
    T = int(3 * tau / plant.dt) + 1
    p = plant.simulate(np.tile([u0 + du, 0.0], (T, 1)), x0).x[:, 0]
    gap = np.abs(float(plant.steady_pressure(u0 + du)) - p)
    t = np.arange(T) * plant.dt
    slope = np.polyfit(t, np.log(gap), 1)[0]
    assert -1 / slope == pytest.approx(tau, rel=2e-3), (-1 / slope, tau)
    # closed form written out independently
    p_ss = float(plant.steady_pressure(u0))
    expected = P.C / (P.c_v / (2 * np.sqrt(p_ss + P.p_eps)) + P.q_max * u0 / P.p_stall)
    assert tau == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("u", [[0.0, 0.0], [0.5, 0.2], [0.3, 0.9], [1.0, 0.0]])
def test_small_signal_bending_mode_matches_closed_form(u):
    """An angular-rate impulse at the static state: the free response is an AR(2) sequence whose
    poles give omega_n = sqrt(k_eff / J) and zeta = b / (2 sqrt(k_eff J)), k_eff = k1 + 3 k3 theta*^2
    (the pressures do not depend on theta, so they stay at their steady values)."""
    plant = SoftTail()
    eq = plant.equilibrium(u)
    x0 = eq.x + np.array([0.0, 0.0, 0.0, 1e-5])
    x = plant.simulate(np.tile(u, (151, 1)), x0).x  # 3 s
    assert np.abs(x[:, :2] - eq.x[:2]).max() <= 1e-12  # kPa
    e = x[:, 2] - eq.x[2]
    alpha = np.linalg.lstsq(np.column_stack([e[1:-1], e[:-2]]), e[2:], rcond=None)[0]
    s = np.log(np.roots([1.0, -alpha[0], -alpha[1]]).astype(complex)) / plant.dt
    omega_n, zeta = abs(s[0]), -s[0].real / abs(s[0])
    k_eff = P.k1 + 3 * P.k3 * eq.x[2] ** 2
    assert omega_n == pytest.approx(np.sqrt(k_eff / P.J), rel=1e-5)
    assert zeta == pytest.approx(P.b / (2 * np.sqrt(k_eff * P.J)), rel=1e-4)
    closed = (np.sqrt(k_eff / P.J), P.b / (2 * np.sqrt(k_eff * P.J)))
    assert (eq.info["omega_n"], eq.info["zeta"]) == pytest.approx(closed, rel=1e-14)


def test_static_map_is_monotone_saturating_and_antisymmetric():
    plant = SoftTail()
    L = np.linspace(0.0, 1.0, 201)
    th = plant.static_angle(np.column_stack([L, np.zeros_like(L)]))
    assert th[0] == 0.0 and np.all(np.diff(th) > 0)
    slope = np.diff(th) / np.diff(L)
    assert slope[-1] < 0.1 * slope.max()  # saturates towards the envelope
    assert plant.bending_envelope == pytest.approx(th[-1], abs=0) and 1.3 < plant.bending_envelope < 1.45
    np.testing.assert_allclose(plant.static_angle(np.column_stack([np.zeros_like(L), L])), -th, rtol=0, atol=1e-15)
    np.testing.assert_allclose(plant.static_angle(np.column_stack([L, L])), 0.0, atol=0)
    # nonlinear: far from proportional to the duty
    assert th[100] / th[-1] > 0.75  # half duty already gives over 3/4 of the envelope
    # every pair of duties stays inside the envelope
    grid = np.random.default_rng(1).uniform(0, 1, (500, 2))
    assert np.abs(plant.static_angle(grid)).max() <= plant.bending_envelope


def test_switching_frequencies_span_quasi_static_to_dynamic():
    """The design numbers of the module docstring: fraction of the static angle reached at the
    end of each half-period of antagonistic switching (periodic regime)."""
    plant = SoftTail()
    expected = {0.5: (0.991, 0.896, 0.710), 1.0: (0.998, 0.925, 0.678)}
    for level, fractions in expected.items():
        static = float(plant.static_angle([level, 0.0]))
        for freq, want in zip((0.25, 0.5, 1.0), fractions):
            u, half = square_wave(level, freq, 1201)  # 24 s
            x = plant.simulate(u).x
            ends = half * np.arange(1, len(x) // half + 1)
            ends = ends[ends * plant.dt >= 12.0]  # ends of the half-periods after 12 s
            reached = np.abs(x[ends, 2]).mean() / static
            assert reached == pytest.approx(want, abs=2e-3), (level, freq, reached)


def test_matches_adaptive_integrator_on_a_switching_sequence_with_rk4_order():
    """RK4 (10 sub-steps of 2 ms) against DOP853 (rtol = atol = 1e-13) on the NumPy model.
    Measured: largest errors 2.3e-7 kPa, 2.8e-8 rad, 7.8e-7 rad/s, where a pump starts from
    0 kPa (the orifice law curves over p_eps = 0.5 kPa, which the pressure crosses within one
    sub-step); 20 and 40 sub-steps divide them by 15.3 and 15.8 (fourth order)."""
    u, half = square_wave(0.8, 1.0, 301)  # 6 s at 1 Hz
    u[150:] *= 0.5  # and a level change
    xk, ref = np.zeros(4), [np.zeros(4)]
    for j in range(0, 300, half):  # u is constant over each half-period: one solve per hold
        t = np.arange(half + 1) * 0.02
        sol = solve_ivp(tail_numpy, (0, t[-1]), xk, args=tuple(u[j]), method="DOP853", rtol=1e-13, atol=1e-13,
                        t_eval=t)
        ref.extend(sol.y.T[1:])
        xk = sol.y[:, -1]
    ref = np.array(ref)
    errs = np.array([np.abs(SoftTail(n_substeps=n).simulate(u).x - ref).max(axis=0) for n in (10, 20, 40)])
    assert np.all(errs[0] < [5e-7, 5e-7, 6e-8, 1.5e-6]), errs[0]  # kPa, kPa, rad, rad/s
    ratios = errs[:-1] / errs[1:]
    assert np.all((ratios > 13) & (ratios < 19)), ratios


# ---------------------------------------------------------------------------- contract
def test_metadata_and_contract():
    plant = SoftTail()
    assert plant.param_names == ("C", "q_max", "p_stall", "c_v", "p_eps", "a", "J", "b", "k1", "k3")
    np.testing.assert_array_equal(plant.param_vector(), [0.12, 20.0, 80.0, 1.2, 0.5, 1.6e-3, 1.25e-4, 1e-3, 0.02, 0.02])
    assert plant.state_layout().state_names == ("p1", "p2", "theta", "omega")
    assert (plant.n_x, plant.n_u, plant.dt, plant.n_substeps) == (4, 2, 0.02, 10)
    step = plant.step_function()
    assert step.name_in() == ["sim_state", "u", "params"]
    assert step.name_out() == ["sim_state_next", "x", "residual_norm"]
    x0, u0 = np.array([10.0, 3.0, 0.2, -1.0]), np.array([0.7, 0.1])
    s1, x1, r = step(x0, u0, plant.param_vector())
    assert float(r) == 0.0 and np.array_equal(np.asarray(s1), np.asarray(x1))
    np.testing.assert_allclose(plant.simulate(np.vstack([u0, u0]), x0).x[1], np.asarray(x1).ravel(), atol=1e-15)
    np.testing.assert_allclose(plant.one_step(x0[None], u0[None])[0], np.asarray(x1).ravel(), atol=1e-15)
    np.testing.assert_allclose(plant.rhs(x0, u0), tail_numpy(0, x0, *u0), rtol=1e-14)
    # the Jacobian is finite at zero pressure (smoothed orifice) and has the orifice's slope there
    import casadi as ca

    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    jac = ca.Function("j", [xs, us], [ca.jacobian(plant.rhs_function()(xs, us, plant.param_vector()), xs)])
    J0 = np.asarray(jac(np.zeros(4), np.zeros(2)))
    assert np.isfinite(J0).all() and J0[0, 0] == pytest.approx(-P.c_v / (2 * np.sqrt(P.p_eps)) / P.C, rel=1e-14)
    assert J0[0, 0] == pytest.approx(-1 / float(plant.pressure_time_constant(0.0)), rel=1e-14)


def test_measurement_noise_is_output_side_and_seeded():
    plant = SoftTail()
    u, _ = square_wave(0.6, 0.5, 2001)
    clean = plant.simulate(u)
    np.testing.assert_array_equal(clean.y, clean.x[:, 2:3])
    assert clean.ok and clean.noise_std == 0.0 and clean.y.shape == (2001, 1)
    a = plant.simulate(u, noise_std=0.01, seed=3)
    b = plant.simulate(u, noise_std=0.01, seed=3)
    c = plant.simulate(u, noise_std=0.01, seed=4)
    np.testing.assert_array_equal(a.x, clean.x)  # the states are not touched
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    assert np.std(a.y - clean.y) == pytest.approx(0.01, rel=0.05) and abs(np.mean(a.y - clean.y)) < 1e-3
    with pytest.raises(ValueError, match="noise_std"):
        plant.simulate(u, noise_std=-0.1)


def test_input_bounds_and_bad_input_errors():
    plant = SoftTail()
    for bad in (1.2, -0.01):
        with pytest.raises(ValueError, match=r"outside the PWM duty range \[0.0, 1.0\]"):
            plant.simulate(np.tile([0.5, bad], (5, 1)))
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.one_step(np.zeros((1, 4)), np.array([[bad, 0.0]]))
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.equilibrium([bad, 0.0])
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.static_angle([0.0, bad])
    res = plant.simulate(np.tile([1.0 + 1e-12, -1e-12], (3, 1)))  # rounding of a bound is clipped onto it
    np.testing.assert_array_equal(res.u, np.tile([1.0, 0.0], (3, 1)))
    np.testing.assert_array_equal(plant.u_min, [0.0, 0.0])
    np.testing.assert_array_equal(plant.u_max, [1.0, 1.0])
    res = plant.simulate(np.array([[0.5, 0.0], [np.nan, 0.0], [0.5, 0.0], [0.5, 0.0]]))  # NaN: failed from there on
    assert res.converged.tolist() == [True, True, False, False] and not res.ok and np.isnan(res.y[2:]).all()
    with pytest.raises(ValueError, match="u_seq must have shape"):
        plant.simulate(np.zeros((5, 1)))
    with pytest.raises(ValueError, match="x0"):
        plant.simulate(np.zeros((5, 2)), x0=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"PWM duties \[u1, u2\]"):
        plant.equilibrium([0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="finite PWM duties"):
        plant.equilibrium([np.nan, 0.0])
    for name in ("C", "q_max", "p_stall", "c_v", "p_eps", "a", "J", "k1"):
        with pytest.raises(ValueError, match=f"{name} must be a finite number > 0"):
            SoftTailParams(**{name: 0.0})
    for name in ("b", "k3"):
        with pytest.raises(ValueError, match=f"{name} must be a finite number >= 0"):
            SoftTailParams(**{name: -1.0})
    with pytest.raises(TypeError, match="SoftTailParams"):
        SoftTail(params={"C": 1.0})


# ---------------------------------------------------------------------------- FMUs
@pytest.fixture(scope="module")
def fmus():
    pytest.importorskip("fmpy")
    from fmu_models.packaging.testing import cached_fmu

    return {(v, k): cached_fmu("soft_tail", v, k) for v, k in ((2, "cs"), (3, "cs"), (3, "me"))}


STATES = ["p1", "p2", "theta", "omega"]


@pytest.mark.parametrize("version", [2, 3])
def test_cs_fmu_matches_the_native_plant_over_a_switching_sequence(fmus, version):
    import fmpy
    from fmpy.validation import validate_fmu

    from fmu_models.packaging.testing import (
        exported_symbols,
        fmi_function_names,
        held_inputs,
        input_signal,
    )

    fmu = fmus[version, "cs"]
    assert validate_fmu(str(fmu)) == []
    assert exported_symbols(fmu) == fmi_function_names(version)
    md = fmpy.read_model_description(str(fmu))
    bounds = {v.name: (float(v.min), float(v.max)) for v in md.modelVariables if v.causality == "input"}
    assert bounds == {"u1": (0.0, 1.0), "u2": (0.0, 1.0)}
    plant = SoftTail()
    u, _ = square_wave(0.9, 1.0, 301)
    u[100:200] = square_wave(0.4, 0.5, 100)[0]  # 0.5 Hz at another level in the middle
    t = np.arange(301) * plant.dt
    for interval in (plant.dt, 5 * plant.dt):
        res = fmpy.simulate_fmu(str(fmu), stop_time=6.0, output_interval=interval,
                                input=input_signal(["u1", "u2"], t, u), output=STATES)
        assert res["time"][-1] == pytest.approx(6.0, abs=1e-12)  # also guards a truncated FMI 2 result
        ref = plant.simulate(held_inputs(u, plant.dt, res["time"])).x[np.rint(res["time"] / plant.dt).astype(int)]
        got = np.column_stack([res[n] for n in STATES])
        assert np.abs(got - ref).max() <= 1e-9, np.abs(got - ref).max()
    # parameters are FMU parameters: a changed compliance as natively
    res = fmpy.simulate_fmu(str(fmu), stop_time=2.0, start_values={"C": 0.3, "u1": 0.7}, output=STATES)
    import dataclasses

    ref = SoftTail(dataclasses.replace(P, C=0.3)).simulate(np.tile([0.7, 0.0], (101, 1))).x
    assert np.abs(np.column_stack([res[n] for n in STATES]) - ref).max() <= 1e-9


@pytest.mark.parametrize("version", [2, 3])
def test_cs_fmu_refuses_duties_outside_the_range(fmus, version):
    from fmu_models.packaging.testing import open_instance, refused

    log = []
    inst = open_instance(fmus[version, "cs"], log)
    setter = inst.setReal if version == 2 else inst.setFloat64
    try:
        with refused(inst):
            setter([5], [1.5])  # u1
        with refused(inst):
            setter([6], [-0.1])  # u2
        with refused(inst):
            setter([7], [0.0])  # C must be > 0
        setter([5, 6], [1.0, 0.0])  # the bounds themselves are accepted
        if version == 2:
            inst.setupExperiment(startTime=0.0)
            inst.enterInitializationMode()
        else:
            inst.enterInitializationMode(startTime=0.0)
        inst.exitInitializationMode()
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.02)
        with refused(inst):  # also between steps
            setter([5], [1.0 + 1e-6])
        assert any("outside its range" in m for _, _, m in log)
    finally:
        inst.terminate()
        inst.freeInstance()


def test_me_fmu_matches_a_reference_integrator(fmus):
    import fmpy
    from fmpy.validation import validate_fmu

    fmu = fmus[3, "me"]
    assert validate_fmu(str(fmu)) == []
    md = fmpy.read_model_description(str(fmu))
    assert md.modelExchange is not None and len(md.derivatives) == 4
    res = fmpy.simulate_fmu(str(fmu), stop_time=4.0, output_interval=0.05, relative_tolerance=1e-10,
                            start_values={"u1": 0.6, "u2": 0.1}, output=STATES)
    assert res["time"][-1] == pytest.approx(4.0)
    plant = SoftTail()
    sol = solve_ivp(lambda t, x: plant.rhs(x, [0.6, 0.1]), (0, 4.0), np.zeros(4), method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=res["time"])
    scale = np.array([50.0, 50.0, 1.0, 10.0])
    assert np.abs((np.column_stack([res[n] for n in STATES]) - sol.y.T) / scale).max() <= 1e-7


def test_cli_lists_and_builds_the_plant(tmp_path, capsys):
    pytest.importorskip("fmpy")
    from anchortools.cli import main

    assert main(["fmu", "list"]) == 0
    assert "soft_tail" in capsys.readouterr().out.split()
    assert main(["fmu", "build", "soft_tail", "--out", str(tmp_path), "--fmi", "3", "--kind", "me"]) == 0
    assert (tmp_path / "soft_tail_fmi3_me.fmu").exists()
